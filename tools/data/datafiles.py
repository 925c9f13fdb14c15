"""Readers and writers of runs: CSV (a DAQ export), ASAM MDF4 (asammdf), CAN logs (python-can).

Every reader returns a :class:`Run` on the channel schema of :mod:`tools.data.channels` in SI units
on a uniform time base. Every broken input ends in one :class:`dbc.errors.DataError` naming the
file, the channel and what was expected: a wrong unit, a missing or misnamed channel, a
truncated record, a non-monotonic time base. A reader never modifies its input; a non-uniform
or multi-rate time base is resampled only with a :class:`DataWarning`. A writer never
overwrites an existing file unless ``force=True`` and writes through a temporary file, so an
interrupted write never leaves half a file under the final name.

A run file holds the channels and nothing else: no metadata about how the run was made.

CAN logs (``.asc``, ``.blf``, ``.log``, ``.trc``, python-can's ``.csv`` and candump text under
any suffix, ``.txt`` included) are read by :mod:`tools.data.log_formats` (candump comment lines
skipped, other lines that are no frame counted in the account) and decoded through the
project's DBC codec (:mod:`dbc`): ``DAQ_Hydraulics`` (pressures, flows), ``DAQ_Status`` (oil
temperature, DAQ engine speed), ``LVDT`` (spool position), ``SolenoidDrive`` (spool command =
drive * full stroke), ``WheelAngleLeft`` / ``WheelAngleRight`` and ``EEC1`` (engine speed).
Frames are sorted to their bus by identifier format: 29-bit frames on the tractor bus, 11-bit
frames on the steering I/O bus.
"""

from __future__ import annotations

import contextlib
import csv
import difflib
import gc
import hashlib
import io
import os
import sys
import warnings
from collections import Counter
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dbc import Codec, load_database
from dbc.errors import DataError
from tools.data import channels as ch
from tools.data import log_formats
from tools.data.inputs import Account, Span, assemble
from tools.data.outputs import atomic_path, refuse_fifo, write_bytes

SAMPLE_RATE = 1000.0  # Hz, the reference DAQ's rate
SPOOL_STROKE = 4e-3  # m, full spool stroke: SolenoidDrive 1.0 = 4 mm set-point (paper)
_JITTER = 0.01  # relative deviation of a sample interval still taken as uniform
CAN_SUFFIXES = (".asc", ".blf", ".log", ".trc")
MDF_SUFFIXES = (".mf4", ".mdf")
RUN_SUFFIXES = (".csv", *MDF_SUFFIXES, *CAN_SUFFIXES)  # what write_run writes
RUN_SUFFIX_TEXT = ", ".join(RUN_SUFFIXES[:-1]) + " or " + RUN_SUFFIXES[-1]  # for messages


class DataWarning(UserWarning):
    """A data file was read but changed on the way in (resampled, re-gridded)."""


@dataclass
class Run:
    """One record on the channel schema, SI units, uniform time base ``t`` [s]."""

    name: str
    t: np.ndarray
    data: dict[str, np.ndarray]
    source: str = ""
    notes: list[str] = field(default_factory=list)
    account: Account | None = None  # what the file measured and what of it this run uses

    def __getitem__(self, channel: str) -> np.ndarray:
        if channel == "time":
            return self.t
        return self.data[channel]

    @property
    def dt(self) -> float:
        """Sample interval [s]."""
        return float(self.t[1] - self.t[0]) if len(self.t) > 1 else 0.0

    @property
    def duration(self) -> float:
        return float(self.t[-1] - self.t[0]) if len(self.t) else 0.0

    def copy(self) -> Run:
        return Run(
            self.name,
            self.t.copy(),
            {k: v.copy() for k, v in self.data.items()},
            self.source,
            list(self.notes),
            self.account,
        )


# ----------------------------------------------------------------------------- checks


def _suggest(name: str) -> str:
    close = difflib.get_close_matches(name, ch.CHANNEL_NAMES, n=1, cutoff=0.6)
    return f" (did you mean {close[0]!r}?)" if close else ""


