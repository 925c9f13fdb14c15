"""The residual account's cases on the paper's runs: sensor effects applied to the files by hand,
the pump ripple over its range of teeth, and an effect outside the catalogue.

Six no-effect runs of the paper's test (1400/0.21 left, 2200/0.26 right, 900/0.16 left,
2200/0.21 left, 1400/0.26 right, 900/0.21 right; seeds 0 to 5) are written by ``ehpv simulate``
and then changed by the few lines of numpy below, outside the project, as a user would change
a measurement: a first-order lag of 15 ms on ``pressure_a``, a 50 Hz hum of 0.6 L/min on
``flow_a``, a drift of ``pressure_b`` by 1.5 bar over each run, and (not in the catalogue) the
spool LVDT reading 4 % high. Each set is diagnosed by ``ehpv diagnose --json`` (one pass) and
its verdict, the selected effect, its parameters and the held-out NRMSE over every fitted
channel (nominal -> selected model) are printed against the clean files' own. Then the first
four runs are simulated with ``pump_ripple:amplitude=0.2,teeth=Z`` for Z = 7, 10, 13, 16, 19 and
diagnosed the same way. Run from the repository root (about 6 min on 2 shared cores)::

    python docs/experiments/residual_cases.py [--cases clean,lag,hum,drift,lvdt,ripple]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
RUNS = [
    "paper:1400:0.21:left",
    "paper:2200:0.26:right",
    "paper:900:0.16:left",
    "paper:2200:0.21:left",
    "paper:1400:0.26:right",
    "paper:900:0.21:right",
]
TEETH = (7, 10, 13, 16, 19)


def ehpv(*args: str) -> str:
    """One ``ehpv`` command of this tree; its standard output."""
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    cmd = [sys.executable, "-m", "tools", *args]
    return subprocess.run(cmd, cwd=ROOT, env=env, check=True, capture_output=True, text=True).stdout


def simulate(folder: Path, scenarios, effect: str | None = None) -> list[Path]:
    folder.mkdir(parents=True, exist_ok=True)
    out = []
    for seed, sc in enumerate(scenarios):
        path = folder / (sc.replace(":", "_") + ".csv")
        args = ["simulate", "--scenario", sc, "--seed", str(seed), "--out", str(path)]
        ehpv(*args, *(["--effect", effect] if effect else []))
        out.append(path)
    return out


def changed(paths, folder: Path, channel: str, change) -> list[Path]:
    """Copies of the CSV files with ``change(x, t)`` applied to one column (engineering units)."""
    folder.mkdir(parents=True, exist_ok=True)
    out = []
    for p in paths:
        lines = p.read_text().splitlines()
        head = lines[0].split(",")
        data = np.loadtxt(lines[1:], delimiter=",")
        k = next(i for i, h in enumerate(head) if h.split(" ")[0] == channel)
        data[:, k] = change(data[:, k], data[:, 0])
        q = folder / p.name
        np.savetxt(q, data, delimiter=",", header=",".join(head), comments="", fmt="%.6g")
        out.append(q)
    return out


def lag(tau: float):
    def f(x, t):
        a = 1.0 - math.exp(-(t[1] - t[0]) / tau)
        y = x.copy()
        for k in range(1, len(x)):
            y[k] = y[k - 1] + a * (x[k] - y[k - 1])
        return y

    return f


def hum(amplitude: float, freq: float, phase: float):
    return lambda x, t: x + amplitude * np.sin(2 * math.pi * freq * (t - t[0]) + phase)


def drift(total: float):
    return lambda x, t: x + total * (t - t[0]) / (t[-1] - t[0])


def diagnose(paths) -> dict:
    return json.loads(ehpv("diagnose", *map(str, paths), "--json"))


def line(name: str, res: dict, clean: float | None) -> str:
    o = res["overall"]
    top = res["findings"][0]
    par = ", ".join(
        f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in top["parameters"].items()
    )
    txt = (
        f"{name}: verdict {res['verdict']}, effect {res['effect']} ({par}), explained share "
        f"{res['explained'].get('share', float('nan')):.3f}; held-out NRMSE every channel "
        f"{o['before']['nrmse']:.4f} -> {o['after']['nrmse']:.4f}"
    )
    if clean:
        txt += f" ({o['after']['nrmse'] / clean:.2f} x clean)"
    h = top["heldout"]
    txt += f"; over its channels {h['before']['nrmse']:.4f} -> {h['after']['nrmse']:.4f}"
    for u in res["unexplained"]:
        txt += f"\n    unexplained: {u['looks_like']}"
    return txt


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", default="clean,lag,hum,drift,lvdt,ripple")
    cases = ap.parse_args().cases.split(",")
    with tempfile.TemporaryDirectory() as tmp:
        base = simulate(Path(tmp) / "clean", RUNS)
        res = diagnose(base)
        clean = res["overall"]["before"]["nrmse"]
        if "clean" in cases:
            print(line("clean", res, None), flush=True)
        rows = {
            "lag": ("pressure_a", lag(0.015)),
            "hum": ("flow_a", hum(0.6, 50.0, 1.0)),
            "drift": ("pressure_b", drift(1.5)),
            "lvdt": ("spool_position", lambda x, t: 1.04 * x),
        }
        for name, (channel, change) in rows.items():
            if name in cases:
                paths = changed(base, Path(tmp) / name, channel, change)
                print(line(f"{name} on {channel}", diagnose(paths), clean), flush=True)
        if "ripple" in cases:
            for z in TEETH:
                eff = f"pump_ripple:amplitude=0.2,teeth={z}"
                paths = simulate(Path(tmp) / f"teeth{z}", RUNS[:4], eff)
                print(line(f"pump_ripple teeth {z}", diagnose(paths), None), flush=True)


if __name__ == "__main__":
    main()
