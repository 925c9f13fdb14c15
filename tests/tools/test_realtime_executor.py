"""Wall-clock deadline executor: no drift, declared time scale, period figures, clean stop."""

import threading
import time

import can
import numpy as np
import pytest

from dbc import Codec, load_database
from dbc.bus.pycan import is_simulation
from dbc.errors import ConfigError
from tools.hil.realtime import MessageNames, PeriodStats, RealtimeRunner


class _Counter:
    name = "counter"

    def __init__(self, period=1e-3):
        self.period = period
        self.t: list[float] = []
        self.rx: list[float] = []
        self.codec = Codec(load_database("tractor"), node=None)

    def step(self, t):
        self.t.append(t)
        if round(t / self.period) % 10 == 0:
            return [self.codec.encode("EEC1", {"EngineSpeed": 150.0}, t)]
        return []

    def receive(self, msg, t):
        self.rx.append(t)


def _bus(name):
    return can.Bus(interface="virtual", channel=name)


def test_steps_on_the_deadline_grid_without_drift():
    node = _Counter()
    with _bus("rt-grid") as bus:
        rep = RealtimeRunner(node, {"tractor": bus}).run(0.3)
    # every deadline is either stepped or counted as an overrun: none lost, none added
    assert rep.steps + rep.skipped == 301
    # the work by phase of the 10 ms cycle: every stepped step in one phase
    bp = rep.work_by_phase
    assert bp["cycle_steps"] == 10 and sum(p["steps"] for p in bp["phases"]) == rep.steps
    assert rep.overruns >= rep.skipped
    # every step lies on the 1 ms grid (a float remainder of k * 1e-3 can sit just below 1e-3,
    # so compare with the nearest grid point rather than with the remainder)
    ticks = np.asarray(node.t) / 1e-3
    assert np.allclose(ticks, np.round(ticks), atol=1e-6)
    assert node.t[0] == 0.0
    assert abs(rep.drift_ms) < 20.0  # one late step at most, never accumulated
    assert set(rep.lateness_ms) == {"p50", "p99", "max"}
    assert rep.counters["tx"] == len([t for t in node.t if round(t * 1e3) % 10 == 0])


def test_time_scale_stretches_wall_time():
    node = _Counter(period=0.01)
    with _bus("rt-scale") as bus:
        t0 = time.monotonic()
        rep = RealtimeRunner(node, {"tractor": bus}, time_scale=0.5).run(0.2)
        wall = time.monotonic() - t0
    assert rep.time_scale == 0.5
    assert 0.38 < wall < 1.5
    assert rep.sim_s == pytest.approx(0.2, abs=0.011)


def test_period_deviation_against_the_dbc_cycle():
    names = MessageNames()
    ps = PeriodStats(names, scale=1.0)
    tr = Codec(load_database("tractor"), node=None)
    rng = np.random.default_rng(0)
    t = 0.0
    for _ in range(500):
        t += 0.010 + rng.normal(0.0, 0.0002)
        ps.add(tr.encode("EEC1", {"EngineSpeed": 100.0}, t), t)
    dev = ps.deviation_pct_p99()["EEC1"]
    assert 2.0 < dev < 10.0  # 0.2 ms sd on 10 ms: p99 about 5 %
    # J1939 by PGN: another source address is the same message
    m = tr.encode("EEC1", {"EngineSpeed": 100.0}, 0.0)
    m.arbitration_id = (m.arbitration_id & ~0xFF) | 0x42
    assert names.lookup(m)[0] == "EEC1"
    assert names.lookup(can.Message(arbitration_id=0x7FF, is_extended_id=False)) is None


def test_stop_request_sends_the_stop_frames_and_closes_the_log(tmp_path):
    node = _Counter()
    log_path = tmp_path / "run.log"
    final = can.Message(arbitration_id=0x100, is_extended_id=False, data=[0] * 3)
    final.channel = "steering_io"
    with _bus("rt-stop-a") as a, _bus("rt-stop-b") as b:
        log = can.Logger(str(log_path))
        runner = RealtimeRunner(
            node, {"tractor": a, "steering_io": b}, log=log, on_stop=lambda t: [final]
        )
        threading.Timer(0.15, runner.request_stop, args=("SIGTERM",)).start()
        rep = runner.run(10.0)
        log.stop()
    assert rep.stopped_by == "SIGTERM"
    assert rep.sim_s < 1.0
    frames = list(can.LogReader(str(log_path)))
    assert frames[-1].arbitration_id == 0x100
    assert sum(1 for f in frames if f.arbitration_id != 0x100) == rep.counters["tx"] - 1