def _check_columns(names: Iterable[str], source: str) -> None:
    names = list(names)
    for n in names:
        if n not in ch.CHANNELS:
            raise DataError(
                f"{source}: channel {n!r} is not in the schema{_suggest(n)}; expected channels "
                f"{', '.join(ch.CHANNEL_NAMES)}"
            )
    seen = set()
    for n in names:
        if n in seen:
            raise DataError(f"{source}: channel {n!r} appears twice; expected each channel once")
        seen.add(n)
    missing = [
        n
        for n in ch.CHANNEL_NAMES
        if n not in seen and n not in ch.DERIVED_CHANNELS and n not in ch.OPTIONAL_CHANNELS
    ]
    if missing:
        exp = ch.file_unit(missing[0])
        raise DataError(
            f"{source}: channel {missing[0]!r} is missing; expected a column "
            f"'{missing[0]} [{exp}]'"
            + (f" (also missing: {', '.join(missing[1:])})" if missing[1:] else "")
        )


def finish_run(
    name: str,
    t: np.ndarray,
    data: dict[str, np.ndarray],
    source: str,
    rate: float | None = None,
    allow_gaps: bool = False,
    fmt: str = "csv",
) -> list[Run]:
    """Channels on one shared time base -> the runs to use (one, or with ``allow_gaps`` the
    pieces between excluded spans), Eq. 1 power derived where the file has none.

    ``rate`` forces a grid rate [Hz]; by default a uniform record is kept as it is and a
    non-uniform one goes onto a grid at its median rate (see :mod:`tools.data.inputs`)."""
    t = np.asarray(t, dtype=float)
    series = {n: (t, np.asarray(v, float)) for n, v in data.items()}
    if not series:
        series = {"time": (t, t)}
    return _runs_of(name, source, fmt, series, rate=rate, allow_gaps=allow_gaps)


def _runs_of(name: str, source: str, fmt: str, series, **kw) -> list[Run]:
    pieces, account = assemble(source, fmt, series, **kw)
    runs = []
    for k, p in enumerate(pieces):
        data = dict(p.data)
        data.pop("time", None)
        if "hydraulic_power" not in data:
            data["hydraulic_power"] = ch.hydraulic_power(
                data["pressure_a"], data["pressure_b"], data["flow_a"], data["flow_b"]
            )
        label = name if len(pieces) == 1 else f"{name}@{p.t[0]:.3f}s"
        runs.append(Run(label, p.t, data, source, list(account.notes), account))
        if k == 0:
            for note in account.notes:
                warnings.warn(note, DataWarning, stacklevel=4)
    return runs


# ----------------------------------------------------------------------------- CSV


def _split_header(field_: str) -> tuple[str, str | None]:
    f = field_.strip().strip('"')
    for o, c in (("[", "]"), ("(", ")")):
        if f.endswith(c) and o in f:
            i = f.rindex(o)
            return f[:i].strip(), f[i + 1 : -1].strip()
    if "/" in f and f.split("/", 1)[0] in ch.CHANNELS:
        a, b = f.split("/", 1)
        return a.strip(), b.strip()
    return f, None


def _is_can_csv(first: str) -> bool:
    return first.replace(" ", "").lower().startswith("timestamp,arbitration_id")


