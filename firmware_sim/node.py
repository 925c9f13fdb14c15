"""``FirmwareNode``: the steering controller's MCU running the task registry, as a CAN node.

Constructor::

    FirmwareNode(config: FirmwareConfig | None = None, *, name="firmware", seed=0,
                 step_period=None, record=False)

``config`` defaults to ``load_firmware_config()`` (``firmware_sim/firmware.toml``); the task set is
checked for schedulability here (``ConfigError`` with the numbers otherwise). ``seed`` is accepted
for symmetry with the plant; the firmware has no random parts. ``step_period`` is the executor
period: by default the period of the fastest task with logic (the 1 kHz LVDT loop) with
``offset`` = that task's response time, so its output leaves exactly at release + response
time; the slower tasks' frames leave at the first step at or after their finish (at most one
period late). ``step_period=mcu.tick_s`` makes every output exact at ten times the calls.

Node protocol (``dbc.node.Node``): ``name``, ``period``, ``offset``, ``buses``, ``step(t)``,
``receive(msg, t)``. Received frames go through the CAN controller's acceptance filter into its
RX FIFO at their arrival time. The node knows no task: it builds one object per entry of
:data:`firmware_sim.tasks.registry.TASKS` and, walking the MCU's schedule, calls each job's
``start`` and ``finish``; a task that drains a bus's FIFO calls :meth:`FirmwareNode.drain`,
which decodes each frame with the ``dbc`` codec (end-to-end check included) and hands it to the
one task that consumes that message (or, for a J1939 parameter group the layer completed, that
PGN). What each task receives, computes and sends is in its module (:mod:`firmware_sim.tasks`).
Every tractor frame passes the J1939 layer (:mod:`firmware_sim.j1939_link`): address claim,
requests (answered by the tasks that declare them), transport protocol, DM13.

Shared between the tasks through the node: ``rx_t`` (message -> time of its last valid
reception, the mailbox ages the cut-off logic supervises), the operator's inputs
(``engage_switch``, ``engage_at`` = the time of a scheduled press, ``reset_request``), the
end-to-end error times (:meth:`e2e_errors`), ``safe_events`` and the ``trace``.

Operator and test hooks: ``set_engage_switch(on)``, ``request_reset()``,
``hang_main_loop(t0, t1)``, ``stall_cpu(t0, t1)``, ``shutdown(t)``. ``report()`` returns per-task
load, response and deadline misses, CAN/codec counters and every task's own entries (filter
rejections, the state-machine history ``[(t, from, to, reason), ...]``, DTCs, GNSS fixes).
``trace`` (after ``record=True``) holds per-10-ms samples.
"""

from __future__ import annotations

import bisect
import math
from collections import deque

import can

from dbc import Codec, load_database
from dbc.address_claim import Name
from dbc.errors import ConfigError
from firmware_sim import j1939_link
from firmware_sim.config import FirmwareConfig, load_firmware_config
from firmware_sim.mcu import Mcu
from firmware_sim.mcu.can_controller import acceptance_filters
from firmware_sim.tasks.base import Task
from firmware_sim.tasks.registry import TASKS

NODE = "SteeringController"
E2E_REASONS = ("checksum", "counter_repeat")
_EMPTY: list[can.Message] = []


def _arrival(entry: tuple[float, int, can.Message]) -> float:
    return entry[0]


def _one_owner(tasks: list[Task], what: str, table: str) -> dict:
    """Merge each task's ``table()`` (key -> handler); a key claimed twice is a ConfigError."""
    out: dict = {}
    owner: dict = {}
    for task in tasks:
        for key, fn in getattr(task, table)().items():
            if key in out:
                raise ConfigError(
                    f"firmware tasks: {what} {key!r} is claimed by {owner[key]} and {task.name}"
                )
            out[key] = fn
            owner[key] = task.name
    return out


