"""Wall-clock executor for one node on python-can buses, with the timing figures a HIL needs.

Scheduling. :class:`RealtimeRunner` runs ``node.step(t_k)`` for ``t_k = k * period + offset``
(simulated seconds). Simulated time maps to the wall clock as ``wall = start + t / scale``, with
``scale`` the declared time scale (simulated seconds per wall second: 1 on the host, below 1 in
the emulated VM). Two processes given the same ``start`` epoch (``time.time()`` seconds) and the
same scale share one simulated clock. All instants are computed from the start, never from the
previous wake-up, so scheduling noise does not add up into drift (the classic
``clock_nanosleep(TIMER_ABSTIME)`` pattern).

Time-triggered transmission (``budget`` > 0). Step ``k`` has two instants: its *output instant*
``t_k + tx_phase`` and its *release* ``budget`` before that. The step is computed at its release;
its frames are held and leave together at the output instant, as the MCU model's rule "a task's
outputs leave at release time plus execution time" with a fixed execution-time budget. A node
whose computing time varies (the plant's integrator, the firmware's 10 ms tasks falling in some
1 ms steps) then still sends at a constant phase, so its 1 ms messages keep their period on the
wire. Waiting for the output instant sleeps in ``select`` (receiving meanwhile) until ``spin``
wall seconds before it and busy-waits the rest, because waking from ``select`` itself is late by
tens to hundreds of microseconds. Frames are serialised before the wait where the interface
allows it (udp_multicast and SocketCAN through :mod:`dbc.bus.wire`: the datagram or ``can_frame`` is
packed ahead, only the system call runs at the instant), and the burst goes out shortest DBC
cycle first, so the 1 ms frames lead. A step that is not done by
its output instant sends at once and is counted (``tx_late``). ``budget`` = 0 sends each step's
frames as soon as it returns (compute time then shows on the wire).

Reception. Between instants the runner waits on the buses' file descriptors (``select``;
python-can's SocketCAN and udp_multicast buses have one, read there by :mod:`dbc.bus.wire` without
python-can's per-frame work), in the same thread, and hands every
frame to ``node.receive(msg, t)`` with ``t`` the simulated time of its reception time stamp;
everything received before a step's release reaches the node before that step. Buses without a
descriptor (``virtual``, vendor drivers) are read by a python-can :class:`can.Notifier` thread
into a queue. A step released more than one period late skips the missed steps, counted as
overruns and as ``skipped``, instead of bursting to catch up.

Figures (:class:`RealtimeReport`, ms are wall milliseconds):

- ``lateness_ms`` p50/p99/max: wake-up for each step minus its release (before the frames
  that arrived meanwhile are handled: that is the step's work);
- ``compute_ms``: the node's ``step`` call; ``work_ms``: all of a step's own work, the wall
  time of receiving and delivering its frames (since the previous step), ``step``, packing and
  sending, waits left out; ``work_cpu_ms``: the same with the step and packing on the thread's
  CPU clock, so time the process was preempted there is not counted (the lateness figures show
  that; reception and sending stay on the wall clock: reading the CPU clock is a system call,
  about a microsecond, and one around every look at the buses cost more than it measured);
  ``work_by_stage``: the same work split into its stages (:data:`WORK_STAGES`: reception in
  the wait, at the release, off the modelled wire; step, packing, sending), each stage's
  p50/p99/max and its mean over all steps and over the run's costliest 1 % of steps
  (:func:`work_by_stage`): where the time of a step goes, and where that of its tail;
  ``idle_work_ms``: a node with ``idle(t)`` and ``next_event()`` (the firmware: its MCU's
  scheduler) has its slow tasks' jobs run when they are due, in the wait between steps, as the
  MCU runs a task when it is released (:meth:`RealtimeRunner._idle_until`; the plant makes
  its trace's next block there, :meth:`plant.can_node.PlantNode.idle`): the wall time of
  those run since the last step; what falls within ``IDLE_GUARD_S`` before a release stays in
  the step;
- ``tx_lateness_ms``: first frame of a burst handed to the interface minus its output instant
  (for ``budget`` = 0: minus the release);
- ``overruns`` (skipped steps plus steps still busy at the next release), ``skipped`` (with
  ``skip_events``, the times the loop woke a period or more late, and ``longest_skip``),
  ``tx_late``;
- ``drift_ms``: lateness of the last step times the scale, simulated ms (wall against simulated
  time at the end of the run) and its least-squares slope over the run;
- ``period_dev_pct_p99``: for every received message with a DBC cycle time, the 99th percentile
  over *all* its consecutive intervals of ``|interval - cycle| / cycle`` in %, where an interval
  is the difference of the *receiver's* interface time stamps (kernel reception stamps on
  SocketCAN and udp_multicast) in simulated seconds. An interval that spans a skipped step or a
  lost frame counts like any other; nothing is filtered. For a 1 ms message 10 % is 0.1 ms.

Stopping: :meth:`RealtimeRunner.request_stop` (safe from a signal handler) ends the loop at the
next iteration; the ``on_stop(t)`` hook's frames (the firmware's safe state) are sent last, and
the frame log is closed, so a run ended by SIGINT/SIGTERM leaves a complete log.
"""

from __future__ import annotations

import contextlib
import gc
import math
import os
import queue
import select
import signal
import time
from array import array
from collections.abc import Callable, Iterable
from dataclasses import asdict, dataclass, field
from typing import Any

import can
import numpy as np

from dbc import load_database
from dbc.address_claim import PGN_ADDRESS_CLAIMED, PGN_COMMANDED_ADDRESS
from dbc.bus.pycan import Inbox, is_simulation_bus
from dbc.bus.virtual_time import restamped
from dbc.bus.wire import wire_for
from dbc.bus.wire_time import WireTime
from dbc.dm1 import PGN_DM2, PGN_DM3, PGN_DM11
from dbc.dm13 import PGN_DM13
from dbc.errors import ConfigError
from dbc.fast_packet import PGN_GNSS_POSITION_DATA
from dbc.node import Node
from dbc.requests import PGN_ACK, PGN_COMPONENT_ID, PGN_REQUEST, PGN_SOFTWARE_ID
from dbc.transport import PGN_TP_CM, PGN_TP_DT
from tools import interrupts

