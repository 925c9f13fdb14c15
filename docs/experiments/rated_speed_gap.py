"""Rated-speed gap: can a bounded fluctuation lift the nominal MAPE into the study's range?

The paper case's 2200 rpm runs score 3.4 to 5.7 % (hydraulic power, up to the end of the ramp)
against the study's 7.45 to 9.79 %: the priority valve is on its full stroke there, so its limit
cycle cannot act. This script tries two further fluctuation sources that do act at full stroke,
each at levels up to its physical bound, and reports what the nominal model then scores:

- ``ef``: the EF back pressure of the priority valve (3 bar, the open-centre tractor circuit)
  swings by +-A bar. Bounded by the line's own 3 bar mean: a larger swing would take the line
  below the tank pressure.
- ``load``: the steering load swings by +-A of itself (stick-slip of the stationary tyres on the
  urethane, the mechanical steering structure the study left out).

Both ride on the limit cycle's phase state at 0.77 times its frequency (23 Hz, the cylinder on
its oil column). They are not ehpv effects: a patch (``rated_speed_gap.patch``) adds them, as two
catalogue effects (``ef_swing``, ``load_swing``: their entries and their terms in the circuit,
the two files any effect takes), to a throw-away worktree of the current commit, and the runs
switch them on with ``ehpv simulate --effect``; the nominal model that scores the runs is the
unpatched one. Run from the repository root (about 3 min on 2 cores)::

    python docs/experiments/rated_speed_gap.py [--out out/gap] [--speeds 2200]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent.parent
RATES = ("0.16", "0.21", "0.26")
DIRS = ("left", "right")
LEVELS = {"none": [0.0], "ef": [1.0, 2.0, 3.0], "load": [0.05, 0.1]}
EFFECT = {"ef": "ef_swing", "load": "load_swing"}  # the patch's catalogue effects
RANGE = (7.45, 9.79)


def _worktree(tmp: Path) -> Path:
    wt = tmp / "wt"
    subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", str(wt)], check=True)
    subprocess.run(["git", "-C", str(wt), "apply", str(HERE / "rated_speed_gap.patch")], check=True)
    return wt


def _simulate(
    wt: Path, env: dict, extra: list[str], rpm: str, rate: str, d: str, seed: int, out: Path
) -> None:
    cmd = [
        sys.executable,
        "-m",
        "tools",
        "simulate",
        "--scenario",
        f"paper:{rpm}:{rate}:{d}",
        "--effect",
        "pump_ripple:amplitude=0.2,teeth=11",
        "--effect",
        "priority_instability:amplitude=0.25,frequency=30",
        "--seed",
        str(seed),
        "--out",
        str(out),
        *extra,
    ]
    subprocess.run(cmd, cwd=wt, env=env, check=True, stdout=subprocess.DEVNULL)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="out/gap", type=Path)
    ap.add_argument("--speeds", default="900,1400,2200")
    args = ap.parse_args()
    speeds = args.speeds.split(",")
    # the README's seeds: one per run of the full matrix, in its loop order
    matrix = [(r, q, d) for r in ("900", "1400", "2200") for q in RATES for d in DIRS]
    seeds = {m: i for i, m in enumerate(matrix)}
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        wt = _worktree(Path(tmp))
        try:
            for mech, levels in LEVELS.items():
                for level in levels:
                    tag = f"{mech}_{level:g}"
                    folder = (args.out / tag).resolve()
                    folder.mkdir(parents=True, exist_ok=True)
                    # the patched kernels compile into a cache of their own
                    env = dict(os.environ, PYTHONPATH=str(wt))
                    env["NUMBA_CACHE_DIR"] = str(Path(tmp) / "numba")
                    extra = []
                    if mech in EFFECT:
                        extra = ["--effect", f"{EFFECT[mech]}:amplitude={level}"]
                    jobs = [m for m in matrix if m[0] in speeds]
                    with ThreadPoolExecutor(2) as ex:
                        list(
                            ex.map(
                                lambda m, env=env, folder=folder, extra=extra: _simulate(
                                    wt,
                                    env,
                                    extra,
                                    *m,
                                    seeds[m],
                                    folder / f"paper_{'_'.join(m)}.csv",
                                ),
                                jobs,
                            )
                        )
                    files = sorted(str(p) for p in folder.glob("paper_*.csv"))
                    cmd = [sys.executable, "-m", "tools", "validate", *files, "--window", "to-peak"]
                    res = subprocess.run(
                        [*cmd, "--json"],
                        cwd=ROOT,
                        check=True,
                        capture_output=True,
                        text=True,
                    )
                    for run in json.loads(res.stdout)["runs"]:
                        hp = run["channels"]["hydraulic_power"]
                        rows.append((tag, run["name"], hp["mape_pct"], hp["r2"]))
        finally:
            subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(wt)])
    print(f"{'source':10s} {'run':26s} {'MAPE %':>7s} {'R^2':>6s}")
    for tag, name, mape, r2 in rows:
        mark = "  in range" if RANGE[0] <= mape <= RANGE[1] else ""
        print(f"{tag:10s} {name:26s} {mape:7.2f} {r2:6.3f}{mark}")


if __name__ == "__main__":
    main()
