"""Generate one straight-line Python function per message for the codec's hot path.

A generic loop over signal specs costs an attribute lookup per field; the generated code has
every shift, mask, scale and limit inlined as a literal, which halves the time per frame.
The generated functions are pure: ``pack(signals, clamped) -> int`` (``clamped`` is a
one-element list counting values clamped to [min, max]), ``unpack(v, rej) -> dict``
(``rej`` is the rejection Counter, for ``out_of_range``) and, for protected messages,
``crc(v) -> int``, the CRC-8/SAE-J1850 of :mod:`dbc.e2e` unrolled over the payload bytes.
Counters, timeouts and addressing stay in :mod:`dbc.codec`.
"""

from __future__ import annotations

import math

from dbc.database import MessageSpec, SignalSpec
from dbc.e2e import CRC8_TABLE, CRC8_XOROUT


def _na_test(s: SignalSpec, var: str) -> str:
    """Python expression true when ``var`` (sign applied) is a not-available / error code."""
    n = s.length
    if s.signed:
        top = (1 << (n - 1)) - 1
        return f"({var} == {top} or {var} == {top - 1})" if n >= 2 else "False"
    if n >= 8:
        return f"({var} >> {n - 8}) >= 0xFE"
    if n >= 2:
        return f"{var} >= {s.mask - 1}"
    return "False"


def _pack_source(m: MessageSpec) -> str:
    lines = [
        "def pack(signals, clamped, floor=floor):",
        f"    v = {m.fill}",
        "    get = signals.get",
    ]
    for i, s in enumerate(m.signals):
        x = f"x{i}"
        if m.composite_spn and s.name == "SPN":
            # the 19-bit SPN is packed whole below: its 16-bit field must not clamp it first
            lines += [
                f"    {x} = get({s.name!r})",
                f"    if {x} is None or {x} != {x}:",
                f"        v |= {s.na_raw << s.start}",
            ]
            continue
        lines += [
            f"    {x} = get({s.name!r})",
            f"    if {x} is None or {x} != {x}:",
            f"        v |= {s.na_raw << s.start}",
            "    else:",
            f"        r = ({x} - {s.c!r}) / {s.k!r}",
            f"        if r >= {s.raw_max}:",
            f"            if r > {s.raw_max + 0.5!r}:",
            "                clamped[0] += 1",
            f"            raw = {s.raw_max}",
            f"        elif r <= {s.raw_min}:",
            f"            if r < {s.raw_min - 0.5!r}:",
            "                clamped[0] += 1",
            f"            raw = {s.raw_min}",
            "        else:",
            "            raw = floor(r + 0.5)",
            f"        v |= (raw & {s.mask}) << {s.start}"
            if s.signed
            else f"        v |= raw << {s.start}",
        ]
    if m.composite_spn:
        lo, hi = m.by_signal["SPN"], m.by_signal["SPNHigh"]
        clear = ~((lo.mask << lo.start) | (hi.mask << hi.start))
        lines += [
            "    spn = get('SPN')",
            "    if spn is not None and spn == spn:",
            "        spn = int(spn) & 0x7FFFF",
            f"        v = (v & {clear}) | (spn & 0xFFFF) << {lo.start} | (spn >> 16) << {hi.start}",
        ]
    lines.append("    return v")
    return "\n".join(lines)


def _unpack_source(m: MessageSpec) -> str:
    lines = ["def unpack(v, rej):", "    out = {}"]
    for s in m.all_signals:
        lines.append(f"    raw = (v >> {s.start}) & {s.mask}")
        if s.signed:
            lines += [
                f"    if raw & {1 << (s.length - 1)}:",
                f"        raw -= {1 << s.length}",
            ]
        value = "raw" if s.is_int else f"raw * {s.k!r} + {s.c!r}"
        lo = f"{s.raw_min} <= raw <= {s.raw_max}"
        if not s.signed and s.raw_min == 0 and s.raw_max == s.mask:
            lines.append(f"    out[{s.name!r}] = {value}")
            continue
        lines += [
            f"    if {lo}:",
            f"        out[{s.name!r}] = {value}",
            "    else:",
            f"        if not {_na_test(s, 'raw')}:",
            "            rej['out_of_range'] += 1",
            f"        out[{s.name!r}] = None",
        ]
    if m.composite_spn:
        lines += [
            "    lo = out.get('SPN')",
            "    hi = out.get('SPNHigh')",
            "    out['SPN'] = None if lo is None or hi is None else lo | hi << 16",
        ]
    lines.append("    return out")
    return "\n".join(lines)


def _crc_source(m: MessageSpec) -> str:
    """CRC-8/SAE-J1850 of the payload int ``v`` (checksum byte skipped), unrolled."""
    lines = ["def crc(v, T=T):"]
    first = True
    for i in range(m.length):
        if i == m.checksum_byte:
            continue
        byte = "(v & 0xFF)" if i == 0 else f"((v >> {8 * i}) & 0xFF)"
        prev = str(m.crc_seed) if first else "c"
        lines.append(f"    c = T[{prev} ^ {byte}]")
        first = False
    lines.append(f"    return c ^ {CRC8_XOROUT}")
    return "\n".join(lines)


def compile_message(m: MessageSpec):
    """Return ``(pack, unpack, crc)`` for ``m`` (``crc`` is None without end-to-end protection)."""
    ns: dict = {"floor": math.floor, "T": CRC8_TABLE}
    exec(compile(_pack_source(m), f"<pack {m.name}>", "exec"), ns)
    exec(compile(_unpack_source(m), f"<unpack {m.name}>", "exec"), ns)
    crc = None
    if m.e2e_mode:
        exec(compile(_crc_source(m), f"<crc {m.name}>", "exec"), ns)
        crc = ns["crc"]
    return ns["pack"], ns["unpack"], crc
