"""CAN log files as users have them: format detection, candump text, channel maps, ASC times.

- Formats: ``candump`` (can-utils ``candump -l``/``-L`` lines ``(sec.usec) dev id#data`` and the
  default ``candump`` screen format ``dev id [n] b0 b1 ...``), ``asc``, ``blf``, ``trc``, ``csv``
  and ``mf4`` (python-can's readers). The format comes from ``--format``, else the suffix
  (``.log`` is candump), else the content (any suffix, ``.txt`` included, holding candump lines).
- Candump text: blank lines and comment lines (``#``, ``;``, ``//``) are skipped; a line that is
  no frame is skipped and counted (:attr:`CandumpReader.skipped`, first line number kept), so a
  capture with a header still loads.
- Channel maps: ``--map can0=tractor,can1=steering_io`` renames a log's channels to ehpv's bus
  names wherever a log meets a node or a bus (:func:`parse_map`). BLF, ASC,
  TRC and MF4 store channel numbers only: their writer leaves a sidecar
  ``<log>.channels.json`` (number -> bus name) that the reader uses.
- :class:`AscWriter`: python-can's ASC writer formats the header's milliseconds without zero
  padding (10 ms written ``.10``, read back as 100 ms) and dates the header at the writer's
  creation rather than at the first frame; this one writes ``.010`` and the first frame's time,
  with the relative times counted from that millisecond, so absolute times read back exact to
  the microsecond.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Iterator
from datetime import datetime
from pathlib import Path

import can

from dbc.errors import ConfigError, DataError
from tools.data.outputs import write_json

FORMATS = ("candump", "asc", "blf", "trc", "csv", "mf4")
BY_SUFFIX = {
    ".log": "candump",
    ".asc": "asc",
    ".blf": "blf",
    ".trc": "trc",
    ".csv": "csv",
    ".mf4": "mf4",
}
NUMBERED = ("asc", "blf", "trc", "mf4")
_COMMENT = ("#", ";", "//")
_L_LINE = re.compile(
    r"^\((?P<ts>\d+\.\d+)\)\s+(?P<dev>\S+)\s+(?P<id>[0-9A-Fa-f]{1,8})"
    r"(?P<sep>##?)(?P<data>\S*)(?:\s+(?P<dir>[RT]))?\s*$"
)
_SCREEN_LINE = re.compile(
    r"^(?:\((?P<ts>\d+\.\d+)\)\s+)?(?P<dev>\S+)\s+(?P<id>[0-9A-Fa-f]{3}|[0-9A-Fa-f]{8})"
    r"\s+\[(?P<n>\d+)\]\s*(?P<data>(?:[0-9A-Fa-f]{2}\s*)*|remote request)\s*$"
)
CAN_ERR_FLAG = 0x20000000


def parse_map(spec: str | None) -> dict[str, str]:
    """``"can0=tractor,can1=steering_io"`` -> ``{"can0": "tractor", "can1": "steering_io"}``."""
    if not spec:
        return {}
    out = {}
    for part in spec.split(","):
        src, eq, dst = part.strip().partition("=")
        if not eq or not src or not dst:
            raise ConfigError(f"--map {spec!r}: expected LOGCHANNEL=BUS[,LOGCHANNEL=BUS...]")
        out[src.strip()] = dst.strip()
    return out


def check_map_targets(mapping: dict[str, str], buses: tuple[str, ...]) -> None:
    """A channel map whose targets are all bus names in ``buses`` (else a ConfigError)."""
    bad = sorted(v for v in mapping.values() if v not in buses)
    if bad:
        raise ConfigError(f"--map: bus {bad[0]!r} unknown, expected one of {list(buses)}")


def format_of(path: str | Path, fmt: str | None = None) -> str:
    """The log format of ``path``: ``fmt`` if given, else by suffix, else by content."""
    if fmt is not None:
        if fmt not in FORMATS:
            raise ConfigError(f"--format {fmt!r}: expected one of {list(FORMATS)}")
        return fmt
    suf = Path(path).suffix.lower()
    if suf in BY_SUFFIX:
        return BY_SUFFIX[suf]
    if _looks_like_candump(Path(path)):
        return "candump"
    raise ConfigError(
        f"log file {path}: format unknown from the suffix {suf!r} and the content; "
        f"pass --format (one of {list(FORMATS)})"
    )


def _looks_like_candump(path: Path) -> bool:
    try:
        with open(path, encoding="ascii", errors="replace") as f:
            for k, line in enumerate(f):
                s = line.strip()
                if not s or s.startswith(_COMMENT):
                    continue
                if _L_LINE.match(s) or _SCREEN_LINE.match(s):
                    return True
                if k > 50:
                    return False
    except OSError:
        return False
    return False


class CandumpReader:
    """Frames of a candump text file (see the module docstring); iterate once."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.skipped = 0
        self.first_skipped: int | None = None

    def __iter__(self) -> Iterator[can.Message]:
        t_screen = 0.0
        with open(self.path, encoding="ascii", errors="replace") as f:
            for lineno, line in enumerate(f, 1):
                s = line.strip()
                if not s or s.startswith(_COMMENT):
                    continue
                msg = _l_frame(s) or _screen_frame(s)
                if msg is None:
                    self.skipped += 1
                    if self.first_skipped is None:
                        self.first_skipped = lineno
                    continue
                if msg.timestamp is None:  # the screen format has no time: keep file order
                    msg.timestamp = t_screen
                    t_screen += 1e-6
                yield msg


