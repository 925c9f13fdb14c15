"""``ehpv bench campaign SPEC``: campaign throughput with N workers against one, tables compared."""

from __future__ import annotations

import os
import platform
import statistics
import tempfile
from pathlib import Path
from typing import Any

import click

from dbc.errors import ConfigError
from tools.bench.campaign import run_campaign
from tools.data.outputs import dumps


@click.command("campaign")
@click.argument("spec", type=click.Path(exists=True, dir_okay=False))
@click.option("--runs", type=int, default=40, show_default=True, help="Runs per campaign.")
@click.option("--workers", type=int, default=2, show_default=True, help="Workers against 1.")
@click.option("--pairs", type=int, default=3, show_default=True, help="1-vs-N pairs.")
@click.option("--json", "as_json", is_flag=True, help="Print the figures as JSON.")
def bench_campaign_cmd(spec: str, runs: int, workers: int, pairs: int, as_json: bool) -> int:
    """Throughput of campaign SPEC with 1 and with N local Dask workers, pair by pair."""
    if runs < 2 * workers or workers < 2 or pairs < 1:
        raise ConfigError(
            f"--runs {runs} --workers {workers} --pairs {pairs}: expected workers >= 2, "
            "runs >= 2 x workers, pairs >= 1"
        )
    rows: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory(prefix="ehpv-bench-campaign-") as tmp:
        for k in range(pairs):
            order = (1, workers) if k % 2 == 0 else (workers, 1)
            got = {w: run_campaign(spec, runs, w, Path(tmp) / f"p{k}-w{w}.csv") for w in order}
            one, many = got[1], got[workers]
            ratio = many["throughput_runs_per_s"] / one["throughput_runs_per_s"]
            rows.append({"w1": one, f"w{workers}": many, "ratio": round(ratio, 3)})
            if not as_json:
                click.echo(
                    f"pair {k + 1}: 1 worker {one['throughput_runs_per_s']:.4f} runs/s "
                    f"(CPU {one['cpu_s_per_run']:.2f} s/run), {workers} workers "
                    f"{many['throughput_runs_per_s']:.4f} runs/s "
                    f"(CPU {many['cpu_s_per_run']:.2f} s/run): x{ratio:.2f}"
                )
    ratios = [r["ratio"] for r in rows]
    shas = {r[k]["sha"] for r in rows for k in ("w1", f"w{workers}")}
    doc = {
        "spec": spec,
        "runs": runs,
        "workers": workers,
        "pairs": rows,
        "ratio_median": round(statistics.median(ratios), 3),
        "ratio_min": min(ratios),
        "ratio_max": max(ratios),
        "tables_identical": len(shas) == 1,
        "table_sha256": sorted(shas),
        "overhead_pct_max": max(r[k]["overhead_pct"] for r in rows for k in ("w1", f"w{workers}")),
        "machine": {
            "cpus": os.cpu_count(),
            "processor": platform.processor() or platform.machine(),
            "python": platform.python_version(),
            "load_avg_after": [round(x, 2) for x in os.getloadavg()],
        },
    }
    if as_json:
        click.echo(dumps(doc, indent=2))
    else:
        click.echo(
            f"{workers} workers vs 1: x{doc['ratio_median']:.2f} median over {pairs} pair(s) "
            f"(x{doc['ratio_min']:.2f} to x{doc['ratio_max']:.2f}); tables identical: "
            f"{doc['tables_identical']}; worker overhead at most {doc['overhead_pct_max']:.2f} %"
        )
    return 0
