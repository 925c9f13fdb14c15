"""The compiled packer (dbc.compiled) against the codec's encode, frame for frame."""

import math

import numpy as np
import pytest

from dbc import Codec
from dbc.compiled import pack_payload, pack_spec
from dbc.errors import ConfigError


def _messages():
    db = Codec("steering_io").db
    return [m for m in db.messages if m.length <= 7 and not m.composite_spn]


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


@pytest.mark.parametrize("m", _messages(), ids=lambda m: m.name)
def test_the_compiled_payload_is_the_codecs(m):
    assert m.signals, m.name
    codec = Codec("steering_io")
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
        assert int(v).to_bytes(m.length, "little") == bytes(msg.data), (m.name, vals)
    assert clamped == codec.clamped[m.name]
    assert clamped > 0  # the limits were reached beyond half a step
    if m.e2e_mode:
        assert counter == codec._tx_counter[m.name]


def test_a_message_it_cannot_pack_is_refused():
    db = Codec("tractor").db
    long = next(m for m in db.messages if m.length == 8)
    with pytest.raises(ConfigError, match="up to 7 bytes"):
        pack_spec(long)