def read_csv(
    path: str | os.PathLike, rate: float | None = None, allow_gaps: bool = False
) -> list[Run]:
    """Read a DAQ export: one header row ``name [unit]`` (or a name row and a unit row), then
    one row per sample; ``#`` lines are comments. Delimiter ``,``, ``;`` or tab."""
    path = Path(path)
    src = str(path)
    try:
        text = path.read_text(encoding="utf-8-sig")
    except OSError as exc:
        raise DataError(
            f"{src}: cannot read ({exc.strerror}); expected a readable CSV file"
        ) from exc
    except UnicodeDecodeError as exc:
        raise DataError(f"{src}: not a text file; expected a CSV DAQ export") from exc
    lines = [
        (i + 1, ln)
        for i, ln in enumerate(text.splitlines())
        if ln.strip() and not ln.lstrip().startswith("#")
    ]
    if not lines:
        raise DataError(f"{src}: empty; expected a header 'time [s],...' and samples")
    header = lines[0][1]
    delim = max((",", ";", "\t"), key=header.count)
    fields = next(csv.reader([header], delimiter=delim))
    names, units = zip(*(_split_header(f) for f in fields), strict=True)
    names, units = list(names), list(units)
    body = lines[1:]
    if any(u is None for u in units):
        if body and not _looks_numeric(body[0][1], delim):
            units = [u.strip().strip('"') for u in next(csv.reader([body[0][1]], delimiter=delim))]
            body = body[1:]
            if len(units) != len(names):
                raise DataError(
                    f"{src}: unit row has {len(units)} fields for {len(names)} channels"
                )
        else:
            n = names[[u is None for u in units].index(True)]
            raise DataError(
                f"{src}: channel {n!r} has no unit; expected "
                f"'{n} [{ch.file_unit(n) if n in ch.CHANNELS else '?'}]'"
            )
    _check_columns(names, src)
    for n, u in zip(names, units, strict=True):
        ch.check_unit(n, u, src)
    ncol = len(names)
    for lineno, ln in body:
        k = ln.count(delim) + 1
        if k != ncol:
            raise DataError(
                f"{src}: line {lineno} has {k} fields; expected {ncol} "
                f"({'truncated record' if k < ncol else 'extra fields'})"
            )
    if not body:
        raise DataError(f"{src}: no samples after the header; expected one row per sample")
    try:
        arr = np.loadtxt(io.StringIO("\n".join(ln for _, ln in body)), delimiter=delim, ndmin=2)
    except ValueError as exc:
        bad = _first_bad_field(body, delim, names)
        raise DataError(f"{src}: {bad or exc}") from exc
    cols = {n: ch.to_si(n, arr[:, i]) for i, n in enumerate(names)}
    t = cols.pop("time")
    return finish_run(path.stem, t, cols, src, rate, allow_gaps)


def _looks_numeric(line: str, delim: str) -> bool:
    try:
        float(line.split(delim)[0])
        return True
    except ValueError:
        return False


def _first_bad_field(body, delim, names) -> str | None:
    for lineno, ln in body:
        for j, f in enumerate(ln.split(delim)):
            try:
                float(f)
            except ValueError:
                return (
                    f"line {lineno}, channel {names[j]!r}: {f.strip()!r} is not a number; "
                    f"expected a number in {ch.file_unit(names[j])}"
                )
    return None


def written_channels(run: Run) -> tuple[str, ...]:
    """The schema's channels a file of ``run`` carries: all of them but an optional input the
    run does not have."""
    return tuple(n for n in ch.CHANNEL_NAMES if n not in ch.OPTIONAL_CHANNELS or n in run.data)


def write_csv(run: Run, path: str | os.PathLike, force: bool = False) -> Path:
    """Write ``run`` as a DAQ export: header ``name [unit]``, engineering units, a row a sample."""
    path = Path(path)
    names = written_channels(run)
    cols = [ch.from_si("time", run.t)] + [ch.from_si(n, run.data[n]) for n in names[1:]]
    header = ",".join(f"{n} [{ch.file_unit(n)}]" for n in names)
    buf = io.StringIO()
    fmt = ["%.6f"] + ["%.9g"] * (len(cols) - 1)
    np.savetxt(buf, np.column_stack(cols), delimiter=",", fmt=fmt, header=header, comments="")
    return write_bytes(path, buf.getvalue().encode(), force)


# ----------------------------------------------------------------------------- MDF4


