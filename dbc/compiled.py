"""The codec's encoding of one frame as a compiled function, for callers that are compiled.

A node whose millisecond is one numba call (:mod:`plant.node_step`) can build its frame's payload
in the same call instead of going back to Python for :meth:`dbc.codec.Codec.encode`. The rules
are the codec's, from the same compiled message spec (:class:`dbc.database.MessageSpec`):

- each data signal ``si = raw * k + c``; ``r = (x - c) / k``, clamped to ``[raw_min, raw_max]``
  (a value beyond the limit by more than half a step is counted as clamped), else
  ``raw = floor(r + 0.5)``; NaN is the signal's not-available pattern (J1939-71 5.1.3);
- the rolling counter (the last one sent + 1, modulo 16) and the CRC-8/SAE-J1850 over the data
  id and every other byte (:mod:`dbc.e2e`) of an end-to-end protected message.

:func:`pack_spec` makes the tables of one message; :func:`pack_payload` packs. The payload is an
``int64`` holding the frame's 64 bits as they are (two's complement: an 8-byte frame whose
last bit is set is a negative number; :func:`dbc.codec.payload_bytes` gives its bytes). Shifts
and masks of ``int64`` keep every bit, so 8-byte frames (the tractor bus's J1939 messages) pack
as the shorter ones do; ``pack_spec`` refuses a message with a composite SPN (DM1) or a signal
wider than 52 bits (the tables are float64). ``tests/dbc/test_compiled.py`` checks it against
``Codec.encode`` value by value, for every message of both databases it takes.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from dbc.database import MessageSpec
from dbc.e2e import CRC8_TABLE, CRC8_XOROUT
from dbc.errors import ConfigError
from dbc.jitcache import ensure_fresh_dbc

ensure_fresh_dbc()  # this module's and the lane's kernels freeze what they call (dbc.jitcache)

CRC_TABLE = np.array(CRC8_TABLE, dtype=np.int64)
WIDEST = 52  # bits of a signal whose raw limits and masks a float64 holds exactly

# columns of the signal table (float64: scale and offset are floats; the integers are exact)
S_START, S_SIGNED, S_K, S_C, S_RAW_MIN, S_RAW_MAX, S_MASK, S_NA_RAW = range(8)
# the message row (int64)
M_FILL, M_LENGTH, M_E2E, M_CTR_SHIFT, M_CRC_BYTE, M_CRC_SEED = range(6)


def pack_spec(m: MessageSpec) -> tuple[np.ndarray, np.ndarray]:
    """The signal table (one row a data signal, in the codec's order) and the message row of
    ``m`` for :func:`pack_payload`; :class:`ConfigError` for a message it cannot pack."""
    wide = [s.name for s in m.signals if s.length > WIDEST]
    if m.length > 8 or m.composite_spn or wide:
        why = " with a composite SPN" if m.composite_spn else ""
        if wide:
            why += f" with signals wider than {WIDEST} bits ({', '.join(wide)})"
        raise ConfigError(
            f"message {m.name}: {m.length} bytes{why}: the compiled packer takes plain messages "
            f"of up to 8 bytes whose signals have at most {WIDEST} bits"
        )
    sig = np.zeros((len(m.signals), 8))
    for i, s in enumerate(m.signals):
        sig[i] = (s.start, 1.0 if s.signed else 0.0, s.k, s.c, s.raw_min, s.raw_max, s.mask,
                  s.na_raw)  # fmt: skip
    e2e = m.e2e_mode != 0
    fill = m.fill - (1 << 64) if m.fill >= 1 << 63 else m.fill  # its bits as an int64
    row = np.array(
        [
            fill,
            m.length,
            1 if e2e else 0,
            m.counter.start if e2e and m.counter is not None else 0,
            m.checksum_byte if e2e else -1,
            m.crc_seed,
        ],
        dtype=np.int64,
    )
    return sig, row


@njit(cache=True)
def pack_payload(values, sig, row, counter):
    """The payload of one frame (``int64``, little-endian bytes ``0 .. length - 1``) from the SI
    ``values`` of its data signals (NaN: not available), the tables of :func:`pack_spec` and the
    last counter sent (``-1``: none yet). Returns ``(payload, counter sent, values clamped)``;
    the counter is returned unchanged for a message without end-to-end protection."""
    v = row[M_FILL]
    clamped = 0
    for i in range(sig.shape[0]):
        x = values[i]
        start = np.int64(sig[i, S_START])
        if x != x:
            v |= np.int64(sig[i, S_NA_RAW]) << start
            continue
        r = (x - sig[i, S_C]) / sig[i, S_K]
        raw_max = sig[i, S_RAW_MAX]
        raw_min = sig[i, S_RAW_MIN]
        if r >= raw_max:
            if r > raw_max + 0.5:
                clamped += 1
            raw = np.int64(raw_max)
        elif r <= raw_min:
            if r < raw_min - 0.5:
                clamped += 1
            raw = np.int64(raw_min)
        else:
            raw = np.int64(math.floor(r + 0.5))
        if sig[i, S_SIGNED] > 0.0:
            v |= (raw & np.int64(sig[i, S_MASK])) << start
        else:
            v |= raw << start
    if row[M_E2E] != 0:
        counter = (counter + 1) & 0xF
        v |= np.int64(counter) << row[M_CTR_SHIFT]
        skip = row[M_CRC_BYTE]
        v |= payload_crc(v, row[M_LENGTH], skip, row[M_CRC_SEED]) << (8 * skip)
    return v, counter, clamped


@njit(cache=True, inline="always")
def payload_crc(v, length, skip, seed):
    """The CRC-8/SAE-J1850 (:mod:`dbc.e2e`) of a payload packed as an ``int64`` (bytes
    ``0 .. length - 1``, little-endian): over the data id's ``seed`` and every byte but the
    checksum's (``skip``), with the final XOR."""
    c = seed
    for b in range(length):
        if b != skip:
            c = CRC_TABLE[c ^ ((v >> (8 * b)) & 0xFF)]
    return c ^ CRC8_XOROUT
