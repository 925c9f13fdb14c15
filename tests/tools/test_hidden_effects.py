"""Hidden-effect tests: switch one catalogue effect on in field-like runs, diagnose the files.

For every effect of ``plant.effects.CATALOGUE`` a seed the diagnosis never sees draws its
magnitude inside the catalogue's range (uniformly over the upper 70 % of the span on either
side of "off", where the effect is visible above the sensor noise; the pump's tooth count over
the catalogue's 7..20, above the 1 kHz DAQ's Nyquist frequency at 2200 rpm from 14 on; the
priority valve's limit-cycle frequency like any other parameter, over its 10-60 Hz range; an
interference's frequency in 10-2000 Hz where its alias is not at 0 or 500 Hz) and,
for sensor effects, the channel. ``ehpv simulate`` writes three noisy runs of the paper's test
matrix at oil temperatures of 30, 40 and 50 degC (a session warming up: a viscosity error is
only visible where the oil is still viscous) to CSV files; ``diagnose`` reads only those files
and always considers the full catalogue. Required: the top finding names the effect, its parameter
lies within the tolerance stated in ``TOLERANCE`` (relative; for sensor_gain relative to
gain - 1), and the held-out NRMSE drops by at least 30 %. With no effect hidden the verdict is
"none" in at least 19 of 20 seeds.
"""

from __future__ import annotations

import zlib
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import pytest

from plant.effects import CATALOGUE
from plant.sensors import apparent_frequency
from tools.diagnosis.hidden_effects import (
    CASES,
    TOLERANCE,
    draw,
    run_simulate,
    simulate_jobs,
    write_runs,
)
from tools.diagnosis.passes import diagnose_files

pytestmark = pytest.mark.slow

SECRET = 20261213  # base of the seeds that pick the hidden magnitudes; never passed on


@pytest.fixture(scope="module")
def pool():
    with ProcessPoolExecutor(max_workers=2) as ex:
        yield ex


@pytest.mark.parametrize("effect", list(CATALOGUE))
def test_hidden_effect_is_named_fitted_and_pays(effect, tmp_path, pool):
    seed = SECRET + zlib.crc32(effect.encode()) % 100_000
    hidden = draw(effect, seed)
    paths = write_runs(tmp_path, effect, hidden, seed, executor=pool)
    d = diagnose_files(paths, executor=pool, progress=False)
    assert set(d.considered) >= set(CATALOGUE)  # the full catalogue, every time
    top = d.findings[0]
    assert d.verdict == "effect", d.findings[:3]
    assert top["effect"] == effect, d.findings[:3]
    main_param = next(p.name for p in CATALOGUE[effect].params if p.name != "teeth")
    true, fit = hidden[main_param], top["parameters"][main_param]
    if effect == "sensor_gain":
        true, fit = true - 1.0, fit - 1.0
    assert fit == pytest.approx(true, rel=TOLERANCE[effect]), (hidden, top["parameters"])
    if CATALOGUE[effect].channels:
        assert top["parameters"]["channel"] == hidden["channel"]
    if effect == "pump_ripple":
        assert top["parameters"]["teeth"] == hidden["teeth"]
    if effect == "priority_instability":  # the frequency from the spectra, within 1 %
        assert top["parameters"]["frequency"] == pytest.approx(hidden["frequency"], rel=0.01)
    if effect == "sensor_hum":  # as the 1 kHz DAQ shows it (folded at 500 Hz)
        shown = apparent_frequency(hidden["frequency"], 1000.0)
        assert top["parameters"]["frequency"] == pytest.approx(shown, abs=0.05)
    before, after = top["heldout"]["before"]["nrmse"], top["heldout"]["after"]["nrmse"]
    assert after <= 0.7 * before, top["heldout"]
    assert top["delta_bic"] < -10


def test_no_effect_hidden_gives_none(tmp_path, pool):
    jobs = []
    for k in range(20):
        sub = tmp_path / f"seed{k}"
        sub.mkdir()
        jobs.append(simulate_jobs(sub, None, {}, SECRET + k))
    paths = list(pool.map(run_simulate, [a for seed in jobs for a in seed]))
    verdicts = []
    for k, seed in enumerate(jobs):
        runs = paths[k * len(seed) : (k + 1) * len(seed)]
        d = diagnose_files(runs, executor=pool, progress=False)
        verdicts.append(d.verdict)  # no effect named, and nothing left unexplained
    assert sum(v == "none" for v in verdicts) >= 19, verdicts


def test_files_carry_no_effect_metadata(tmp_path):
    a = tmp_path / "a"
    b = tmp_path / "b"
    a.mkdir()
    b.mkdir()
    with_eff = write_runs(a, "leakage", {"coefficient": 3.0}, 1, cases=CASES[:1])[0]
    without = write_runs(b, None, {}, 1, cases=CASES[:1])[0]
    ta, tb = Path(with_eff).read_text(), Path(without).read_text()
    assert ta.splitlines()[0] == tb.splitlines()[0]  # the same channel header
    assert len(ta.splitlines()) == len(tb.splitlines())
    for word in [*CATALOGUE, "coefficient", "effect", "seed"]:
        assert word not in ta


def test_a_study_run_is_the_run_the_command_writes(tmp_path):
    """A study's run (the engine) and its ``ehpv simulate`` command line write the same file."""
    from tools.cli import main

    job = simulate_jobs(tmp_path, "delay", {"time": 0.03}, 7, cases=CASES[:1])[0]
    mine = Path(run_simulate(job))
    argv = job.argv()
    argv[argv.index("--out") + 1] = str(tmp_path / "cli.csv")
    assert main(argv) == 0
    assert (tmp_path / "cli.csv").read_bytes() == mine.read_bytes()
