"""``ehpv bench diagnose``: the diagnosis of the paper's full matrix against its time budget.

Makes the reference study's 18 cases (900 / 1400 / 2200 rpm x 0.16 / 0.21 / 0.26 rad/s x left /
right) as field-like runs of 8 s at 1 kHz with the paper's case in the data (docs/paper_case.md):
the gear pump's ripple (20 % peak to peak, z = 11: the physical level of hydraulics_facts.md)
and the priority valve's limit cycle (a quarter of the load-sense margin at 30 Hz), diagnoses
them (local processes, one per core) and prints the wall time against the 120 s budget. Half
the data (every other case: each engine speed and rate, left turns) is diagnosed too, and one
replay of all runs (the unit of work of every candidate fit) is timed for both sets: its ratio
shows how the cost grows with data length (linear: about 2). The diagnosis' own ratio also
depends on how many evaluations its fits needed on each data set.
"""

from __future__ import annotations

import math
import os
import time

from plant.paper_matrix import field_cases
from tools.cosim.field_runs import PaperCase, field_run
from tools.data.datafiles import Run

BUDGET_S = 120.0
RIPPLE = {"pump_ripple": {"amplitude": 0.2, "teeth": 11.0}}
FIELD = {**RIPPLE, "priority_instability": {"amplitude": 0.25, "frequency": 30.0}}


def paper_matrix() -> list[PaperCase]:
    """The 18 cases of the reference study's test matrix."""
    return [PaperCase(rpm, rate, d) for rpm, rate, _, d in field_cases()]


def _half(runs: list[Run]) -> list[Run]:
    """Half the data of the same kind: every other case of the matrix (each rpm and rate)."""
    return runs[::2]


def bench(duration: float = 8.0, workers: int | None = None, seed: int = 0) -> dict:
    """Generate, diagnose all and half the data; return the timings and the verdict."""
    # lazy: scipy and the numba plant: loaded when the benchmark runs
    from tools.diagnosis.passes import diagnose_runs, make_executor

    t0 = time.perf_counter()
    runs = [
        field_run(c, FIELD, seed=seed + i, duration=duration) for i, c in enumerate(paper_matrix())
    ]
    t_gen = time.perf_counter() - t0
    n = workers or os.cpu_count() or 2
    times = {}
    result = None
    for frac in (1.0, 0.5):
        data = _half(runs) if frac < 1 else runs
        t0 = time.perf_counter()
        with make_executor(None, n) as ex:
            d = diagnose_runs(data, executor=ex, progress=False)
        times[frac] = time.perf_counter() - t0
        if frac == 1.0:
            result = d
    assert result is not None
    samples = sum(len(r.t) for r in runs)
    ratio = times[1.0] / times[0.5]
    # the unit of work of every fit: one replay of every run; timed alone at both lengths
    # (best of three), so the scaling is not hidden by how many evaluations a fit needed
    from tools.diagnosis.replay import PlantReplay

    rep = PlantReplay()
    unit = {}
    for frac in (1.0, 0.5):
        data = _half(runs) if frac < 1 else runs
        best = math.inf
        for _ in range(3):
            t0 = time.perf_counter()
            for r in data:
                rep._replay(rep.params, r, 0.0)
            best = min(best, time.perf_counter() - t0)
        unit[frac] = best
    unit_ratio = unit[1.0] / unit[0.5]
    top = result.findings[0]
    return {
        "runs": len(runs),
        "duration_s": duration,
        "rate_hz": 1000.0,
        "samples": samples,
        "workers": n,
        "generate_s": round(t_gen, 2),
        "diagnose_s": round(times[1.0], 2),
        "diagnose_half_data_s": round(times[0.5], 2),
        "time_ratio_full_to_half": round(ratio, 3),
        "replay_all_runs_s": round(unit[1.0], 3),
        "replay_half_data_s": round(unit[0.5], 3),
        "replay_ratio_full_to_half": round(unit_ratio, 3),
        "linear_in_length": bool(1.7 <= unit_ratio <= 2.3),
        "us_per_sample": round(1e6 * times[1.0] / samples, 2),
        "budget_s": BUDGET_S,
        "within_budget": bool(times[1.0] <= BUDGET_S),
        "verdict": result.verdict,
        "top_effect": top["effect"],
        "top_parameters": top["parameters"],
        "heldout": top["heldout"],
    }
