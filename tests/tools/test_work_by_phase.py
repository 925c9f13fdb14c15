"""tools.hil.realtime.work_by_phase: the step work folded by phase of the 10 ms cycle."""

import numpy as np

from tools.hil.realtime import work_by_phase


def test_a_phase_with_one_more_frame_shows_in_its_median_and_its_share_of_the_tail():
    rng = np.random.default_rng(3)
    k = np.arange(20_000)
    t = 0.25e-3 + k * 1e-3  # a node's steps at an offset from the grid
    work = 60e-6 + rng.exponential(10e-6, k.size)
    work[k % 10 == 3] += 60e-6  # the phase that sends one more frame
    bp = work_by_phase(t - 0.25e-3, work, 1e-3)
    assert bp["cycle_steps"] == 10 and [p["phase"] for p in bp["phases"]] == list(range(10))
    assert sum(p["steps"] for p in bp["phases"]) == k.size
    p3 = bp["phases"][3]
    others = [p for p in bp["phases"] if p["phase"] != 3]
    assert p3["p50"] > max(p["p50"] for p in others) + 0.05  # ms: the 60 us shows
    assert p3["top1_share"] > 0.9  # the tail is that phase's
    assert abs(sum(p["top1_share"] for p in bp["phases"]) - 1.0) < 1e-6


def test_a_tail_of_every_phase_is_spread_over_them_and_nan_work_is_left_out():
    rng = np.random.default_rng(4)
    k = np.arange(20_000)
    work = 60e-6 + rng.exponential(30e-6, k.size)
    work[::997] = np.nan  # a step with no figure
    bp = work_by_phase(k * 1e-3, work, 1e-3)
    shares = [p["top1_share"] for p in bp["phases"]]
    assert max(shares) < 0.2 and min(shares) > 0.03  # about 1/10 each
    assert sum(p["steps"] for p in bp["phases"]) == np.isfinite(work).sum()
    assert bp["p99_over_p50"] > 2.0
    assert work_by_phase(np.zeros(0), np.zeros(0), 1e-3) == {}


def test_the_bench_text_names_each_phase_median_and_tail_share():
    from tools.bench.hil import step_work
    from tools.commands.bench_hil import summary_lines

    k = np.arange(5000)
    work = np.where(k % 10 == 1, 90e-6, 60e-6)
    bp = work_by_phase(k * 1e-3, work, 1e-3)
    node = {"period_s": 1e-3, "time_scale": 1.0, "work_ms": {"p50": 0.06, "p99": 0.09},
            "work_cpu_ms": {}, "compute_ms": {}, "work_by_phase": bp}  # fmt: skip
    doc = {"lateness_ms": {"p50": 0.01, "p99": 0.02, "max": 0.1}, "floor": {}, "load": 0,
           "scheduling": "SCHED_FIFO 20", "load_average": [0, 0, 0], "machine_cpu_pct": {},
           "skipped": 0, "overruns": 0, "drift_ms": 0.0, "period_dev_pct_p99": {},
           "result": {}, "checks": {}, "all_met": True, "work_target_met": True,
           "nodes": {"plant": node}}  # fmt: skip
    doc["step_work"] = step_work(doc)
    line = next(x for x in summary_lines(doc) if "by phase" in x)
    assert "work p50 [ms] 0.060 0.090 0.060" in line and "1.00" in line, line
    assert not any("beyond the 0.1 % target" in x for x in summary_lines(doc))
    doc["floor_beyond_skipped_target"] = True  # bench.judge's word on the floor
    assert any("beyond the 0.1 % target itself" in x for x in summary_lines(doc))