def read_mdf(
    path: str | os.PathLike, rate: float | None = None, allow_gaps: bool = False
) -> list[Run]:
    """Read an ASAM MDF4 file written by a DAQ or by :func:`write_mdf` (asammdf); channels on
    different time bases are each checked for gaps and coverage (:mod:`tools.data.inputs`)."""
    from asammdf import MDF

    path = Path(path)
    src = str(path)
    if not path.is_file():
        raise DataError(f"{src}: no such file; expected an MDF4 file")
    with open(path, "rb") as f:
        if f.read(3) != b"MDF":
            raise DataError(f"{src}: no MDF identification block; expected ASAM MDF 4.x")
    why = ""
    with _half_built_quiet():
        try:
            mdf = MDF(str(path))
        except Exception as exc:  # asammdf raises many kinds on a broken file
            why = _one_line(exc)
        if why:
            gc.collect()  # the half-built object sits in a reference cycle
    if why:
        raise DataError(f"{src}: not a readable MDF4 file ({why}); expected ASAM MDF 4.x")
    try:
        names = [n for n in mdf.channels_db if not n.startswith("$") and n not in ("t", "time")]
        names = [n for n in names if not _is_master(mdf, n)]
        if any(n.startswith("CAN_DataFrame") for n in names):
            raise DataError(f"{src}: holds raw CAN frames; read it as a CAN log, expected channels")
        _check_columns(["time", *names], src)
        series = {}
        for n in names:
            try:
                s = mdf.get(n)
                ts, vs = np.asarray(s.timestamps, float), np.asarray(s.samples, float)
            except DataError:
                raise
            except Exception as exc:  # a damaged data block
                raise DataError(
                    f"{src}: channel {n!r} unreadable ({_one_line(exc)}); expected ASAM MDF 4.x"
                ) from exc
            ch.check_unit(n, s.unit or "", src)
            series[n] = (ts, ch.to_si(n, vs))
    finally:
        mdf.close()
    return _runs_of(path.stem, src, "mdf4", series, rate=rate, allow_gaps=allow_gaps)


@contextlib.contextmanager
def _half_built_quiet():
    """asammdf leaves a half-built object when a file does not open, whose ``__del__`` then
    raises AttributeError as an "unraisable" exception; drop those, and only those."""
    prev = sys.unraisablehook

    def hook(u):
        mod = getattr(u.object, "__module__", "") or ""
        if not (isinstance(u.exc_value, AttributeError) and mod.startswith("asammdf")):
            prev(u)

    sys.unraisablehook = hook
    try:
        yield
    finally:
        sys.unraisablehook = prev


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return (text[:160] + "...") if len(text) > 160 else (text or type(exc).__name__)


def _is_master(mdf, name: str) -> bool:
    try:
        gi, ci = mdf.channels_db[name][0]
        return mdf.groups[gi].channels[ci].channel_type in (2, 3)  # master / virtual master
    except Exception:
        return False


def write_mdf(run: Run, path: str | os.PathLike, force: bool = False) -> Path:
    """Write ``run`` as ASAM MDF 4.10: one channel group, time as master, engineering units."""
    from asammdf import MDF, Signal

    path = Path(path)
    mdf = MDF(version="4.10")
    t = ch.from_si("time", run.t)
    sigs = [
        Signal(
            samples=ch.from_si(n, run.data[n]),
            timestamps=t,
            name=n,
            unit=ch.file_unit(n),
            comment=ch.CHANNELS[n].description,
        )
        for n in written_channels(run)[1:]
    ]
    mdf.append(sigs, comment="ehpv run")
    try:
        with atomic_path(path, force) as tmp:
            out = mdf.save(tmp, overwrite=True)
            if Path(out) != tmp:  # asammdf may change the suffix
                os.replace(out, tmp)
    finally:
        mdf.close()
    return path


# ----------------------------------------------------------------------------- CAN logs

# DBC message/signal -> channel; first listed source wins when several are in the log
_CAN_SOURCES: dict[str, list[tuple[str, str, float]]] = {
    "pressure_a": [("DAQ_Hydraulics", "PressureA", 1.0)],
    "pressure_b": [("DAQ_Hydraulics", "PressureB", 1.0)],
    "flow_a": [("DAQ_Hydraulics", "FlowA", 1.0)],
    "flow_b": [("DAQ_Hydraulics", "FlowB", 1.0)],
    "spool_position": [("LVDT", "SpoolPosition", 1.0), ("EHPV_SpoolStatus", "SpoolPosition", 1.0)],
    "spool_command": [
        ("SolenoidDrive", "Drive", SPOOL_STROKE),
        ("EHPV_SpoolSetpoint", "SpoolSetpoint", 1.0),
    ],
    "wheel_angle_left": [("WheelAngleLeft", "WheelAngle", 1.0)],
    "wheel_angle_right": [("WheelAngleRight", "WheelAngle", 1.0)],
    "engine_speed": [("EEC1", "EngineSpeed", 1.0), ("DAQ_Status", "EngineSpeedDaq", 1.0)],
    "oil_temp": [("DAQ_Status", "OilTemperature", 1.0)],
}
# messages written per bus, with their node and period [s]
_CAN_WRITE = [
    ("steering_io", "DAQ_Hydraulics", 1e-3),
    ("steering_io", "LVDT", 1e-3),
    ("steering_io", "SolenoidDrive", 1e-3),
    ("steering_io", "DAQ_Status", 0.1),
    ("tractor", "WheelAngleLeft", 0.01),
    ("tractor", "WheelAngleRight", 0.01),
    ("tractor", "EEC1", 0.01),
]


