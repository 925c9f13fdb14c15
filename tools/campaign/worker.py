"""What one worker does with a batch of runs: sample, simulate, measure, return small rows.

The heavy modules (the plant model with its compiled kernels, the firmware) are imported once
per worker process, at :func:`warm` or on its first batch; a task ships only the campaign
(scattered once) and run indices, and returns one row dict per run plus its timings.
"""

from __future__ import annotations

import contextlib
import gc
import math
import resource
import time
from typing import Any

from dbc.errors import ConfigError, EhpvError
from tools.campaign.metrics import run_figures, verdict
from tools.campaign.spec import Campaign, sample


def warm(camp: Campaign | None = None) -> float:
    """Import the simulation stack in this process and, given ``camp``, build its first run's
    nodes once (which loads the compiled plant kernels); the seconds it took.

    What is loaded then lives as long as the worker, so it is moved out of the garbage
    collector's sight (``gc.freeze``): the full collection after every run (:func:`run_one`)
    then looks at that run's objects only (5 ms instead of 120 ms here)."""
    t0 = time.perf_counter()
    import firmware_sim.node  # noqa: F401
    import plant.model  # noqa: F401
    import tools.cosim.demo
    import tools.cosim.engine
    import tools.cosim.run_metrics
    from tools.cosim.scenario import scenario_from_dict

    if camp is not None:
        doc, _ = sample(camp, 0)
        with contextlib.suppress(ConfigError):  # such a run reports its own error
            tools.cosim.engine.build(scenario_from_dict(doc, source=camp.source))
    gc.collect()
    gc.freeze()
    return time.perf_counter() - t0


def run_one(camp: Campaign, run: int) -> dict[str, Any]:
    """Run ``run`` of ``camp``: its table row, the simulation's wall time, the run's total
    wall time and the CPU time the worker got for it [s].

    A plant that diverges is a failed run (every requirement "fail", the reason in
    ``trace_sha256``); a sampled value the scenario schema refuses is the campaign's error."""
    from tools.cosim.engine import run_scenario
    from tools.cosim.scenario import scenario_from_dict

    t0, c0 = time.perf_counter(), time.process_time()
    doc, row = sample(camp, run)
    try:
        sc = scenario_from_dict(doc, source=f"{camp.source}: run {run}")
    except ConfigError as exc:
        return {"run": run, "error": str(exc)}
    sim = 0.0
    try:
        res = run_scenario(sc)
    except EhpvError as exc:
        for r in camp.requirements:
            row[f"{r.name}.value"] = math.nan
            row[f"{r.name}.verdict"] = "fail"
        row["trace_sha256"] = f"error: {exc}".replace("\n", " ")
        trace_bytes = 0
    else:
        sim = res.wall_seconds
        figs = run_figures(res, camp.metrics)
        for r in camp.requirements:
            v = figs[r.metric]
            row[f"{r.name}.value"] = v
            row[f"{r.name}.verdict"] = verdict(v, r.bound, r.limit)
        row["trace_sha256"] = res.trace_hash()
        trace_bytes = sum(a.nbytes for a in res.trace.values())
        del res
    # A run leaves about a thousand reference cycles (nodes that point at each other); collected
    # now, a worker stays at its size after warm-up instead of growing by hundreds of MB.
    gc.collect()
    return {
        "run": run,
        "row": row,
        "sim_s": sim,
        "total_s": time.perf_counter() - t0,
        "cpu_s": time.process_time() - c0,
        "trace_bytes": trace_bytes,
        "max_rss_kb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss,
    }


def run_batch(camp: Campaign, runs: list[int]) -> list[dict[str, Any]]:
    """:func:`run_one` over a batch of run indices (one Dask task)."""
    return [run_one(camp, i) for i in runs]
