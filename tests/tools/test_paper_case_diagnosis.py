"""The README's worked example, end to end: the paper's 18-run test matrix with the pump ripple
and the priority valve's limit cycle, diagnosed in passes from the nominal model.

Checks what the README claims, on the same files: the first verdict names the limit cycle at
its frequency (the bulk of the residual: verdict ``effect``, the ripple its rest), a later pass
names the ripple with its tooth count, a joint refit of both levels (and of the limit cycle's
frequency) follows, the passes end in "none" (the residual account finds noise) with both levels
within 5 % and the frequency within 2 mHz,
and the final model, fitted on the 12 training runs only, scores the 6 held-out runs below the
reference study's best hydraulic-power MAPE (7.45 %) where the nominal model does not.
"""

from __future__ import annotations

import json
from concurrent.futures import ProcessPoolExecutor

import numpy as np
import pytest

from plant.params import load_params
from tools.cli import main
from tools.data.datafiles import read_runs
from tools.diagnosis.passes import diagnose_passes, extended_params, write_model_file
from tools.diagnosis.replay import PlantReplay
from tools.diagnosis.validation import validate_runs

pytestmark = pytest.mark.slow

STUDY_BEST_MAPE = 7.45  # %, the reference study's lowest hydraulic-power MAPE


def _simulate(args: tuple[str, str, int]) -> int:
    scenario, path, seed = args
    argv = ["simulate", "--scenario", scenario, "--seed", str(seed), "--out", path]
    argv += ["--effect", "pump_ripple:amplitude=0.2,teeth=11"]
    argv += ["--effect", "priority_instability:amplitude=0.25,frequency=30"]
    return main(argv)


@pytest.fixture(scope="module")
def paper_runs(tmp_path_factory):
    d = tmp_path_factory.mktemp("paper")
    jobs = []
    i = 0
    for rpm in (900, 1400, 2200):
        for rate in ("0.16", "0.21", "0.26"):
            for side in ("left", "right"):
                name = f"paper:{rpm}:{rate}:{side}"
                jobs.append((name, str(d / f"paper_{rpm}_{rate}_{side}.csv"), i))
                i += 1
    with ProcessPoolExecutor(2) as ex:
        assert list(ex.map(_simulate, jobs)) == [0] * len(jobs)
    return sorted(p for _, p, _ in jobs)


def test_readme_paper_case(paper_runs, tmp_path, capsys):
    data = read_runs(paper_runs)
    with ProcessPoolExecutor(2) as ex:
        done = diagnose_passes(data, PlantReplay(), passes=6, executor=ex, progress=False)
    verdicts = [p.diagnosis.findings[0]["effect"] for p in done]
    first = done[0].diagnosis.findings[0]
    assert verdicts[0] == "priority_instability", verdicts
    assert first["parameters"]["frequency"] == pytest.approx(30.0, rel=0.01)
    assert first["parameters"]["amplitude"] == pytest.approx(0.25, rel=0.2)
    assert "pump_ripple" in verdicts[1:], verdicts
    # once the model has both, their levels are refitted together (not one at a time)
    assert "joint" in verdicts[2:], verdicts
    # the first pass's limit cycle explains the bulk of the residual: its verdict, with the
    # ripple as the rest beside it
    assert done[0].diagnosis.verdict == "effect", done[0].diagnosis.residual["explained"]
    assert done[0].diagnosis.residual["unexplained"], "the ripple is left after pass 1"
    last_d = done[-1].diagnosis
    # the joint refit also refits the limit cycle's frequency (30.02 Hz from the first pass's
    # periodogram, 30 in the data), so the final model leaves noise: the verdict is "none"
    assert last_d.verdict == "none", (verdicts, last_d.residual["unexplained"])
    last = done[-1]
    final = extended_params(last.diagnosis, last.replay)
    assert final["effects.pump_ripple_teeth"] == 11
    assert final["effects.pump_ripple"] == pytest.approx(0.2, rel=0.05)
    assert final["effects.priority_instability"] == pytest.approx(0.25, rel=0.05)
    assert final["effects.priority_instability_frequency"] == pytest.approx(30.0, abs=2e-3)
    # held-out runs (never fitted), scored as the study did: up to the end of the power ramp
    held = [r for r in data if r.name in set(done[0].diagnosis.held)]
    assert len(held) == 6
    nominal, _ = validate_runs(held, PlantReplay(), window="to-peak")
    extended, _ = validate_runs(held, PlantReplay(final), window="to-peak")
    mape_nom = [r["channels"]["hydraulic_power"]["mape_pct"] for r in nominal["runs"]]
    mape_ext = [r["channels"]["hydraulic_power"]["mape_pct"] for r in extended["runs"]]
    r2_ext = [r["channels"]["hydraulic_power"]["r2"] for r in extended["runs"]]
    assert max(mape_nom) > STUDY_BEST_MAPE, mape_nom  # the nominal model misses the fluctuation
    assert max(mape_ext) < STUDY_BEST_MAPE, mape_ext
    assert all(b < 0.5 * a for a, b in zip(mape_nom, mape_ext, strict=True)), (mape_nom, mape_ext)
    assert min(r2_ext) > 0.986, r2_ext  # the study's lowest R^2
    # the written model file is what `validate --model` scores the same way
    model = tmp_path / "extended.toml"
    write_model_file(model, last.diagnosis, last.replay)
    assert load_params(model)["effects.pump_ripple"] == pytest.approx(final["effects.pump_ripple"])
    capsys.readouterr()
    files = [p for p in paper_runs if any(p.endswith(f"{h.name}.csv") for h in held)]
    assert main(["validate", *files, "--window", "to-peak", "--model", str(model), "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    got = [r["channels"]["hydraulic_power"]["mape_pct"] for r in res["runs"]]
    assert np.allclose(sorted(got), sorted(mape_ext), rtol=1e-9), (got, mape_ext)