# PGN -> name of the J1939 frames a node may send that no DBC message describes
J1939_PROTOCOL_PGNS: dict[int, str] = {
    PGN_REQUEST: "J1939_Request",
    PGN_ACK: "J1939_Acknowledgment",
    PGN_TP_DT: "J1939_TP_DT",
    PGN_TP_CM: "J1939_TP_CM",
    PGN_ADDRESS_CLAIMED: "J1939_AddressClaimed",
    PGN_COMMANDED_ADDRESS: "J1939_CommandedAddress",
    PGN_DM2: "DM2",
    PGN_DM3: "DM3",
    PGN_DM11: "DM11",
    PGN_DM13: "DM13",
    PGN_SOFTWARE_ID: "SoftwareIdentification",
    PGN_COMPONENT_ID: "ComponentIdentification",
    PGN_GNSS_POSITION_DATA: "GNSSPositionData",
}


class MessageNames:
    """Frame id -> (DBC message name, cycle time [s]) for both buses, J1939 by PGN.

    On a J1939 bus a PDU1 message (PF < 240) carries the destination in PS, so the PGN is
    ``id >> 8 & 0x3FF00``; a PDU2 message's PGN is ``id >> 8 & 0x3FFFF`` (SAE J1939-21).
    """

    def __init__(self, buses: Iterable[str] = ("tractor", "steering_io")) -> None:
        self._ext: dict[int, tuple[str, float | None]] = {}
        self._std: dict[int, tuple[str, float | None]] = {}
        self.cycle: dict[str, float | None] = {}
        for bus in buses:
            db = load_database(bus)
            for m in db.messages:
                entry = (m.name, m.cycle)
                self.cycle[m.name] = m.cycle
                if m.is_extended:
                    self._ext[m.pgn] = entry
                else:
                    self._std[m.frame_id] = entry
        # J1939 network management and transport (SAE J1939-21, -81) and the diagnostic
        # messages beside DM1 (J1939-73): frames of the protocol, not of the DBC, with no cycle
        for pgn, name in J1939_PROTOCOL_PGNS.items():
            self._ext.setdefault(pgn, (name, None))
        self._cache: dict[tuple[int, bool], tuple[str, float | None] | None] = {}

    def lookup(self, msg: can.Message) -> tuple[str, float | None] | None:
        """The DBC name and cycle time of ``msg``, or None for an unknown frame."""
        key = (msg.arbitration_id, msg.is_extended_id)
        try:
            return self._cache[key]
        except KeyError:
            pass
        aid = msg.arbitration_id
        if msg.is_extended_id:
            pgn = (aid >> 8) & 0x3FFFF
            if (pgn >> 8) & 0xFF < 240:
                pgn &= 0x3FF00
            entry = self._ext.get(pgn)
        else:
            entry = self._std.get(aid)
        self._cache[key] = entry
        return entry


#: Simulated seconds of reception stamps :meth:`PeriodStats.reserve` allocates ahead for each
#: periodic message (at most), and of each later block; a message without a cycle gets blocks
#: of ``STAMP_BLOCK`` stamps.
STAMPS_AHEAD_S = 600.0
STAMPS_MORE_S = 60.0
STAMP_BLOCK = 256


class PeriodStats:
    """Reception time stamps per message name; period deviation from the DBC cycle time.

    Every interval between consecutive receptions of a message counts, in simulated seconds
    (wall interval times the scale): a lost frame or a skipped step shows as a long interval.

    The stamps go into float64 blocks allocated ahead (:meth:`reserve`: the run's duration of
    every periodic message, before the loop), not into lists that grow a float object a frame:
    new memory inside a real-time step is a stall on this kind of machine (a fresh page costs
    3 to 4 us to fault in, now and then milliseconds; ``docs/realtime.md``).
    """

    def __init__(self, names: MessageNames, scale: float = 1.0) -> None:
        self.names = names
        self.scale = scale
        self._slots: dict[str, list] = {}  # name -> [blocks, current block, next index]
        self.unknown = 0
        self.unknown_ids: dict[str, int] = {}  # frames of no DBC message, by id (hex)

    def _block_size(self, name: str, span_s: float) -> int:
        cycle = self.names.cycle.get(name)
        if not cycle:
            return STAMP_BLOCK
        return max(STAMP_BLOCK, int(span_s / cycle * 1.05) + 16)

    def reserve(self, duration_s: float) -> None:
        """Allocate each periodic message's stamps for ``duration_s`` simulated seconds (at
        most :data:`STAMPS_AHEAD_S`) now, so that the loop writes into memory it has."""
        span = min(max(float(duration_s), 0.0), STAMPS_AHEAD_S)  # s; 0: STAMP_BLOCK stamps
        for name, cycle in self.names.cycle.items():
            if cycle and name not in self._slots:
                block = array("d", bytes(8 * self._block_size(name, span)))
                self._slots[name] = [[block], block, 0]

    def slot(self, name: str) -> list:
        """Message ``name``'s stamps as ``[blocks, current block, next index]``: a reader that
        stamps frames itself (:class:`tools.hil.lane.CommandLane`) writes into the current block
        and moves the index; :meth:`add` goes on from there."""
        slot = self._slots.get(name)
        if slot is None:
            block = array("d", bytes(8 * STAMP_BLOCK))
            slot = self._slots[name] = [[block], block, 0]
        return slot

    def add(self, msg: can.Message, wall_t: float) -> None:
        """Record one frame received at wall time ``wall_t`` [s] (its reception time stamp)."""
        entry = self.names.lookup(msg)
        if entry is None:
            self.unknown += 1
            aid = msg.arbitration_id
            key = f"{aid:08X}" if msg.is_extended_id else f"{aid:03X}"
            ids = self.unknown_ids
            if key in ids or len(ids) < 32:  # a random flood cannot grow the report without end
                ids[key] = ids.get(key, 0) + 1
            return
        slot = self._slots.get(entry[0])
        if slot is None:
            block = array("d", bytes(8 * STAMP_BLOCK))
            slot = self._slots[entry[0]] = [[block], block, 0]
        i = slot[2]
        block = slot[1]
        if i >= len(block):
            block = array("d", bytes(8 * self._block_size(entry[0], STAMPS_MORE_S)))
            slot[0].append(block)
            slot[1] = block
            i = 0
        block[i] = wall_t
        slot[2] = i + 1

    @property
    def stamps(self) -> dict[str, np.ndarray]:
        """Per message received, its reception wall times [s] in order."""
        out = {}
        for name, (blocks, last, n) in self._slots.items():
            if n == 0 and len(blocks) == 1:
                continue  # reserved, never received
            parts = [np.frombuffer(b, dtype=float) for b in blocks[:-1]]
            parts.append(np.frombuffer(last, dtype=float)[:n])
            out[name] = np.concatenate(parts)
        return out

    @property
    def intervals(self) -> dict[str, np.ndarray]:
        """Per message, the intervals between consecutive receptions [simulated s]."""
        return {n: np.diff(st) * self.scale for n, st in self.stamps.items() if len(st) > 1}

    def deviation_pct_p99(self) -> dict[str, float]:
        """Per message with a DBC cycle time: p99 of ``|period - cycle| / cycle`` in %."""
        out = {}
        for name, iv in sorted(self.intervals.items()):
            cycle = self.names.cycle.get(name)
            if not cycle or len(iv) < 2:
                continue
            dev = np.abs(iv - cycle) / cycle * 100.0
            out[name] = round(float(np.percentile(dev, 99)), 3)
        return out

    def counts(self) -> dict[str, int]:
        """Frames received per message name."""
        return {n: len(st) for n, st in sorted(self.stamps.items())}