def test_listen_only_bus_sends_nothing():
    node = _Counter()
    with _bus("rt-quiet") as bus, _bus("rt-quiet") as spy:
        rep = RealtimeRunner(node, {"tractor": bus}, transmit={"tractor": False}).run(0.05)
        assert spy.recv(timeout=0.05) is None
    assert rep.counters.get("tx", 0) == 0 and rep.counters["tx_suppressed"] >= 5


def test_received_frames_reach_the_node_and_are_timed():
    node = _Counter()
    tr = Codec(load_database("tractor"), node=None)
    with _bus("rt-rx") as bus, _bus("rt-rx") as peer:

        def feed():
            for k in range(20):
                peer.send(tr.encode("VDC2", {"SteeringWheelAngle": 0.0}, k * 0.01))
                time.sleep(0.01)

        th = threading.Thread(target=feed)
        th.start()
        rep = RealtimeRunner(node, {"tractor": bus}).run(0.3)
        th.join()
    assert len(node.rx) == 20
    assert rep.rx_counts["VDC2"] == 20
    assert "VDC2" in rep.period_dev_pct_p99


def test_simulation_buses_are_told_from_vehicle_buses():
    assert is_simulation("virtual", "x") and is_simulation("udp_multicast", "239.0.0.1")
    assert is_simulation("socketcan", "vcan0")
    assert not is_simulation("socketcan", "can0")
    assert not is_simulation("pcan", "PCAN_USBBUS1")


def test_bad_time_scale_is_a_config_error():
    with _bus("rt-bad") as bus, pytest.raises(ConfigError, match="time scale"):
        RealtimeRunner(_Counter(), {"tractor": bus}, time_scale=0.0)


class _Slow(_Counter):
    """Every step takes ``busy`` wall seconds and sends a 10 ms frame before a 1 ms one."""

    name = "slow"

    def __init__(self, busy=0.0):
        super().__init__()
        self.busy = busy
        self.io = Codec(load_database("steering_io"), node=None)

    def step(self, t):
        self.t.append(t)
        end = time.monotonic() + self.busy
        while time.monotonic() < end:
            pass
        return [
            self.io.encode("CutoffCommand", {"CutoffOpen": 1, "OnOffSolenoid": 1}, t),
            self.io.encode("LVDT", {"SpoolPosition": 0.0, "LvdtFault": 0}, t),
        ]


def test_time_triggered_frames_leave_at_the_output_instant_shortest_cycle_first():
    node = _Slow()
    with _bus("rt-tt") as bus, _bus("rt-tt") as spy:
        runner = RealtimeRunner(node, {"steering_io": bus}, budget_s=0.4e-3, spin_s=0.1e-3)
        rep = runner.run(0.1)
        got = []
        while (m := spy.recv(timeout=0.0)) is not None:
            got.append(m.arbitration_id)
    assert rep.budget_s == 0.4e-3 and rep.steps + rep.skipped == 101
    # never before the output instant: the lateness of every burst is >= 0
    tl = runner.timeline
    sent = np.isfinite(tl[:, 4])
    assert sent.sum() == rep.steps and np.all(tl[sent, 4] >= 0.0)
    assert set(rep.tx_lateness_ms) == {"p50", "p99", "max"} and set(rep.compute_ms) == {
        "p50",
        "p99",
        "max",
    }
    # the 1 ms LVDT (0x110) goes first in every burst, the 10 ms CutoffCommand (0x100) after
    assert got[:2] == [0x110, 0x100] and len(got) == 2 * rep.steps


def test_a_step_over_its_budget_is_counted_and_sent_at_once():
    node = _Slow(busy=0.6e-3)
    with _bus("rt-late") as bus:
        rep = RealtimeRunner(node, {"steering_io": bus}, budget_s=0.2e-3).run(0.05)
    assert rep.tx_late == rep.steps > 0  # 0.6 ms of work never fits a 0.2 ms budget
    assert rep.counters["tx"] == 2 * rep.steps


def test_bad_budget_is_a_config_error():
    with _bus("rt-bad-budget") as bus, pytest.raises(ConfigError, match="budget"):
        RealtimeRunner(_Counter(), {"tractor": bus}, budget_s=2e-3)


