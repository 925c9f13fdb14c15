"""Where a campaign's runs execute: in this process, a local Dask cluster or a Dask scheduler.

``--workers N`` starts a ``distributed.LocalCluster`` of N single-threaded worker processes
(the simulation is Python and numba code that holds the GIL: one run per process);
``--scheduler tcp://HOST:8786`` uses any running cluster whose workers have ehpv installed;
``--workers 0`` runs in this process. The campaign is scattered to every worker once; tasks
are batches of run indices with explicit keys, kept at most two per worker thread in flight so
that a 100,000-run campaign never holds more than a window of futures, and results come back
in completion order (the table sorts them at the end).
"""

from __future__ import annotations

import itertools
import sys
import time
from collections.abc import Callable
from typing import Any

from tqdm import tqdm

from dbc.errors import ConfigError
from tools.campaign.spec import Campaign
from tools.campaign.worker import run_batch, warm
from tools.dask_cluster import dask_client

#: How long a campaign waits for the first worker of a given scheduler [s].
WORKER_WAIT_S = 120.0


def _profiler_on(dask_worker: Any = None) -> bool:
    """Whether this Dask worker runs the statistical profiler (which costs a busy machine a
    quarter of the run time: see :mod:`tools.dask_cluster`)."""
    return dask_worker is not None and "profile" in dask_worker.periodic_callbacks


def _batches(todo: list[int], size: int) -> list[list[int]]:
    return [todo[i : i + size] for i in range(0, len(todo), size)]


def execute(
    camp: Campaign,
    todo: list[int],
    on_result: Callable[[dict[str, Any]], None],
    workers: int = 2,
    scheduler: str | None = None,
    batch: int = 1,
) -> dict[str, Any]:
    """Run the runs ``todo`` of ``camp``, calling ``on_result`` with each run's result as it
    arrives; return the execution's figures (workers, start-up and run wall times)."""
    if batch < 1:
        raise ConfigError(f"--batch {batch}: expected 1 or more")
    if workers < 0:
        raise ConfigError(f"--workers {workers}: expected 0 (in process) or more")
    stats: dict[str, Any] = {"executor": "in-process", "workers": 1, "startup_s": 0.0}
    t0 = time.perf_counter()
    if not todo:
        stats["run_wall_s"] = 0.0
        return stats
    if workers == 0 and not scheduler:
        stats["startup_s"] = warm(camp)
        t1 = time.perf_counter()
        for chunk in _batches(todo, batch):
            for r in run_batch(camp, chunk):
                on_result(r)
        stats["run_wall_s"] = time.perf_counter() - t1
        return stats
    from distributed import as_completed

    with dask_client(
        scheduler, workers, need="campaign on Dask", hint="; --workers 0 runs in this process"
    ) as client:
        if scheduler:
            try:  # a cluster whose workers have not joined yet (or never will)
                client.wait_for_workers(1, timeout=WORKER_WAIT_S)
            except TimeoutError:
                raise ConfigError(
                    f"--scheduler {scheduler}: no worker joined in {WORKER_WAIT_S:.0f} s"
                ) from None
        info = client.scheduler_info(n_workers=-1)
        threads = sum(w.get("nthreads", 1) for w in info["workers"].values()) or 1
        client.run(warm, camp)  # imports and kernels once per worker, before the runs' clock
        profiling = client.run(_profiler_on)
        stats.update(
            executor=scheduler or "dask-local",
            workers=threads,
            startup_s=time.perf_counter() - t0,
            workers_profiling=sum(bool(v) for v in profiling.values()),
        )
        t1 = time.perf_counter()
        camp_f = client.scatter(camp, broadcast=True)
        pending = iter(_batches(todo, batch))
        window = 2 * threads

        def submit(chunk: list[int]) -> Any:
            key = f"campaign-{camp.fingerprint[:12]}-{chunk[0]}-{len(chunk)}"
            return client.submit(run_batch, camp_f, chunk, key=key, pure=False)

        ac = as_completed([submit(c) for c in itertools.islice(pending, window)])
        for fut in ac:
            results = fut.result()
            fut.release()
            nxt = next(pending, None)
            if nxt is not None:
                ac.add(submit(nxt))
            for r in results:
                on_result(r)
        stats["run_wall_s"] = time.perf_counter() - t1
    return stats


def progress_bar(total: int, initial: int, desc: str) -> Any:
    """A tqdm bar on stderr when it is a terminal (else nothing is drawn)."""
    return tqdm(
        total=total,
        initial=initial,
        desc=desc,
        unit="run",
        file=sys.stderr,
        disable=not sys.stderr.isatty(),
    )
