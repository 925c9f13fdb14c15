"""A node's command frames taken off an ``ehpv_shm`` ring by compiled code: the 1 ms lane.

A node's 1 ms input frame, on the host's shared-memory bus (:mod:`dbc.bus.shm`), costs the
real-time runner a few hundred Python operations a step: the ring's look, a ``can.Message``,
the delivery with its time stamp, the modelled wire's transmission time
(:mod:`dbc.bus.wire_time`), the period statistics, the codec's end-to-end checks and the
decoding. :func:`take` does all of that for up to two messages of one sender (the plant's
``SolenoidDrive`` and ``CutoffCommand``) in one numba call and hands back what the node needs of
each frame: which message, the instant its transmission ended and its (up to two) signals.

It takes a frame only when nothing about it is unusual, and otherwise stops before it and says
why (``code``), so that the runner's Python path reads that frame and everything after it, with
every rule and every count of its own (:meth:`dbc.codec.Codec.decode`). The frames it takes are
exactly those the Python path would accept as they are:

- the ring's next slot holds the writer's next frame, read under its sequence lock (the number,
  the slot, the number again, with a compiler and load fence between: :func:`_fence`); a number
  beyond the next one means frames were overwritten (``LOST``: Python counts them);
- its identifier and length are the message's (``FOREIGN`` otherwise), its time stamp is set;
- reception time ``t_rx`` = (stamp - epoch) x scale, not before the last frame's on this bus and
  not after now; end of transmission = ``t_rx`` + the frame's worst-case bit time, not before the
  last frame's end (:class:`dbc.bus.wire_time.WireTime`); a frame still in transmission at the
  step's time stays in the ring (``ON_WIRE``) and is taken by a later call;
- the CRC-8/SAE-J1850 over the data id and the other bytes matches (:mod:`dbc.e2e`), the rolling
  counter moved by 1 to ``max_delta`` since the last accepted frame, and that frame is not older
  than the message's timeout (the codec counts and re-synchronises on these: ``FOREIGN``);
- each signal's raw value lies inside its range (not-available and error patterns, and values
  beyond the range, are the codec's to count: ``FOREIGN``); its value is ``raw * k + c``, the
  same floating-point operations as the codec's generated decoder.

Its state (one ``float64`` array: in row 0 the bus's, :data:`LAST_RX` .., in row ``1 + i``
message ``i``'s, :data:`LAST_COUNTER` ..) is the bus's and the codec's state for these messages
while the lane runs; the caller copies it to and from them whenever Python reads the
ring (:class:`tools.hil.lane.CommandLane`). ``tests/tools/test_hil_lane.py`` checks a runner with
the lane against one without it, frame for frame.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, types
from numba.core.extending import intrinsic

from dbc.bus.shm import _GEN_AT, _RINGS_AT, _SLOT, RING, ShmBus
from dbc.bus.virtual_time import frame_bits_worst
from dbc.compiled import WIDEST, payload_crc
from dbc.database import MessageSpec
from dbc.errors import ConfigError

# what stopped a call (the frames before it were taken): nothing more, a frame still in
# transmission, then those the Python path reads: another frame, overwritten frames, no room,
# a sender that joined or left (the channel's generation moved)
DONE, ON_WIRE, FOREIGN, LOST, FULL, GENERATION = range(6)
# the reader's place, int64: byte offset of the sender's ring, next frame number, generation
I_BASE, I_NEXT, I_GEN = range(3)
# the bus's state (float64): the last reception time and end of transmission [simulated s]
LAST_RX, LAST_END = range(2)
# each message's state (float64 rows): its last accepted counter (-1: none) and that frame's
# end of transmission [s], the next index into its stamps
LAST_COUNTER, LAST_VALID, N_STAMPS = range(3)
# a message's spec, int64 row: id, length, CRC seed, checksum byte, counter shift, max delta,
# signals (1 or 2), then per signal start, length, signed, raw min, raw max
S_ID, S_LEN, S_SEED, S_CRC_BYTE, S_CTR_SHIFT, S_MAX_DELTA, S_NSIG, S_SIG = range(8)
SIG_START, SIG_BITS, SIG_SIGNED, SIG_RAW_MIN, SIG_RAW_MAX = range(5)
# float64 row: timeout (inf: none), the frame's time on the wire [s], per signal scale, offset
F_TIMEOUT, F_WIRE, F_SIG = range(3)
MAX_SIGNALS = 2
MAX_MESSAGES = 2

SLOT = _SLOT.size
# a row of take's output: the message's row in spec, the end of transmission, the signals
O_MSG, O_END, O_SIG = range(3)
if SLOT != 32 or _RINGS_AT % 8 or _GEN_AT % 8:
    raise RuntimeError("dbc.bus.shm_lane reads 32-byte slots from an 8-byte aligned ring")


@intrinsic
def _fence(typingctx):
    """An LLVM ``fence acquire``: no load is moved across it by the compiler (on x86-64 the
    processor keeps loads in order itself: the sequence lock's rule, :mod:`dbc.bus.shm`)."""

    def codegen(context, builder, signature, args):
        builder.fence("acquire")
        return context.get_dummy_value()

    return types.void(), codegen


def lane_spec(messages: list[MessageSpec], bitrate: int | None) -> tuple[np.ndarray, np.ndarray]:
    """The int and float spec rows of ``messages`` for :func:`take` on a bus of ``bitrate``
    bit/s (None: no modelled wire); :class:`ConfigError` for a message the lane does not take
    (it takes 11-bit frames with end-to-end protection always on and one or two signals)."""
    if not 1 <= len(messages) <= MAX_MESSAGES:
        raise ConfigError(f"the 1 ms lane takes 1 to {MAX_MESSAGES} messages, not {len(messages)}")
    spec = np.zeros((len(messages), S_SIG + 5 * MAX_SIGNALS), dtype=np.int64)
    fspec = np.zeros((len(messages), F_SIG + 2 * MAX_SIGNALS))
    for row, m in enumerate(messages):
        sigs = m.signals
        if (
            m.is_extended
            or not m.e2e_mode
            or m.counter is None
            or m.unprotected_from
            or not 1 <= len(sigs) <= MAX_SIGNALS
            or any(s.length > WIDEST for s in sigs)
        ):
            raise ConfigError(
                f"message {m.name}: the 1 ms lane takes 11-bit end-to-end protected frames of "
                f"1 to {MAX_SIGNALS} signals"
            )
        spec[row, :S_SIG] = (m.frame_id, m.length, m.crc_seed, m.checksum_byte, m.counter.start,
                             m.max_delta, len(sigs))  # fmt: skip
        fspec[row, F_TIMEOUT] = math.inf if m.timeout is None else float(m.timeout)
        fspec[row, F_WIRE] = 0.0 if bitrate is None else frame_bits_worst(m.length, False) / bitrate
        for j, s in enumerate(sigs):
            spec[row, S_SIG + 5 * j : S_SIG + 5 * j + 5] = (s.start, s.length, 1 if s.signed else 0,
                                                            s.raw_min, s.raw_max)  # fmt: skip
            fspec[row, F_SIG + 2 * j : F_SIG + 2 * j + 2] = (s.k, s.c)
    return spec, fspec


def ring_view(bus: ShmBus) -> np.ndarray:
    """The channel file of ``bus`` as a uint8 array (release it, ``del``, before the bus shuts
    down: an mmap with views cannot close)."""
    return np.frombuffer(bus._ch.mm, dtype=np.uint8)


@njit(cache=True)
def take(ring, place, spec, fspec, state, t_until, now, epoch, scale, out, stamps0, stamps1):
    """Take the frames of the messages of ``spec`` (rows) from the sender's ring at ``place``
    (:data:`I_BASE` ..: its byte offset, the next frame number, the channel's generation when
    the reader last read the senders' table) in the channel file ``ring`` (uint8) whose
    transmission ended by ``t_until`` [simulated s] (module docstring); ``now`` the simulated
    time now, ``epoch`` the wall time of simulated 0, ``scale`` the time scale. ``state`` row 0
    is the bus's (:data:`LAST_RX`, :data:`LAST_END`), row ``1 + i`` message ``i``'s
    (:data:`LAST_COUNTER` ..). Each taken frame's message row, end of transmission and signal
    values go into a row of ``out`` (:data:`O_MSG`, :data:`O_END`, :data:`O_SIG` ..), its
    sender's stamp into the message's stamps (``stamps0``, ``stamps1``) from its ``N_STAMPS``
    on; ``place`` and ``state`` are updated. Returns ``(frames taken, code)``. The arrays are
    few on purpose: each argument of a compiled call costs its unboxing, and after a period's
    pause its cache misses (``docs/experiments/call_cost.py``)."""
    u64 = ring.view(np.uint64)
    f64 = ring.view(np.float64)
    u32 = ring.view(np.uint32)
    u8 = ring
    bus = state[0]
    msgs = state[1:]
    n = 0
    base = place[I_BASE]
    k = place[I_NEXT]
    if u64[_GEN_AT // 8] != np.uint64(place[I_GEN]):
        return n, GENERATION
    while True:
        if n >= out.shape[0]:
            return n, FULL
        at = base + (k % RING) * SLOT
        seq = u64[at // 8]
        if seq != np.uint64(k + 1):
            if seq > np.uint64(k + 1):
                return n, LOST
            return n, DONE
        _fence()
        ts = f64[at // 8 + 1]
        cid = np.int64(u32[at // 4 + 4])
        dlc = np.int64(u8[at + 20])
        v = np.int64(0)
        for b in range(min(dlc, 8)):
            v |= np.int64(u8[at + 24 + b]) << np.int64(8 * b)
        _fence()
        if u64[at // 8] != seq:
            return n, DONE  # being written again: the next look takes it
        row = -1
        for r in range(spec.shape[0]):
            if cid == spec[r, S_ID]:
                row = r
        if row < 0 or dlc != spec[row, S_LEN] or ts == 0.0:
            return n, FOREIGN
        t_rx = (ts - epoch) * scale
        if t_rx < bus[LAST_RX]:
            t_rx = bus[LAST_RX]
        if t_rx > now:
            t_rx = now
        end = t_rx + fspec[row, F_WIRE]
        if end < bus[LAST_END]:
            end = bus[LAST_END]
        if end > t_until:
            return n, ON_WIRE
        # end-to-end: CRC over the data id and every other byte, then the rolling counter
        skip = spec[row, S_CRC_BYTE]
        if payload_crc(v, dlc, skip, spec[row, S_SEED]) != ((v >> (8 * skip)) & 0xFF):
            return n, FOREIGN
        ctr = (v >> spec[row, S_CTR_SHIFT]) & 0xF
        last = msgs[row, LAST_COUNTER]
        if last >= 0.0:
            if end - msgs[row, LAST_VALID] > fspec[row, F_TIMEOUT]:
                return n, FOREIGN
            delta = (ctr - np.int64(last)) & 0xF
            if delta == 0 or delta > spec[row, S_MAX_DELTA]:
                return n, FOREIGN
        for j in range(spec[row, S_NSIG]):
            o = S_SIG + 5 * j
            bits = spec[row, o + SIG_BITS]
            raw = (v >> spec[row, o + SIG_START]) & ((np.int64(1) << bits) - 1)
            if spec[row, o + SIG_SIGNED] != 0 and raw & (np.int64(1) << (bits - 1)):
                raw -= np.int64(1) << bits
            if raw < spec[row, o + SIG_RAW_MIN] or raw > spec[row, o + SIG_RAW_MAX]:
                return n, FOREIGN
            out[n, O_SIG + j] = raw * fspec[row, F_SIG + 2 * j] + fspec[row, F_SIG + 2 * j + 1]
        stamps = stamps0 if row == 0 else stamps1
        i = np.int64(msgs[row, N_STAMPS])
        if i >= stamps.shape[0]:
            return n, FULL
        stamps[i] = ts
        msgs[row, N_STAMPS] = i + 1
        out[n, O_MSG] = row
        out[n, O_END] = end
        bus[LAST_RX] = t_rx
        bus[LAST_END] = end
        msgs[row, LAST_COUNTER] = ctr
        msgs[row, LAST_VALID] = end
        k += 1
        place[I_NEXT] = k
        n += 1


_warm = False


def warm_up() -> None:
    """Load (or compile) :func:`take` now, on an empty ring, so that no step waits for it (once
    a process: the plant's warm-up and each lane ask)."""
    global _warm
    if _warm:
        return
    _warm = True
    ring = np.zeros(_RINGS_AT + RING * SLOT, dtype=np.uint8)
    place = np.array([_RINGS_AT, 0, 0], dtype=np.int64)
    spec = np.zeros((1, S_SIG + 5 * MAX_SIGNALS), dtype=np.int64)
    fspec = np.zeros((1, F_SIG + 2 * MAX_SIGNALS))
    out = np.zeros((1, O_SIG + MAX_SIGNALS))
    take(ring, place, spec, fspec, np.zeros((2, 3)), 0.0, 0.0, 0.0, 1.0, out, np.zeros(1),
         np.zeros(1))  # fmt: skip
