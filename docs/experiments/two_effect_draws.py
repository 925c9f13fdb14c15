"""Two hidden effects at once, more draws than the test makes.

``tests/test_diagnose_passes.py::test_two_hidden_effects_are_both_found`` draws 10 pairs from
one seed and requires 8 found. This script makes the same draws from other seeds, diagnoses each
pair in passes from the nominal model and prints every outcome and the count. Run from the
repository root (about 4 min for 30 draws on 2 cores)::

    python docs/experiments/two_effect_draws.py [--seeds 1,2,3] [--draws 10]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from plant.effects import CATALOGUE
from tests.test_diagnose_passes import _found
from tests.test_hidden_effects import CASES, DURATION, draw
from tools.cli import main as cli
from tools.datafiles import read_runs
from tools.diagnose_cmd import diagnose_passes, extended_params
from tools.simulate import PlantReplay


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="1,2,3")
    ap.add_argument("--draws", type=int, default=10)
    args = ap.parse_args()
    names = sorted(CATALOGUE)
    found = total = 0
    with tempfile.TemporaryDirectory() as tmp, ProcessPoolExecutor(2) as ex:
        for s in (int(x) for x in args.seeds.split(",")):
            rng = np.random.default_rng(s)  # the same sequence of draws as the test's
            for k in range(args.draws):
                a, b = (str(x) for x in rng.choice(names, 2, replace=False))
                seed = int(rng.integers(1_000_000))
                hidden = {a: draw(a, seed), b: draw(b, seed + 1)}
                paths = []
                for i, (scenario, oil_c) in enumerate(CASES):
                    path = str(Path(tmp) / f"s{s}_pair{k}_run{i}.csv")
                    argv = ["simulate", "--scenario", scenario, "--seed", str(seed * 10 + i)]
                    argv += ["--duration", str(DURATION), "--oil-temp", str(oil_c), "--out", path]
                    for e, v in hidden.items():
                        argv += ["--effect", e + ":" + ",".join(f"{q}={x}" for q, x in v.items())]
                    assert cli(argv) == 0
                    paths.append(path)
                done = diagnose_passes(
                    read_runs(paths), PlantReplay(), passes=6, executor=ex, progress=False
                )
                last = done[-1]
                ok = _found(hidden, extended_params(last.diagnosis, last.replay))
                chosen = [
                    p.diagnosis.best.candidate.key if p.diagnosis.best else "none" for p in done
                ]
                found += ok
                total += 1
                print(f"seed {s} draw {k}: {'found' if ok else 'MISSED'} {hidden} -> {chosen}")
                sys.stdout.flush()
    print(f"both effects found in {found} of {total} draws")


if __name__ == "__main__":
    main()
