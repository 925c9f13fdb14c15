"""tools.hil.preflight: the budget verdict, its one line, and the time scale that would hold."""

import pytest

from dbc.errors import ConfigError
from tools.hil import nodes as hil_nodes
from tools.hil import preflight


def _doc(work_p99_ms, lat_p99_ms=0.05, lat_max_ms=0.5, time_scale=1.0):
    """The measure() verdict for given figures (the arithmetic of measure, without timing)."""
    hold = {"plant": 0.7e-3, "firmware": 0.3e-3}
    nodes, run, order = {}, [], []
    for r, w in work_p99_ms.items():
        need = (lat_p99_ms + w) * 1e-3
        run.append(preflight.HOLD_FRACTION * 1e-3 / need)
        order.append(hold[r] / need)
        nodes[r] = {
            "work_ms": {"p99": w},
            "need_ms": need * 1e3,
            "limit_ms": preflight.HOLD_FRACTION / time_scale,
            "hold_ms": hold[r] / time_scale * 1e3,
        }
    run.append(0.5 * 5e-3 / (lat_max_ms * 1e-3))
    mx = preflight._round_down(min(run))
    om = preflight._round_down(min([*order, mx]))
    return {
        "time_scale": time_scale,
        "holds": time_scale <= mx,
        "max_time_scale": mx,
        "order_holds": time_scale <= om,
        "order_time_scale": om,
        "scheduling": "SCHED_FIFO 20",
        "wakeup_lateness_ms": {"p50": 0.03, "p99": lat_p99_ms, "max": lat_max_ms},
        "nodes": nodes,
        "lvdt_timeout_ms": 5.0,
    }


def test_a_budget_that_holds_passes_and_one_that_does_not_is_one_line():
    ok = _doc({"plant": 0.1, "firmware": 0.08})
    preflight.check(ok, ignore=False)
    assert preflight.warning(ok) is None
    bad = _doc({"plant": 0.9, "firmware": 0.3})
    with pytest.raises(ConfigError) as e:
        preflight.check(bad, ignore=False)
    line = str(e.value)
    assert "\n" not in line and "plant step work p99 0.900 ms" in line
    assert f"largest time scale that holds: {bad['max_time_scale']:g}" in line
    assert bad["max_time_scale"] == 0.52  # 0.5 ms / (0.9 + 0.05) ms, two digits down
    preflight.check(bad, ignore=True)  # --ignore-preflight runs anyway


def test_frames_after_the_other_nodes_release_are_a_warning_not_a_refusal():
    doc = _doc({"plant": 0.2, "firmware": 0.35})
    assert doc["holds"] and not doc["order_holds"]
    assert "exact order up to time scale 0.75" in preflight.warning(doc)


def test_a_worst_wakeup_beyond_half_the_lvdt_timeout_refuses():
    doc = _doc({"plant": 0.1, "firmware": 0.1}, lat_max_ms=4.0)
    assert not doc["holds"] and doc["max_time_scale"] == 0.62


def test_hold_times_follow_the_node_timing():
    sc = hil_nodes.load_hil_scenario("paper_1400_021_left", 1.0)
    hold = preflight.hold_times(hil_nodes.build_firmware_node(sc))
    assert hold["plant"] == pytest.approx(0.7e-3, abs=1e-9)
    assert hold["firmware"] == pytest.approx(0.3e-3, abs=1e-9)


def test_round_down_keeps_two_digits():
    assert preflight._round_down(2.3000001) == 2.3
    assert preflight._round_down(0.0567) == 0.056
    assert preflight._round_down(float("inf")) == float("inf")


def test_measure_where_multicast_cannot_open_uses_socket_pairs(monkeypatch):
    def no_multicast(*args, **kwargs):
        raise ConfigError("could not create or configure socket")

    monkeypatch.setattr(preflight, "bus_specs", no_multicast)
    sc = hil_nodes.load_hil_scenario("paper_1400_021_left", 1.0)
    doc = preflight.measure(sc, ("firmware",), time_scale=1.0, rt_priority=0)
    w = doc["nodes"]["firmware"]["work_ms"]
    assert 0.0 < w["p50"] <= w["p99"] <= w["max"]
    assert doc["max_time_scale"] > 0 and doc["scheduling"] == "SCHED_OTHER"
    assert set(doc) >= {"holds", "order_holds", "wakeup_lateness_ms", "lvdt_timeout_ms"}


@pytest.mark.slow
def test_hil_run_refuses_a_time_scale_the_machine_cannot_hold_in_one_line(capsys):
    from tools.cli import main

    # time scale 9: 1 ms of simulated time in 0.11 ms of wall time, beyond any machine here
    assert main(["hil", "run", "--duration", "0.5", "--time-scale", "9", "--rt-priority", "0"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "cannot hold time scale 9" in err[0]
    assert "largest time scale that holds" in err[0] and "--ignore-preflight" in err[0]
