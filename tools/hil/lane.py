"""The 1 ms lane: a node's command frames off an ``ehpv_shm`` ring without Python per frame.

On the host's shared-memory bus the real-time runner (:mod:`tools.hil.realtime`) reads every
frame in Python: the ring's look, a ``can.Message``, its delivery (the reception time, the
period statistics, the modelled wire), the node's decoding and its end-to-end checks. For the
plant's ``SolenoidDrive``, a frame every millisecond, that is a third of the plant's step
work (``docs/realtime.md``). :class:`CommandLane` hands the node its command frames (the
plant's ``SolenoidDrive`` and ``CutoffCommand``) from one compiled call
(:func:`dbc.bus.shm_lane.take`) at the step, and leaves every other frame, and any of these that
is not as it should be, to the runner's Python path.

What a node needs for it: ``lane_frames`` (their bus and messages), ``lane_codec()`` (the codec
whose end-to-end state of those messages the lane keeps) and ``lane_command(i, t, a, b)`` (what
the node does with a valid frame of message ``i`` received at ``t``, its signals ``a``, ``b``):
:class:`plant.can_node.PlantNode` has them. The lane runs when that bus is an ``ehpv_shm`` bus
the runner looks at, with one sender on it, and no bus log (a log gets every frame as a
message, so the Python path).

The runner then does not look at that bus in its waits; at each step, after the frames of the
other bus, the lane takes the ring's frames up to the first one it does not take, and the
runner's Python path reads the rest of the ring at once (``_python``). Whatever the Python path
reads, it reads with the state the lane left: the ring's position, the reception time and the
end of transmission of the last frame on the bus, the codec's counters and last valid times of
the messages, the period statistics' stamps (the lane writes them into the same blocks). A
frame still in transmission at the step stays in the ring until a later step, as it would stay
on the modelled wire. So a run with the lane delivers the same frames at the same simulated
times as one without it (``tests/tools/test_hil_lane.py``); the one difference is when a frame
stamped after "now" is clamped to "now": at the step, not at the look in the wait that read it.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from dbc.bus import shm_lane as sl
from dbc.bus.shm import _GEN_AT, _Q, ShmBus, ShmWire
from dbc.errors import ConfigError

OUT = 64  # frames one call takes at most (a stall's backlog is taken over the next steps)


class CommandLane:
    """The lane of one runner (module docstring); :meth:`for_runner` makes it where it applies.

    While it runs, the lane's arrays hold the bus's reader position, the reception time and end
    of transmission of the bus's last frame, the messages' end-to-end state and their stamps'
    indices; :meth:`_sync_out` puts them where the Python path reads them (before it reads the
    bus, and at the end), :meth:`_sync_in` takes them back after it."""

    def __init__(self, runner: Any, name: str, messages: tuple[str, ...]) -> None:
        node = runner.node
        self.runner = runner
        self.name = name
        self.messages = messages
        self.bus: ShmBus = runner._wires[name].bus
        self.wire_time = runner._wire.get(name)
        self.codec = node.lane_codec()
        self.apply = node.lane_command
        bitrate = self.wire_time.bitrate if self.wire_time is not None else None
        specs = [self.codec.db.message(m) for m in messages]
        self.spec, self.fspec = sl.lane_spec(specs, bitrate)
        sl.warm_up()
        self.ring = sl.ring_view(self.bus)
        self.place = np.zeros(3, dtype=np.int64)
        # the bus's state in row 0, the messages' in the rows after it (shm_lane.take)
        self.state = np.zeros((1 + len(messages), 3))
        self.bus_state = self.state[0]
        self.msgs = self.state[1:]
        self.out = np.zeros((OUT, sl.O_SIG + sl.MAX_SIGNALS))
        self.slots = [runner.periods.slot(m) for m in messages]
        self._blocks: list[Any] = [None] * len(messages)
        self._stamps = [np.zeros(0)] * sl.MAX_MESSAGES
        self.taken = 0  # frames the lane handed to the node
        self._unsynced = 0  # of them, since the Python path last saw the lane's state
        self._dirty = [False] * len(messages)  # messages the lane took frames of since then
        self.fallbacks = 0  # steps at which the Python path read the ring after the lane
        self.why: dict[int, int] = {}  # their causes (dbc.bus.shm_lane: FOREIGN ..)
        self.active = True
        self._sync_in()
        runner._polled.remove(name)

    @classmethod
    def for_runner(cls, runner: Any) -> CommandLane | None:
        """The lane of ``runner``'s node, or None where it does not apply (module docstring)."""
        node = runner.node
        frames = getattr(node, "lane_frames", None)
        if frames is None or not hasattr(node, "lane_command") or runner.log is not None:
            return None
        name, messages = frames
        wire = runner._wires.get(name)
        if not isinstance(wire, ShmWire) or name not in runner._polled:
            return None
        bus = wire.bus
        if bus._closed or bus._rx:
            return None
        if _Q.unpack_from(bus._ch.mm, _GEN_AT)[0] != bus._gen:
            bus._scan()  # the senders' table changed since the bus last read it: its readers now
        if bus._readers is None or len(bus._readers) != 1:
            return None
        try:
            return cls(runner, name, tuple(messages))
        except ConfigError:
            return None

    # ------------------------------------------------------------------ state
    def _sync_in(self) -> None:
        """Go on from the state the Python path left: the bus's, the wire's, the codec's."""
        bus, msgs = self.bus, self.msgs
        r = bus._readers[0]
        self.place[:] = (r[2], r[1], bus._gen)
        self.bus_state[sl.LAST_RX] = self.runner._last_rx.get(self.name, 0.0)
        wt = self.wire_time
        self.bus_state[sl.LAST_END] = wt._last_end if wt is not None else -math.inf
        for i, m in enumerate(self.messages):
            msgs[i, sl.LAST_COUNTER], msgs[i, sl.LAST_VALID] = self.codec.rx_state(m)
            slot = self.slots[i]
            if slot[1] is not self._blocks[i]:
                self._blocks[i] = slot[1]
                self._stamps[i] = np.frombuffer(slot[1], dtype=np.float64)
            msgs[i, sl.N_STAMPS] = slot[2]

    def _sync_out(self) -> None:
        """Put the lane's state where the Python path reads it."""
        bus, msgs, runner = self.bus, self.msgs, self.runner
        k = int(self.place[sl.I_NEXT])
        r = bus._readers[0]
        if r[1] != k:
            r[1] = k
            bus._next[r[0]] = k
        for i, slot in enumerate(self.slots):
            slot[2] = int(msgs[i, sl.N_STAMPS])
        if self._unsynced:
            runner._last_rx[self.name] = float(self.bus_state[sl.LAST_RX])
            if self.wire_time is not None:
                self.wire_time._last_end = float(self.bus_state[sl.LAST_END])
            for i, m in enumerate(self.messages):
                if self._dirty[i]:
                    self.codec.accepted(m, int(msgs[i, sl.LAST_COUNTER]), msgs[i, sl.LAST_VALID])
                    self._dirty[i] = False
            runner._count("rx", self._unsynced)
            self._unsynced = 0

    # ------------------------------------------------------------------ a step
    def take(self, t: float) -> None:
        """Hand the node every command frame whose transmission ended by simulated ``t`` (the
        step's time), then let the Python path read whatever the lane stopped at."""
        wt = self.wire_time
        if wt is not None and wt._on:
            # a frame the Python path read is still in transmission at t: every frame behind it
            # in the ring ends later, so none is due now; the lane goes on once it has arrived
            return
        runner = self.runner
        stamps = self._stamps
        n, code = sl.take(
            self.ring, self.place, self.spec, self.fspec, self.state,
            t if wt is not None else math.inf, runner.sim_now(), runner._epoch, runner.scale,
            self.out, stamps[0], stamps[1],
        )  # fmt: skip
        if n:
            self.taken += n
            self._unsynced += n
            apply, dirty = self.apply, self._dirty
            for m, end, a, b in self.out[:n].tolist():  # O_MSG, O_END, two signals
                i = int(m)
                dirty[i] = True
                apply(i, end, a, b)
        if code >= sl.FOREIGN:
            self.why[code] = self.why.get(code, 0) + 1
            self._python(t, code == sl.GENERATION)

    def stops(self) -> dict[str, int]:
        """How often the lane stopped for the Python path, by cause: ``foreign`` (a frame it
        does not take as it is), ``lost`` (overwritten frames), ``full`` (no room), ``senders``
        (a sender joined or left)."""
        names = {sl.FOREIGN: "foreign", sl.LOST: "lost", sl.FULL: "full", sl.GENERATION: "senders"}
        return {names[c]: n for c, n in sorted(self.why.items())}

    def _python(self, t: float, closing: bool = False) -> None:
        """The runner's Python path reads the bus now, from where the lane stopped, and hands
        the node what has arrived by ``t``; with ``closing`` (another sender joined or one left)
        it goes on reading the bus from now on."""
        runner = self.runner
        self.fallbacks += 1
        self._sync_out()
        if closing:
            self.close()
        got = runner._got
        try:
            runner._wires[self.name].recv(runner._sinks[self.name])
        except OSError:
            runner._count("rx_errors")
        for name, msg in got:
            runner._deliver(name, msg)
        got.clear()
        if runner._wire:
            runner._arrived(t)
        if self.active:
            bus = self.bus
            if len(bus._readers) == 1 and not bus._rx and bus._gen == self.place[sl.I_GEN]:
                self._sync_in()
            else:
                self.close(sync=False)  # the senders changed as Python read: its state holds

    def close(self, sync: bool = True) -> None:
        """Stop: the lane's state goes to the Python path (``sync``), which looks at the bus
        again; the ring's views are released (an mmap with views cannot close)."""
        if not self.active:
            return
        if sync:
            self._sync_out()
        self.active = False
        if self.name not in self.runner._polled:
            self.runner._polled.append(self.name)
        self.ring = np.zeros(0, dtype=np.uint8)
        self._stamps = [np.zeros(0)] * sl.MAX_MESSAGES
        self._blocks = [None] * len(self.messages)
