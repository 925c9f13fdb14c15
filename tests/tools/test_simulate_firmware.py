"""Field-like records from the firmware closed loop (``ehpv simulate --controller firmware``).

The firmware model (SASA fusion, angle loop, LVDT spool loop, cut-off logic) steers the
stepwise plant over the virtual CAN buses; the DAQ record goes through the same sensor model as
the tracker's runs. Checked: the record is bit-reproducible from its seed and replays through
the batch plant to the sensor noise; without an effect the diagnosis says "none"; every
catalogue effect hidden in such records (magnitude, and channel for sensors, from a seed the
diagnosis never sees) is named and fitted within the single-effect tolerance; a record in which
the firmware trips (the cut-off valve closes, which the channel schema cannot carry) is refused.
"""

from __future__ import annotations

from concurrent.futures import ProcessPoolExecutor

import numpy as np
import pytest

from plant.effects import CATALOGUE
from plant.params import load_params
from tools.cli import main
from tools.cosim.field_runs import firmware_field_run, parse_scenario
from tools.diagnosis import hidden_effects as single
from tools.diagnosis.engine import NONE
from tools.diagnosis.hidden_effects import TOLERANCE, draw
from tools.diagnosis.passes import diagnose_files
from tools.diagnosis.replay import PlantReplay
from tools.diagnosis.validation import validate_runs

SECRET = 881  # base of the seeds of the hidden magnitudes; never passed on
DELAY_MAX = 0.04  # s: a longer command delay trips the firmware's spool-tracking monitor


def write_runs(tmp_path, effect: str | None, values: dict, seed: int, pool) -> list[str]:
    return single.write_runs(tmp_path, effect, values, seed, controller="firmware", executor=pool)


@pytest.fixture(scope="module")
def pool():
    with ProcessPoolExecutor(2) as ex:
        yield ex


def test_record_is_reproducible_and_replays_to_the_noise():
    case = parse_scenario("paper:1400:0.21:left")
    a = firmware_field_run(case, seed=5, duration=3.0)
    b = firmware_field_run(case, seed=5, duration=3.0)
    c = firmware_field_run(case, seed=6, duration=3.0)
    for k in a.data:
        assert np.array_equal(a.data[k], b.data[k]), k
    assert not np.array_equal(a.data["pressure_a"], c.data["pressure_a"])
    assert np.max(np.abs(a.data["spool_command"])) > 2e-4  # the firmware steered
    res, _ = validate_runs([a], PlantReplay())
    hp = res["runs"][0]["channels"]["hydraulic_power"]
    assert hp["nrmse"] < 0.03 and hp["r2"] > 0.998, hp
    # the replay's residual is the sensor noise: flows within 1.5 sigma rms
    sim = PlantReplay().simulate(a, NONE, {})
    sigma = load_params()["sensors.flow_noise"]  # flow sensor noise [m^3/s]
    r = a.data["flow_a"] - sim["flow_a"]
    assert np.sqrt(np.mean(r**2)) < 1.5 * sigma


PRESSURES = ("pressure_a", "pressure_b")


def test_noise_free_record_replays_with_its_cutoff_command():
    """The firmware opens the cut-off valve and drives the spool in the same cycle, 21 ms in,
    while the valve is still opening; a replay that took the valve as open from the start let
    oil through it and left the hold's pressures off by up to 3 sigma at 2200 rpm (0.86 sigma
    rms on pressure_b over this record). With the record's cut-off command the replay is within
    a third of the sensor noise (what is left is the drive held over each millisecond by the
    stepwise plant, which the batch replay interpolates)."""
    case = parse_scenario("paper:2200:0.26:left")
    run = firmware_field_run(case, seed=9822, duration=4.0, oil_temp_c=50.0, noise=False)
    assert run["cutoff_open"][0] == 0.0 and run["cutoff_open"][-1] == 1.0
    sigma = load_params()["sensors.pressure_noise"]

    def rms_over_noise(r) -> float:
        sim = PlantReplay().simulate(r, NONE, {})
        return max(float(np.sqrt(np.mean((r[c] - sim[c]) ** 2))) / sigma for c in PRESSURES)

    assert rms_over_noise(run) < 0.35
    del run.data["cutoff_open"]  # the valve taken as open throughout
    assert rms_over_noise(run) > 0.7


def test_no_effect_gives_none(tmp_path, pool):
    verdicts = []
    for k in range(3):
        sub = tmp_path / f"seed{k}"
        sub.mkdir()
        d = diagnose_files(
            write_runs(sub, None, {}, SECRET + 100 + k, pool), executor=pool, progress=False
        )
        verdicts.append(d.verdict)
    assert verdicts == ["none"] * 3, verdicts


# the sensor dynamics (lag, drift, hum) act in the DAQ model that both recorders share, after the
# plant: tests/tools/test_hidden_effects.py covers them; the seeds of the others stay as they were
DAQ_DYNAMICS = ("sensor_drift", "sensor_hum", "sensor_lag")


@pytest.mark.slow
@pytest.mark.parametrize("effect", [e for e in sorted(CATALOGUE) if e not in DAQ_DYNAMICS])
def test_hidden_effect_in_firmware_records(effect, tmp_path, pool):
    seed = SECRET + [e for e in sorted(CATALOGUE) if e not in DAQ_DYNAMICS].index(effect)
    hidden = draw(effect, seed)
    if effect == "delay":
        hidden["time"] = float(np.random.default_rng(seed).uniform(0.3, 1.0) * DELAY_MAX)
    paths = write_runs(tmp_path, effect, hidden, seed, pool)
    d = diagnose_files(paths, executor=pool, progress=False)
    top = d.findings[0]
    assert d.verdict == "effect" and top["effect"] == effect, d.findings[:3]
    for name, want in hidden.items():
        got = top["parameters"][name]
        if name in ("channel", "teeth"):
            assert got == want, (name, got, want)
        elif name == "frequency":
            assert got == pytest.approx(want, rel=0.01)
        elif effect == "sensor_gain":
            assert abs(got - want) <= TOLERANCE[effect] * abs(want - 1.0), (got, want)
        else:
            assert got == pytest.approx(want, rel=TOLERANCE[effect]), (name, got, want)
    before, after = top["heldout"]["before"]["nrmse"], top["heldout"]["after"]["nrmse"]
    assert after <= 0.7 * before, top["heldout"]


def test_a_run_in_which_the_firmware_trips_is_refused(tmp_path, capsys):
    out = tmp_path / "trip.csv"
    argv = ["simulate", "--scenario", "paper:1400:0.21:right", "--controller", "firmware"]
    argv += ["--effect", "delay:time=0.15", "--out", str(out)]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "closed the cut-off valve" in err and "SPOOL_TRACKING" in err, err
    assert not out.exists()
