"""Load the ehpv DBC files (cantools) and compile each message for the run-time codec.

``load_database("tractor")`` / ``load_database("steering_io")`` / ``load_database(path)`` return a
:class:`BusDatabase`: the cantools database (kept for linting and as the reference the tests
compare against) plus, per message, a :class:`MessageSpec` of plain ints and floats that
:class:`dbc.codec.Codec` packs and unpacks with shifts and masks.

Conventions the compiler applies (SAE J1939-71 section 5.1.4, NMEA 2000 alike):

- Byte order: Intel (little-endian), as every J1939 and NMEA 2000 parameter.
- Not available / error: for unsigned fields of 8 bits or more, a most significant byte of
  0xFF means "not available" and 0xFE "error"; for shorter unsigned fields all ones is "not
  available" and all ones minus one "error"; for signed fields the largest positive value is
  "not available" and the one below it "error" (NMEA 2000). A raw value outside the signal's
  DBC [min, max] that is one of these decodes as missing (None); any other raw value outside
  [min, max] decodes as missing and is counted ``out_of_range``.
- PGN: for a 29-bit id ``priority(3) | EDP | DP | PF | PS | SA``, PGN = EDP|DP|PF|PS with PS
  zeroed when PF < 240 (PDU1: PS is the destination address).
- A Proprietary A (PF 0xEF) or B (PF 0xFF) message means what its maker says only from the
  maker's source address, so those are accepted only from the DBC transmitter's address
  (``unexpected_sa`` otherwise); standard PGNs are accepted from any address.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import cantools

from dbc.e2e import crc_seed
from dbc.errors import ConfigError
from dbc.units import si_conversion

DBC_DIR = Path(__file__).resolve().parent
BUS_NAMES = ("tractor", "steering_io")

E2E_NONE, E2E_REQUIRED, E2E_OPTIONAL = 0, 1, 2


@dataclass(slots=True)
class SignalSpec:
    """One signal compiled to integer operations; ``si = raw * k + c``."""

    name: str
    start: int
    length: int
    mask: int
    signed: bool
    k: float
    c: float
    raw_min: int
    raw_max: int
    na_raw: int  # raw "not available" pattern (unsigned bits of the field)
    is_int: bool  # decodes to int (scale 1, offset 0, dimensionless)
    unit: str
    minimum: float  # DBC engineering min
    maximum: float  # DBC engineering max
    scale: float
    offset: float

    def is_na_or_error(self, raw: int) -> bool:
        """True when ``raw`` (sign applied) is the J1939/NMEA 2000 not-available or error code."""
        n = self.length
        if self.signed:
            top = (1 << (n - 1)) - 1
            return raw in (top, top - 1) if n >= 2 else False
        if n >= 8:
            return (raw >> (n - 8)) >= 0xFE
        if n >= 2:
            return raw >= self.mask - 1
        return False


@dataclass(slots=True)
class MessageSpec:
    """One message compiled for the codec."""

    index: int
    name: str
    frame_id: int  # DBC id (bit 31 cleared)
    is_extended: bool
    length: int
    pgn: int | None
    pdu1: bool
    priority: int
    default_sa: int | None
    default_da: int | None
    senders: tuple[str, ...]
    receivers: tuple[str, ...]
    cycle: float | None  # s
    timeout: float | None  # s
    signals: tuple[SignalSpec, ...]  # data signals (no counter/checksum)
    all_signals: tuple[SignalSpec, ...]
    fill: int  # all-ones outside the data signals (J1939 padding), zeros in them
    e2e_mode: int = E2E_NONE
    data_id: int = 0
    crc_seed: int = 0
    max_delta: int = 3
    counter: SignalSpec | None = None
    checksum_byte: int = -1
    unprotected_from: int = 0  # optional E2E: bytes [from:] all 0xFF or all 0x00 = third party
    check_sa: bool = False
    composite_spn: bool = False  # DM1: SPN = SPN | SPNHigh << 16
    comment: str = ""
    by_signal: dict[str, SignalSpec] = field(default_factory=dict)
    # GenMsgStartDelayTime: where in its cycle a periodic message's sender puts it [s]; None
    # when the DBC gives the message no such attribute of its own (dbc.schedule)
    phase: float | None = None


@dataclass
class BusDatabase:
    """A loaded DBC: the cantools database plus compiled messages and node addresses."""

    name: str
    path: Path
    bitrate: int
    extended: bool
    cantools: cantools.database.can.Database
    messages: list[MessageSpec]
    nodes: dict[str, int | None]  # node name -> J1939 source address (None on 11-bit buses)

    def __post_init__(self) -> None:
        self._by_name = {m.name: m for m in self.messages}

    def message(self, name: str) -> MessageSpec:
        """The compiled message called ``name``; :class:`ConfigError` if the DBC has none."""
        try:
            return self._by_name[name]
        except KeyError:
            raise ConfigError(
                f"message {name!r} is not in {self.path.name}: expected one of "
                f"{sorted(self._by_name)}"
            ) from None

    def message_names(self) -> list[str]:
        """Names of all messages, in DBC order."""
        return [m.name for m in self.messages]


def _attr(obj, name: str, default=None):
    dbc = getattr(obj, "dbc", None)
    if dbc is None:
        return default
    a = dbc.attributes.get(name)
    return default if a is None else a.value


def _attr_default(db, name: str, default=None):
    d = db.dbc.attribute_definitions.get(name) if db.dbc else None
    if d is None or d.default_value is None:
        return default
    return d.default_value


def _compile_signal(sig, msg_name: str) -> SignalSpec:
    if sig.byte_order != "little_endian":
        raise ConfigError(f"signal {msg_name}.{sig.name}: expected Intel byte order (@1)")
    n = sig.length
    scale = float(sig.conversion.scale)
    offset = float(sig.conversion.offset)
    if scale <= 0:
        raise ConfigError(f"signal {msg_name}.{sig.name}: expected a positive scale")
    factor, si_off = si_conversion(sig.unit or "")
    signed = bool(sig.is_signed)
    lo_rep, hi_rep = (-(1 << (n - 1)), (1 << (n - 1)) - 1) if signed else (0, (1 << n) - 1)
    mn = sig.minimum if sig.minimum is not None else lo_rep * scale + offset
    mx = sig.maximum if sig.maximum is not None else hi_rep * scale + offset
    eps = 1e-6
    raw_min = max(lo_rep, math.ceil((mn - offset) / scale - eps))
    raw_max = min(hi_rep, math.floor((mx - offset) / scale + eps))
    na_raw = (1 << (n - 1)) - 1 if signed else (1 << n) - 1
    is_int = scale == 1.0 and offset == 0.0 and factor == 1.0 and si_off == 0.0
    return SignalSpec(
        name=sig.name,
        start=sig.start,
        length=n,
        mask=(1 << n) - 1,
        signed=signed,
        k=scale * factor,
        c=offset * factor + si_off,
        raw_min=raw_min,
        raw_max=raw_max,
        na_raw=na_raw,
        is_int=is_int,
        unit=sig.unit or "",
        minimum=float(mn),
        maximum=float(mx),
        scale=scale,
        offset=offset,
    )


def _compile_message(index: int, m, db, nodes: dict[str, int | None]) -> MessageSpec:
    ext = bool(m.is_extended_frame)
    fid = m.frame_id
    pgn = None
    pdu1 = False
    prio = 0
    default_sa = default_da = None
    if ext:
        prio = (fid >> 26) & 0x7
        pf = (fid >> 16) & 0xFF
        pdu1 = pf < 240
        pgn = (fid >> 8) & (0x3FF00 if pdu1 else 0x3FFFF)
        default_sa = fid & 0xFF
        default_da = (fid >> 8) & 0xFF if pdu1 else 0xFF
    sigs = tuple(_compile_signal(s, m.name) for s in m.signals)
    by = {s.name: s for s in sigs}
    mode = _attr(m, "EhpvE2EMode", _attr_default(db, "EhpvE2EMode", 0)) or 0
    if isinstance(mode, str):  # cantools hands back the enum label for defaults
        mode = {"None": 0, "Required": 1, "Optional": 2}.get(mode, mode)
    mode = int(mode)
    data_id = int(_attr(m, "EhpvE2EDataID", 0) or 0)
    cycle_ms = m.cycle_time or 0
    delay = m.dbc.attributes.get("GenMsgStartDelayTime") if m.dbc is not None else None
    phase = int(delay.value) / 1000.0 if delay is not None else None
    timeout_ms = int(_attr(m, "EhpvTimeout", 0) or 0)
    cycle = cycle_ms / 1000.0 if cycle_ms else None
    timeout = timeout_ms / 1000.0 if timeout_ms else (3.0 * cycle if cycle else None)
    counter = by.get("Counter") if mode else None
    checksum_byte = -1
    if mode:
        cs = by.get("Checksum")
        if counter is None or cs is None or cs.length != 8 or cs.start % 8 or counter.length != 4:
            raise ConfigError(
                f"message {m.name}: end-to-end protection needs a byte-aligned 8-bit Checksum "
                "and a 4-bit Counter"
            )
        checksum_byte = cs.start // 8
    data_sigs = tuple(s for s in sigs if not (mode and s.name in ("Counter", "Checksum")))
    used = 0
    for s in sigs:
        used |= s.mask << s.start
    fill = ((1 << (8 * m.length)) - 1) & ~used
    unprotected_from = 0
    if mode == E2E_OPTIONAL:
        # third-party senders fill everything after the last standard signal
        end_bits = max(s.start + s.length for s in data_sigs)
        unprotected_from = (end_bits + 7) // 8
    senders = tuple(m.senders)
    check_sa = ext and ((fid >> 16) & 0xFF) in (0xEF, 0xFF)
    max_delta = int(_attr(m, "EhpvMaxDeltaCounter", _attr_default(db, "EhpvMaxDeltaCounter", 3)))
    return MessageSpec(
        index=index,
        name=m.name,
        frame_id=fid,
        is_extended=ext,
        length=m.length,
        pgn=pgn,
        pdu1=pdu1,
        priority=prio,
        default_sa=default_sa,
        default_da=default_da,
        senders=senders,
        receivers=tuple(sorted({r for s in m.signals for r in s.receivers})),
        cycle=cycle,
        timeout=timeout,
        signals=data_sigs,
        all_signals=sigs,
        fill=fill,
        e2e_mode=mode,
        data_id=data_id,
        crc_seed=crc_seed(data_id),
        max_delta=max_delta,
        counter=counter,
        checksum_byte=checksum_byte,
        unprotected_from=unprotected_from,
        check_sa=check_sa,
        composite_spn="SPN" in by and "SPNHigh" in by,
        comment=m.comment or "",
        by_signal=by,
        phase=phase,
    )


def resolve_path(name_or_path: str | Path) -> Path:
    """``"tractor"`` / ``"steering_io"`` -> the shipped file; anything else is a path."""
    s = str(name_or_path)
    if s in BUS_NAMES:
        return DBC_DIR / f"{s}.dbc"
    p = Path(s).expanduser()
    if not p.is_file():
        raise ConfigError(
            f"DBC {s!r} not found: expected one of {list(BUS_NAMES)} or a path to a .dbc file"
        )
    return p.resolve()


@lru_cache(maxsize=16)
def _load(path: Path) -> BusDatabase:
    try:
        db = cantools.database.load_file(str(path), database_format="dbc", strict=True)
    except Exception as exc:  # cantools raises many types on a bad file
        raise ConfigError(f"cannot load DBC {path}: {exc}") from None
    name = str(db.dbc.attributes["DBName"].value) if "DBName" in db.dbc.attributes else path.stem
    bitrate_attr = db.dbc.attributes.get("Baudrate")
    bitrate = int(bitrate_attr.value) if bitrate_attr else int(_attr_default(db, "Baudrate", 0))
    if not bitrate:
        raise ConfigError(f"DBC {path}: expected a database attribute Baudrate [bit/s]")
    nodes: dict[str, int | None] = {}
    for n in db.nodes:
        sa = _attr(n, "NmStationAddress", None)
        nodes[n.name] = int(sa) if sa is not None else None
    msgs = [_compile_message(i, m, db, nodes) for i, m in enumerate(db.messages)]
    extended = any(m.is_extended for m in msgs)
    return BusDatabase(
        name=name,
        path=path,
        bitrate=bitrate,
        extended=extended,
        cantools=db,
        messages=msgs,
        nodes=nodes,
    )


def load_database(name_or_path: str | Path = "tractor") -> BusDatabase:
    """Load ``"tractor"``, ``"steering_io"`` or a .dbc path (cached; the result is read-only)."""
    return _load(resolve_path(name_or_path))
