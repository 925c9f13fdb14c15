"""Lint a DBC for the ehpv conventions and compute its worst-case bus load.

Checks: identifiers inside the 11-bit / 29-bit J1939 range (EDP = 0, priority 0-7),
``VFrameFormat J1939PG`` on 29-bit messages, DLC <= 8, one message per PGN, overlapping
signals, signals beyond the DLC, Intel byte order, a unit on every scaled signal and one that
:mod:`dbc.units` knows, [min, max] on every signal and representable by its raw bits, a
``GenMsgCycleTime`` on every message, a transmitter that is a node whose source address
(``NmStationAddress``) matches the id, unique source addresses, and the end-to-end layout.

Bus load: sum over messages of worst-case frame bits (bit stuffing, Davis et al. 2007; see
:func:`dbc.bus.virtual_time.frame_bits_worst`) divided by cycle time and bitrate.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import cantools

from dbc.bus.virtual_time import frame_bits_worst
from dbc.database import _compile_message, resolve_path
from dbc.errors import ConfigError, EhpvError
from dbc.units import UNIT_TO_SI


@dataclass
class BusReport:
    """Lint and load of one database."""

    name: str
    path: str
    bitrate: int
    load_pct: float
    messages: int
    problems: list[str] = field(default_factory=list)
    loads: dict[str, float] = field(default_factory=dict)  # message -> % of the bus

    def as_dict(self) -> dict:
        """The JSON shape of ``ehpv dbc check --json``."""
        return {
            "name": self.name,
            "path": self.path,
            "bitrate": self.bitrate,
            "load_pct": self.load_pct,
            "messages": self.messages,
            "problems": self.problems,
            "message_load_pct": self.loads,
        }


def _attr(obj, name, default=None):
    d = getattr(obj, "dbc", None)
    if d is None or name not in d.attributes:
        return default
    return d.attributes[name].value


def check_database(name_or_path: str | Path) -> BusReport:
    """Lint one DBC (shipped name or path); problems are strings, never exceptions."""
    path = resolve_path(name_or_path)
    problems: list[str] = []
    try:
        db = cantools.database.load_file(str(path), database_format="dbc", strict=False)
    except Exception as exc:
        raise ConfigError(f"cannot parse DBC {path}: {exc}") from None
    name = str(_attr(db, "DBName", path.stem) or path.stem)
    bitrate = _attr(db, "Baudrate")
    if bitrate is None:
        problems.append("database: no Baudrate attribute (bus bitrate)")
        bitrate = 250_000
    bitrate = int(bitrate)
    nodes = {n.name: _attr(n, "NmStationAddress") for n in db.nodes}
    seen_sa: dict[int, str] = {}
    for n, sa in nodes.items():
        if sa is None:
            continue
        if sa in seen_sa:
            problems.append(f"nodes {seen_sa[sa]} and {n}: same source address 0x{sa:02X}")
        seen_sa[sa] = n
    pgns: dict[int, str] = {}
    loads: dict[str, float] = {}
    total = 0.0
    for idx, m in enumerate(db.messages):
        where = f"{m.name} (0x{m.frame_id:X})"
        fid = m.frame_id
        if m.is_extended_frame:
            if fid > 0x1FFFFFFF:
                problems.append(f"{where}: id outside 29 bits")
            if (fid >> 25) & 1:
                problems.append(f"{where}: EDP bit set, not a J1939 PGN")
            if _attr(m, "VFrameFormat") not in (3, "J1939PG"):
                problems.append(f"{where}: 29-bit message without VFrameFormat J1939PG")
            pf = (fid >> 16) & 0xFF
            pgn = (fid >> 8) & (0x3FF00 if pf < 240 else 0x3FFFF)
            if pgn in pgns:
                problems.append(f"{where}: PGN 0x{pgn:X} also used by {pgns[pgn]}")
            pgns[pgn] = m.name
            sa = fid & 0xFF
            for s in m.senders:
                if s not in nodes:
                    problems.append(f"{where}: transmitter {s} is not a node")
                elif nodes[s] is not None and nodes[s] != sa:
                    problems.append(
                        f"{where}: id source address 0x{sa:02X} but {s} is 0x{nodes[s]:02X}"
                    )
        elif fid > 0x7FF:
            problems.append(f"{where}: 11-bit id above 0x7FF")
        if not m.senders:
            problems.append(f"{where}: no transmitter")
        if m.length > 8:
            problems.append(f"{where}: DLC {m.length} > 8")
        cycle = m.cycle_time
        if not cycle:
            problems.append(f"{where}: no GenMsgCycleTime")
        else:
            pct = 100.0 * frame_bits_worst(m.length, m.is_extended_frame) / bitrate / (cycle / 1e3)
            loads[m.name] = round(pct, 3)
            total += pct
        masks = []
        for s in m.signals:
            sw = f"{m.name}.{s.name}"
            if s.byte_order != "little_endian":
                problems.append(f"{sw}: Motorola byte order (J1939 is Intel)")
                continue
            mask = ((1 << s.length) - 1) << s.start
            if s.start + s.length > 8 * m.length:
                problems.append(f"{sw}: bits {s.start}..{s.start + s.length - 1} beyond DLC")
            for other, om in masks:
                if mask & om:
                    problems.append(f"{sw}: overlaps {other}")
            masks.append((s.name, mask))
            scale, offset = s.conversion.scale, s.conversion.offset
            unit = (s.unit or "").strip()
            if unit not in UNIT_TO_SI:
                problems.append(f"{sw}: unit {unit!r} unknown to dbc.units")
            elif not unit and (scale != 1 or offset != 0):
                problems.append(f"{sw}: scaled signal without a unit")
            if s.minimum is None or s.maximum is None:
                problems.append(f"{sw}: no [min|max] range")
            else:
                n = s.length
                lo, hi = (-(1 << (n - 1)), (1 << (n - 1)) - 1) if s.is_signed else (0, (1 << n) - 1)
                pmin, pmax = sorted((lo * scale + offset, hi * scale + offset))
                tol = abs(scale) * 1e-6
                if s.minimum < pmin - tol or s.maximum > pmax + tol:
                    problems.append(
                        f"{sw}: range [{s.minimum}|{s.maximum}] not representable "
                        f"in {n} bits ([{pmin:g}|{pmax:g}])"
                    )
                if s.minimum > s.maximum:
                    problems.append(f"{sw}: min > max")
        try:
            _compile_message(idx, m, db, nodes)
        except EhpvError as exc:
            problems.append(f"{where}: {exc}")
    return BusReport(
        name=name,
        path=str(path),
        bitrate=bitrate,
        load_pct=round(total, 2),
        messages=len(db.messages),
        problems=problems,
        loads=loads,
    )
