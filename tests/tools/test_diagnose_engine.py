"""The selection logic on a toy replay: it names a hidden effect and lets "no effect" win."""

import pytest

from tests.helpers import ToyReplay, toy_runs
from tools.diagnosis.engine import NONE, diagnose, split_runs


def test_split_keeps_runs_apart():
    runs = toy_runs(NONE, {}, 0, n_runs=6, n=100)
    tr, he = split_runs(runs)
    assert [r.name for r in he] == ["r1", "r4"] and len(tr) == 4
    tr, he = split_runs(runs[:1])
    assert len(tr[0].t) + len(he[0].t) == 100


@pytest.mark.parametrize(
    "cand,values,check",
    [
        (ToyReplay().candidates()[0], {"delay": 37.0}, ("delay", 37.0, 0.1)),
        (ToyReplay().candidates()[1], {"width": 0.2}, ("width", 0.2, 0.1)),
        (ToyReplay().candidates()[3], {"offset": 0.4}, ("offset", 0.4, 0.1)),
    ],
)
def test_names_hidden_effect(cand, values, check):
    d = diagnose(toy_runs(cand, values, seed=3), ToyReplay(), progress=False)
    top = d.findings[0]
    assert d.verdict == "effect"
    assert top["effect"] == cand.effect
    name, true, tol = check
    assert top["parameters"][name] == pytest.approx(true, rel=tol)
    assert top["delta_bic"] < -10
    assert top["heldout"]["after"]["nrmse"] < 0.7 * top["heldout"]["before"]["nrmse"]


def test_no_effect_wins_on_clean_data():
    nones = 0
    for seed in range(5):
        d = diagnose(toy_runs(NONE, {}, seed=seed), ToyReplay(), progress=False)
        nones += d.verdict == "none"
        assert d.findings[0]["effect"] == "none" or d.verdict == "effect"
    assert nones == 5


def test_an_effect_that_explains_the_bulk_is_the_verdict_with_its_rest_beside_it():
    """A hidden delay and, on one channel, a small gain error no toy candidate has: the delay is
    the verdict (it removes nearly all of the held-out excess residual) and the gain error is
    the significant rest, on its channel."""
    runs = toy_runs(ToyReplay().candidates()[0], {"delay": 37.0}, seed=4)
    for r in runs:
        r.data["wheel_angle_right"] = 1.03 * r.data["wheel_angle_right"]
    d = diagnose(runs, ToyReplay(), progress=False)
    assert d.verdict == "effect" and d.findings[0]["effect"] == "delay", d.findings[:2]
    assert d.residual["explained"]["share"] > 0.9, d.residual["explained"]
    rows = d.residual["unexplained"]
    assert [r["channels"] for r in rows] == [["wheel_angle_right"]], rows
    assert rows[0]["looks_like"].startswith("wheel_angle_right only"), rows
    js = d.to_json()
    assert js["effect"] == "delay" and js["partial"] is None and js["unexplained"] == rows


def test_an_effect_that_explains_only_a_small_part_is_not_the_verdict():
    """A large out-of-catalogue error (a 10 % gain of the spool sensor) with a small hidden
    offset of the toy catalogue: the offset is fitted, but it removes a small share of the
    excess residual, so the verdict is ``unexplained`` with the offset as the part explained."""
    runs = toy_runs(ToyReplay().candidates()[4], {"offset": 0.05}, seed=5)
    for r in runs:
        r.data["spool_position"] = 1.10 * r.data["spool_position"]
    d = diagnose(runs, ToyReplay(), progress=False)
    assert d.best is not None and d.findings[0]["effect"] == "sensor_offset", d.findings[:2]
    assert d.residual["explained"]["share"] < 0.5, d.residual["explained"]
    assert d.verdict == "unexplained"
    js = d.to_json()
    assert js["effect"] is None and js["partial"]["effect"] == "sensor_offset", js["partial"]
    assert [r["channels"] for r in js["unexplained"]] == [["spool_position"]], js["unexplained"]
