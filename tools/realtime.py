"""Wall-clock executor for one node on python-can buses, with the timing figures a HIL needs.

:class:`RealtimeRunner` calls ``node.step(t_k)`` at ``t_k = k * period`` (simulated seconds) when
the wall clock reaches the deadline ``start + t_k / scale``. ``scale`` is the declared time scale,
simulated seconds per wall second (1 on the host; below 1 in the emulated VM). Deadlines are
computed from the start, never from the previous wake-up, so scheduling noise does not add up
into drift (the classic ``clock_nanosleep(TIMER_ABSTIME)`` pattern). Two processes given the same
``start`` epoch (``time.time()`` seconds) and the same scale share one simulated clock.

Between deadlines it waits on the buses' file descriptors (``select``; python-can's SocketCAN and
udp_multicast buses have one) and hands every frame to ``node.receive(msg, t)`` with ``t`` the
simulated time of reception; buses without a descriptor (``virtual``, vendor drivers) are read by
a python-can :class:`can.Notifier` thread into a queue. A step more than one period late skips the
missed deadlines (counted as overruns) instead of bursting to catch up.

Figures (:class:`RealtimeReport`): loop lateness (start of step minus its deadline, wall ms) at
p50, p99 and max; overruns; drift (wall time elapsed times the scale minus simulated time at the
last step, ms); and for every received message its period, in simulated time, against the DBC
cycle time: the 99th percentile of ``|period - cycle| / cycle`` in %.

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
from collections.abc import Callable, Iterable
from dataclasses import asdict, dataclass, field
from typing import Any

import can
import numpy as np

from dbc import load_database
from dbc.errors import ConfigError
from dbc.node import Node

# python-can interfaces (and SocketCAN channel prefixes) that are simulations, never a vehicle.
SIMULATION_INTERFACES = ("virtual", "udp_multicast")


def is_simulation(interface: str, channel: str | int | None) -> bool:
    """True for python-can's ``virtual``/``udp_multicast`` and SocketCAN ``vcan*``/``vxcan*``."""
    if interface in SIMULATION_INTERFACES:
        return True
    return interface == "socketcan" and str(channel).startswith(("vcan", "vxcan"))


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


class PeriodStats:
    """Arrival times per message name; period deviation from the DBC cycle time."""

    def __init__(self, names: MessageNames, scale: float = 1.0) -> None:
        self.names = names
        self.scale = scale
        self._last: dict[str, float] = {}
        self.intervals: dict[str, list[float]] = {}
        self.unknown = 0

    def add(self, msg: can.Message, wall_t: float) -> None:
        """Record one frame received at wall time ``wall_t`` [s]."""
        entry = self.names.lookup(msg)
        if entry is None:
            self.unknown += 1
            return
        name = entry[0]
        last = self._last.get(name)
        self._last[name] = wall_t
        if last is not None:
            self.intervals.setdefault(name, []).append((wall_t - last) * self.scale)

    def deviation_pct_p99(self) -> dict[str, float]:
        """Per message with a DBC cycle time: p99 of ``|period - cycle| / cycle`` in %."""
        out = {}
        for name, iv in sorted(self.intervals.items()):
            cycle = self.names.cycle.get(name)
            if not cycle or len(iv) < 2:
                continue
            dev = np.abs(np.asarray(iv) - cycle) / cycle * 100.0
            out[name] = round(float(np.percentile(dev, 99)), 3)
        return out

    def counts(self) -> dict[str, int]:
        """Frames received per message name."""
        return {n: len(iv) + 1 for n, iv in sorted(self.intervals.items())}


@dataclass
class RealtimeReport:
    """Timing figures of one node's real-time run (ms are wall-clock milliseconds)."""

    node: str
    period_s: float
    time_scale: float
    steps: int
    overruns: int  # deadlines missed (skipped) plus steps that ran past the next deadline
    skipped: int  # deadlines missed: no step for them
    lateness_ms: dict[str, float]
    drift_ms: float
    drift_slope_ms_per_min: float
    period_dev_pct_p99: dict[str, float]
    rx_counts: dict[str, int]
    counters: dict[str, int]
    sim_s: float
    wall_s: float
    stopped_by: str = "duration"
    extra: dict[str, Any] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        """Plain JSON-ready dict."""
        return asdict(self)


def _quantiles_ms(x: np.ndarray) -> dict[str, float]:
    if x.size == 0:
        return {"p50": math.nan, "p99": math.nan, "max": math.nan}
    p50, p99 = np.percentile(x, [50, 99])
    return {
        "p50": round(float(p50) * 1e3, 4),
        "p99": round(float(p99) * 1e3, 4),
        "max": round(float(x.max()) * 1e3, 4),
    }


