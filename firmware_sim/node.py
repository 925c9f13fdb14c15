"""``FirmwareNode``: the steering controller's firmware on its MCU model, as a CAN node.

Constructor::

    FirmwareNode(config: FirmwareConfig | None = None, *, name="firmware", seed=0,
                 step_period=None)

``config`` defaults to ``load_firmware_config()`` (``firmware_sim/firmware.toml``); the task set is
checked for schedulability here (``ConfigError`` with the numbers otherwise). ``seed`` is accepted
for symmetry with the plant; the firmware has no random parts. ``step_period`` is the executor
period: by default the 1 kHz LVDT loop's period with ``offset`` = that loop's response time, so
the solenoid drive leaves exactly at release + response time; the slower tasks' frames leave at
the first step at or after their finish (at most one period late). ``step_period=mcu.tick_s``
makes every output exact at ten times the executor calls.

Node protocol (``dbc.node.Node``): ``name``, ``period``, ``offset``, ``buses``, ``step(t)``,
``receive(msg, t)``. Received frames go through the CAN controller's acceptance filter into its
RX FIFO at their arrival time; the LVDT loop drains the steering_io FIFO (1 kHz), the SASA filter
task drains the tractor FIFO (100 Hz), each frame decoded by the ``dbc`` codec (end-to-end check
included). Sent: ``SolenoidDrive`` (1 ms) and ``CutoffCommand`` (10 ms and on every state change)
on steering_io; ``EHPV_SpoolSetpoint`` (10 ms), ``GuidanceMachineStatus`` and
``SteeringControllerStatus`` (100 ms), ``DM1`` (1 s and on change) on tractor (contents:
:mod:`firmware_sim.tasks.status_tx`); their cycles are the DBC's, their phases in jobs of
the sending
task :data:`SENT_BY_TASK` those of :mod:`dbc.schedule`. A J1939-73 DM13 stops the status and DM1
broadcasts (not the spool set-point, a command to the valve); requests for DM1, DM2, DM3 and
DM11 go through the J1939 layer to one DTC memory (:mod:`firmware_sim.j1939_link`,
:mod:`firmware_sim.dtc_memory`).

Operator and test hooks: ``set_engage_switch(on, t=None)``, ``request_reset()``,
``hang_main_loop(t0, t1)``, ``stall_cpu(t0, t1)``. ``report()`` returns per-task load, response
and deadline misses, CAN/codec counters, filter rejections and the state-machine history
``[(t, from, to, reason), ...]``. ``trace`` (after ``record=True``) holds per-10-ms samples.
"""

from __future__ import annotations

import bisect
import contextlib
import math
from collections import deque

import can

from dbc import Codec, load_database
from dbc.address_claim import Name
from dbc.dm1 import PGN_DM1, PGN_DM3, decode_dm1, encode_dm1
from dbc.errors import ConfigError
from dbc.fast_packet import PGN_GNSS_POSITION_DATA, gnss_position_data
from dbc.requests import ACK, NACK
from dbc.schedule import slot
from firmware_sim import j1939_link
from firmware_sim.config import FirmwareConfig, load_firmware_config
from firmware_sim.dtc_memory import DtcMemory
from firmware_sim.mcu import Mcu
from firmware_sim.tasks import status_tx
from firmware_sim.tasks.cutoff_logic import CutoffLogic, ExitReason, SafetyInputs, State
from firmware_sim.tasks.gps_target import (
    LocalFrame,
    PathFollower,
    PoseEstimator,
    TestRamp,
    curvature_to_angle,
    make_path,
)
from firmware_sim.tasks.lvdt_loop import LvdtLoop
from firmware_sim.tasks.sasa_filter import ColumnRate, SasaFilter
from firmware_sim.tasks.steering_angle_loop import SteeringAngleLoop

NODE = "SteeringController"
# Each periodic message and the task whose finish sends it; when: dbc.schedule.
SENT_BY_TASK = {
    "SolenoidDrive": "lvdt_loop",
    "CutoffCommand": "cutoff_logic",
    "EHPV_SpoolSetpoint": "steering_angle_loop",
    "GuidanceMachineStatus": "status_tx",
    "SteeringControllerStatus": "status_tx",
    "DM1": "status_tx",
}
_ON_EVERY_KTH = ("CutoffCommand", "DM1")  # sent on some jobs of their task, not on each
DEG = math.pi / 180.0
E2E_REASONS = ("checksum", "counter_repeat")
_EMPTY: list[can.Message] = []


