"""``ehpv bench campaign SPEC``: how a campaign's throughput scales from 1 to N Dask workers.

One machine's speed drifts over minutes (other jobs, CPU steal), so a 1-worker figure taken
now and an N-worker figure taken later compare the machine with itself as much as the workers.
This bench runs the same campaign ``--pairs`` times with 1 and with ``--workers`` workers in
turn (1, N, N, 1, 1, N, ...: each pair shares its neighbourhood in time), each as its own
``ehpv campaign --json`` process into a temporary table, and reports per pair the throughput
ratio (runs per second over the runs' wall time, start-up excluded), its median, the per-run
overhead and CPU, and whether every table is identical bit for bit.

JSON (``--json``)::

    {"spec", "runs", "workers", "pairs": [{"w1": {...execution...}, "wN": {...}, "ratio"}],
     "ratio_median", "ratio_min", "ratio_max", "tables_identical", "table_sha256",
     "overhead_pct_max", "machine"}
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

from dbc.errors import ConfigError


def run_campaign(spec: str, runs: int, workers: int, out: Path) -> dict[str, Any]:
    cmd = [sys.executable, "-m", "tools", "campaign", spec, "--runs", str(runs),
           "--workers", str(workers), "--out", str(out), "--json"]  # fmt: skip
    p = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if p.returncode != 0:
        tail = (p.stderr.strip().splitlines() or ["(no message)"])[-1]
        raise ConfigError(f"campaign {spec} with {workers} worker(s) failed: {tail}")
    doc = json.loads(p.stdout)
    return {"sha": doc["table_sha256"], **doc["execution"]}