def test_a_sigint_a_library_swallowed_while_loading_stops_the_run_before_its_first_step():
    """asammdf (imported by python-can) imports sympy inside a bare ``except:``: a Ctrl-C in
    those seconds raises KeyboardInterrupt there and is swallowed. The recorded interrupt
    (tools.interrupts) stops the runner as soon as it takes the signals over."""
    import os
    import signal

    from tools import interrupts

    old = signal.signal(signal.SIGINT, signal.default_int_handler)
    old_term = signal.getsignal(signal.SIGTERM)
    try:
        interrupts.install()
        swallowed = False
        try:
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.2)  # the handler runs here
        except:  # noqa: E722 - exactly what the library does
            swallowed = True
        assert swallowed
        node = _Counter()
        with _bus("rt-early-sigint") as bus:
            runner = RealtimeRunner(node, {"tractor": bus})
            runner.install_signal_handlers()
            t0 = time.monotonic()
            rep = runner.run(5.0)
        assert rep.stopped_by == "SIGINT"
        assert rep.steps == 0 and node.t == []
        assert time.monotonic() - t0 < 2.0  # not the 5 s it was given
        # taken once: a later runner is not stopped by the same interrupt
        assert interrupts.take_pending() is None
    finally:
        signal.signal(signal.SIGINT, old)
        signal.signal(signal.SIGTERM, old_term)


def test_raise_pending_raises_a_swallowed_interrupt_once():
    import os
    import signal

    from tools import interrupts

    old = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        interrupts.install()
        interrupts.raise_pending()  # nothing recorded: nothing raised
        try:
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.2)
        except KeyboardInterrupt:
            pass
        with pytest.raises(KeyboardInterrupt):
            interrupts.raise_pending()
        interrupts.raise_pending()  # taken: not raised again
    finally:
        signal.signal(signal.SIGINT, old)


class _Jobs:
    """A node with a scheduler: a job at 2.5 ms of every 5 ms (mid-period) and one at every
    5 ms (at a release); records where each ran (``idle`` in the runner's wait, or ``step``) and
    the runner's clock when an idle call started."""

    name = "jobs"
    period = 1e-3

    def __init__(self, clock):
        self.clock = clock
        self.jobs = sorted(
            [j * 5e-3 for j in range(1, 80)] + [j * 5e-3 + 2.5e-3 for j in range(80)]
        )
        self.ran: list[tuple[float, str, float]] = []  # (job time, where, arg)
        self.idle_wall: list[float] = []

    def next_event(self):
        return self.jobs[0] if self.jobs else float("inf")

    def _run(self, t, where):
        while self.jobs and self.jobs[0] <= t:
            self.ran.append((self.jobs.pop(0), where, t))

    def idle(self, t):
        self.idle_wall.append(self.clock())
        self._run(t, "idle")

    def step(self, t):
        self._run(t, "step")
        return []

    def receive(self, msg, t):
        pass


def test_scheduler_jobs_run_in_the_wait_when_due_and_never_in_the_guard_before_a_release():
    from tools.hil.realtime import IDLE_GUARD_S

    clock = time.monotonic
    node = _Jobs(clock)
    with _bus("rt-jobs") as bus:
        r = RealtimeRunner(node, {"tractor": bus})
        rep = r.run(0.4)
    # every period stepped or, on a machine that woke the loop a period late, skipped
    assert rep.stopped_by == "duration" and rep.steps + rep.skipped >= 400 and rep.steps > 100
    mid = [(j, w, t) for j, w, t in node.ran if round(j * 1e3 % 5, 6) == 2.5]
    on_release = [w for j, w, _ in node.ran if round(j * 1e3 % 5, 6) == 0]
    # a job due at a release is within the guard: the step runs it
    assert on_release and set(on_release) == {"step"}
    # a job due mid-period runs in the wait, never before its time. A wake-up for it later
    # than the half period less the guard leaves it to the step: no more of them than this
    # machine's late wake-ups explain (the steps' own wake-ups in the same run, at twice
    # their share, as the two are separate samples), and at most 10 % on a punctual one
    in_idle = [(j, t) for j, w, t in mid if w == "idle"]
    late = float(np.mean(r.timeline[:, 2] > 0.5e-3 - IDLE_GUARD_S)) + rep.skipped / 400
    left = 1.0 - len(in_idle) / len(mid)
    assert late < 0.4, f"the machine woke the loop late too often to tell ({late:.2f})"
    assert left <= 0.1 + 2.0 * late, (left, late, node.ran)
    assert all(t >= j for j, t in in_idle)
    # no idle call starts within the guard before a release (t_k on the wall clock)
    t0 = r._t0
    for w in node.idle_wall:
        to_next = (np.ceil((w - t0) / 1e-3 - 1e-9) * 1e-3) - (w - t0)
        assert to_next >= IDLE_GUARD_S - 20e-6, (w - t0, to_next)
    assert rep.idle_work_ms and rep.idle_work_ms["p99"] >= 0.0


