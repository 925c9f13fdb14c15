"""The compiled packer (dbc.compiled) against the codec's encode, frame for frame."""

import math

import numpy as np
import pytest

from dbc import Codec
from dbc.codec import payload_bytes
from dbc.compiled import pack_payload, pack_spec
from dbc.errors import ConfigError


def _messages():
    """Every message of both databases but DM1 (a composite SPN), with its database's name."""
    out = []
    for bus in ("steering_io", "tractor"):
        out += [(bus, m) for m in Codec(bus).db.messages if not m.composite_spn]
    assert {m.length for _, m in out} >= {3, 4, 8}
    return out


def _values(m, rng, n):
    """Values of each data signal: inside the range, at and beyond its limits (clamped), on
    half steps (rounding), not available (NaN)."""
    out = []
    for _ in range(n):
        row = []
        for s in m.signals:
            lo, hi = s.raw_min * s.k + s.c, s.raw_max * s.k + s.c
            lo, hi = min(lo, hi), max(lo, hi)
            kind = rng.integers(6)
            if kind == 0:
                x = float("nan")
            elif kind == 1:
                x = hi + abs(s.k) * rng.uniform(0.0, 3.0)  # above: clamped beyond half a step
            elif kind == 2:
                x = lo - abs(s.k) * rng.uniform(0.0, 3.0)
            elif kind == 3:
                x = (rng.integers(s.raw_min, s.raw_max + 1) + 0.5) * s.k + s.c  # a half step
            else:
                x = rng.uniform(lo, hi)
            row.append(x)
        out.append(row)
    return out


@pytest.mark.parametrize(("bus", "m"), _messages(), ids=lambda x: getattr(x, "name", x))
def test_the_compiled_payload_is_the_codecs(bus, m):
    assert m.signals, m.name
    codec = Codec(bus)
    sig, row = pack_spec(m)
    rng = np.random.default_rng(m.frame_id)
    counter = -1
    clamped = 0
    for vals in _values(m, rng, 3000):
        signals = {
            s.name: (None if math.isnan(x) else x) for s, x in zip(m.signals, vals, strict=True)
        }
        msg = codec.encode(m.name, signals, 0.0)
        v, counter, n = pack_payload(np.array(vals), sig, row, counter)
        clamped += n
        assert payload_bytes(v, m.length) == bytes(msg.data), (m.name, vals)
        again = codec.packed(m.name, v, counter, 0, 0.0)  # the codec's frame of the payload
        assert (again.arbitration_id, bytes(again.data)) == (msg.arbitration_id, bytes(msg.data))
    assert clamped == codec.clamped[m.name]
    assert clamped > 0  # the limits were reached beyond half a step
    if m.e2e_mode:
        assert counter == codec._tx_counter[m.name]


def test_a_message_it_cannot_pack_is_refused():
    db = Codec("tractor").db
    dm1 = db.message("DM1")
    with pytest.raises(ConfigError, match="composite SPN"):
        pack_spec(dm1)


def test_an_8_byte_frame_with_its_last_bit_set_keeps_it():
    """J1939 fills unused bits with ones: the payload is then a negative int64, its bytes
    the frame's."""
    codec = Codec("tractor")
    m = codec.db.message("EHPV_SpoolStatus")
    assert m.fill >> 63  # the last bit is fill
    sig, row = pack_spec(m)
    v, _, _ = pack_payload(np.full(len(m.signals), np.nan), sig, row, -1)
    assert v < 0
    assert payload_bytes(v, 8) == bytes(codec.encode(m.name, {}, 0.0).data)
