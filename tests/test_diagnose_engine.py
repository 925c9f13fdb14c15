"""The selection logic on a toy replay: it names a hidden effect and lets "no effect" win."""

import numpy as np
import pytest

from tools.datafiles import Run
from tools.diagnosis import NONE, Candidate, Param, diagnose, split_runs

DT = 1e-3


class ToyReplay:
    """A made-up valve-cylinder: spool lag, flow ~ spool, angle = integral of flow."""

    teeth = 9

    def candidates(self):
        out = [
            Candidate("delay", (Param("delay", "ms", 0.0, 80.0),), "lag"),
            Candidate("deadband", (Param("width", "mm", 0.0, 0.5),), "small-command gain"),
        ]
        for c in ("pressure_a", "flow_a", "wheel_angle_left"):
            out.append(
                Candidate("sensor_offset", (Param("offset", "", -1.0, 1.0),), "", (("channel", c),))
            )
        return out

    def simulate(self, run, cand, values):
        cmd = run["spool_command"].copy()
        if cand.effect == "delay":
            k = round(values["delay"] * 1e-3 / DT)
            cmd = np.concatenate([np.full(k, cmd[0]), cmd[: len(cmd) - k]]) if k else cmd
        if cand.effect == "deadband":
            w = values["width"] * 1e-3
            cmd = np.sign(cmd) * np.maximum(np.abs(cmd) - w, 0.0)
        x = np.empty_like(cmd)
        acc = 0.0
        a = DT / 0.01
        for i, c in enumerate(cmd):
            acc += a * (c - acc)
            x[i] = acc
        q = 1e-4 * x / 1e-3
        ang = np.cumsum(q) * DT * 500
        out = {
            "spool_position": x,
            "flow_a": q,
            "flow_b": -q,
            "pressure_a": 3e6 + 2e6 * np.abs(ang),
            "pressure_b": 3e5 + 0 * q,
            "wheel_angle_left": ang,
            "wheel_angle_right": 0.9 * ang,
        }
        if cand.effect == "sensor_offset":
            ch = dict(cand.fixed)["channel"]
            scale = {"pressure_a": 1e6, "flow_a": 1e-5, "wheel_angle_left": 0.05}[ch]
            out[ch] = out[ch] + values["offset"] * scale
        return out


NOISE = {
    "spool_position": 5e-6,
    "flow_a": 5e-7,
    "flow_b": 5e-7,
    "pressure_a": 3e4,
    "pressure_b": 3e4,
    "wheel_angle_left": 2e-3,
    "wheel_angle_right": 2e-3,
}


def toy_runs(cand, values, seed, n_runs=3, n=3000):
    rng = np.random.default_rng(seed)
    rep = ToyReplay()
    runs = []
    for k in range(n_runs):
        t = np.arange(n) * DT
        amp = (0.6 + 0.3 * k) * 1e-3
        cmd = amp * np.clip(t / 0.5, 0, 1) * (1 - np.clip((t - 2.0) / 0.5, 0, 1))
        base = Run(
            f"r{k}",
            t,
            {
                "spool_command": cmd,
                "engine_speed": np.full(n, 150.0),
                "oil_temp": np.full(n, 313.0),
            },
        )
        sim = rep.simulate(base, cand, values)
        for c, s in NOISE.items():
            base.data[c] = sim[c] + rng.normal(0, s, n)
        runs.append(base)
    return runs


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
