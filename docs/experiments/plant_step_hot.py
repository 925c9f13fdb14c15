"""The plant's 1 ms step in its own process: ``PlantNode.step`` timed call by call.

Builds the paper case's nodes as the HIL does (``paper_1400_021_left``), steps the plant alone
``--steps`` times (no commands arrive: the drive stays 0, every step after the first takes the
compiled way) back to back or with ``--pause-us`` of sleep and spin before each step, and prints
p50/p90/p99 [us] of the step, the first 1000 steps left out. Run it with one tree and another
in turn (``PYTHONPATH``) to compare two versions of the step:

    PYTHONPATH=. python docs/experiments/plant_step_hot.py [--steps 20000] [--pause-us 0]

On the 2-core development machine, 25 December, three alternating pairs of 20000 steps back to
back, p50 before/after the state array of the compiled step: 68112d0 against 7878378 at 13:55
UTC 7.9/6.8, 7.8/6.6, 7.7/6.7 us (an earlier form of this script); against 0040e06 at 15:30 UTC
9.3/7.8, 9.1/8.0, 9.2/8.2 us.
"""

from __future__ import annotations

import argparse

import numpy as np
from call_cost import time_calls  # this folder's: the scripts run from it

from tools.hil import nodes as hil_nodes
from tools.hil import run as hil


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--steps", type=int, default=20000)
    ap.add_argument("--pause-us", type=float, default=0.0)
    args = ap.parse_args()
    sc = hil_nodes.load_hil_scenario("paper_1400_021_left", args.steps * 1e-3 + 1.0)
    hil.warm_up_plant(sc)
    node = hil_nodes.build_nodes(sc)["plant_node"]
    took = time_calls(lambda k: node.step(k * 1e-3), args.steps, args.pause_us * 1e-6)
    q = np.percentile(took[1000:], [50, 90, 99])
    print(f"PlantNode.step p50/p90/p99 {q[0]:.1f}/{q[1]:.1f}/{q[2]:.1f} us ({args.steps} steps)")


if __name__ == "__main__":
    main()
