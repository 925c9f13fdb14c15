"""Diagnosis from an extended model: ``ehpv diagnose --model FILE`` and ``--passes N``.

The data carry two effects at once (the priority valve's limit cycle and the pump's flow
ripple, each with a phase unknown per record). From a base model that already has one of them
the diagnosis must name the other; from a base model with both it must say "none"; iterated
from the nominal model it must end with both, each near its hidden level. The ripple's level is
drawn from a seed the diagnosis never sees.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from plant.effects import apply_effects
from plant.params import load_params
from tools.cli import main
from tools.data.datafiles import read_runs
from tools.diagnosis.engine import FIT_CHANNELS, NONE, Diagnosis, headline
from tools.diagnosis.hidden_effects import CASES, two_effect_draw
from tools.diagnosis.passes import diagnose_passes, extended_params, write_model_file
from tools.diagnosis.replay import PlantReplay

SECRET = 7319  # seed of the hidden ripple level; never passed on
LIMIT_CYCLE = {"amplitude": 0.25, "frequency": 30.0}


def hidden_ripple() -> dict:
    rng = np.random.default_rng(SECRET)
    return {"amplitude": float(rng.uniform(0.12, 0.3)), "teeth": int(rng.integers(9, 13))}


def write_runs(tmp_path, ripple: dict, duration: float = 4.0) -> list[str]:
    paths = []
    for i, (scenario, oil_c) in enumerate(CASES):
        path = str(tmp_path / f"run{i}.csv")
        argv = ["simulate", "--scenario", scenario, "--seed", str(41 + i), "--oil-temp", str(oil_c)]
        argv += ["--duration", str(duration), "--out", path]
        argv += ["--effect", "pump_ripple:" + ",".join(f"{k}={v}" for k, v in ripple.items())]
        argv += ["--effect", "priority_instability:amplitude=0.25,frequency=30"]
        assert main(argv) == 0
        paths.append(path)
    return paths


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    d = tmp_path_factory.mktemp("two_effects")
    return write_runs(d, hidden_ripple())


def test_base_phases_are_fitted_per_record(runs):
    """A base model with both effects at their levels reproduces each record once the phases
    (unknown, random per record) are fitted; with the phases left at zero it does not."""
    data = read_runs(runs)
    p = apply_effects(
        load_params(), {"pump_ripple": hidden_ripple(), "priority_instability": LIMIT_CYCLE}
    )
    fitted = PlantReplay(p)
    sims = [fitted.simulate(r, NONE, {}) for r in data]
    zero = PlantReplay(p)
    zero._base_phase = {zero._key(r): (0.0, 0.0) for r in data}
    sims0 = [zero.simulate(r, NONE, {}) for r in data]
    nominal = [PlantReplay().simulate(r, NONE, {}) for r in data]
    e_fit = headline(data, sims, FIT_CHANNELS)["nrmse"]
    e_zero = headline(data, sims0, FIT_CHANNELS)["nrmse"]
    e_nom = headline(data, nominal, FIT_CHANNELS)["nrmse"]
    assert e_fit < 0.5 * e_nom, (e_fit, e_nom)
    assert e_fit < 0.7 * e_zero, (e_fit, e_zero)


def test_from_a_base_with_one_effect_the_other_is_found(runs, tmp_path, capsys):
    base = tmp_path / "base.toml"
    nominal = PlantReplay()
    p = apply_effects(load_params(), {"priority_instability": LIMIT_CYCLE})
    d0 = Diagnosis({}, "none", [], {}, ["a"], ["b"], None, [])
    write_model_file(base, d0, PlantReplay(p))  # a model file that is the base as it is
    assert load_params(base)["effects.priority_instability"] == pytest.approx(0.25)
    assert nominal.params["effects.priority_instability"] == 0.0
    out = tmp_path / "ext.toml"
    capsys.readouterr()
    argv = ["diagnose", *runs, "--model", str(base), "--out-model", str(out), "--json"]
    assert main([*argv, "--workers", "2"]) == 0
    res = json.loads(capsys.readouterr().out)
    hid = hidden_ripple()
    assert res["base_model"] == str(base)
    top = res["findings"][0]
    assert res["verdict"] == "effect" and top["effect"] == "pump_ripple", res["findings"]
    assert top["parameters"]["teeth"] == hid["teeth"]
    assert top["parameters"]["amplitude"] == pytest.approx(hid["amplitude"], rel=0.25)
    before, after = top["heldout"]["before"]["nrmse"], top["heldout"]["after"]["nrmse"]
    assert after <= 0.7 * before, top["heldout"]
    ext = load_params(out)  # the written model keeps the base's effect and adds the new one
    assert ext["effects.priority_instability"] == pytest.approx(0.25)
    assert ext["effects.priority_instability_frequency"] == pytest.approx(30.0)
    assert ext["effects.pump_ripple"] == pytest.approx(top["parameters"]["amplitude"])
    assert "fitted by ehpv diagnose" in ext.sources["effects.pump_ripple"]


def test_from_the_true_model_the_verdict_is_none(runs):
    p = apply_effects(
        load_params(), {"pump_ripple": hidden_ripple(), "priority_instability": LIMIT_CYCLE}
    )
    done = diagnose_passes(read_runs(runs), PlantReplay(p), passes=1, progress=False)
    assert done[0].diagnosis.verdict == "none", done[0].diagnosis.findings[:3]


@pytest.mark.parametrize(("limit_cycle", "ripple_factor"), [(0.28, 0.8), (0.22, 1.15)])
def test_levels_off_in_a_base_with_both_are_refitted_jointly(runs, limit_cycle, ripple_factor):
    """Both effects in the base model, both at the wrong level: the joint refit wins over the
    one-at-a-time refits and puts both levels back within 5 %."""
    hid = hidden_ripple()
    p = apply_effects(
        load_params(),
        {
            "pump_ripple": {**hid, "amplitude": hid["amplitude"] * ripple_factor},
            "priority_instability": {**LIMIT_CYCLE, "amplitude": limit_cycle},
        },
    )
    replay = PlantReplay(p)
    assert "joint" in [c.effect for c in replay.candidates()]
    assert "joint" not in [c.effect for c in PlantReplay().candidates()]
    d = diagnose_passes(read_runs(runs), replay, passes=1, progress=False)[0].diagnosis
    top = d.findings[0]
    assert d.verdict == "effect" and top["effect"] == "joint", d.findings[:3]
    got = top["parameters"]
    assert got["pump_ripple.amplitude"] == pytest.approx(hid["amplitude"], rel=0.05)
    assert got["pump_ripple.teeth"] == hid["teeth"]  # kept from the base model
    assert got["priority_instability.amplitude"] == pytest.approx(0.25, rel=0.05)
    before, after = top["heldout"]["before"]["nrmse"], top["heldout"]["after"]["nrmse"]
    assert after <= 0.8 * before, top["heldout"]
    ext = extended_params(d, replay)  # the model the next pass starts from has both levels
    assert ext["effects.pump_ripple"] == pytest.approx(got["pump_ripple.amplitude"])
    assert ext["effects.priority_instability"] == pytest.approx(
        got["priority_instability.amplitude"]
    )
    assert "fitted by ehpv diagnose (joint" in ext.sources["effects.pump_ripple"]


def test_joint_refit_on_a_dask_cluster_gives_the_same_answer(runs):
    """The joint refit spreads its replays over the executor (here a Dask cluster): the same
    fit as in this process."""
    from distributed import LocalCluster

    from tools.diagnosis.engine import diagnose
    from tools.diagnosis.passes import make_executor

    hid = hidden_ripple()
    p = apply_effects(
        load_params(),
        {
            "pump_ripple": {**hid, "amplitude": 0.8 * hid["amplitude"]},
            "priority_instability": {**LIMIT_CYCLE, "amplitude": 0.28},
        },
    )
    data = read_runs(runs)
    ref = diagnose(data, PlantReplay(p), progress=False)
    with (
        LocalCluster(n_workers=2, threads_per_worker=1, dashboard_address=None) as lc,
        make_executor(lc.scheduler_address) as ex,
    ):
        got = diagnose(data, PlantReplay(p), executor=ex, progress=False)
    assert ref.findings[0]["effect"] == got.findings[0]["effect"] == "joint"
    assert got.findings[0]["parameters"] == ref.findings[0]["parameters"]
    assert got.findings[0]["delta_bic"] == ref.findings[0]["delta_bic"]


@pytest.mark.slow
def test_passes_from_the_nominal_model_find_both(runs, tmp_path, capsys):
    out = tmp_path / "final.toml"
    capsys.readouterr()
    argv = ["diagnose", *runs, "--passes", "5", "--out-model", str(out), "--json"]
    assert main([*argv, "--workers", "2"]) == 0
    res = json.loads(capsys.readouterr().out)
    chosen = [p["effect"] for p in res["passes"]]
    assert {"priority_instability", "pump_ripple"} <= set(chosen), res["passes"]
    assert chosen[0] == res["findings"][0]["effect"]
    final = load_params(out)
    hid = hidden_ripple()
    assert final["effects.pump_ripple"] == pytest.approx(hid["amplitude"], rel=0.25)
    assert final["effects.pump_ripple_teeth"] == hid["teeth"]
    assert final["effects.priority_instability"] == pytest.approx(0.25, rel=0.2)
    assert final["effects.priority_instability_frequency"] == pytest.approx(30.0, rel=0.01)
    o = res["overall"]
    assert o["after"]["nrmse"] <= 0.5 * o["before"]["nrmse"], o
    pw = o["hydraulic_power_mape_pct"]
    assert np.mean(pw["after"]) < np.mean(pw["before"]), pw
    # the written model validates better than the nominal one on every run
    capsys.readouterr()
    assert main(["validate", *runs, "--json"]) == 0
    nom = json.loads(capsys.readouterr().out)
    assert main(["validate", *runs, "--json", "--model", str(out)]) == 0
    ext = json.loads(capsys.readouterr().out)
    assert ext["model"] == str(out) and nom["model"] == "nominal"
    for a, b in zip(nom["runs"], ext["runs"], strict=True):
        hp_a, hp_b = a["channels"]["hydraulic_power"], b["channels"]["hydraulic_power"]
        assert hp_b["mape_pct"] < hp_a["mape_pct"], (a["name"], hp_a, hp_b)


def test_bad_model_and_passes_are_refused(runs, tmp_path, capsys):
    missing = tmp_path / "nope.toml"
    assert main(["diagnose", runs[0], "--model", str(missing)]) == 2
    assert "nope.toml" in capsys.readouterr().err
    assert main(["validate", runs[0], "--model", str(missing)]) == 2
    assert main(["diagnose", runs[0], "--passes", "0"]) == 2
    assert "--passes 0" in capsys.readouterr().err


PAIR_SECRET = 2027  # seed of the hidden effect pairs and magnitudes; never passed on
PAIRS = 10
PAIRS_REQUIRED = 8


@pytest.mark.slow
def test_two_hidden_effects_are_both_found(tmp_path):
    """Two catalogue effects hidden at once (the pair, the magnitudes and the sensor channels
    drawn from a seed the diagnosis never sees): iterated from the nominal model, the final
    model holds both, each within the single-effect tolerance, in at least 8 of 10 draws."""
    from concurrent.futures import ProcessPoolExecutor

    rng = np.random.default_rng(PAIR_SECRET)
    with ProcessPoolExecutor(2) as ex:
        outcomes = [two_effect_draw(rng, tmp_path / f"pair{k}", ex) for k in range(PAIRS)]
    print(*outcomes, sep="\n")
    assert sum(ok for *_, ok in outcomes) >= PAIRS_REQUIRED, outcomes
