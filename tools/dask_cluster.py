"""The one way ehpv reaches Dask: a ``distributed.Client`` to a given scheduler or a new local
cluster, with the same errors for every command (``campaign``, ``diagnose``).

A scheduler address is any running cluster (``dask scheduler`` + ``dask worker`` processes, a
``dask-jobqueue`` or Kubernetes cluster) whose workers have ehpv installed; a local cluster is
``workers`` single-threaded worker processes (the simulation is Python and numba code that holds
the GIL: one task per process) with Dask's statistical profiler off.

Why the profiler is off: every 10 ms it takes the GIL from the task thread to walk the deep
stack of the closed loop. Two workers on this 2-core machine, 40 runs each, one after the other
on the idle machine: 0.58 runs/s at 3.24 s of CPU a run with it, 0.83 runs/s at 2.31 s without.
A cluster given by ``--scheduler`` keeps its own settings: start its workers with
``DASK_DISTRIBUTED__WORKER__PROFILE__ENABLED=False`` for the same effect.
"""

from __future__ import annotations

import contextlib
import logging
from collections.abc import Iterator
from typing import Any

from dbc.errors import ConfigError

#: How long a client waits for a scheduler to answer before the command gives up.
CONNECT_TIMEOUT = "10s"


def _distributed(what: str, hint: str) -> Any:
    try:
        import distributed
    except ImportError as exc:
        raise ConfigError(
            f"{what} needs dask.distributed (pip install 'ehpv[dask]'){hint}"
        ) from exc
    return distributed


@contextlib.contextmanager
def dask_client(
    scheduler: str | None, workers: int = 1, *, need: str = "Dask", hint: str = ""
) -> Iterator[Any]:
    """A ``distributed.Client``: to ``scheduler`` (``tcp://HOST:8786``) if given, else to a new
    local cluster of ``workers`` processes, closed on exit. ``need`` names the caller and
    ``hint`` the way round in the error when dask.distributed is missing."""
    distributed = _distributed(f"--scheduler {scheduler}" if scheduler else need, hint)
    if scheduler:
        try:
            client = distributed.Client(scheduler, timeout=CONNECT_TIMEOUT)
        except OSError as exc:
            raise ConfigError(
                f"--scheduler {scheduler}: no Dask scheduler answers ({exc}); "
                "expected tcp://HOST:8786"
            ) from exc
        try:
            yield client
        finally:
            client.close()
        return
    if workers < 1:
        raise ConfigError(f"--workers {workers}: a local Dask cluster needs at least 1")
    import dask

    # The nannies hand the configuration current at their start to their worker processes.
    with dask.config.set({"distributed.worker.profile.enabled": False}):
        cluster = distributed.LocalCluster(
            n_workers=workers,
            threads_per_worker=1,
            processes=True,
            dashboard_address=None,
            silence_logs=logging.ERROR,
        )
    client = distributed.Client(cluster)
    try:
        yield client
    finally:
        client.close()
        cluster.close()