def _codecs() -> dict[str, object]:
    try:
        # lazy: cantools: the DBC is parsed only when a log is decoded
        from dbc import Codec, load_database
    except ImportError as exc:  # the codec is part of the project; a broken install is a user error
        raise DataError(f"CAN logs need the dbc codec ({exc}); expected an installed ehpv") from exc
    out = {}
    for bus in ("tractor", "steering_io"):
        out[bus] = Codec(load_database(bus))  # a neutral observer: decodes every message
    return out


def _can_format(path: Path) -> str | None:
    """The CAN log format of ``path`` (:func:`tools.data.log_formats.format_of`: by suffix, a
    python-can CSV by its header, else candump text by content), None if it is no CAN log."""
    suf = "".join(path.suffixes[-2:]) if path.suffix == ".gz" else path.suffix
    suf = suf.replace(".gz", "").lower()
    if suf in CAN_SUFFIXES:
        return log_formats.BY_SUFFIX[suf]
    if suf == ".csv":
        try:
            with open(path, encoding="utf-8", errors="replace") as f:
                return "csv" if _is_can_csv(f.readline()) else None
        except OSError:
            return None
    if suf in MDF_SUFFIXES:
        return None
    try:
        return log_formats.format_of(path)  # candump text under any suffix (.txt, ...)
    except Exception:  # ConfigError: not a log of a known format
        return None


def _is_can_file(path: Path) -> bool:
    return _can_format(path) is not None


def _names_by_id(codecs) -> dict[tuple[str, int], str]:
    """(bus, arbitration id or PGN) -> message name, to charge a rejected frame to its message."""
    out = {}
    for bus, codec in codecs.items():
        for m in codec.db.messages:
            if m.is_extended:
                out[(bus, m.pgn)] = m.name
            else:
                out[(bus, m.frame_id)] = m.name
    return out


def _message_of(names, bus: str, msg) -> str:
    aid = msg.arbitration_id
    if msg.is_extended_id:
        pgn = (aid >> 8) & 0x3FFFF
        key = pgn & 0x3FF00 if (pgn >> 8) & 0xFF < 240 else pgn
    else:
        key = aid
    return names.get((bus, key), f"0x{aid:X}")


def _log_reader(path: Path, kind: str):
    """The reader of a ``kind`` log (:mod:`tools.data.log_formats`): candump text with comment
    lines skipped and other non-frame lines counted, else python-can's reader."""
    if kind == "candump":
        return log_formats.CandumpReader(path)
    return log_formats.python_can_reader(path, kind)


def can_log_reader(path: str):
    """python-can's reader chosen by the suffix (compressed ``.gz`` logs)."""
    # lazy: python-can: loaded only for a CAN log
    import can

    return can.LogReader(path)


def _truncation(path: Path, kind: str, reader, n_frames: int, t_last: float) -> Span | None:
    """A Span if the file says it is incomplete: a BLF with fewer objects or bytes than its
    header counts, an ASC without its closing ``End TriggerBlock``, candump text whose last
    line has no end (candump ends every line with a newline)."""
    if kind == "blf":
        expected = int(getattr(reader, "object_count", 0) or 0)
        size = int(getattr(reader, "file_size", 0) or 0)
        if n_frames < expected or (size and path.stat().st_size < size):
            return Span("*", t_last, t_last, max(expected - n_frames, 0), "truncated")
    if kind == "candump" and path.stat().st_size:
        with open(path, "rb") as f:
            f.seek(-1, os.SEEK_END)
            if f.read(1) != b"\n":
                return Span("*", t_last, t_last, 0, "truncated")
    if kind == "asc":
        with open(path, "rb") as f:
            f.seek(max(path.stat().st_size - 256, 0))
            tail = f.read().decode("latin-1").lower()
        if "end triggerblock" not in tail:
            return Span("*", t_last, t_last, 0, "truncated")
    return None