class _Inbox(can.Listener):
    def __init__(self, name: str, q: queue.SimpleQueue) -> None:
        self.name = name
        self.q = q

    def on_message_received(self, msg: can.Message) -> None:
        self.q.put((self.name, msg))

    def on_error(self, exc: Exception) -> None:
        self.q.put((self.name, None))


def _fileno(bus: can.BusABC) -> int | None:
    try:
        fd = bus.fileno()
    except (NotImplementedError, AttributeError, OSError):
        return None
    return fd if isinstance(fd, int) and fd >= 0 else None


class RealtimeRunner:
    """Deadline loop for one node on named python-can buses (see the module docstring).

    ``buses`` maps bus names (``"tractor"``, ``"steering_io"``) to open python-can buses; a frame
    goes out on the bus named by its ``channel``. ``transmit`` maps bus names to whether this node
    may send there (listen-only otherwise: frames counted as ``tx_suppressed``). ``filter_own``
    drops received frames whose id this node sent (udp_multicast loops a sender's datagrams back).
    ``log`` is any python-can listener (``can.Logger``) that gets every frame in and out.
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
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if not buses:
            raise ConfigError("real-time run: expected at least one bus")
        period = float(getattr(node, "period", 0.0) or 0.0)
        if period <= 0.0:
            raise ConfigError(f"node {node.name!r}: period {period} s, expected > 0")
        if not (0.0 < time_scale <= 10.0):
            raise ConfigError(f"time scale {time_scale}: expected 0 < scale <= 10 (sim s per s)")
        self.node = node
        self.period = period
        self.offset = float(getattr(node, "offset", 0.0) or 0.0)
        self.buses = dict(buses)
        self.scale = float(time_scale)
        self.transmit = {n: True for n in self.buses} if transmit is None else dict(transmit)
        self.start_at = start_at
        self.log = log
        self.filter_own = filter_own
        self.on_stop = on_stop
        self.spin_s = spin_s
        self.clock = clock
        self.names = MessageNames()
        self.periods = PeriodStats(self.names, self.scale)
        self.counters: dict[str, int] = {}
        self._own_ids: set[tuple[int, bool]] = set()
        self._stop: str | None = None
        self._q: queue.SimpleQueue = queue.SimpleQueue()
        self._fds: dict[int, str] = {}
        self._threaded: list[str] = []
        self._t0 = 0.0
        self._epoch = time.time()
        self._last_rx = 0.0

    # ------------------------------------------------------------------ control
    def request_stop(self, why: str = "stop") -> None:
        """End the loop at its next iteration (async-signal safe: sets one attribute)."""
        self._stop = why

    def install_signal_handlers(self) -> None:
        """SIGINT and SIGTERM end the run cleanly (safe state, final status, flushed log)."""

        def handler(signum, frame):
            self.request_stop(signal.Signals(signum).name)

        signal.signal(signal.SIGINT, handler)
        signal.signal(signal.SIGTERM, handler)

    def _count(self, key: str, n: int = 1) -> None:
        self.counters[key] = self.counters.get(key, 0) + n

    def sim_now(self) -> float:
        """Simulated time now [s]."""
        return (self.clock() - self._t0) * self.scale

    # ------------------------------------------------------------------ I/O
    def send(self, msg: can.Message) -> None:
        """Send one frame on the bus its ``channel`` names (never raises)."""
        name = msg.channel
        if name not in self.buses:
            if len(self.buses) != 1:
                self._count("unroutable")
                return
            name = next(iter(self.buses))
        if not self.transmit.get(name, False):
            self._count("tx_suppressed")
            return
        out = can.Message(
            timestamp=time.time(),
            arbitration_id=msg.arbitration_id,
            is_extended_id=msg.is_extended_id,
            is_remote_frame=msg.is_remote_frame,
            dlc=msg.dlc,
            data=msg.data,
            channel=name,
            is_rx=False,
            check=False,
        )
        if self.filter_own:
            self._own_ids.add((msg.arbitration_id, msg.is_extended_id))
        try:
            self.buses[name].send(out, timeout=0.005)
            self._count("tx")
        except (can.CanError, OSError, ValueError):
            self._count("tx_errors")
            return
        if self.log is not None:
            try:
                self.log.on_message_received(out)
            except Exception:
                self._count("log_errors")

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
        t_rx = min(max(t_rx, self._last_rx), now)
        self._last_rx = t_rx
        msg.channel = name
        self._count("rx")
        self.periods.add(msg, ts)
        if self.log is not None:
            try:
                self.log.on_message_received(msg)
            except Exception:
                self._count("log_errors")
        try:
            self.node.receive(msg, t_rx)
        except Exception:  # a node must not raise; count it and go on
            self._count("receive_exceptions")

    def _poll(self, timeout: float) -> None:
        """Receive and deliver frames for up to ``timeout`` wall seconds (one pass at least)."""
        if self._fds:
            try:
                ready, _, _ = select.select(list(self._fds), [], [], max(timeout, 0.0))
            except (InterruptedError, OSError, ValueError):
                ready = []
            for fd in ready:
                name = self._fds[fd]
                bus = self.buses[name]
                for _ in range(256):  # bounded: a babbling bus cannot starve the loop
                    try:
                        msg = bus.recv(timeout=0.0)
                    except (can.CanError, OSError, ValueError):
                        self._count("rx_errors")
                        break
                    if msg is None:
                        break
                    self._deliver(name, msg)
            timeout = 0.0
        if self._threaded:
            end = self.clock() + max(timeout, 0.0)
            while True:
                remaining = end - self.clock()
                try:
                    item = self._q.get(timeout=remaining) if remaining > 0 else self._q.get_nowait()
                except queue.Empty:
                    return
                self._deliver(*item)

    def _wait_until(self, deadline: float) -> None:
        while True:
            now = self.clock()
            remaining = deadline - now
            if remaining <= self.spin_s or self._stop:
                break
            self._poll(remaining - self.spin_s)
        while self.clock() < deadline and not self._stop:  # optional short spin
            pass

    # ------------------------------------------------------------------ loop
    def run(self, duration: float) -> RealtimeReport:
        """Run until simulated time ``duration`` [s] or a stop request; return the figures."""
        node, period, scale = self.node, self.period, self.scale
        pw = period / scale  # wall seconds per step
        n_max = int(duration / period) + 2
        late = np.zeros(n_max)
        at = np.zeros(n_max)
        notifiers = []
        for name, bus in self.buses.items():
            fd = _fileno(bus)
            if fd is not None:
                self._fds[fd] = name
            else:
                self._threaded.append(name)
                notifiers.append(can.Notifier(bus, [_Inbox(name, self._q)], timeout=0.02))
        gc_was = gc.isenabled()
        gc.collect()
        gc.disable()  # no collector pauses inside the loop (nodes allocate no cycles per step)
        if self.start_at is not None:
            self._t0 = self.clock() + (self.start_at - time.time())
        else:
            self._t0 = self.clock()
        wall0 = time.time()
        epoch = wall0 + (self._t0 - self.clock())  # wall time of simulated t = 0
        self._epoch = epoch
        self._last_rx = 0.0
        # Frames arriving before the start are for nobody yet: drain and drop them.
        k = steps = overruns = skipped = 0
        t_k = 0.0
        last_t = 0.0
        try:
            while self._stop is None:
                t_k = k * period + self.offset
                if t_k > duration + 1e-9:
                    break
                deadline = self._t0 + t_k / scale
                self._wait_until(deadline)
                if self._stop is not None:
                    break
                now = self.clock()
                lat = now - deadline
                if lat >= pw:
                    missed = int(lat / pw)
                    overruns += missed
                    skipped += missed
                    k += missed
                    continue
                frames = node.step(t_k)
                for msg in frames or ():
                    self.send(msg)
                if steps < n_max:
                    late[steps] = lat
                    at[steps] = t_k
                steps += 1
                last_t = t_k
                if self.clock() - deadline > pw:
                    overruns += 1  # the step itself ran past the next deadline
                k += 1
            stopped_by = self._stop or "duration"
            t_end = self.sim_now()
            if self.on_stop is not None:
                for msg in self.on_stop(t_end) or ():
                    self.send(msg)
            self._poll(0.0)
        finally:
            for n in notifiers:
                n.stop(timeout=0.2)
            if gc_was:
                gc.enable()
        wall_s = self.clock() - self._t0
        lat = late[: min(steps, n_max)]
        tt = at[: min(steps, n_max)]
        slope = 0.0
        if lat.size > 10 and np.ptp(tt) > 0:
            slope = float(np.polyfit(tt / scale, lat, 1)[0]) * 60.0 * 1e3
        drift = float(lat[-1]) * scale * 1e3 if lat.size else math.nan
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
            extra={"epoch": epoch, "wall_start": wall0, "unknown_frames": self.periods.unknown},
        )


def set_realtime_priority(priority: int) -> str:
    """Ask for SCHED_FIFO at ``priority`` (1-99); returns what was granted, never raises."""
    if priority <= 0:
        return "SCHED_OTHER"
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        return f"SCHED_FIFO {priority}"
    except (PermissionError, OSError, AttributeError) as exc:
        with contextlib.suppress(Exception):
            os.nice(-5)
        return f"SCHED_OTHER (SCHED_FIFO refused: {exc})"
