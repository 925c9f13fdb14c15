"""``ehpv demo``: the paper's 18 cases closed loop; JSON shape and every target of the issue."""

import json

import pytest

from tools.cli import main
from tools.demo import ENGINE_RPM, check_cases


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    import contextlib
    import io

    plot = tmp_path_factory.mktemp("demo") / "demo.png"
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rc = main(["demo", "--json", "--plot", str(plot)])
    assert rc == 0
    return json.loads(buf.getvalue()), plot


def test_json_shape(demo):
    doc, _ = demo
    assert set(doc) == {"cases", "sim_seconds", "wall_seconds"}
    assert len(doc["cases"]) == 18
    keys = {
        "engine_rpm",
        "rate_rad_s",
        "target_deg",
        "direction",
        "max_power_w",
        "mean_power_w",
        "max_spool_pct",
        "angle_error_deg",
        "rate_achieved_rad_s",
    }
    for c in doc["cases"]:
        assert set(c) == keys
    assert {c["engine_rpm"] for c in doc["cases"]} == set(ENGINE_RPM)
    assert doc["sim_seconds"] > 80


def test_tracking_targets_met(demo):
    """Firmware + plant: final angle within 1 deg, rate within 10 %, spool opening < 50 %."""
    doc, _ = demo
    bad = [b for b in check_cases(doc["cases"]) if "power" not in b]
    assert not bad, "\n".join(bad)


def test_power_targets_met(demo):
    """Plant: max power 200-1150 W, mean 120-480 W, rising with engine speed and rate."""
    doc, _ = demo
    bad = [b for b in check_cases(doc["cases"]) if "power" in b]
    assert not bad, "\n".join(bad)


def test_plot_written(demo):
    _, plot = demo
    assert plot.stat().st_size > 10_000
