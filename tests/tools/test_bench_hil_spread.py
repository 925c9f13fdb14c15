"""bench hil's judging: the seed spread (the virtual-time runs of other seeds beside the HIL's
deviation) and a floor that skipped more than the skipped-steps target itself."""

from dataclasses import replace

from tools.bench import hil as bench
from tools.hil import nodes as hil_nodes

REF = {"final_angle_deg": 38.0, "max_power_w": 500.0, "mean_power_w": 300.0}


def test_the_spread_spans_the_seeds_and_the_reference_and_judges_the_hil(monkeypatch):
    by_seed = {  # what the virtual-time run of each seed gives
        1: {"final_angle_deg": 37.962, "max_power_w": 490.0, "mean_power_w": 300.3},
        2: {"final_angle_deg": 37.981, "max_power_w": 525.0, "mean_power_w": 299.1},
        3: {"final_angle_deg": 37.943, "max_power_w": 505.0, "mean_power_w": 300.6},
    }
    asked = []

    def virtual_result(sc):
        asked.append(sc.seed)
        return by_seed[sc.seed]

    monkeypatch.setattr(bench.hil, "virtual_result", virtual_result)
    sc = replace(hil_nodes.load_hil_scenario(bench.SCENARIO, 1.0), seed=0)
    hil_run = {"final_angle_deg": 38.019, "max_power_w": 515.0, "mean_power_w": 303.0}
    out = bench.seed_spread(sc, REF, hil_run, 3)
    assert asked == [1, 2, 3] and out["seeds"] == [1, 2, 3]
    assert out["dev_pct"]["max_power_w"] == [-2.0, 5.0]
    assert out["dev_pct"]["final_angle_deg"] == [-0.15, 0.0]  # the reference itself is in it
    assert out["dev_pct"]["mean_power_w"] == [-0.3, 0.2]
    assert out["hil_dev_pct"] == {"final_angle_deg": 0.05, "max_power_w": 3.0, "mean_power_w": 1.0}
    assert out["result_within_seed_spread"] == {
        "final_angle_deg": False,
        "max_power_w": True,
        "mean_power_w": False,
    }


def test_a_floor_that_skipped_more_than_the_target_is_said_beside_the_verdict():
    def doc(skipped):
        node = {"steps": 9990, "skipped": skipped}
        return {"result": {}, "skipped": skipped, "drift_ms": 0.0, "nodes": {"plant": node},
                "lateness_ms": {"p99": 0.05}, "period_dev_pct_p99": {"LVDT": 1.0}}  # fmt: skip

    floor = {"wakeups": 9985, "skipped": 15, "lateness_ms": {"p99": 0.06},
             "interval_dev_pct_p99": 4.0}  # fmt: skip
    d = doc(20)
    checks = bench.judge(d, floor)
    assert d["floor_skipped_pct"] == 0.15 and d["floor_beyond_skipped_target"] is True
    assert checks["skipped_pct"] is False  # the verdict stands: the target is absolute
    d = doc(2)
    checks = bench.judge(d, {**floor, "wakeups": 9998, "skipped": 2})
    assert d["floor_beyond_skipped_target"] is False and checks["skipped_pct"] is True
