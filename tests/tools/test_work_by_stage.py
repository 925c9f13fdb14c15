"""tools.hil.realtime.work_by_stage: a step's work split into its stages, in the run."""

import can
import numpy as np
import pytest

from dbc import Codec, load_database
from tools.hil.realtime import (
    TIMELINE_COLUMNS,
    WORK_STAGES,
    RealtimeRunner,
    work_by_stage,
)


def test_the_stage_that_makes_the_tail_has_the_tails_share():
    rng = np.random.default_rng(5)
    n = 20_000
    st = np.column_stack([10e-6 + rng.exponential(2e-6, n) for _ in WORK_STAGES])
    slow = rng.random(n) < 0.02  # one stage in 2 % of the steps: the tail's
    st[slow, WORK_STAGES.index("compute")] += 150e-6
    st[::1009, 0] = np.nan  # a step with no figure is left out
    bs = work_by_stage(st, st.sum(axis=1))
    assert list(bs) == list(WORK_STAGES)
    c = bs["compute"]
    assert c["top1_share"] > 0.65  # 160 of some 220 us: the tail is the step's
    assert all(bs[k]["top1_share"] < 0.15 for k in WORK_STAGES if k != "compute")
    assert sum(bs[k]["top1_share"] for k in WORK_STAGES) == pytest.approx(1.0, abs=0.01)
    # the means are of all steps, the top1 means of the costliest 1 % only
    assert c["top1_mean"] > c["mean"] + 0.05 and c["p99"] > c["p50"]
    assert bs["rx_wait"]["mean"] == pytest.approx(0.012, abs=0.001)
    assert work_by_stage(np.zeros((0, len(WORK_STAGES))), np.zeros(0)) == {}


class _Echo:
    """Answers each frame it receives with one frame in its next step."""

    name = "echo"
    period = 1e-3

    def __init__(self):
        self.codec = Codec(load_database("tractor"), node=None)
        self.pending = 0

    def receive(self, msg, t):
        self.pending += 1

    def step(self, t):
        out = [self.codec.encode("EEC1", {"EngineSpeed": 100.0}, t) for _ in range(self.pending)]
        self.pending = 0
        return out


def test_a_runs_stages_add_up_to_its_work_and_reception_is_where_the_frames_were():
    with (
        can.Bus(interface="virtual", channel="rt-stage", receive_own_messages=False) as bus,
        can.Bus(interface="virtual", channel="rt-stage") as peer,
    ):
        runner = RealtimeRunner(_Echo(), {"tractor": bus}, budget_s=0.5e-3)
        codec = Codec(load_database("tractor"), node=None)

        import threading

        stop = threading.Event()

        def feed():
            while not stop.wait(2e-3):
                peer.send(codec.encode("WBSD", {"WheelBasedSpeed": 1.0}, 0.0))

        th = threading.Thread(target=feed, daemon=True)
        th.start()
        try:
            rep = runner.run(0.3)
        finally:
            stop.set()
            th.join()
    tl = runner.timeline
    cols = {n: TIMELINE_COLUMNS.index(n) for n in TIMELINE_COLUMNS}
    stages = tl[:, [cols[n] for n in WORK_STAGES]]
    assert np.all(stages >= 0.0)
    assert np.allclose(stages.sum(axis=1), tl[:, cols["work"]], rtol=0, atol=1e-9)
    assert np.array_equal(tl[:, cols["compute"]], stages[:, WORK_STAGES.index("compute")])
    sent = tl[:, cols["frames"]] > 0
    assert sent.any() and np.all(stages[~sent, WORK_STAGES.index("send")] == 0.0)
    assert set(rep.work_by_stage) == set(WORK_STAGES)
    assert rep.as_dict()["work_by_stage"]["compute"]["p50"] > 0.0