def acceptance_filters(
    codec: Codec, names: tuple[str, ...], own: int | None = -1
) -> list[tuple[int, int, bool]]:
    """Identifier/mask filters that pass exactly the named messages of a codec's database.

    11-bit: the id itself. J1939: the PGN (and, for PDU1, ``own`` as destination: by default the
    codec's node address, None for a node without an address, which then takes only frames to
    the global address), any priority and any source address.
    """
    out = []
    if own == -1:
        own = codec.sa
    own = own if own is not None else 0xFF
    for n in names:
        m = codec.message(n)
        if not m.is_extended:
            out.append((m.frame_id, 0x7FF, False))
        elif m.pdu1:
            out.append(((m.pgn & 0x3FF00) << 8 | own << 8, 0x03FFFF00, True))
        else:
            out.append(((m.pgn & 0x3FFFF) << 8, 0x03FFFF00, True))
    return out


def _arrival(entry: tuple[float, int, can.Message]) -> float:
    return entry[0]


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
        filters = {
            bus: acceptance_filters(self.codec[bus], getattr(cfg.can, bus).rx_messages)
            for bus in self.buses
        }
        filters["tractor"] += j1939_link.network_filters(self.codec["tractor"].sa)
        self.mcu = Mcu(cfg, filters)
        mcu = self.mcu
        ti = {n: i for i, n in enumerate(mcu.names)}
        lvdt_i = ti["lvdt_loop"]
        if step_period is None:
            self.period = cfg.tasks["lvdt_loop"].period_s
            lvdt = mcu.timings[lvdt_i]
            self.offset = (lvdt.offset + mcu.schedule.response_of(lvdt_i)) / mcu.clock_hz
        else:
            self.period = step_period
            self.offset = 0.0
        v = cfg.vehicle
        self.L = v.wheelbase_m
        self.track = v.track_m
        self.max_angle = v.max_angle_deg * DEG
        self.stroke = cfg.lvdt_loop.stroke_m
        self.lvdt_limit = cfg.lvdt_loop.out_of_range_m
        self.lvdt = LvdtLoop(cfg.lvdt_loop, cfg.tasks["lvdt_loop"].period_s, mcu.pwm)
        self.kf = SasaFilter(cfg.sasa_filter, v.track_m, v.wheelbase_m)
        self.column = ColumnRate(cfg.sasa_filter.column_rate_window_s)
        self.angle_loop = SteeringAngleLoop(
            cfg.steering_angle_loop, cfg.tasks["steering_angle_loop"].period_s
        )
        self.mode = cfg.guidance.mode
        self.cutoff = CutoffLogic(cfg.cutoff_logic, self.mode)
        tr = cfg.guidance.test_ramp
        self.ramp = TestRamp(tr.target_deg * DEG, tr.rate_rad_s, tr.direction, tr.accel_rad_s2)
        p = cfg.guidance.path
        self.frame = LocalFrame(p.points_deg[0][0] * DEG, p.points_deg[0][1] * DEG)
        pts = [self.frame.to_local(a * DEG, b * DEG) for a, b in p.points_deg]
        self.path = make_path(p.kind, pts, p.radius_m, p.turn)
        g = cfg.gps_target
        self.follower = PathFollower(
            self.path,
            self.L,
            self.max_angle,
            g.lookahead_min_m,
            g.lookahead_time_s,
            g.min_speed_m_s,
        )
        self.pose = PoseEstimator(self.L, v.gnss_antenna_forward_m, g.heading_blend)
        self.engage_at = cfg.guidance.engage_at_s
        self._engage_switch = False
        self._reset_request = False
        self.e2e_window = cfg.cutoff_logic.e2e_window_s
        self.record = record
        self.trace: list[tuple] = []

        # mailbox: latest valid values and their reception times
        self.rx_t = {
            n: -math.inf
            for n in (
                "LVDT",
                "WheelAngleLeft",
                "WheelAngleRight",
                "VDC2",
                "EEC1",
                "GNSSPositionRapid",
                "GNSSCogSogRapid",
                "GuidanceSystemCmd",
                "WBSD",
            )
        }
        self.lvdt_pos = 0.0
        self.lvdt_fault = False
        self.wheel_new: list[float | None] = [None, None]
        self.column_angle = 0.0
        self.engine_speed = 0.0
        self.wheel_speed = 0.0
        self.gnss_new: tuple[float, float] | None = None
        self.cog_new: tuple[float, float] | None = None
        self.curvature = 0.0
        self.curv_status = 3
        self.curv_out_of_range = False
        self.e2e_times: deque[float] = deque()
        self.e2e_total = 0
        self._rej_snap = {b: dict(c.rejections) for b, c in self.codec.items()}
        self._names_std = {m.frame_id: m.name for m in self.codec["steering_io"].db.messages}
        self.rx_overflow_seen = 0

        # published (shared-memory) values: written at a task's finish
        self.state = State.OFF
        self.drive = 0.0
        self.spool_sp = 0.0
        self.fused = 0.0
        self.fused_rate = 0.0
        self.column_rate = 0.0
        self.target = 0.0
        self.target_rate = 0.0
        self.spool_error = 0.0
        self.lvdt_oor = False
        self.flagged: str | None = None
        # pending (computed at start, published at finish)
        self._p_drive = 0.0
        self._p_spool_err = 0.0
        self._p_lvdt_oor = False
        self._p_fused = (0.0, 0.0, 0.0, None)
        self._p_target = (0.0, 0.0)
        self._p_spool = 0.0
        self._p_state = State.OFF
        self._p_changed = False
        self._cutoff_jobs = 0
        self._status_jobs = 0
        # (every, at) in jobs of its sending task of each periodic message (dbc.schedule)
        self._every = {
            msg: slot(msg).steps(cfg.tasks[task].period_s) for msg, task in SENT_BY_TASK.items()
        }
        for msg, task in SENT_BY_TASK.items():
            if msg not in _ON_EVERY_KTH and self._every[msg] != (1, 0):
                raise ConfigError(
                    f"firmware config: tasks.{task}.period_s = {cfg.tasks[task].period_s} "
                    f"must be the DBC cycle of {msg} ({slot(msg).cycle} s): it sends on every job"
                )
        self._dtc_sent: tuple | None = None
        self._engaged_at: float | None = None
        self._pending: list[tuple[float, int, can.Message]] = []
        self._t = 0.0
        self.safe_events: list[tuple[float, str]] = []

        self._start = [None] * len(mcu.names)
        self._finish = [None] * len(mcu.names)
        for n, s, f in (
            ("lvdt_loop", self._lvdt_start, self._lvdt_finish),
            ("cutoff_logic", self._cutoff_start, self._cutoff_finish),
            ("sasa_filter", self._sasa_start, self._sasa_finish),
            ("gps_target", self._gps_start, self._gps_finish),
            ("steering_angle_loop", self._angle_start, self._angle_finish),
            ("status_tx", self._status_start, self._status_finish),
            ("background", None, self._background_finish),
        ):
            self._start[ti[n]] = s
            self._finish[ti[n]] = f
        self._rx_handlers = {
            "LVDT": self._rx_lvdt,
            "WheelAngleLeft": self._rx_wheel_left,
            "WheelAngleRight": self._rx_wheel_right,
            "VDC2": self._rx_vdc2,
            "EEC1": self._rx_eec1,
            "GNSSPositionRapid": self._rx_gnss,
            "GNSSCogSogRapid": self._rx_cog,
            "GuidanceSystemCmd": self._rx_guidance,
            "WBSD": self._rx_wbsd,
        }
        self._tx_io = mcu.can["steering_io"]
        self._tx_tr = mcu.can["tractor"]
        self._ctrl = (mcu.can["tractor"], mcu.can["steering_io"])
        # J1939 network management, requests, transport protocol: every tractor frame passes it
        self.j1939 = j1939_link.make_layer(
            Name.for_steering_controller(), self.codec["tractor"].sa, self._dm1_data,
            self._dm2_data, self._clear_dtcs, self._follow_address,
        )  # fmt: skip
        self.dtcs = DtcMemory()
        self.suspended_broadcasts = 0  # frames a DM13 kept back
        self._last_inputs: SafetyInputs | None = None
        self.gnss_fix: tuple | None = None  # (t, lat, lon, PGN) of the last position taken
        self.gnss_fixes: dict[int, int] = {}  # PGN -> positions taken
        self.peer_dm1: dict[int, dict] = {}  # source address -> last DM1 of another ECU

    # ------------------------------------------------------------------ operator / test hooks
    def set_engage_switch(self, on: bool) -> None:
        """The operator's engage switch (level; engagement needs a rising edge)."""
        self._engage_switch = bool(on)
        self.engage_at = -1.0

    def request_reset(self) -> None:
        """Ask to leave FAULT (honoured when no fault condition remains)."""
        self._reset_request = True

    def hang_main_loop(self, t0: float, t1: float = math.inf) -> None:
        """From t0 to t1 the main loop hangs: the watchdog is no longer kicked."""
        self.mcu.hang_main_loop(t0, t1)

    def stall_cpu(self, t0: float, t1: float = math.inf) -> None:
        """From t0 to t1 no task runs (every job due is lost)."""
        self.mcu.stall_cpu(t0, t1)

    def shutdown(self, t: float) -> list[can.Message]:
        """Enter the safe state now and return the frames that announce it.

        The state machine leaves ENGAGED/READY for OFF (operator disengage; a FAULT stays FAULT),
        the drive and spool set-point go to zero, and the returned frames are the cut-off command
        (valve closed, on/off solenoid off), a neutral solenoid drive and spool set-point, then the
        final GuidanceMachineStatus and SteeringControllerStatus. Used when the process is told
        to stop (SIGINT/SIGTERM); the node stays in the safe state for any later ``step``.
        """
        self.state = self.cutoff.shutdown(t)
        self.drive = 0.0
        self.spool_sp = 0.0
        self.safe_events.append((t, "shutdown"))
        io, tr = self.codec["steering_io"], self.codec["tractor"]
        frames = [
            io.encode("CutoffCommand", {"CutoffOpen": 0, "OnOffSolenoid": 0}, t),
            io.encode("SolenoidDrive", {"Drive": 0.0}, t),
            tr.encode("EHPV_SpoolSetpoint", {"SpoolSetpoint": 0.0}, t),
        ]
        try:
            self._status_finish(t)
            frames += self._tx_tr.transmit()
        except Exception:  # the status broadcast must never hold back the safe-state frames
            pass
        return self.j1939.outgoing(frames, t)  # never from an address it does not hold

    # ------------------------------------------------------------------ node protocol
    def receive(self, msg: can.Message, t: float) -> None:
        """A frame arrives at ``t``: it reaches the RX FIFO when the scheduler gets there."""
        try:
            ch = msg.channel
            bus = 1 if ch == "steering_io" else (0 if ch == "tractor" else -1)
            if bus < 0:
                return
            ctrl = self._ctrl[bus]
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
        tx_io, tx_tr = self._tx_io, self._tx_tr
        if tx_io._tx or tx_tr._tx:
            frames = tx_io.transmit() + tx_tr.transmit()
            return out + frames if out else frames
        return out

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
        # early-warning interrupt: outputs to the safe state before the reset
        self.safe_events.append((trip, "watchdog"))
        if self.cutoff.state != State.FAULT:
            self.cutoff._go(trip, State.FAULT, ExitReason.WATCHDOG)
        self.state = State.FAULT
        self.drive = 0.0
        self.lvdt.reset()
        self.angle_loop.reset()
        self.spool_sp = 0.0
        self._send_dm1(trip)
        return [
            *self._tx_tr.transmit(),
            self.codec["steering_io"].encode(
                "CutoffCommand", {"CutoffOpen": 0, "OnOffSolenoid": 0}, trip
            ),
            self.codec["steering_io"].encode("SolenoidDrive", {"Drive": 0.0}, trip),
        ]

    # ------------------------------------------------------------------ reception
    def _decode_all(self, bus: str, t: float) -> None:
        ctrl = self.mcu.can[bus]
        if not ctrl._fifo:
            if ctrl.rx_overflow != self.rx_overflow_seen:
                self.rx_overflow_seen = ctrl.rx_overflow
            return
        codec = self.codec[bus]
        handlers = self._rx_handlers
        j = self.j1939 if bus == "tractor" else None
        for ta, msg in ctrl.drain():
            if j is not None and j.handles(msg):
                for pg in j.receive(msg, ta):
                    self._rx_pg(pg, ta)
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
        if (
            now.get("out_of_range", 0) != snap.get("out_of_range", 0)
            and bus == "steering_io"
            and self._names_std.get(msg.arbitration_id) == "LVDT"
        ):
            self.lvdt_fault = True
        self._rej_snap[bus] = dict(now)

    def _rx_lvdt(self, dec, t: float) -> None:
        s = dec.signals
        x = s["SpoolPosition"]
        self.rx_t["LVDT"] = t
        if x is None:
            self.lvdt_fault = True
            return
        self.lvdt_pos = x
        self.lvdt_fault = s.get("LvdtFault") == 1

    def _rx_wheel_left(self, dec, t: float) -> None:
        s = dec.signals
        a = s["WheelAngle"]
        if a is not None and s.get("SensorStatus") in (0, None):
            self.wheel_new[0] = a
            self.rx_t["WheelAngleLeft"] = t

    def _rx_wheel_right(self, dec, t: float) -> None:
        s = dec.signals
        a = s["WheelAngle"]
        if a is not None and s.get("SensorStatus") in (0, None):
            self.wheel_new[1] = a
            self.rx_t["WheelAngleRight"] = t

    def _rx_vdc2(self, dec, t: float) -> None:
        a = dec.signals["SteeringWheelAngle"]
        if a is not None:
            self.column_angle = a
            self.column.update(t, a)
            self.rx_t["VDC2"] = t

    def _rx_eec1(self, dec, t: float) -> None:
        w = dec.signals["EngineSpeed"]
        if w is not None:
            self.engine_speed = w
            self.rx_t["EEC1"] = t

    def _rx_wbsd(self, dec, t: float) -> None:
        v = dec.signals["WheelBasedSpeed"]
        if v is not None:
            self.wheel_speed = v
            self.rx_t["WBSD"] = t

    def _rx_gnss(self, dec, t: float) -> None:
        s = dec.signals
        lat, lon = s["Latitude"], s["Longitude"]
        if lat is not None and lon is not None:
            self.gnss_new = (lat, lon)
            self.rx_t["GNSSPositionRapid"] = t
            self._took_fix(t, lat, lon, 129025)

    def _took_fix(self, t: float, lat: float, lon: float, pgn: int) -> None:
        self.gnss_fix = (t, lat, lon, pgn)
        self.gnss_fixes[pgn] = self.gnss_fixes.get(pgn, 0) + 1

    def _rx_pg(self, pg, t: float) -> None:
        """A parameter group the J1939 layer completed (fast packet or transport protocol)."""
        if pg.pgn == PGN_GNSS_POSITION_DATA:
            g = gnss_position_data(pg.data)
            if g is not None and g.has_fix:  # NMEA 2000 129029 as a position source
                self.gnss_new = (g.lat, g.lon)
                self.rx_t["GNSSPositionRapid"] = t
                self._took_fix(t, g.lat, g.lon, PGN_GNSS_POSITION_DATA)
        elif pg.pgn == PGN_DM1:
            with contextlib.suppress(ValueError):
                self.peer_dm1[pg.sa] = {"t": t, **decode_dm1(pg.data)}

    def _follow_address(self, address: int | None) -> None:
        """The tractor acceptance filters follow the held address (J1939-81)."""
        ctrl = self.mcu.can["tractor"]
        codec = self.codec["tractor"]
        names = self.cfg.can.tractor.rx_messages
        ctrl.filters = acceptance_filters(codec, names, own=address)
        ctrl.filters += j1939_link.network_filters(address)
        ctrl._accept_cache.clear()

    def _rx_cog(self, dec, t: float) -> None:
        s = dec.signals
        cog, sog = s["COG"], s["SOG"]
        if cog is not None and sog is not None:
            self.cog_new = (cog, sog)
            self.rx_t["GNSSCogSogRapid"] = t

    def _rx_guidance(self, dec, t: float) -> None:
        s = dec.signals
        k = s["Curvature"]
        st = s["CurvatureCmdStatus"]
        self.rx_t["GuidanceSystemCmd"] = t
        if k is None:
            self.curv_out_of_range = True
            return
        self.curv_out_of_range = abs(math.atan(k * self.L)) > self.max_angle
        self.curvature = k
        self.curv_status = 3 if st is None else int(st)

    # ------------------------------------------------------------------ tasks
    def _lvdt_start(self, t: float) -> None:
        self._decode_all("steering_io", t)
        x, rail = self.mcu.adc.read(self.lvdt_pos)
        oor = rail or abs(x) > self.lvdt_limit or self.lvdt_fault
        fresh = t - self.rx_t["LVDT"] <= self.cfg.cutoff_logic.lvdt_timeout_s
        ok = self.state == State.ENGAGED and not oor and fresh
        sp = self.spool_sp
        self._p_drive = self.lvdt.update(sp, x, ok)
        self._p_spool_err = abs(sp - x) / self.stroke
        self._p_lvdt_oor = oor

    def _lvdt_finish(self, t: float) -> None:
        self.drive = self._p_drive
        self.spool_error = self._p_spool_err
        self.lvdt_oor = self._p_lvdt_oor
        self._tx_io.queue(
            self.codec["steering_io"].encode("SolenoidDrive", {"Drive": self.drive}, t)
        )

    def _sasa_start(self, t: float) -> None:
        self._decode_all("tractor", t)
        left, right = self.wheel_new
        self.wheel_new = [None, None]
        rx = self.rx_t
        a, w = self.kf.step(t, left, right, t - rx["WheelAngleLeft"], t - rx["WheelAngleRight"])
        if self.rx_t["VDC2"] >= 0.0 and t - self.rx_t["VDC2"] > self.column.window:
            rate = 0.0  # no fresh column samples: no rate evidence (the timeout handles it)
        else:
            rate = self.column.rate
        self._p_fused = (a, w, rate, self.kf.flagged)

    def _sasa_finish(self, t: float) -> None:
        self.fused, self.fused_rate, self.column_rate, self.flagged = self._p_fused

    def _gps_start(self, t: float) -> None:
        engaged = self.state == State.ENGAGED
        if engaged and self._engaged_at is None:
            self._engaged_at = t
            self.ramp.start(t, self.fused)
            self._hold = self.fused
        elif not engaged:
            self._engaged_at = None
        mode = self.mode
        if mode == "test_ramp":
            self._p_target = self.ramp.target(t) if engaged else (self.fused, 0.0)
        elif mode == "iso_curvature":
            a = curvature_to_angle(self.curvature, self.L)
            self._p_target = (max(-self.max_angle, min(self.max_angle, a)), 0.0)
        elif mode == "path":
            pose = self.pose
            pose.propagate(t, self.fused)
            if self.cog_new is not None:
                pose.course(*self.cog_new)
                self.cog_new = None
            if self.gnss_new is not None:
                pose.fix(*self.frame.to_local(*self.gnss_new))
                self.gnss_new = None
            if pose.have_pos and pose.have_heading:
                self._p_target = (self.follower.target(pose, self.fused), 0.0)
            else:
                self._p_target = (self.fused, 0.0)
        else:  # hold
            self._p_target = (self._hold if engaged else self.fused, 0.0)

    _hold = 0.0

    def _gps_finish(self, t: float) -> None:
        self.target, self.target_rate = self._p_target

    def _angle_start(self, t: float) -> None:
        self._p_spool = self.angle_loop.update(
            self.target,
            self.target_rate,
            self.fused,
            self.fused_rate,
            self.state == State.ENGAGED,
        )

    def _angle_finish(self, t: float) -> None:
        self.spool_sp = self._p_spool
        self._tx_tr.queue(
            self.codec["tractor"].encode(
                "EHPV_SpoolSetpoint",
                {"SpoolSetpoint": self.spool_sp, "SpoolEnable": int(self.state == State.ENGAGED)},
                t,
            )
        )
        if self.record:
            self.trace.append(
                (
                    t,
                    int(self.state),
                    self.target,
                    self.fused,
                    self.fused_rate,
                    self.spool_sp,
                    self.drive,
                    self.column_rate,
                )
            )

    def _safety_inputs(self, t: float) -> SafetyInputs:
        rx = self.rx_t
        w = self.e2e_window
        q = self.e2e_times
        while q and t - q[0] > w:
            q.popleft()
        ov = self.mcu.can["tractor"].rx_overflow + self.mcu.can["steering_io"].rx_overflow
        if self.engage_at >= 0.0:
            self._engage_switch = t >= self.engage_at
        inp = self._last_inputs = SafetyInputs(
            lvdt_age=t - rx["LVDT"],
            left_age=t - rx["WheelAngleLeft"],
            right_age=t - rx["WheelAngleRight"],
            column_age=t - rx["VDC2"],
            engine_age=t - rx["EEC1"],
            gnss_age=t - rx["GNSSPositionRapid"],
            cog_age=t - rx["GNSSCogSogRapid"],
            guidance_age=t - rx["GuidanceSystemCmd"],
            engine_speed=self.engine_speed,
            lvdt_out_of_range=self.lvdt_oor,
            disagreement=self.flagged,
            e2e_errors=len(q),
            rx_overflow=ov > 0,
            watchdog=bool(self.mcu.watchdog_trips) and not self._reset_request,
            spool_error=self.spool_error,
            column_angle=self.column_angle,
            column_rate=self.column_rate,
            guidance_status=self.curv_status,
            guidance_out_of_range=self.curv_out_of_range,
            engage_switch=self._engage_switch,
            reset_request=self._reset_request,
            filter_ready=self.kf.initialised,
        )
        return inp

    def _cutoff_start(self, t: float) -> None:
        inp = self._safety_inputs(t)
        before = self.cutoff.state
        st = self.cutoff.update(t, inp)
        if self._reset_request and st != State.FAULT:
            self._reset_request = False
            self.mcu.watchdog_trips.clear()
            for c in self.mcu.can.values():
                c.rx_overflow = 0
            self.kf.flagged = None
            self.flagged = None
            self.e2e_times.clear()
            self.lvdt_fault = False
        self._p_state = st
        self._p_changed = st != before

    def _cutoff_finish(self, t: float) -> None:
        st = self._p_state
        self.state = st
        n, (every, at) = self._cutoff_jobs, self._every["CutoffCommand"]
        self._cutoff_jobs = n + 1
        io = self.codec["steering_io"]
        if self._p_changed or n % every == at:
            on = int(st == State.ENGAGED)
            self._tx_io.queue(
                io.encode("CutoffCommand", {"CutoffOpen": on, "OnOffSolenoid": on}, t)
            )
        if self._p_changed and st != State.ENGAGED:
            self.safe_events.append((t, st.name))
            self.drive = 0.0
            self.spool_sp = 0.0
            self.lvdt.reset()
            self.angle_loop.reset()
            self._tx_io.queue(io.encode("SolenoidDrive", {"Drive": 0.0}, t))
        if self._p_changed and st == State.FAULT:
            self._send_dm1(t)

    def _status_start(self, t: float) -> None:
        pass

    def _status_finish(self, t: float) -> None:
        n, (every, at) = self._status_jobs, self._every["DM1"]
        self._status_jobs = n + 1
        if not self.j1939.broadcasting(t):  # J1939-73 DM13: the status broadcasts stop
            self.suspended_broadcasts += 2 + (n % every == at)
            return
        tr = self.codec["tractor"]
        cut = self.cutoff
        st = self.state
        code = status_tx.exit_code(st, cut.fault, cut.exit_reason)
        msg = tr.encode(
            "GuidanceMachineStatus",
            status_tx.guidance_machine_status(
                st,
                code,
                self.fused,
                self.L,
                abs(self.column_rate) <= cut.cfg.override_rate_rad_s,
                self.angle_loop.limited,
                self._engage_switch,
            ),
            t,
            # The DBC range [0, 61] leaves out the ISO 11783-7 "error" (62) and "n/a" (63)
            # codes: those go in as raw field values.
            raw={"ExitReasonCode": code} if code > 61 else None,
        )
        self._tx_tr.queue(msg)
        reason = cut.fault if (st == State.FAULT and cut.fault) else cut.exit_reason
        self._tx_tr.queue(
            tr.encode(
                "SteeringControllerStatus",
                status_tx.steering_controller_status(
                    st, reason, self.fused, self.target, self.mcu.utilisation
                ),
                t,
            )
        )
        if n % every == at:
            self._send_dm1(t)

    def _active_dtcs(self):
        cut = self.cutoff
        f = cut.fault if self.state == State.FAULT else None
        return self.dtcs.update(cut, f, self._last_inputs)

    def _send_dm1(self, t: float) -> None:
        dtcs = self._active_dtcs()
        if not self.j1939.broadcasting(t):  # DM13: no DM1 broadcast (a request still gets it)
            self.suspended_broadcasts += 1
            return
        if len(dtcs) > 1:  # J1939-73: 2 + 4 n bytes, broadcast by the transport protocol (BAM)
            lamps, flash = status_tx.dm1_lamps(True)
            for m in self.j1939.send_pg(PGN_DM1, encode_dm1(dtcs, lamps, flash), t):
                self._tx_tr.queue(m)
            return
        sig = status_tx.dm1(dtcs[0] if dtcs else None)
        self._tx_tr.queue(self.codec["tractor"].encode("DM1", sig, t))

    def _dm1_data(self, t: float) -> bytes:
        """DM1 as a request is answered with it (the same content as the broadcast)."""
        dtcs = self._active_dtcs()
        return encode_dm1(dtcs, *status_tx.dm1_lamps(bool(dtcs)))

    def _dm2_data(self, t: float) -> bytes:
        """J1939-73 DM2: the previously active DTCs, the lamps as they are now."""
        active = self._active_dtcs()  # brings the previously active set up to date
        return encode_dm1(self.dtcs.previously_active(), *status_tx.dm1_lamps(bool(active)))

    def _clear_dtcs(self, pgn: int, t: float) -> int:
        """DM3 (previously active) or DM11 (active) clear; NACK while the steering is engaged."""
        if self.state == State.ENGAGED:
            return NACK
        self._active_dtcs()
        if pgn == PGN_DM3:
            self.dtcs.clear_previous()
        else:
            self.dtcs.clear_active()
        return ACK

    def _background_finish(self, t: float) -> None:
        self.mcu.kick(t)

    # ------------------------------------------------------------------ report
    def report(self) -> dict:
        """Per-task timing, CAN and codec counters, filter rejections, state history."""
        mcu = self.mcu
        t = self._t
        cut = self.cutoff
        return {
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
            "filter": {
                "rejected_left": self.kf.rejected[0],
                "rejected_right": self.kf.rejected[1],
                "flagged": self.kf.flagged,
            },
            "watchdog_trips": list(mcu.watchdog_trips),
            "state": cut.state.name,
            "exit_reason": cut.exit_reason.name,
            "exit_reason_code": cut.exit_reason.iso_code,
            "fault": cut.fault.name if cut.fault else None,
            "dtc": (cut.fault.spn, cut.fault.fmi) if cut.fault else None,
            "history": list(cut.history),
            "safe_events": list(self.safe_events),
            "not_ready": list(cut.not_ready),
            "j1939": self.j1939.report(),
            "dtcs": {
                "occurrences": {r.name: n for r, n in self.dtcs.occurrences.items()},
                "previously_active": [(d.spn, d.fmi, d.oc) for d in self.dtcs.previously_active()],
            },
            "suspended_broadcasts": self.suspended_broadcasts,
            "gnss": {
                "fixes": {str(k): v for k, v in self.gnss_fixes.items()},
                "last": None
                if self.gnss_fix is None
                else dict(zip(("t", "lat_rad", "lon_rad", "pgn"), self.gnss_fix, strict=True)),
            },
            "peer_dm1": {f"0x{sa:02X}": d for sa, d in self.peer_dm1.items()},
            "tx_clamped": {b: dict(c.clamped) for b, c in self.codec.items() if c.clamped},
            # a value clamped to its DBC range in operation is a defect of the DBC or the code
            "defects": [
                f"{b}: {n} clamped {k} time(s)"
                for b, c in self.codec.items()
                for k, n in sorted(c.clamped.items())
            ],
        }