class _Arrivals(_Counter):
    """Records each frame's reception time and the node's last step time when it came."""

    def __init__(self):
        super().__init__()
        self.got: list[tuple[float, float]] = []  # (t given, last step t before it)

    def step(self, t):
        self.t.append(t)
        return []

    def receive(self, msg, t):
        self.got.append((t, self.t[-1] if self.t else -1.0))


def test_a_frame_reaches_the_node_at_the_end_of_its_transmission_on_the_modelled_wire():
    from dbc.bus.virtual_time import frame_bits_worst

    node = _Arrivals()
    tr = Codec(load_database("tractor"), node=None)
    with _bus("rt-wire") as bus, _bus("rt-wire") as peer:
        r = RealtimeRunner(node, {"tractor": bus}, wire_bitrates={"tractor": 250_000})
        sent: list[float] = []
        started = threading.Event()
        start_clock = r.start_clock

        def start_and_say(at: float = 0.0) -> float:
            t0 = start_clock(at)
            started.set()
            return t0

        r.start_clock = start_and_say

        def burst():
            # after the run's clock started (its set-up can take longer than a fixed sleep on
            # a loaded machine: a frame sent before t = 0 is received at 0)
            assert started.wait(5.0)
            time.sleep(0.05)
            for _ in range(3):
                sent.append(time.time())
                peer.send(tr.encode("VDC2", {"SteeringWheelAngle": 0.0}, 0.0))
                time.sleep(0.004)

        th = threading.Thread(target=burst)
        th.start()
        rep = r.run(0.4)
        th.join()
    one = frame_bits_worst(8, True) / 250_000  # 160 bits: 0.64 ms
    ts = [t for t, _ in node.got]
    assert len(ts) == 3 and rep.counters["rx"] == 3
    # each one frame time after its sending (the interface's stamp), to within the stamping
    sim_sent = [(w - rep.extra["epoch"]) for w in sent]
    assert np.allclose(np.asarray(ts) - sim_sent, one, rtol=0, atol=0.3e-3)
    # none reaches the node before the end of its transmission: given before the first step
    # at or after it, never before a step that precedes it
    for t, last in node.got:
        assert last < t
        nxt = min(s for s in node.t if s >= t)
        # (the first step after it is the next on the grid unless the machine woke the loop
        # so late that steps were skipped)
        assert nxt - t < 1e-3 + 1e-9 or rep.skipped, (t, nxt)
    assert rep.extra["wire_bitrates"] == {"tractor": 250_000}
    with pytest.raises(ConfigError, match="wire bitrate"):
        RealtimeRunner(_Counter(), {"tractor": object()}, wire_bitrates={"tractor": 0})


def test_reception_stamps_go_into_memory_reserved_before_the_loop():
    from tools.hil import realtime

    names = MessageNames()
    ps = PeriodStats(names, scale=0.5)
    ps.reserve(2.0)  # 2 s: 2000 LVDT frames and a margin, 200 EEC1 frames
    io = Codec(load_database("steering_io"), node="ValveIO")
    tr = Codec(load_database("tractor"), node=None)
    lv = [io.encode("LVDT", {"SpoolPosition": 0.0}, 0.0) for _ in range(3)]
    blocks = {n: s[1] for n, s in ps._slots.items()}
    rng = np.random.default_rng(1)
    t = np.cumsum(0.002 + rng.normal(0.0, 1e-5, 2500))  # wall s at scale 0.5: 1 ms simulated
    for i, ti in enumerate(t[:2000]):
        ps.add(lv[i % 3], float(ti))
    assert ps._slots["LVDT"][1] is blocks["LVDT"]  # no new memory for the declared duration
    for ti in t[2000:]:
        ps.add(lv[0], float(ti))  # past the reservation: one more block, nothing lost
    assert len(ps._slots["LVDT"][0]) == 2
    assert np.array_equal(ps.stamps["LVDT"], t)
    assert np.allclose(ps.intervals["LVDT"], np.diff(t) * 0.5)
    assert ps.counts() == {"LVDT": 2500}  # reserved messages never received are not reported
    ps.add(tr.encode("EEC1", {"EngineSpeed": 100.0}, 0.0), 1.0)
    assert ps.counts()["EEC1"] == 1 and "WBSD" not in ps.stamps
    # a message of no cycle (J1939 protocol frames) gets small blocks as it comes
    assert realtime.STAMP_BLOCK < 2000