class FirmwareNode:
    """The steering controller node (see the module docstring for the API)."""

    def __init__(
        self,
        config: FirmwareConfig | None = None,
        *,
        name: str = "firmware",
        seed: int = 0,
        step_period: float | None = None,
        record: bool = False,
    ):
        cfg = config if config is not None else load_firmware_config()
        self.cfg = cfg
        self.name = name
        self.seed = seed
        self.buses = ("tractor", "steering_io")
        self.codec = {
            "tractor": Codec(load_database("tractor"), node=NODE),
            "steering_io": Codec(load_database("steering_io"), node=NODE),
        }
        idle = tuple(n for n, cls in TASKS.items() if not cls.runs)
        # the acceptance filters are set once the tasks say what they consume (below)
        self.mcu = mcu = Mcu(cfg, {}, idle)
        self.record = record
        self.trace: list[tuple] = []
        self.safe_events: list[tuple[float, str]] = []
        self._t = 0.0

        # the operator's inputs (digital inputs of the MCU)
        self.engage_at = cfg.guidance.engage_at_s
        self.engage_switch = False
        self.reset_request = False

        # reception: the mailbox ages, the end-to-end errors, the codec's rejections so far
        self.e2e_times: deque[float] = deque()
        self.e2e_total = 0
        self._rej_snap = {b: dict(c.rejections) for b, c in self.codec.items()}
        self._names_std = {
            b: {m.frame_id: m.name for m in c.db.messages if not m.is_extended}
            for b, c in self.codec.items()
        }
        self._pending: list[tuple[float, int, can.Message]] = []
        self._ctrl = (mcu.can["tractor"], mcu.can["steering_io"])

        # the tasks, in the MCU's order (by priority); each reads its peers once all exist
        self.tasks: dict[str, Task] = {}
        self.rx_t: dict[str, float] = {}
        for n in mcu.names:
            self.tasks[n] = TASKS[n](self)
        tasks = list(self.tasks.values())
        for task in tasks:
            task.bind()
        self._handlers = _one_owner(tasks, "message", "handlers")
        self._pg_handlers = _one_owner(tasks, "parameter group", "pg_handlers")
        self._range_faults = _one_owner(tasks, "range fault of", "range_fault_handlers")
        for msg in self._handlers:
            self.rx_t.setdefault(msg, -math.inf)
        # each controller accepts the messages of its bus that a task consumes, nothing else
        self.rx_messages = {
            bus: tuple(m for m in self._handlers if m in self.codec[bus].db.message_names())
            for bus in self.buses
        }
        mcu.can["steering_io"].set_filters(
            acceptance_filters(self.codec["steering_io"], self.rx_messages["steering_io"])
        )
        self._follow_address(self.codec["tractor"].sa)
        self._start = [t.start if type(t).start is not Task.start else None for t in tasks]
        self._finish = [t.finish for t in tasks]

        # executor period: the fastest task with logic, its outputs exact at release + response
        fast = min((i for i, t in enumerate(tasks) if t.runs), key=lambda i: mcu.timings[i].period)
        if step_period is None:
            self.period = cfg.tasks[mcu.names[fast]].period_s
            self.offset = (mcu.timings[fast].offset + mcu.schedule.response_of(fast)) / mcu.clock_hz
        else:
            self.period = step_period
            self.offset = 0.0

        # J1939 network management, requests, transport protocol: every tractor frame passes it
        self.j1939 = j1939_link.make_layer(
            Name.for_steering_controller(),
            self.codec["tractor"].sa,
            _one_owner(tasks, "J1939 request", "answers"),
            _one_owner(tasks, "J1939 command", "commands"),
            self._follow_address,
        )

    # ------------------------------------------------------------------ operator / test hooks
    def set_engage_switch(self, on: bool) -> None:
        """The operator's engage switch (level; engagement needs a rising edge)."""
        self.engage_switch = bool(on)
        self.engage_at = -1.0

    def request_reset(self) -> None:
        """Ask to leave FAULT (honoured when no fault condition remains)."""
        self.reset_request = True

    def hang_main_loop(self, t0: float, t1: float = math.inf) -> None:
        """From t0 to t1 the main loop hangs: the watchdog is no longer kicked."""
        self.mcu.hang_main_loop(t0, t1)

    def stall_cpu(self, t0: float, t1: float = math.inf) -> None:
        """From t0 to t1 no task runs (every job due is lost)."""
        self.mcu.stall_cpu(t0, t1)

    def shutdown(self, t: float) -> list[can.Message]:
        """Enter the safe state now and return the frames that announce it.

        Each task puts its outputs in the safe state (``Task.safe_state(t, "shutdown")``): the
        state machine leaves ENGAGED/READY for OFF (operator disengage; a FAULT stays FAULT),
        the drive and spool set-point go to zero, and the frames are the cut-off command (valve
        closed, on/off solenoid off), a neutral solenoid drive and spool set-point, then the
        final GuidanceMachineStatus and SteeringControllerStatus. Used when the process is told
        to stop (SIGINT/SIGTERM); the node stays in the safe state for any later ``step``.
        """
        self.safe_events.append((t, "shutdown"))
        frames = self._safe_state(t, "shutdown")
        return self.j1939.outgoing(frames, t)  # never from an address it does not hold

    def _safe_state(self, t: float, why: str) -> list[can.Message]:
        frames: list[can.Message] = []
        for task in self.tasks.values():
            try:
                frames += task.safe_state(t, why)
            except Exception:  # one task's failure must not hold back the others' safe state
                continue
        return frames

    @property
    def state(self):
        """The controller's state (:class:`~firmware_sim.tasks.cutoff_logic.State`) as the
        cut-off logic last published it: what the node reports as its own."""
        return self.tasks["cutoff_logic"].state

    def task(self, name: str) -> Task:
        """The running task of that registry name."""
        return self.tasks[name]

    # ------------------------------------------------------------------ services of the tasks
    def e2e_errors(self, t: float, window: float) -> int:
        """End-to-end errors (checksum, repeated counter) received within ``window`` before
        ``t`` (older ones are forgotten)."""
        q = self.e2e_times
        while q and t - q[0] > window:
            q.popleft()
        return len(q)

    def clear_faults(self) -> None:
        """The operator's reset is honoured: watchdog trips, RX overflows, end-to-end errors
        and every task's latched fault inputs are forgotten."""
        self.reset_request = False
        self.mcu.watchdog_trips.clear()
        for c in self.mcu.can.values():
            c.clear_overflow()
        for task in self.tasks.values():
            task.clear_faults()
        self.e2e_times.clear()

    # ------------------------------------------------------------------ node protocol
    def receive(self, msg: can.Message, t: float) -> None:
        """A frame arrives at ``t``: it reaches the RX FIFO when the scheduler gets there."""
        try:
            ch = msg.channel
            bus = 1 if ch == "steering_io" else (0 if ch == "tractor" else -1)
            if bus < 0:
                return
            ctrl = self._ctrl[bus]
            if bus == 0:
                self.j1939.sync(t)  # the filters follow the address held at arrival (J1939-81)
            if not ctrl.accepts(msg):  # the acceptance filter works at arrival, in hardware
                ctrl.rx_filtered += 1
                return
            pend = self._pending
            if pend and t < pend[-1][0]:
                # a real-time executor hands over each bus in order, not the two buses merged:
                # arrival order is time order, as on the MCU's two controllers
                bisect.insort_right(pend, (t, bus, msg), key=_arrival)
            else:
                pend.append((t, bus, msg))
        except Exception:  # never raise into the executor
            return

    def step(self, t: float) -> list[can.Message]:
        """Run every scheduler event up to ``t`` and return the frames that leave now (every
        one through the J1939 layer)."""
        j = self.j1939
        frames = self._step(t)
        if j.next_due <= t:
            return j.poll(t) + j.outgoing(frames, t)
        return j.outgoing(frames, t)

    def _step(self, t: float) -> list[can.Message]:
        mcu = self.mcu
        pend = self._pending
        tt = t + 1e-12
        if mcu.next_time > tt and not pend:
            if t >= mcu.last_kick + mcu.watchdog_timeout:
                return self._watchdog(t)
            return _EMPTY
        self._run_events(tt, True)
        self._t = t
        out = self._watchdog(t) if t >= mcu.last_kick + mcu.watchdog_timeout else _EMPTY
        tx_tr, tx_io = self._ctrl
        if tx_tr.queued():
            frames = tx_io.transmit() + tx_tr.transmit()
        elif tx_io.queued():
            frames = tx_io.transmit()  # most steps: the 1 ms SolenoidDrive alone
        else:
            return out
        return out + frames if out else frames

    def next_event(self) -> float:
        """Simulated time [s] of the MCU's next scheduler event (a job's release or end): when
        a real-time executor's wait should call :meth:`idle`."""
        return self.mcu.next_time

    def idle(self, t: float) -> None:
        """Run the scheduler events up to ``t`` now, without sending (a real-time executor's
        idle time between steps). Their frames leave at the next :meth:`step`, as they would
        have; the results are the same as when that step runs them, because every frame
        received by ``t`` has been handed to :meth:`receive` before (the executor's order).
        This is the MCU running its 10 and 100 ms tasks when they are released, instead of all
        at once at the next 1 ms output."""
        if self.mcu.next_time <= t:
            self._run_events(t, False)

    def _run_events(self, tt: float, flush: bool) -> None:
        """Scheduler events up to ``tt``, received frames stored in time order between them;
        with ``flush`` every pending frame is stored at the end (a step), else those after
        ``tt`` stay pending."""
        mcu = self.mcu
        pend = self._pending
        # frames arrive in time order (the executor delivers them so); merge with the jobs
        k = 0
        npend = len(pend)
        ctrl = self._ctrl
        faulty = bool(mcu.stalls or mcu.hangs)
        starts, finishes = self._start, self._finish
        jobs = mcu.jobs
        pop = mcu.pop_event
        while mcu.next_time <= tt:
            ev_t, kind, i, n = pop()
            while k < npend and pend[k][0] <= ev_t:
                ta, b, m = pend[k]
                ctrl[b].store(m, ta)
                k += 1
            if faulty:
                if mcu.job_allowed(i, n, ev_t, kind):
                    fn = finishes[i] if kind == 0 else starts[i]
                    if fn is not None:
                        fn(ev_t)
            elif kind:
                fn = starts[i]
                if fn is not None:
                    fn(ev_t)
            else:
                jobs[i] += 1
                finishes[i](ev_t)
        if npend:
            if flush:
                while k < npend:
                    ta, b, m = pend[k]
                    ctrl[b].store(m, ta)
                    k += 1
                pend.clear()
            elif k:
                del pend[:k]

    def _watchdog(self, t: float) -> list[can.Message]:
        trip = self.mcu.watchdog_due(t)
        if trip is None:
            return _EMPTY
        # early-warning interrupt: every task's outputs to the safe state before the reset
        self.safe_events.append((trip, "watchdog"))
        return self._safe_state(trip, "watchdog")

    # ------------------------------------------------------------------ reception
    def drain(self, bus: str, t: float) -> None:
        """Take every frame out of ``bus``'s RX FIFO (a task's start at ``t``): J1939 layer
        frames to the layer (and a parameter group it completes to its task), the rest decoded
        and handed to the task that consumes the message; rejected ones counted."""
        ctrl = self.mcu.can[bus]
        if not len(ctrl):
            return
        codec = self.codec[bus]
        handlers = self._handlers
        j = self.j1939 if bus == "tractor" else None
        for ta, msg in ctrl.drain():
            if j is not None and j.handles(msg):
                for pg in j.receive(msg, ta):
                    h = self._pg_handlers.get(pg.pgn)
                    if h is not None:
                        h(pg, ta)
                continue
            dec = codec.decode(msg, ta)
            if dec is None:
                self._rejected(bus, codec, msg, ta)
                continue
            h = handlers.get(dec.name)
            if h is not None:
                h(dec, ta)

    def _rejected(self, bus: str, codec: Codec, msg: can.Message, t: float) -> None:
        snap = self._rej_snap[bus]
        now = codec.rejections
        for reason in E2E_REASONS:
            if now.get(reason, 0) != snap.get(reason, 0):
                self.e2e_times.append(t)
                self.e2e_total += 1
                break
        if now.get("out_of_range", 0) != snap.get("out_of_range", 0):
            h = self._range_faults.get(self._names_std[bus].get(msg.arbitration_id))
            if h is not None:  # a value outside its DBC range: the consuming task's fault
                h(t)
        self._rej_snap[bus] = dict(now)

    def _follow_address(self, address: int | None) -> None:
        """The tractor acceptance filters follow the held address (J1939-81)."""
        codec = self.codec["tractor"]
        filters = acceptance_filters(codec, self.rx_messages["tractor"], own=address)
        self.mcu.can["tractor"].set_filters(filters + j1939_link.network_filters(address))

    # ------------------------------------------------------------------ report
    def report(self) -> dict:
        """Per-task timing, CAN and codec counters, then every task's own entries."""
        mcu = self.mcu
        t = self._t
        out = {
            "t": t,
            "cpu_clock_hz": mcu.clock_hz,
            "cpu_load": mcu.utilisation,
            "hyperperiod_s": mcu.schedule.hyper_s,
            "tasks": mcu.task_report(t),
            "deadline_misses": sum(mcu.misses),
            "can": {
                bus: {
                    "rx_accepted": c.rx_accepted,
                    "rx_filtered": c.rx_filtered,
                    "rx_overflow": c.rx_overflow,
                    "rx_max_fill": c.rx_max_fill,
                    "rx_fifo_depth": c.rx_depth,
                    "tx_sent": c.tx_sent,
                    "tx_dropped": c.tx_dropped,
                    "codec_rejections": dict(self.codec[bus].rejections),
                }
                for bus, c in mcu.can.items()
            },
            "e2e_errors": self.e2e_total,
            "watchdog_trips": list(mcu.watchdog_trips),
            "safe_events": list(self.safe_events),
            "j1939": self.j1939.report(),
        }
        for task in self.tasks.values():
            out.update(task.report())
        out["tx_clamped"] = {b: dict(c.clamped) for b, c in self.codec.items() if c.clamped}
        # a value clamped to its DBC range in operation is a defect of the DBC or the code
        out["defects"] = [
            f"{b}: {n} clamped {k} time(s)"
            for b, c in self.codec.items()
            for k, n in sorted(c.clamped.items())
        ]
        return out
