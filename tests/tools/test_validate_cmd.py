"""ehpv validate: replay with measured inputs, the study's metrics per channel, the figures."""

import json

import pytest

from tools.cli import main


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    d = tmp_path_factory.mktemp("val")
    out = {}
    for name, extra in [
        ("clean", ["--noise", "none"]),
        ("ripple", ["--effect", "pump_ripple:amplitude=0.25"]),
    ]:
        p = d / f"{name}.csv"
        argv = ["simulate", "--scenario", "paper:900:0.16:left", "--duration", "3", "--seed", "2"]
        assert main([*argv, *extra, "--out", str(p)]) == 0
        out[name] = p
    return out


def test_clean_run_replays_exactly(runs, capsys):
    capsys.readouterr()
    assert main(["validate", str(runs["clean"]), "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    hp = res["runs"][0]["channels"]["hydraulic_power"]
    assert hp["mape_pct"] < 1e-3 and hp["r2"] > 0.999999
    assert hp["slope"] == pytest.approx(1.0, abs=1e-6)
    assert set(hp) >= {
        "mape_pct",
        "rmse",
        "nrmse",
        "r2",
        "slope",
        "intercept",
        "t_stat",
        "t_p",
        "u_stat",
        "u_p",
    }


def test_missed_ripple_shows_in_metrics_and_report(runs, tmp_path, capsys):
    rep = tmp_path / "rep"
    assert main(["validate", str(runs["ripple"]), str(runs["clean"]), "--report", str(rep)]) == 0
    text = capsys.readouterr().out
    assert "hydraulic power over 2 runs" in text
    res = json.loads((rep / "validate.json").read_text())
    mape = [r["channels"]["hydraulic_power"]["mape_pct"] for r in res["runs"]]
    assert mape[0] > 1.0 > mape[1]
    assert (rep / "identity_hydraulic_power.png").stat().st_size > 1000
    assert (rep / "ripple_time.png").exists() and (rep / "clean_time.png").exists()
    assert main(["validate", str(runs["clean"]), "--report", str(rep)]) == 2  # not empty


def test_to_peak_window_scores_the_power_ramp_only(runs, capsys):
    capsys.readouterr()
    assert main(["validate", str(runs["ripple"]), "--json", "--window", "to-peak"]) == 0
    win = json.loads(capsys.readouterr().out)["runs"][0]
    assert main(["validate", str(runs["ripple"]), "--json"]) == 0
    full = json.loads(capsys.readouterr().out)["runs"][0]
    assert win["window"] == "to-peak" and full["window"] == "record"
    # 16 deg at 0.16 rad/s: the ramp ends 0.5 + 1.75 s into the 3 s record
    assert win["scored_s"] == pytest.approx(2.25, abs=0.1)
    assert full["scored_s"] == pytest.approx(3.0, abs=1e-6)
    # the hold after the ramp (small power, large percentage errors) is left out
    mw = win["channels"]["hydraulic_power"]["mape_pct"]
    assert mw < full["channels"]["hydraulic_power"]["mape_pct"]


def test_user_errors_are_one_line(tmp_path, capsys):
    assert main(["validate", str(tmp_path / "none.csv")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "no such file" in err
