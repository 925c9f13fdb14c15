"""ehpv diagnose end to end on files, its JSON, the model file, the Dask executor, and the
effect catalogue it considers (ehpv effects)."""

import json

import pytest

from plant.params import load_params
from tests.helpers import ToyReplay, toy_runs
from tools.cli import main
from tools.diagnosis.engine import diagnose
from tools.diagnosis.passes import make_executor

KEYS = {
    "baseline",
    "verdict",
    "effect",
    "partial",
    "explained",
    "unexplained",
    "residual",
    "findings",
    "model_file",
    "base_model",
    "passes",
    "overall",
    "inputs",
}


@pytest.mark.slow
def test_diagnose_files_json_model_and_report(tmp_path, capsys):
    paths = []
    for i, sc in enumerate(["paper:900:0.16:left", "paper:1400:0.21:right"]):
        p = tmp_path / f"r{i}.csv"
        argv = ["simulate", "--scenario", sc, "--duration", "3", "--seed", str(i)]
        argv += ["--effect", "sensor_offset:channel=pressure_b,offset=3.0", "--out", str(p)]
        assert main(argv) == 0
        paths.append(str(p))
    model = tmp_path / "extended.toml"
    rep = tmp_path / "rep"
    capsys.readouterr()
    argv = ["diagnose", *paths, "--json", "--out-model", str(model), "--report", str(rep)]
    assert main([*argv, "--workers", "2"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert set(res) == KEYS
    assert set(res["baseline"]) == {"nrmse", "mape_pct"}
    assert res["verdict"] == "effect"
    top = res["findings"][0]
    assert set(top) == {"effect", "parameters", "evidence", "delta_bic", "heldout"}
    assert set(top["heldout"]) == {"before", "after"}
    assert top["effect"] == "sensor_offset" and top["parameters"]["channel"] == "pressure_b"
    assert top["parameters"]["offset"] == pytest.approx(3.0, rel=0.05)
    assert any(f["effect"] == "none" for f in res["findings"])
    assert res["model_file"] == str(model)
    p = load_params(model)
    assert p.file_value("effects.sensor_offset_pressure_b") == pytest.approx(3.0, rel=0.05)
    assert (rep / "diagnose.json").exists() and (rep / "signatures.json").exists()
    assert main([*argv[:-4], "--out-model", str(model)]) == 2  # never overwrites


def test_dask_local_cluster_gives_the_same_answer():
    from distributed import LocalCluster

    from tools.diagnosis.engine import NONE

    runs = toy_runs(ToyReplay().candidates()[0], {"delay": 25.0}, seed=4)
    ref = diagnose(runs, ToyReplay(), progress=False)
    with (
        LocalCluster(
            n_workers=1, threads_per_worker=2, processes=False, dashboard_address=None
        ) as lc,
        make_executor(lc.scheduler_address) as ex,
    ):
        got = diagnose(runs, ToyReplay(), executor=ex, progress=False)
    assert [f["effect"] for f in got.findings] == [f["effect"] for f in ref.findings]
    assert got.findings[0]["parameters"] == pytest.approx(ref.findings[0]["parameters"])
    assert NONE.effect == "none"


def test_bad_scheduler_is_a_user_error(tmp_path, capsys):
    from dbc.errors import ConfigError

    with pytest.raises(ConfigError, match="--workers -1"), make_executor(None, -1):
        pass


# ehpv effects: the catalogue the diagnosis always considers

NAMES = {"delay", "deadband", "hysteresis", "pump_ripple", "leakage", "oil_temperature", "air",
         "steering_load", "sensor_offset", "sensor_gain"}  # fmt: skip


def test_effects_json(capsys):
    assert main(["effects", "--json"]) == 0
    cat = json.loads(capsys.readouterr().out)
    assert {e["name"] for e in cat} >= NAMES
    for e in cat:
        assert e["signature"] and e["parameters"]
        for p in e["parameters"]:
            assert set(p) == {"name", "unit", "min", "max"} and p["min"] < p["max"]


def test_effects_text(capsys):
    assert main(["effects"]) == 0
    assert "pump_ripple" in capsys.readouterr().out