def read_can_log(
    path: str | os.PathLike, rate: float = SAMPLE_RATE, allow_gaps: bool = False
) -> list[Run]:
    """Read a CAN log, decode it through the DBC, hold each signal onto a ``rate`` grid.

    The format is the suffix's, else the content's (:mod:`tools.data.log_formats`: candump text
    under any suffix, its comment lines skipped; a line that is no frame is skipped, counted
    and named in the account).

    CAN signals arrive at their own cycle times (1 ms to 100 ms), so the record is always put
    on the grid by a zero-order hold of each signal's last valid frame (the account says so).
    Frames the codec rejects (checksum, counter, DLC, ...) are counted per message and reason;
    the holes they leave are spans like any gap (:mod:`tools.data.inputs`). Times are counted
    from the first time every channel has a frame.
    """
    path = Path(path)
    src = str(path)
    if not path.is_file():
        raise DataError(f"{src}: no such file; expected a CAN log")
    codecs = _codecs()
    ids = _names_by_id(codecs)
    series: dict[tuple[str, str], tuple[list[float], list[float]]] = {}
    bad_t: dict[str, list[float]] = {}
    rejected: dict[str, dict[str, int]] = {}
    kind = _can_format(path) or "candump"
    gz = path.suffix.lower() == ".gz"  # python-can's LogReader opens compressed logs
    try:
        reader = can_log_reader(str(path)) if gz else _log_reader(path, kind)
    except Exception as exc:  # ValueError, BLFParseError, struct.error, UnicodeDecodeError...
        raise DataError(
            f"{src}: not a readable CAN log ({_one_line(exc)}); expected .asc .blf .log .trc .csv"
        ) from exc
    n_frames = 0
    t_prev = -np.inf
    broken: Exception | None = None
    seen = {bus: Counter() for bus in codecs}  # rejections up to the last rejected frame
    try:
        for msg in reader:
            n_frames += 1
            bus = "tractor" if msg.is_extended_id else "steering_io"
            t = float(msg.timestamp)
            if not np.isfinite(t):
                raise DataError(f"{src}: frame {n_frames} has time stamp {t}; expected a number")
            if t < t_prev - 1e-6:
                raise DataError(
                    f"{src}: frame {n_frames} (id 0x{msg.arbitration_id:X}) at t = {t:.6f} s comes "
                    f"after t = {t_prev:.6f} s; expected a log in time order"
                )
            t_prev = max(t_prev, t)
            codec = codecs[bus]
            dec = codec.decode(msg, t)
            if dec is None:
                now = codec.rejections
                new = [k for k, v in now.items() if v != seen[bus].get(k, 0) and k != "timeout"]
                seen[bus] = Counter(now)
                reason = new[0] if new else "rejected"
                if reason in ("unknown_id", "error_frame", "remote_frame"):
                    continue  # not a frame of the record's messages
                name = _message_of(ids, bus, msg)
                r = rejected.setdefault(name, {})
                r[reason] = r.get(reason, 0) + 1
                bad_t.setdefault(name, []).append(t)
                continue
            for sig, val in dec.signals.items():
                if val is None:
                    continue
                ts, vs = series.setdefault((dec.name, sig), ([], []))
                ts.append(t)
                vs.append(float(val))
    except DataError:
        raise
    except Exception as exc:  # python-can readers raise ValueError/struct.error on broken lines
        broken = exc
    finally:
        stop = getattr(reader, "stop", None)
        if stop:
            stop()
    truncated = None
    if broken is not None:
        if not allow_gaps or not np.isfinite(t_prev):
            raise DataError(
                f"{src}: unreadable after frame {n_frames} ({_one_line(broken)}); expected a "
                "complete CAN log (--allow-gaps uses the frames before)"
            ) from broken
        truncated = Span("*", float(t_prev), float(t_prev), 0, "truncated")
    elif np.isfinite(t_prev) and not gz:
        truncated = _truncation(path, kind, reader, n_frames, float(t_prev))
    skipped = int(getattr(reader, "skipped", 0))
    chosen: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    rejected_t: dict[str, np.ndarray] = {}
    for chan, sources in _CAN_SOURCES.items():
        for mname, sname, scale in sources:
            if (mname, sname) in series and len(series[(mname, sname)][0]) > 0:
                ts, vs = series[(mname, sname)]
                chosen[chan] = (np.asarray(ts), np.asarray(vs) * scale)
                rejected_t[chan] = np.asarray(bad_t.get(mname, []))
                break
        else:
            alts = " or ".join(f"{m}.{s}" for m, s, _ in sources)
            raise DataError(
                f"{src}: channel {chan!r} is missing; expected valid frames of {alts} in the log "
                f"({n_frames} frames read"
                + (f", rejected: {_rejections(rejected)}" if rejected else "")
                + (f", {skipped} line(s) no candump frame" if skipped else "")
                + ")"
            )
    t0 = max(float(ts[0]) for ts, _ in chosen.values())
    for chan, (ts, vs) in chosen.items():
        if len(ts) < 2:
            raise DataError(
                f"{src}: channel {chan!r} has {len(ts)} frame(s); expected a record of frames"
            )
        chosen[chan] = (ts - t0, vs)
        rejected_t[chan] = rejected_t[chan] - t0
    if truncated is not None:
        truncated = Span("*", truncated.t0 - t0, truncated.t1 - t0, truncated.count, "truncated")
    notes = [
        f"{src}: CAN signals held onto a uniform {rate:.6g} Hz grid "
        "(zero-order hold of each signal's last frame); times from t = "
        f"{t0:.6f} s of the log"
    ]
    if skipped:
        notes.append(
            f"{src}: {skipped} line(s) that are no candump frame skipped (the first is line "
            f"{reader.first_skipped}); frames they held count as missing"
        )
    suf = path.suffix.lower()
    return _runs_of(
        path.name.split(".")[0],
        src,
        "can" + (suf if suf in (*CAN_SUFFIXES, ".csv", ".gz") else "." + kind),
        chosen,
        rate=rate,
        hold=True,
        allow_gaps=allow_gaps,
        rejected_t=rejected_t,
        rejected=rejected,
        truncated=truncated,
        skipped_lines=skipped,
        notes=notes,
    )


