"""How much of the plant's step cost is its integrator's extra work, and when that comes.

The plant's 1 ms step advances the circuit by two BDF2 steps of 0.5 ms with a simplified Newton
iteration (plant.solve.integrator): the Jacobian is refreshed when convergence slows, and a step
whose Newton iteration fails even with a fresh Jacobian is retried with 2, 4, ... sub-steps.
Those steps cost many right-hand-side evaluations more than the usual two. This runs the HIL
scenario of ``ehpv bench hil`` in virtual time (the same nodes, the same frames; no sleep, no
second process) and, for every plant step, takes its wall time and the integrator's counters
(right-hand sides, Jacobians, failures) before and after, then prints:

- how many steps refreshed the Jacobian and how many had a Newton failure, and what they cost;
- the share of the costliest 1 % of steps that did either;
- the same by part of the run (the ramp of the paper case, the hold after it).

    python docs/experiments/plant_step_numerics.py [--duration 20] [--scenario NAME]
"""

from __future__ import annotations

import argparse
import itertools
import time

import numpy as np

from plant.solve.integrator import M_NFAIL, M_NJAC, M_NRHS
from tools.cosim import engine
from tools.hil import run as hil
from tools.hil.nodes import load_hil_scenario


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--scenario", default="paper_1400_021_left")
    a = ap.parse_args()
    sc = load_hil_scenario(a.scenario, a.duration)
    hil.warm_up_plant(sc)
    parts = engine.build(sc)
    node = parts["plant_node"]
    meta = node.plant._st["meta"]
    rows: list[tuple[float, float, float, float, float]] = []
    step, pc = node.step, time.perf_counter_ns

    def timed(t: float):
        r0, j0, f0 = meta[M_NRHS], meta[M_NJAC], meta[M_NFAIL]
        c0 = pc()
        out = step(t)
        c1 = pc()
        rows.append((t, (c1 - c0) / 1e3, meta[M_NRHS] - r0, meta[M_NJAC] - j0, meta[M_NFAIL] - f0))
        return out

    node.step = timed
    parts["executor"].run(sc.duration)
    x = np.array(rows)
    t, us, rhs, jac, fail = x.T
    refreshed, failed = jac > 0, fail > 0
    plain = ~refreshed & ~failed
    top = us >= np.percentile(us, 99)
    print(f"{a.scenario}, {sc.duration:g} s in virtual time: {len(x)} plant steps")
    print(
        f"  Jacobian refreshed in {refreshed.sum()} ({100 * refreshed.mean():.2f} %), Newton failed"
        f" in {failed.sum()} ({100 * failed.mean():.2f} %); right-hand sides a step p50 "
        f"{np.median(rhs):.0f}, mean {rhs.mean():.1f}, p99 {np.percentile(rhs, 99):.0f}, "
        f"p99.9 {np.percentile(rhs, 99.9):.0f}, max {rhs.max():.0f}; Jacobians {jac.sum():.0f}"
    )
    for name, sel in (("plain", plain), ("refreshed", refreshed & ~failed), ("failed", failed)):
        if sel.any():
            print(
                f"  {name:9s} steps: cost p50 {np.median(us[sel]):6.1f} p99 "
                f"{np.percentile(us[sel], 99):6.1f} max {us[sel].max():6.0f} us, right-hand "
                f"sides mean {rhs[sel].mean():.1f}"
            )
    print(
        f"  costliest 1 % (from {np.percentile(us, 99):.1f} us): "
        f"{100 * refreshed[top].mean():.0f} % refreshed, {100 * failed[top].mean():.0f} % "
        f"failed; right-hand sides mean {rhs[top].mean():.1f}"
    )
    edges = [0.0, sc.engage_s, sc.duration + 1e-9]
    if sc.ramp is not None:  # the end of the commanded ramp: engagement + target / rate
        rate = sc.ramp["rate_rad_s"]
        edges.insert(2, sc.engage_s + abs(sc.target_angle) / rate)
    for lo, hi in itertools.pairwise(edges):
        sel = (t >= lo) & (t < hi)
        if sel.any():
            print(
                f"  {lo:5.2f} to {min(hi, sc.duration):5.2f} s: refreshed "
                f"{100 * refreshed[sel].mean():5.2f} %, failed {failed[sel].sum():4.0f}, cost p50 "
                f"{np.median(us[sel]):5.1f} p99 {np.percentile(us[sel], 99):5.1f} us"
            )


if __name__ == "__main__":
    main()