def _l_frame(s: str) -> can.Message | None:
    m = _L_LINE.match(s)
    if m is None:
        return None
    cid, data, fd = m["id"], m["data"], m["sep"] == "##"
    ext = len(cid) > 3
    aid = int(cid, 16)
    kw = {}
    if data.upper().startswith("R"):
        kw = {"is_remote_frame": True, "dlc": int(data[1:] or "0", 16)}
        payload = b""
    else:
        flags = 0
        if fd:
            flags, data = int(data[:1] or "0", 16), data[1:]
            kw = {"is_fd": True, "bitrate_switch": bool(flags & 1)}
        if len(data) % 2:
            return None
        payload = bytes.fromhex(data)
    err = ext and bool(aid & CAN_ERR_FLAG)
    return can.Message(
        timestamp=float(m["ts"]), arbitration_id=aid & 0x1FFFFFFF if not err else 0,
        is_extended_id=ext, data=payload, channel=m["dev"], is_error_frame=err, check=False,
        is_rx=m["dir"] != "T", **kw,
    )  # fmt: skip


def _screen_frame(s: str) -> can.Message | None:
    m = _SCREEN_LINE.match(s)
    if m is None:
        return None
    cid = m["id"]
    remote = m["data"] == "remote request"
    payload = b"" if remote else bytes.fromhex(m["data"].replace(" ", ""))
    if not remote and len(payload) != int(m["n"]):
        return None
    return can.Message(
        timestamp=float(m["ts"]) if m["ts"] else None, arbitration_id=int(cid, 16),
        is_extended_id=len(cid) == 8, data=payload, channel=m["dev"], is_remote_frame=remote,
        dlc=int(m["n"]), check=False,
    )  # fmt: skip


def python_can_reader(path: str | Path, fmt: str):
    """python-can's reader for ``fmt`` (whatever the suffix); ASC with absolute times."""
    cls = {
        "asc": can.ASCReader,
        "blf": can.BLFReader,
        "trc": can.TRCReader,
        "csv": can.CSVReader,
        "mf4": can.MF4Reader,
    }[fmt]
    kw = {"relative_timestamp": False} if fmt == "asc" else {}
    return cls(str(path), **kw)


# ---------------------------------------------------------------------------- channel sidecar
def sidecar_path(path: str | Path) -> Path:
    """Where a numbered-channel log keeps its number -> bus-name map."""
    return Path(str(path) + ".channels.json")


def write_sidecar(path: str | Path, numbers: dict[str, int]) -> None:
    """Write ``<path>.channels.json``: {"0": "tractor", ...} (python-can's channel numbers).

    By :mod:`tools.data.outputs` (a temporary file renamed into place): an interrupted write leaves
    the map as it was. It replaces the map of an earlier log of the same name, which would
    name the channels of a log no longer there."""
    doc = {"format": "ehpv channel map", "channels": {str(n): b for b, n in numbers.items()}}
    write_json(sidecar_path(path), doc, force=True)


def read_sidecar(path: str | Path) -> dict[int, str] | None:
    """The channel map of a log's sidecar, None when it has none."""
    p = sidecar_path(path)
    if not p.is_file():
        return None
    try:
        doc = json.loads(p.read_text())
        return {int(k): str(v) for k, v in doc["channels"].items()}
    except (ValueError, KeyError, TypeError) as exc:
        raise DataError(
            f"channel map {p}: {exc}; expected {{'channels': {{'0': 'tractor'}}}}"
        ) from None


# ---------------------------------------------------------------------------- ASC writer
class AscWriter(can.ASCWriter):
    """python-can's ASC writer with zero-padded milliseconds and the first frame's date."""

    @staticmethod
    def _date(dt: datetime) -> str:
        return dt.strftime(f"%a %b %d %H:%M:%S.{dt.microsecond // 1000:03d} %Y")

    def _format_header_datetime(self, dt: datetime) -> str:
        return self._date(dt)

    def log_event(self, message: str, timestamp: float | None = None) -> None:
        if message and not self.header_written:
            # the header's time has millisecond resolution: count from that millisecond
            t0 = math.floor((timestamp or 0.0) * 1000.0) / 1000.0
            date = self._date(datetime.fromtimestamp(t0))
            end = self.file.tell()
            self.file.seek(0)
            self.file.write(f"date {date}\n")  # same width as the line written at creation
            self.file.seek(end)
            self.file.write(f"Begin Triggerblock {date}\n")
            self.header_written = True
            self.started = self.last_timestamp = t0
            super().log_event("Start of measurement")
        super().log_event(message, timestamp)