def _rejections(rejected: dict[str, dict[str, int]]) -> str:
    return ", ".join(f"{m} {r} x{n}" for m, rs in sorted(rejected.items()) for r, n in rs.items())


def write_can_log(run: Run, path: str | os.PathLike, force: bool = False) -> Path:
    """Encode ``run`` through the DBC at each message's cycle time and write a python-can log."""
    # lazy: python-can: loaded only for a CAN log
    import can

    path = Path(path)
    codecs: dict[str, Codec] = {}
    t = run.t
    frames: list[can.Message] = []
    for bus, mname, period in _CAN_WRITE:
        if bus not in codecs:
            codecs[bus] = Codec(load_database(bus))  # each message from its DBC transmitter
        codec = codecs[bus]
        step = max(1, round(period / run.dt))
        for i in range(0, len(t), step):
            frames.append(codec.encode(mname, _signals_for(mname, run, i), t=float(t[i])))
    frames.sort(key=lambda m: m.timestamp)
    with atomic_path(path, force) as tmp, can.Logger(str(tmp)) as logger:
        for m in frames:
            logger.on_message_received(m)
    return path


def _signals_for(mname: str, run: Run, i: int) -> dict[str, float]:
    d = run.data
    if mname == "DAQ_Hydraulics":
        return {
            "PressureA": d["pressure_a"][i],
            "PressureB": d["pressure_b"][i],
            "FlowA": d["flow_a"][i],
            "FlowB": d["flow_b"][i],
        }
    if mname == "LVDT":
        return {"SpoolPosition": d["spool_position"][i]}
    if mname == "SolenoidDrive":
        return {"Drive": float(np.clip(d["spool_command"][i] / SPOOL_STROKE, -1.0, 1.0))}
    if mname == "DAQ_Status":
        return {"OilTemperature": d["oil_temp"][i], "EngineSpeedDaq": d["engine_speed"][i]}
    if mname == "WheelAngleLeft":
        return {"WheelAngle": d["wheel_angle_left"][i]}
    if mname == "WheelAngleRight":
        return {"WheelAngle": d["wheel_angle_right"][i]}
    if mname == "EEC1":
        return {"EngineSpeed": d["engine_speed"][i]}
    raise KeyError(mname)


