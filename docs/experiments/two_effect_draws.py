"""Two hidden effects at once, more draws than the test makes.

``tests/tools/test_diagnose_passes.py::test_two_hidden_effects_are_both_found`` draws 10 pairs from
one seed and requires 8 found. This script makes the same draws
(:func:`tools.diagnosis.hidden_effects.two_effect_draw`) from other seeds, diagnoses each pair in
passes from the nominal model and prints every outcome and the count. Run from the repository root
(about 4 min for 30 draws on 2 cores)::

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

from tools.diagnosis.hidden_effects import two_effect_draw


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="1,2,3")
    ap.add_argument("--draws", type=int, default=10)
    args = ap.parse_args()
    found = total = 0
    with tempfile.TemporaryDirectory() as tmp, ProcessPoolExecutor(2) as ex:
        for s in (int(x) for x in args.seeds.split(",")):
            rng = np.random.default_rng(s)  # the same sequence of draws as the test's
            for k in range(args.draws):
                hidden, chosen, ok = two_effect_draw(rng, Path(tmp) / f"s{s}_pair{k}", ex)
                found += ok
                total += 1
                print(f"seed {s} draw {k}: {'found' if ok else 'MISSED'} {hidden} -> {chosen}")
                sys.stdout.flush()
    print(f"both effects found in {found} of {total} draws")


if __name__ == "__main__":
    main()