@dataclass
class RealtimeReport:
    """Timing figures of one node's real-time run (see the module docstring for each figure)."""

    node: str
    period_s: float
    time_scale: float
    steps: int
    overruns: int  # steps skipped plus steps still busy at the next release
    skipped: int  # releases missed by more than a period: no step for them
    lateness_ms: dict[str, float]
    drift_ms: float
    drift_slope_ms_per_min: float
    period_dev_pct_p99: dict[str, float]
    rx_counts: dict[str, int]
    counters: dict[str, int]
    sim_s: float
    wall_s: float
    stopped_by: str = "duration"
    compute_ms: dict[str, float] = field(default_factory=dict)
    tx_lateness_ms: dict[str, float] = field(default_factory=dict)
    work_ms: dict[str, float] = field(default_factory=dict)
    work_cpu_ms: dict[str, float] = field(default_factory=dict)
    idle_work_ms: dict[str, float] = field(default_factory=dict)
    work_by_phase: dict[str, Any] = field(default_factory=dict)
    work_by_stage: dict[str, Any] = field(default_factory=dict)
    tx_late: int = 0  # steps not done by their output instant (frames sent late)
    skip_events: int = 0  # times the loop found itself a period or more late (skipped >= 1)
    longest_skip: int = 0  # most steps skipped at once
    budget_s: float = 0.0
    tx_phase_s: float = 0.0
    extra: dict[str, Any] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        """Plain JSON-ready dict."""
        return asdict(self)


#: Steps of the cycle ``work_by_phase`` folds the steps into: the 10 ms of the DBC's 10 ms
#: messages, whose phases (``dbc.schedule``) put one more frame into some steps of the cycle.
PHASE_CYCLE_STEPS = 10


def work_by_phase(
    t_sim: np.ndarray, work: np.ndarray, period: float, cycle: int = PHASE_CYCLE_STEPS
) -> dict[str, Any]:
    """Each step's work folded by its phase ``k mod cycle`` (``k = t / period``): per phase
    the work's p50/p99/max [ms], its steps, and its share of the run's costliest 1 % of steps
    (``top1_share``: ``1 / cycle`` each where the p99 is a tail of every phase, more where a
    phase's own work sets it). ``p99_over_p50`` is the run's p99 over its p50."""
    work = np.asarray(work, dtype=float)
    ok = np.isfinite(work)
    work = work[ok]
    if work.size == 0:
        return {}
    k = np.rint(np.asarray(t_sim, dtype=float)[ok] / period).astype(np.int64) % cycle
    p50, p99 = np.percentile(work, [50, 99])
    top = work >= p99  # never empty: the largest step is in it
    n_top = int(top.sum())
    phases = []
    for i in range(cycle):
        sel = k == i
        q = _quantiles_ms(work[sel])
        share = round(float(top[sel].sum()) / n_top, 3)
        phases.append({"phase": i, "steps": int(sel.sum()), **q, "top1_share": share})
    return {
        "cycle_steps": cycle,
        "phases": phases,
        "p99_over_p50": round(float(p99 / p50), 3) if p50 > 0 else math.nan,
    }


#: The stages of a step's work, in its order, as :attr:`RealtimeRunner.timeline` holds them:
#: the frames received and delivered in the wait since the last step (``rx_wait``), those of
#: the look right after the release (``rx_release``), the frames handed to the node off the
#: modelled wire (``rx_wire``), the node's ``step`` (``compute``), packing its frames
#: (``pack``), and sending them at the output instant (``send``). They add up to ``work``.
WORK_STAGES = ("rx_wait", "rx_release", "rx_wire", "compute", "pack", "send")


