"""SAE J1939-73 DM1, Active Diagnostic Trouble Codes (PGN 65226, 0xFECA), any number of DTCs.

Byte 1: lamp status, 2 bits each (bits 1-2 protect, 3-4 amber warning, 5-6 red stop, 7-8
malfunction indicator; 0 off, 1 on, 2 error, 3 not available). Byte 2: the flash fields in the
same order (0 slow flash, 1 fast flash, 2 reserved, 3 unavailable / do not flash). Then 4 bytes
per DTC (J1939-73 5.7.1, conversion method 4):

- bytes 1-2 and bits 6-8 of byte 3: SPN (19 bits, least significant first),
- bits 1-5 of byte 3: FMI,
- bit 8 of byte 4: SPN conversion method (0), bits 1-7: occurrence count (0-126, 127 n/a).

With no active DTC the DTC field is all zero and bytes 7-8 are 0xFF; with one DTC the message is
8 bytes (bytes 7-8 0xFF); with n >= 2 it is 2 + 4 n bytes and travels by the transport protocol
(:mod:`dbc.transport`, BAM when broadcast).

DM2, Previously Active DTCs (PGN 65227, 0xFECB), has DM1's format (the lamp fields the current
lamp state) and is sent on request only. DM3 (65228, 0xFECC) and DM11 (65235, 0xFED3) carry no
data: a Request for them clears the previously active or the active DTCs, and a
destination-specific one is acknowledged through PGN 59392.
"""

from __future__ import annotations

from dataclasses import dataclass

PGN_DM1 = 65226  # 0xFECA
PGN_DM2 = 65227  # 0xFECB, previously active DTCs
PGN_DM3 = 65228  # 0xFECC, clear previously active DTCs
PGN_DM11 = 65235  # 0xFED3, clear active DTCs
LAMPS = ("protect", "amber_warning", "red_stop", "malfunction_indicator")
FLASH_OFF = 3  # "unavailable / do not flash"


@dataclass(frozen=True)
class Dtc:
    """One diagnostic trouble code."""

    spn: int
    fmi: int
    oc: int = 1
    cm: int = 0


def encode_dm1(
    dtcs: list[Dtc] | tuple[Dtc, ...],
    lamps: tuple[int, int, int, int] = (0, 0, 0, 0),
    flash: tuple[int, int, int, int] = (FLASH_OFF,) * 4,
) -> bytes:
    """DM1's data bytes (8 for none or one DTC, 2 + 4 n for more)."""
    for v in (*lamps, *flash):
        if not 0 <= v <= 3:
            raise ValueError(f"DM1 lamp/flash field {v}: expected 0..3")
    b1 = sum(v << (2 * i) for i, v in enumerate(lamps))
    b2 = sum(v << (2 * i) for i, v in enumerate(flash))
    out = bytearray((b1, b2))
    for d in dtcs or (Dtc(0, 0, 0),):
        if not (0 <= d.spn < 1 << 19 and 0 <= d.fmi < 32 and 0 <= d.oc <= 127):
            raise ValueError(f"DM1 DTC {d}: SPN 0..524287, FMI 0..31, OC 0..127 expected")
        out += bytes(
            (d.spn & 0xFF, (d.spn >> 8) & 0xFF, ((d.spn >> 16) & 0x7) << 5 | d.fmi,
             (d.cm & 1) << 7 | d.oc)
        )  # fmt: skip
    if len(out) < 8:
        out += b"\xff" * (8 - len(out))
    return bytes(out)


def decode_dm1(data: bytes) -> dict:
    """Lamps, flash fields and the DTC list of DM1 data (the all-zero "no DTC" is left out)."""
    d = bytes(data)
    if len(d) < 6:
        raise ValueError(f"DM1: {len(d)} bytes, expected at least 6")
    lamps = {n: (d[0] >> (2 * i)) & 3 for i, n in enumerate(LAMPS)}
    flash = {n: (d[1] >> (2 * i)) & 3 for i, n in enumerate(LAMPS)}
    dtcs = []
    for k in range(2, len(d) - 3, 4):
        a, b, c, e = d[k : k + 4]
        if (a, b, c, e) == (0xFF, 0xFF, 0xFF, 0xFF):
            continue  # padding of a single-frame DM1
        spn = a | b << 8 | (c >> 5) << 16
        fmi = c & 0x1F
        if spn == 0 and fmi == 0:
            continue
        dtcs.append({"spn": spn, "fmi": fmi, "oc": e & 0x7F, "cm": e >> 7})
    return {"lamps": lamps, "flash": flash, "dtcs": dtcs}
