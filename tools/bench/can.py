"""``ehpv bench can``: cost of encode + end-to-end protection + decode per CAN frame.

The frame mix is one second of the shipped schedule (both buses, each message as often as its
cycle time says: the 1 kHz steering I/O frames dominate), with values inside each signal's
range. Each frame is encoded by the sender's codec and decoded by the receiver's, checksum
and counter checks included. ``us_per_frame`` is the process CPU time per frame of the best
of ``--repeats`` passes (the machine is shared: CPU time does not count the time other
processes hold the core, the best pass is the least disturbed); ``wall_us_per_frame`` is the
wall-clock figure of the same best pass.
"""

from __future__ import annotations

import time

import numpy as np

from dbc import Codec, load_database


def frame_mix(seed: int = 0) -> list[tuple[Codec, Codec, str, dict[str, float]]]:
    """One second of traffic in time order: (tx codec, rx codec, message, SI values)."""
    rng = np.random.default_rng(seed)
    events = []
    for bus in ("tractor", "steering_io"):
        db = load_database(bus)
        for m in db.messages:
            tx = Codec(db, node=m.senders[0] if m.senders else None)
            rx = Codec(db, node=m.receivers[0] if m.receivers else None)
            n = round(1.0 / m.cycle) if m.cycle else 1
            for k in range(n):
                vals = {
                    s.name: int(rng.integers(s.raw_min, s.raw_max + 1)) * s.k + s.c
                    for s in m.signals
                }
                events.append((k * (m.cycle or 1.0), m.name, tx, rx, vals))
    events.sort(key=lambda e: (e[0], e[1]))
    return [(tx, rx, name, vals) for _, name, tx, rx, vals in events]


def measure(frames: int = 20_000, repeats: int = 3, seed: int = 0) -> dict[str, float]:
    """Best-of-``repeats`` microseconds per frame for encode + protection + decode."""
    mix = frame_mix(seed)
    seq = [mix[i % len(mix)] for i in range(frames)]
    best = best_wall = float("inf")
    rejected = 0
    for r in range(repeats):
        t_base = r * 10.0
        dt = 1.0 / len(mix)
        c0, w0 = time.process_time(), time.perf_counter()
        for i, (tx, rx, name, vals) in enumerate(seq):
            t = t_base + i * dt
            if rx.decode(tx.encode(name, vals, t), t) is None:
                rejected += 1
        cpu, wall = time.process_time() - c0, time.perf_counter() - w0
        if cpu < best:
            best, best_wall = cpu, wall
    return {
        "us_per_frame": round(best / frames * 1e6, 3),
        "wall_us_per_frame": round(best_wall / frames * 1e6, 3),
        "frames": frames,
        "repeats": repeats,
        "mix_frames_per_s": len(mix),
        "rejected": rejected,
    }