def work_by_stage(stages: np.ndarray, work: np.ndarray) -> dict[str, Any]:
    """A step's work split into :data:`WORK_STAGES` (``stages``: one column per stage, one row
    per step, wall s; ``work``: their sum per step): per stage its p50/p99/max [ms], its mean
    over all steps (``mean``) and over the steps of the run's costliest 1 % (``top1_mean``)
    [ms], and that mean as a share of their mean work (``top1_share``): a stage whose share of
    the tail is above its share of the mean is where the p99 comes from."""
    stages = np.asarray(stages, dtype=float)
    work = np.asarray(work, dtype=float)
    ok = np.isfinite(work) & np.all(np.isfinite(stages), axis=1)
    stages, work = stages[ok], work[ok]
    if work.size == 0:
        return {}
    top = work >= np.percentile(work, 99)
    top_work = float(work[top].mean())
    out: dict[str, Any] = {}
    for i, name in enumerate(WORK_STAGES):
        x = stages[:, i]
        top_mean = float(x[top].mean())
        out[name] = {
            **_quantiles_ms(x),
            "mean": round(float(x.mean()) * 1e3, 4),
            "top1_mean": round(top_mean * 1e3, 4),
            "top1_share": round(top_mean / top_work, 3) if top_work > 0 else math.nan,
        }
    return out


def _quantiles_ms(x: np.ndarray) -> dict[str, float]:
    if x.size == 0:
        return {"p50": math.nan, "p99": math.nan, "max": math.nan}
    p50, p99 = np.percentile(x, [50, 99])
    return {
        "p50": round(float(p50) * 1e3, 4),
        "p99": round(float(p99) * 1e3, 4),
        "max": round(float(x.max()) * 1e3, 4),
    }

    def on_error(self, exc: Exception) -> None:
        self.q.put((self.name, None))


def _fileno(bus: can.BusABC) -> int | None:
    try:
        fd = bus.fileno()
    except (NotImplementedError, AttributeError, OSError):
        return None
    return fd if isinstance(fd, int) and fd >= 0 else None


# wall s before a release within which no idle() call starts: it would make the release late.
# Above the firmware's costliest job cold (the 100 ms status, about 0.12 ms here) would keep
# the 5 ms cut-off logic's end (0.15 ms of wall before the loop's release at time scale 1) in
# the step; a job that starts before the guard ends before the release but in its rare worst.
IDLE_GUARD_S = 0.12e-3
RX_GUARD_S = 0.1e-3  # wall s before an instant in which no frame is handled


def idle_before_release(node: Any, t_release: float) -> None:
    """What a run's wait (:meth:`RealtimeRunner._idle_until`) does for ``node`` before its
    release at simulated ``t_release`` [s] at time scale 1, for the benchmarks that step nodes
    in lock-step: every scheduler job due up to ``IDLE_GUARD_S`` before it (none for a node
    without ``idle`` and ``next_event``)."""
    idle = getattr(node, "idle", None)
    if idle is not None and getattr(node, "next_event", None) is not None:
        idle(t_release - IDLE_GUARD_S)


# Columns of :attr:`RealtimeRunner.timeline`, one row per step (s; wall s from the start).
TIMELINE_COLUMNS = (
    "t_sim",  # simulated time of the step
    "release",  # wall time of its release after the start
    "lateness",  # start of the step minus its release
    "compute",  # duration of node.step
    "tx_lateness",  # first frame handed to the interface minus the output instant (NaN: none)
    "tx_end",  # wall time after the last frame of the burst, after the start
    "frames",  # frames the step returned
    "work",  # the step's own work: its frames' reception and delivery, step, packing, sending
    "work_cpu",  # the same, step and packing on the thread's CPU clock (preemption left out)
    "idle_work",  # the node's idle() jobs since the last step: work done in the wait (NaN: none)
    # the other stages of the work (WORK_STAGES; "compute" is the step's), wall s
    *(n for n in WORK_STAGES if n != "compute"),
)


_STAGE_COLS = [TIMELINE_COLUMNS.index(n) for n in WORK_STAGES]


def _received(name: str, msg: can.Message) -> can.Message:
    """A frame from python-can's ``recv`` as the node and the log take it: on the runner's bus
    ``name``, and received. The direct wires (:mod:`dbc.bus.wire`) make their frames so; python-
    can's SocketCAN marks every frame made on this host as not received (``MSG_DONTROUTE``),
    and on vcan every frame is, so the log would have each received frame as sent. The node's
    own frames never get here (``filter_own``)."""
    msg.channel = name
    msg.is_rx = True
    return msg


def _rx_time(item: tuple[str, can.Message | None]) -> float:
    msg = item[1]
    return (msg.timestamp or 0.0) if msg is not None else 0.0


