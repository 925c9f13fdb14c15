"""Property tests: random frames into the decoder never raise and never yield bad numbers."""

from __future__ import annotations

import math

import can
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dbc import REJECTION_REASONS, Codec, load_database

DBS = [load_database("tractor"), load_database("steering_io")]
SHARED = [Codec(db) for db in DBS]


def _check(codec: Codec, d) -> None:
    if d is None:
        return
    m = codec.db.message(d.name)
    for s in m.all_signals:
        v = d.signals[s.name]
        if v is None or (m.composite_spn and s.name == "SPN"):
            continue
        assert math.isfinite(v)
        lo, hi = s.raw_min * s.k + s.c, s.raw_max * s.k + s.c
        assert lo - 1e-9 <= v <= hi + 1e-9, (d.name, s.name, v)


def _random_frames(n: int, seed: int):
    """Random frames: a third near-valid ids with random SA/DA/priority, the rest anything."""
    rng = np.random.default_rng(seed)
    known_ext = [m.frame_id for m in DBS[0].messages]
    known_std = [m.frame_id for m in DBS[1].messages]
    kind = rng.integers(0, 12, n)
    ids29 = rng.integers(0, 1 << 29, n)
    ids11 = rng.integers(0, 1 << 11, n)
    pick_e = rng.integers(0, len(known_ext), n)
    pick_s = rng.integers(0, len(known_std), n)
    addr = rng.integers(0, 1 << 16, n)
    prio = rng.integers(0, 8, n)
    dlcs = rng.integers(0, 9, n)
    payload = rng.integers(0, 256, (n, 8), dtype=np.uint8).tobytes()
    for i in range(n):
        k = int(kind[i])
        dlc = int(dlcs[i]) if k % 3 == 0 else 8
        data = payload[8 * i : 8 * i + dlc]
        if k <= 3:  # known PGN, any addresses and priority
            aid = (known_ext[pick_e[i]] & 0x03FF0000) | int(addr[i]) | int(prio[i]) << 26
            if (aid >> 16) & 0xFF >= 240:
                aid = (aid & ~0xFF00) | (known_ext[pick_e[i]] & 0xFF00)
            yield can.Message(arbitration_id=aid, data=data, check=False)
        elif k <= 5:
            std = known_std[pick_s[i]]
            dlc4 = dlc if k == 4 else len(data)
            yield can.Message(arbitration_id=std, is_extended_id=False, data=data[:dlc4])
        elif k <= 7:
            yield can.Message(arbitration_id=int(ids29[i]), data=data)
        elif k == 8:
            yield can.Message(arbitration_id=int(ids11[i]), is_extended_id=False, data=data)
        elif k == 9:  # DLC that lies about the data
            yield can.Message(
                arbitration_id=known_ext[pick_e[i]], dlc=8, data=data[: dlc // 2], check=False
            )
        elif k == 10:
            yield can.Message(arbitration_id=known_ext[pick_e[i]], is_remote_frame=True, dlc=dlc)
        else:
            yield can.Message(is_error_frame=True, data=data)


def test_100k_random_frames_never_raise():
    codecs = [Codec(db) for db in DBS]
    n = 100_000
    accepted = 0
    for i, msg in enumerate(_random_frames(n, seed=1234)):
        for c in codecs:
            d = c.decode(msg, i * 1e-4)
            _check(c, d)
            accepted += d is not None
    for c in codecs:
        assert c.rejections["malformed"] == 0, "an exception escaped the fast path"
        assert set(c.rejections) <= set(REJECTION_REASONS)
    frame_level = sum(
        v for c in codecs for k, v in c.rejections.items() if k not in ("out_of_range", "timeout")
    )
    assert accepted + frame_level == 2 * n
    assert accepted > 1000  # the generator reaches the decode path, not only the rejections


@settings(max_examples=1000, deadline=None)
@given(
    ext=st.booleans(),
    aid=st.integers(0, (1 << 29) - 1),
    data=st.binary(min_size=0, max_size=8),
    dlc=st.one_of(st.none(), st.integers(0, 15)),
    remote=st.booleans(),
    error=st.booleans(),
    fd=st.booleans(),
)
def test_structured_frames_never_raise(ext, aid, data, dlc, remote, error, fd):
    aid = aid if ext else aid & 0x7FF
    msg = can.Message(
        arbitration_id=aid,
        is_extended_id=ext,
        data=data,
        dlc=dlc,
        is_remote_frame=remote,
        is_error_frame=error,
        is_fd=fd,
        check=False,
    )
    for c in SHARED:
        _check(c, c.decode(msg, 0.0))
        assert c.rejections["malformed"] == 0


@settings(max_examples=300, deadline=None)
@given(st.data())
def test_protected_messages_reject_any_payload_change(data):
    db = DBS[data.draw(st.integers(0, 1))]
    names = [m.name for m in db.messages if m.e2e_mode]
    name = data.draw(st.sampled_from(names))
    f = Codec(db).encode(name, {})
    byte = data.draw(st.integers(0, f.dlc - 1))
    mask = data.draw(st.integers(1, 255))
    f.data = bytearray(f.data)
    f.data[byte] ^= mask
    c = Codec(db, strict_e2e=True)
    assert c.decode(f, 0.0) is None


def test_random_payloads_decode_like_cantools():
    """Any payload of a known message: each signal equals cantools' value or is missing."""
    from dbc.units import from_si

    rng = np.random.default_rng(99)
    for db in DBS:
        for m in db.messages:
            ref = db.cantools.get_message_by_name(m.name)
            payloads = rng.integers(0, 256, (300, m.length), dtype=np.uint8)
            for row in payloads:
                data = bytes(row)
                aid = m.frame_id
                if m.e2e_mode:  # make the checksum right so the payload reaches the signals
                    data = _with_valid_crc(m, data)
                d = Codec(db).decode(
                    can.Message(arbitration_id=aid, is_extended_id=m.is_extended, data=data)
                )
                if d is None:  # optional-E2E payload that looks third-party, etc.
                    continue
                want = ref.decode(data, decode_choices=False, scaling=True)
                for s in m.all_signals:
                    got = d.signals[s.name]
                    if got is None or (m.composite_spn and s.name == "SPN"):
                        continue
                    tol = 1e-9 + s.scale * 1e-9
                    assert from_si(got, s.unit) == pytest.approx(want[s.name], abs=tol)


def _with_valid_crc(m, data: bytes) -> bytes:
    from dbc.e2e import e2e_crc

    b = bytearray(data)
    payload = bytes(b[: m.checksum_byte] + b[m.checksum_byte + 1 :])
    b[m.checksum_byte] = e2e_crc(m.data_id, payload)
    return bytes(b)