# ----------------------------------------------------------------------------- dispatch


def read_record(
    path: str | os.PathLike, rate: float | None = None, allow_gaps: bool = False
) -> list[Run]:
    """Read a record from CSV, MDF4 or a CAN log, chosen by the file's suffix (and content):
    one run, or with ``allow_gaps`` the pieces between the spans left out, each carrying the
    file's :class:`tools.data.inputs.Account`. The file is only read, and must be a regular file
    (a FIFO would block)."""
    path = Path(path)
    refuse_fifo(path, f"a run file ({RUN_SUFFIX_TEXT})")  # also: no such file
    suf = path.suffix.lower()
    if suf not in (".csv", *MDF_SUFFIXES) and not _is_can_file(path):
        raise DataError(f"{path}: unknown suffix {suf!r}; expected {RUN_SUFFIX_TEXT}")
    try:
        digest = hashlib.sha256(path.read_bytes()).hexdigest()
    except OSError as exc:
        raise DataError(f"{path}: cannot read ({exc.strerror}); expected a readable file") from None
    if _is_can_file(path):
        runs = read_can_log(path, rate or SAMPLE_RATE, allow_gaps)
    elif suf == ".csv":
        runs = read_csv(path, rate, allow_gaps)
    else:
        runs = read_mdf(path, rate, allow_gaps)
    for r in runs:
        r.account.sha256 = digest
    return runs


def read_run(path: str | os.PathLike, rate: float | None = None, allow_gaps: bool = False) -> Run:
    """:func:`read_record` of a file that gives one run (with ``allow_gaps``, the longest
    piece)."""
    runs = read_record(path, rate, allow_gaps)
    return max(runs, key=lambda r: len(r.t))


def write_run(run: Run, path: str | os.PathLike, force: bool = False) -> Path:
    """Write a run as CSV, MDF4 or a CAN log, chosen by the suffix; refuses to overwrite."""
    path = Path(path)
    suf = path.suffix.lower()
    if suf == ".csv":
        return write_csv(run, path, force)
    if suf in MDF_SUFFIXES:
        return write_mdf(run, path, force)
    if suf in CAN_SUFFIXES:
        return write_can_log(run, path, force)
    raise DataError(f"{path}: unknown suffix {suf!r}; expected {RUN_SUFFIX_TEXT}")


def read_runs(paths: Iterable[str | os.PathLike], allow_gaps: bool = False) -> list[Run]:
    """Read several records (each may give several pieces with ``allow_gaps``). A file given
    twice, by name or by content, is refused: it would be its own held-out data. Names are
    made unique by appending an index where they clash."""
    runs: list[Run] = []
    seen_files: dict[str, str] = {}
    for p in paths:
        rec = read_record(p, allow_gaps=allow_gaps)
        acc = rec[0].account
        key = acc.sha256 if acc is not None and acc.sha256 else str(Path(p).resolve())
        if key in seen_files:
            raise DataError(
                f"{p}: the same record as {seen_files[key]} (same content); expected each run once"
            )
        seen_files[key] = str(p)
        runs += rec
    seen: dict[str, int] = {}
    for r in runs:
        k = seen.get(r.name, 0)
        seen[r.name] = k + 1
        if k:
            r.name = f"{r.name}#{k}"
    return runs


def accounts(runs: Iterable[Run]) -> list[dict]:
    """The input account of every file behind ``runs`` (once per file), for JSON and reports."""
    out, seen = [], set()
    for r in runs:
        if r.account is not None and id(r.account) not in seen:
            seen.add(id(r.account))
            out.append(r.account.to_json())
    return out