class RealtimeRunner:
    """Deadline loop for one node on named python-can buses (see the module docstring).

    ``buses`` maps bus names (``"tractor"``, ``"steering_io"``) to open python-can buses; a frame
    goes out on the bus named by its ``channel``. ``transmit`` maps bus names to whether this node
    may send there (listen-only otherwise: frames counted as ``tx_suppressed``); by default it
    sends on simulation buses only (:func:`dbc.bus.pycan.is_simulation_bus`). ``filter_own``
    drops received frames whose id this node sent (udp_multicast loops a sender's datagrams back).
    ``log`` is any python-can listener (``can.Logger``) that gets every frame in and out.
    ``budget`` and ``tx_phase`` [simulated s] set the time-triggered output (module docstring);
    ``spin`` [wall s] is the busy-wait before each output instant (before each release when
    ``budget`` is 0). ``wire_bitrates`` maps the names of buses whose interface has no
    transmission time (vcan, ``ehpv_shm``, udp_multicast: a frame is there the instant it is
    sent) to the bitrate [bit/s] of the CAN bus they stand for: each received frame then reaches
    the node at the end of its transmission on that bus (:class:`dbc.bus.wire_time.WireTime`).
    A real bus's interface stamps its frames at their end already.
    """

    def __init__(
        self,
        node: Node,
        buses: dict[str, can.BusABC],
        *,
        time_scale: float = 1.0,
        transmit: dict[str, bool] | None = None,
        start_at: float | None = None,
        log: can.Listener | None = None,
        filter_own: bool = False,
        on_stop: Callable[[float], list[can.Message]] | None = None,
        spin_s: float = 0.0,
        budget_s: float = 0.0,
        tx_phase_s: float = 0.0,
        wire_bitrates: dict[str, int] | None = None,
        clock: Callable[[], float] = time.monotonic,
        use_lane: bool = True,
    ) -> None:
        if not buses:
            raise ConfigError("real-time run: expected at least one bus")
        period = float(getattr(node, "period", 0.0) or 0.0)
        if period <= 0.0:
            raise ConfigError(f"node {node.name!r}: period {period} s, expected > 0")
        if not (0.0 < time_scale <= 10.0):
            raise ConfigError(f"time scale {time_scale}: expected 0 < scale <= 10 (sim s per s)")
        if not (0.0 <= budget_s < period):
            raise ConfigError(
                f"node {node.name!r}: output budget {budget_s} s, expected 0 <= budget < "
                f"the period {period} s"
            )
        if not (0.0 <= spin_s < 0.01):
            raise ConfigError(f"spin {spin_s} s: expected 0 <= spin < 0.01 s")
        self.node = node
        self.period = period
        self.offset = float(getattr(node, "offset", 0.0) or 0.0)
        self.buses = dict(buses)
        self.scale = float(time_scale)
        # Sending where a real vehicle could hear it is asked for, never assumed: by default
        # only on simulation buses (python-can virtual, udp_multicast, SocketCAN vcan*).
        self.transmit = (
            {n: is_simulation_bus(b) for n, b in self.buses.items()}
            if transmit is None
            else dict(transmit)
        )
        self.start_at = start_at
        self.log = log
        self.filter_own = filter_own
        self.on_stop = on_stop
        self.spin_s = float(spin_s)
        self.budget = float(budget_s)
        self.tx_phase = float(tx_phase_s)
        self.clock = clock
        self.names = MessageNames()
        self.periods = PeriodStats(self.names, self.scale)
        self.counters: dict[str, int] = {}
        self._own_ids: set[tuple[int, bool]] = set()
        self._stop: str | None = None
        self._q: queue.SimpleQueue = queue.SimpleQueue()
        self._fds: dict[int, str] = {}
        self._polled: list[str] = []  # buses read by looking (no file descriptor)
        self._threaded: list[str] = []
        self._t0 = 0.0
        self._epoch = time.time()
        self._last_rx: dict[str, float] = {}
        # direct socket I/O where the interface allows it (dbc.bus.wire); python-can otherwise
        self._wires = {n: wire_for(b, n) for n, b in self.buses.items()}
        self._rx_wall = 0  # ns of frame handling (reception, delivery) since the last step
        # the modelled wire of each bus in wire_bitrates (dbc.bus.wire_time checks the bitrate)
        for n in wire_bitrates or {}:
            if n not in self.buses:
                raise ConfigError(f"wire bitrate of bus {n!r}: no such bus in {sorted(self.buses)}")
        self._wire = {n: WireTime(br) for n, br in (wire_bitrates or {}).items()}
        # the node's command frames taken by compiled code on an ehpv_shm bus (lane.py)
        self.use_lane = use_lane
        self.lane: Any = None  # the CommandLane of the last run, if it had one
        self._order: dict[tuple[int, bool], float] = {}
        self._got: list[tuple[str, can.Message | None]] = []  # one poll's frames, all buses
        self._sinks = {n: (lambda msg, _n=n: self._got.append((_n, msg))) for n in self.buses}
        self.timeline = np.zeros((0, len(TIMELINE_COLUMNS)))

    # ------------------------------------------------------------------ control
    def sort_buses(self) -> list[str]:
        """Sort the buses by how the loop reads them, and return the names of those that need
        a python-can ``Notifier`` thread (the caller starts it).

        A bus with a file descriptor is in the loop's ``select`` set (``_fds``); one without
        whose direct path is looked at (``polled``: ``ehpv_shm``) is read at every look
        (``_polled``); any other is read by a notifier thread into the queue (``_threaded``).
        The one place this is decided: :meth:`run`, the preflight and ``bench hil-steps``
        call it so that they measure the loop as it runs. Sorting again starts afresh."""
        self._fds.clear()
        self._polled.clear()
        self._threaded.clear()
        for name, bus in self.buses.items():
            fd = _fileno(bus)
            if fd is not None:
                self._fds[fd] = name
            elif getattr(self._wires[name], "polled", False):
                self._polled.append(name)
            else:
                self._threaded.append(name)
        return list(self._threaded)

    def start_clock(self, at: float = 0.0) -> float:
        """Make now simulated time ``at`` [s] (a run: t = 0 now, or at ``start_at`` [wall s]
        when given) on this runner's clock and on the wall clock the frames' reception stamps
        are on; the clock's value of t = 0. :meth:`run` calls it once. The preflight and
        ``bench hil-steps``, which step nodes in lock-step through the loop's own methods at
        their own pace, call it before each step with that step's time, so that a frame
        received just now is stamped at about that time, as in a run."""
        clock = self.clock
        base = clock() if self.start_at is None else clock() + (self.start_at - time.time())
        self._t0 = base - at / self.scale
        self._epoch = time.time() + (self._t0 - clock())  # wall time of simulated t = 0
        self._last_rx = {}
        return self._t0

    def request_stop(self, why: str = "stop") -> None:
        """End the loop at its next iteration (async-signal safe: sets one attribute)."""
        self._stop = why

    def install_signal_handlers(self) -> None:
        """SIGINT and SIGTERM end the run cleanly (safe state, final status, flushed log).

        A SIGINT that came while the process was loading and that a library swallowed
        (:mod:`tools.interrupts`) stops the run before its first step."""

        def handler(signum, frame):
            self.request_stop(signal.Signals(signum).name)

        signal.signal(signal.SIGINT, handler)
        signal.signal(signal.SIGTERM, handler)
        early = interrupts.take_pending()
        if early is not None:
            self.request_stop(signal.Signals(early).name)

    def _count(self, key: str, n: int = 1) -> None:
        self.counters[key] = self.counters.get(key, 0) + n

    def sim_now(self) -> float:
        """Simulated time now [s]."""
        return (self.clock() - self._t0) * self.scale

    # ------------------------------------------------------------------ I/O
    def _prepare(self, msg: can.Message) -> tuple[str, can.Message, bytes | None] | None:
        """The frame as it will go out: (bus name, message, packed bytes or None).

        On a bus with a :mod:`dbc.bus.wire` the bytes are packed here, before the output instant,
        and only the system call runs at it; elsewhere a copy for ``bus.send`` is made."""
        name = msg.channel
        if name not in self.buses:
            if len(self.buses) != 1:
                self._count("unroutable")
                return None
            name = next(iter(self.buses))
        if not self.transmit.get(name, False):
            self._count("tx_suppressed")
            return None
        wire = self._wires[name]
        if self.filter_own and wire is None:  # a wire drops its own datagrams itself
            self._own_ids.add((msg.arbitration_id, msg.is_extended_id))
        if wire is not None:
            if msg.channel != name:
                msg = restamped(msg, msg.timestamp, name, is_rx=False)
            try:
                return name, msg, wire.pack(msg, time.time())
            except Exception:
                self._wires[name] = None  # an unusual frame: python-can from now on
        return name, restamped(msg, time.time(), name, is_rx=False), None

    def _emit(self, item: tuple[str, can.Message, bytes | None]) -> bool:
        name, out, payload = item
        try:
            if payload is not None:
                self._wires[name].send(payload)
            else:
                self.buses[name].send(out, timeout=0.005)
        except (can.CanError, OSError, ValueError, AttributeError):
            self._count("tx_errors")
            return False
        return True

    def _logged(self, items: list, sent: list[bool]) -> None:
        n = sum(sent)
        if n:
            self._count("tx", n)
        if self.log is None:
            return
        now = time.time()
        for item, ok in zip(items, sent, strict=True):
            if not ok:
                continue
            out = restamped(item[1], now, item[0], is_rx=False)
            try:
                self.log.on_message_received(out)
            except Exception:
                self._count("log_errors")

    def send(self, msg: can.Message) -> None:
        """Send one frame now on the bus its ``channel`` names (never raises)."""
        item = self._prepare(msg)
        if item is not None:
            self._logged([item], [self._emit(item)])

    def _cycle(self, msg: can.Message) -> float:
        key = (msg.arbitration_id, msg.is_extended_id)
        c = self._order.get(key)
        if c is None:
            entry = self.names.lookup(msg)
            c = entry[1] if entry is not None and entry[1] else math.inf
            self._order[key] = c
        return c

    def _deliver(self, name: str, msg: can.Message | None) -> None:
        if msg is None:
            self._count("rx_errors")
            return
        if self.filter_own and (msg.arbitration_id, msg.is_extended_id) in self._own_ids:
            self._count("rx_own")
            return
        now = self.sim_now()
        ts = msg.timestamp if msg.timestamp else time.time()
        # The node sees the frame at its reception time (the interface's time stamp on the
        # shared wall clock), not when this loop got round to it: a late step then still
        # interleaves the frames with the events in between in their true order.
        t_rx = (ts - self._epoch) * self.scale
        # Monotonic per bus (one bus delivers in order; the node orders the buses' frames by
        # time itself), never after now.
        t_rx = min(max(t_rx, self._last_rx.get(name, 0.0)), now)
        self._last_rx[name] = t_rx
        self._count("rx")
        self.periods.add(msg, ts)
        if self.log is not None:
            try:
                self.log.on_message_received(msg)
            except Exception:
                self._count("log_errors")
        wire = self._wire.get(name)
        if wire is not None:
            # sent at t_rx (the interface has no wire time): the node gets it at the end of its
            # transmission (_arrived, before the node's next call with a later time)
            wire.sent(msg, t_rx)
            return
        try:
            self.node.receive(msg, t_rx)
        except Exception:  # a node must not raise; count it and go on
            self._count("receive_exceptions")

    def _arrived(self, t: float) -> None:
        """Hand the node every received frame whose transmission on the modelled wire has
        ended by simulated ``t``, at its end, bus after bus (the node orders the buses' frames
        by time itself), before the node's call at ``t``."""
        node = self.node
        for wire in self._wire.values():
            for t_end, msg in wire.arrived(t):
                try:
                    node.receive(msg, t_end)
                except Exception:  # a node must not raise; count it and go on
                    self._count("receive_exceptions")

    def _poll(self, timeout: float) -> None:
        """Receive and deliver frames for up to ``timeout`` wall seconds (one pass at least).

        Buses with a file descriptor are waited on with ``select``; a polled wire (an
        ``ehpv_shm`` bus, :mod:`dbc.bus.shm`, which has none) is read after the wait."""
        polled = self._polled
        if self._fds or polled:
            ready: list[int] = []
            if self._fds:
                try:
                    ready, _, _ = select.select(list(self._fds), [], [], max(timeout, 0.0))
                except (InterruptedError, OSError, ValueError):
                    ready = []
            elif timeout > 0.0:
                with contextlib.suppress(InterruptedError, OSError, ValueError):
                    select.select([], [], [], timeout)
            w0 = time.perf_counter_ns()  # the wall clock only: the CPU clock is a system call
            got = self._got
            sources = 0
            for fd in ready:
                name = self._fds[fd]
                wire = self._wires[name]
                sources += 1
                if wire is not None:
                    try:
                        wire.recv(self._sinks[name])
                    except OSError:
                        self._count("rx_errors")
                    continue
                bus = self.buses[name]
                for _ in range(256):  # bounded: a babbling bus cannot starve the loop
                    try:
                        msg = bus.recv(timeout=0.0)
                    except (can.CanError, OSError, ValueError):
                        self._count("rx_errors")
                        break
                    if msg is None:
                        break
                    got.append((name, _received(name, msg)))
            for name in polled:
                try:
                    if self._wires[name].recv(self._sinks[name]):
                        sources += 1
                except OSError:
                    self._count("rx_errors")
            if got:
                if sources > 1 and len(got) > 1:
                    # Both buses had frames waiting (after a stall, a backlog on each): hand
                    # them over in reception order, not bus after bus, or the clamp to
                    # monotonic reception times in _deliver would stack one bus's backlog at
                    # the other's last time stamp (and overflow a FIFO that its frames, spread
                    # out, never would).
                    got.sort(key=_rx_time)
                for name, msg in got:
                    self._deliver(name, msg)
                got.clear()
                self._rx_wall += time.perf_counter_ns() - w0
            elif polled:
                self._rx_wall += time.perf_counter_ns() - w0  # looking costs, too
            timeout = 0.0
        if self._threaded:
            end = self.clock() + max(timeout, 0.0)
            while True:
                remaining = end - self.clock()
                try:
                    item = self._q.get(timeout=remaining) if remaining > 0 else self._q.get_nowait()
                except queue.Empty:
                    return
                name, msg = item
                self._deliver(name, None if msg is None else _received(name, msg))

    def _wait_until(self, deadline: float, spin: float) -> None:
        """Receive until ``RX_GUARD_S`` + ``spin`` before ``deadline``, sleep to ``spin``
        before it, then busy-wait to it.

        In the guard window frames are left in the socket: handling one there (tens to a
        hundred microseconds on a slow machine) would make the instant late; they are handled
        right after it, as the step's reception work, with everything else that arrived."""
        clock = self.clock
        guard = spin + RX_GUARD_S
        while True:
            remaining = deadline - clock()
            if remaining <= spin or self._stop:
                break
            if remaining <= guard:
                with contextlib.suppress(InterruptedError, OSError, ValueError):
                    select.select([], [], [], remaining - spin)
                continue
            self._poll(remaining - guard)
        while clock() < deadline and not self._stop:
            pass

    def _idle_until(
        self, release: float, idle: Callable[[float], None], next_event: Callable[[], float]
    ) -> None:
        """Run the node's scheduler jobs as they fall due until ``IDLE_GUARD_S`` before
        ``release`` (receiving meanwhile), as the MCU runs a task when it is released: the
        firmware's 5, 10 and 100 ms tasks then leave the 1 ms step's work. Each call of
        ``idle(t)`` follows the delivery of every frame received by then, so the jobs run on
        what they would see in the step (:meth:`firmware_sim.node.FirmwareNode.idle`)."""
        clock, t0, scale = self.clock, self._t0, self.scale
        limit = release - IDLE_GUARD_S
        while self._stop is None:
            t_ev = next_event()
            due = t0 + t_ev / scale
            if due > limit:
                return
            self._wait_until(due, 0.0)
            if self._stop is not None:
                return
            self._poll(0.0)
            i0 = clock()
            if i0 > limit:
                return  # it stays for the step
            t_idle = max((i0 - t0) * scale, t_ev)  # never before the job the wait was for
            if self._wire:
                self._arrived(t_idle)
            idle(t_idle)
            self._idle_wall += clock() - i0
            self._idle_jobs += 1

    def start_lane(self) -> Any:
        """Start the node's 1 ms lane (:mod:`tools.hil.lane`) where it applies (``use_lane``):
        the lane, or None. After :meth:`sort_buses`; :meth:`run` calls it."""
        lane = None
        if self.use_lane and getattr(self.node, "lane_frames", None) is not None:
            from tools.hil.lane import CommandLane  # numba: only in a process whose node has one

            lane = CommandLane.for_runner(self)
        self.lane = lane
        return lane

    def hand_over(self, t: float) -> None:
        """Before the node's step at simulated ``t``: the frames whose transmission on the
        modelled wire ended by ``t`` (:meth:`_arrived`), then the lane's bus (its frames, and
        what the Python path reads after them)."""
        if self._wire:
            self._arrived(t)
        lane = self.lane
        if lane is not None and lane.active:
            lane.take(t)

    # ------------------------------------------------------------------ loop
    def run(self, duration: float) -> RealtimeReport:
        """Run until simulated time ``duration`` [s] or a stop request; return the figures."""
        node, period, scale = self.node, self.period, self.scale
        clock = self.clock
        pw = period / scale  # wall seconds per step
        tt = self.budget > 0.0  # time-triggered output
        lead = (self.budget - self.tx_phase) / scale  # release before t_k [wall s]
        out_after = self.budget / scale  # output instant after the release [wall s]
        spin_rel = 0.0 if tt else self.spin_s
        spin_out = self.spin_s
        n_max = int(duration / period) + 2
        tl = np.full((n_max, len(TIMELINE_COLUMNS)), np.nan)
        notifiers = [
            can.Notifier(self.buses[name], [Inbox(name, self._q)], timeout=0.02)
            for name in self.sort_buses()
        ]
        self.periods.reserve(duration)  # the stamps' memory, before the loop
        lane = self.start_lane()  # its kernel loaded now, not in a step
        gc_was = gc.isenabled()
        gc.collect()
        gc.disable()  # no collector pauses inside the loop (nodes allocate no cycles per step)
        t0 = self.start_clock()
        wall0, epoch = time.time(), self._epoch
        k = steps = overruns = skipped = tx_late = skip_events = longest_skip = 0
        t_k = 0.0
        last_t = 0.0
        cycle = self._cycle
        thread_ns = time.thread_time_ns
        idle, next_event = getattr(node, "idle", None), getattr(node, "next_event", None)
        if next_event is None:
            idle = None
        self._idle_wall = 0.0
        self._idle_jobs = 0
        try:
            while self._stop is None:
                t_k = k * period + self.offset
                if t_k > duration + 1e-9:
                    break
                release = t0 + t_k / scale - lead
                if idle is not None:
                    self._idle_until(release, idle, next_event)
                self._wait_until(release, spin_rel)
                if self._stop is not None:
                    break
                now = clock()  # woken: the lateness is the wake-up's, as the floor's
                lat = now - release
                rx_wait = self._rx_wall  # ns: the reception of the wait, since the last step
                self._poll(0.0)  # whatever arrived before the release is there for the step
                rx_release = self._rx_wall - rx_wait
                if lat >= pw:
                    # never count deadlines past the end of the run as skipped
                    missed = min(int(lat / pw), int((duration - t_k) / period + 1e-9) + 1)
                    overruns += missed
                    skipped += missed
                    skip_events += 1
                    longest_skip = max(longest_skip, missed)
                    k += missed
                    continue
                if self._wire or lane is not None:
                    w0 = time.perf_counter_ns()
                    self.hand_over(t_k)
                    self._rx_wall += time.perf_counter_ns() - w0
                cpu0 = thread_ns()  # before the wall stamp: its system call is not the step's
                s0 = clock()
                frames = node.step(t_k)
                c_end = clock()
                tx0 = tx1 = math.nan
                w_tx = 0.0
                if frames:
                    if len(frames) > 1:
                        frames = sorted(frames, key=cycle)  # 1 ms frames lead the burst
                    items = [it for it in map(self._prepare, frames) if it is not None]
                    p_end, cpu1 = clock(), thread_ns()
                    if items:
                        due = release + out_after
                        if tt:
                            if p_end > due:
                                tx_late += 1
                            else:
                                self._wait_until(due, spin_out)
                        tx0 = clock()
                        sent = [self._emit(it) for it in items]
                        tx1 = clock()
                        self._logged(items, sent)
                        w_tx = clock() - tx0
                        tx0 -= due
                else:
                    p_end, cpu1 = c_end, thread_ns()
                # the frames handled since the last step are this step's reception work
                rx_wire = self._rx_wall - rx_wait - rx_release
                work = self._rx_wall * 1e-9 + (p_end - s0) + w_tx
                # the step and packing on the CPU clock (preemption left out), reception and
                # sending on the wall clock: two system calls a step, not one per look at the
                # buses (a microsecond each here, more than some of what they measured)
                work_cpu = self._rx_wall * 1e-9 + (cpu1 - cpu0) * 1e-9 + w_tx
                self._rx_wall = 0
                if steps < n_max:
                    nf = len(frames) if frames else 0
                    tl[steps] = (
                        t_k, release - t0, lat, c_end - s0, tx0, tx1 - t0, nf, work, work_cpu,
                        self._idle_wall if self._idle_jobs else math.nan,
                        rx_wait * 1e-9, rx_release * 1e-9, rx_wire * 1e-9, p_end - c_end,
                        w_tx,
                    )  # fmt: skip
                self._idle_wall = 0.0
                self._idle_jobs = 0
                steps += 1
                last_t = t_k
                if clock() - release > pw:
                    overruns += 1  # the step was still busy at the next release
                k += 1
            stopped_by = self._stop or "duration"
            if lane is not None:
                lane.close()  # the bus is looked at again: what is left in its ring, below
            on_wire = sum(map(len, self._wire.values()))
            if on_wire:  # still in transmission on the modelled wire at the end
                self._count("rx_on_wire_at_end", on_wire)
            t_end = self.sim_now()
            if self.on_stop is not None:
                for msg in self.on_stop(t_end) or ():
                    self.send(msg)
            self._poll(0.0)
        finally:
            if lane is not None:
                lane.close()
                if lane.taken:
                    self._count("rx_lane", lane.taken)
                for why, n in lane.stops().items():  # what made the Python path read after it
                    self._count(f"rx_lane_stopped_{why}", n)
            for n in notifiers:
                n.stop(timeout=0.2)
            own = sum(getattr(w, "own", 0) for w in self._wires.values() if w is not None)
            if own:
                self._count("rx_own", own)
            if gc_was:
                gc.enable()
        wall_s = clock() - t0
        tl = tl[: min(steps, n_max)]
        self.timeline = tl
        lat = tl[:, 2]
        tt_sim = tl[:, 0]
        slope = 0.0
        if lat.size > 10 and np.ptp(tt_sim) > 0:
            slope = float(np.polyfit(tt_sim / scale, lat, 1)[0]) * 60.0 * 1e3
        drift = float(lat[-1]) * scale * 1e3 if lat.size else math.nan
        txl = tl[:, 4]
        return RealtimeReport(
            node=node.name,
            period_s=period,
            time_scale=scale,
            steps=steps,
            overruns=overruns,
            skipped=skipped,
            lateness_ms=_quantiles_ms(lat),
            drift_ms=round(drift, 4),
            drift_slope_ms_per_min=round(slope, 5),
            period_dev_pct_p99=self.periods.deviation_pct_p99(),
            rx_counts=self.periods.counts(),
            counters=dict(self.counters),
            sim_s=last_t,
            wall_s=wall_s,
            stopped_by=stopped_by,
            compute_ms=_quantiles_ms(tl[:, 3]),
            work_ms=_quantiles_ms(tl[:, 7]),
            work_cpu_ms=_quantiles_ms(tl[:, 8]),
            work_by_phase=work_by_phase(tt_sim - self.offset, tl[:, 7], period),
            work_by_stage=work_by_stage(tl[:, _STAGE_COLS], tl[:, 7]),
            idle_work_ms=_quantiles_ms(tl[:, 9][np.isfinite(tl[:, 9])]),
            tx_lateness_ms=_quantiles_ms(txl[np.isfinite(txl)]),
            tx_late=tx_late,
            skip_events=skip_events,
            longest_skip=longest_skip,
            budget_s=self.budget,
            tx_phase_s=self.tx_phase,
            extra={
                "epoch": epoch,
                "wall_start": wall0,
                "wire_bitrates": {n: w.bitrate for n, w in self._wire.items()},
                "unknown_frames": self.periods.unknown,
                "unknown_ids": dict(self.periods.unknown_ids),
            },
        )


def pin_to_cpu(cpu: int | None) -> str | None:
    """Pin this process to ``cpu`` (``os.sched_setaffinity``); what was granted, never raises."""
    if cpu is None:
        return None
    try:
        os.sched_setaffinity(0, {int(cpu)})
        return f"cpu {int(cpu)}"
    except (OSError, ValueError, AttributeError) as exc:
        return f"not pinned ({exc})"
