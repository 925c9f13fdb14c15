"""Effects applied to the data files after ``ehpv simulate``, outside the generator, and effects
outside the catalogue: the diagnosis must name the first and leave the second ``unexplained``
on the right channel, never under a catalogue name.

Three no-effect runs of the paper's test are written once by ``ehpv simulate`` (those of
``tests/tools/test_hidden_effects``); each case
changes copies of the CSV files here, on a channel and with a size drawn from a seed the
diagnosis never sees (gain, offset, lag, drift and hum on a hose channel; an offset of a
wheel-angle sensor and a gain error of the spool LVDT, which the catalogue does not have).
"""

from __future__ import annotations

import math
import zlib
from concurrent.futures import ProcessPoolExecutor

import numpy as np
import pytest

from tools.data.datafiles import read_runs, write_run
from tools.diagnosis.hidden_effects import write_runs
from tools.diagnosis.passes import diagnose_files

pytestmark = pytest.mark.slow

SECRET = 20261217  # base of the seeds of the hidden channels and sizes; never passed on
HOSE = ("pressure_a", "pressure_b", "flow_a", "flow_b")
SI = {"pressure": 1e5, "flow": 1e-3 / 60.0}  # bar, L/min -> SI


@pytest.fixture(scope="module")
def pool():
    with ProcessPoolExecutor(max_workers=2) as ex:
        yield ex


@pytest.fixture(scope="module")
def clean(tmp_path_factory, pool):
    return write_runs(tmp_path_factory.mktemp("clean"), None, {}, 7, executor=pool)


def _unit(channel: str) -> float:
    return SI[channel.split("_")[0]]


def change(paths, tmp_path, kind: str, seed: int) -> dict:
    """Copies of ``paths`` with effect ``kind`` on a seeded channel and size; the truth."""
    rng = np.random.default_rng(seed)
    truth: dict = {"kind": kind}
    if kind in ("wheel_offset", "lvdt_gain"):
        ch = str(rng.choice(["wheel_angle_left", "wheel_angle_right"]))
        ch = ch if kind == "wheel_offset" else "spool_position"
    else:
        ch = str(rng.choice(HOSE))
    truth["channel"] = ch
    size = float(rng.uniform(0.5, 1.0))
    out = []
    for i, run in enumerate(read_runs(paths)):
        x = run.data[ch].copy()
        t = run.t
        if kind == "gain":
            truth["gain"] = 1.0 + 0.08 * size * rng.choice([-1, 1]) if i == 0 else truth["gain"]
            x = truth["gain"] * x
        elif kind == "offset":
            truth["offset"] = 3.0 * size if i == 0 else truth["offset"]
            x = x + truth["offset"] * _unit(ch)
        elif kind == "lag":
            truth["tau"] = 0.02 * size
            a = 1.0 - math.exp(-run.dt / truth["tau"])
            for k in range(1, len(x)):
                x[k] = x[k - 1] + a * (x[k] - x[k - 1])
        elif kind == "drift":
            truth["drift"] = 2.0 * size
            x = x + truth["drift"] * _unit(ch) * (t - t[0]) / (t[-1] - t[0])
        elif kind == "hum":
            truth["amplitude"], truth["frequency"] = 0.8 * size, 50.0 if seed % 2 else 60.0
            w = 2 * math.pi * truth["frequency"] * (t - t[0]) + rng.uniform(0, 2 * math.pi)
            x = x + truth["amplitude"] * _unit(ch) * np.sin(w)
        elif kind == "wheel_offset":
            truth["offset_deg"] = 0.6 * size
            x = x + math.radians(truth["offset_deg"])
        elif kind == "lvdt_gain":
            truth["gain"] = 1.0 + 0.05 * size
            x = truth["gain"] * x
        run.data[ch] = x
        path = tmp_path / f"run{i}.csv"
        write_run(run, path)
        out.append(str(path))
    truth["paths"] = out
    return truth


PARAM = {"gain": "gain", "offset": "offset", "lag": "tau", "drift": "drift", "hum": "amplitude"}
EFFECT = {k: f"sensor_{k}" for k in PARAM}


@pytest.mark.parametrize("kind", list(PARAM))
def test_effect_applied_to_the_files_is_named(kind, clean, tmp_path, pool):
    truth = change(clean, tmp_path, kind, SECRET + zlib.crc32(kind.encode()) % 1000)
    d = diagnose_files(truth["paths"], executor=pool, progress=False)
    top = d.findings[0]
    assert d.verdict == "effect", (d.findings[:2], d.residual["unexplained"])
    assert top["effect"] == EFFECT[kind], d.findings[:3]
    assert top["parameters"]["channel"] == truth["channel"]
    p = PARAM[kind]
    true, fit = truth[p], top["parameters"][p]
    if kind == "gain":
        true, fit = true - 1.0, fit - 1.0
    assert fit == pytest.approx(true, rel=0.1), (truth, top["parameters"])
    if kind == "hum":
        assert top["parameters"]["frequency"] == pytest.approx(truth["frequency"], abs=0.05)
    assert top["heldout"]["after"]["nrmse"] <= 0.7 * top["heldout"]["before"]["nrmse"]


@pytest.mark.parametrize("kind", ["wheel_offset", "lvdt_gain"])
def test_effect_outside_the_catalogue_is_unexplained_on_its_channel(kind, clean, tmp_path, pool):
    truth = change(clean, tmp_path, kind, SECRET + zlib.crc32(kind.encode()) % 1000)
    d = diagnose_files(truth["paths"], executor=pool, progress=False)
    assert d.verdict == "unexplained", d.findings[:3]
    assert d.best is None, d.findings[:3]  # never a wrong catalogue name
    rows = d.residual["unexplained"]
    assert [r["channels"] for r in rows] == [[truth["channel"]]], rows
    assert rows[0]["looks_like"].startswith(f"{truth['channel']} only"), rows
    shape = "offset-like" if kind == "wheel_offset" else "proportional"
    assert shape in rows[0]["looks_like"], rows
    js = d.to_json()
    assert js["unexplained"] == rows and js["effect"] is None and js["partial"] is None
