"""The pump ripple where the DAQ folds it: tooth frequencies above the 1 kHz DAQ's Nyquist
frequency are found at their alias, with the tooth count exact.

The paper's runs 1400/0.21 left, 2200/0.26 right (held out), 900/0.16 left and 2200/0.21 left,
3 s each, with ``pump_ripple:amplitude=0.2`` and 16 or 19 teeth: at 2200 rpm the tooth
frequency is 587 or 697 Hz, recorded at 413 or 303 Hz. Required: the verdict names the ripple
with the tooth count, the amplitude within 25 % and the held-out NRMSE over the channels it
changes down by at least 30 % (``docs/experiments/residual_cases.py`` makes the full-length
runs for 7, 10, 13, 16 and 19 teeth).
"""

from __future__ import annotations

from concurrent.futures import ProcessPoolExecutor

import pytest

from plant.sensors import apparent_frequency
from tools.diagnosis.hidden_effects import SimulateJob, run_simulate
from tools.diagnosis.passes import diagnose_files

pytestmark = pytest.mark.slow

RUNS = [
    "paper:1400:0.21:left",
    "paper:2200:0.26:right",
    "paper:900:0.16:left",
    "paper:2200:0.21:left",
]


@pytest.mark.parametrize("teeth", [16, 19])
def test_ripple_above_nyquist_is_found_with_its_tooth_count(teeth, tmp_path):
    tooth_hz = teeth * 2200 / 60  # at 2200 rpm: above the 1 kHz DAQ's Nyquist frequency
    assert tooth_hz > 500.0 and apparent_frequency(tooth_hz, 1000.0) < 500.0
    effect = (f"pump_ripple:amplitude=0.2,teeth={teeth}",)
    jobs = [
        SimulateJob(sc, str(tmp_path / f"run{seed}.csv"), seed, duration=3.0, effects=effect)
        for seed, sc in enumerate(RUNS)
    ]
    with ProcessPoolExecutor(2) as ex:
        paths = list(ex.map(run_simulate, jobs))  # the runs side by side
        d = diagnose_files(paths, executor=ex, progress=False)
    top = d.findings[0]
    assert d.verdict == "effect" and top["effect"] == "pump_ripple", d.findings[:3]
    assert top["parameters"]["teeth"] == teeth and isinstance(top["parameters"]["teeth"], int)
    assert top["parameters"]["amplitude"] == pytest.approx(0.2, rel=0.25), top["parameters"]
    assert top["heldout"]["after"]["nrmse"] <= 0.7 * top["heldout"]["before"]["nrmse"]
