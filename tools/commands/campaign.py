"""``ehpv campaign SPEC.toml``: the firmware against many sampled variations, on Dask.

Runs every run of the campaign (:mod:`tools.campaign.spec`) not yet in the result table
(``--out``, CSV, one row per run), on a local Dask cluster of ``--workers`` processes, any
cluster given by ``--scheduler tcp://HOST:8786``, or in this process (``--workers 0``). An
existing table is continued only with ``--resume`` (finished runs are not redone) and replaced
only with ``--force``. ``--report DIR`` writes pass rates with confidence intervals, the worst
runs as replayable scenario files, failure drivers and figures (:mod:`tools.campaign.report`).

JSON (``--json``)::

    {"campaign", "table", "table_sha256", "runs", "resumed", "done_now",
     "execution": {"executor", "workers", "startup_s", "run_wall_s",
                   "throughput_runs_per_s", "sim_s_per_run", "total_s_per_run",
                   "cpu_s_per_run", "cpu_share_pct",
                   "overhead_pct", "campaign_overhead_pct", "trace_mb_per_run",
                   "worker_max_rss_mb", "workers_profiling"},
     "requirements": {name: {"pass", "fail", "n/a", "pass_rate", "ci95"}}, "report"}

``overhead_pct`` is the time a worker spends per run outside the simulation (sampling,
scenario check, building the nodes, figures, hashing), in % of the simulation's wall time;
``workers_profiling`` counts the Dask workers that run Dask's statistical profiler (none
in a local cluster: :mod:`tools.dask_cluster` says why); ``cpu_share_pct`` is the CPU time
the workers got over their wall time (below 100 % on a machine other jobs share);
``campaign_overhead_pct`` is everything else too (scheduling, idle workers, writing the
table) over the runs' wall time: ``(workers x run_wall_s - sum of simulation times) / that
sum``.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from pathlib import Path
from typing import Any

import click

from dbc.errors import ConfigError
from tools.campaign.engine import execute, progress_bar
from tools.campaign.report import pass_rates, write_report
from tools.campaign.spec import load_campaign
from tools.campaign.table import ResultTable, read_table
from tools.data.outputs import check_folder, report_folder, write_json


def _execution(stats: dict[str, Any], results: list[dict[str, Any]]) -> dict[str, Any]:
    n = len(results)
    sim = sum(r["sim_s"] for r in results)
    total = sum(r["total_s"] for r in results)
    wall = stats.get("run_wall_s", 0.0)
    doc = {
        "executor": stats["executor"],
        "workers": stats["workers"],
        "startup_s": round(stats["startup_s"], 3),
        "run_wall_s": round(wall, 3),
    }
    if "workers_profiling" in stats:
        doc["workers_profiling"] = stats["workers_profiling"]
    if n and sim > 0 and wall > 0:
        doc.update(
            throughput_runs_per_s=round(n / wall, 4),
            sim_s_per_run=round(sim / n, 4),
            total_s_per_run=round(total / n, 4),
            cpu_s_per_run=round(sum(r["cpu_s"] for r in results) / n, 4),
            cpu_share_pct=round(100.0 * sum(r["cpu_s"] for r in results) / total, 1),
            overhead_pct=round(100.0 * (total - sim) / sim, 3),
            campaign_overhead_pct=round(100.0 * (stats["workers"] * wall - sim) / sim, 3),
            trace_mb_per_run=round(sum(r["trace_bytes"] for r in results) / n / 1e6, 3),
            worker_max_rss_mb=round(max(r["max_rss_kb"] for r in results) / 1024, 1),
        )
    return doc


@click.command("campaign")
@click.argument("spec", type=click.Path(dir_okay=False))
@click.option("--runs", type=int, help="Number of runs (default: the file's campaign.runs).")
@click.option(
    "--workers",
    type=int,
    default=None,
    help="Local Dask worker processes (default: CPU count; 0 = in this process).",
)
@click.option("--scheduler", help="Dask scheduler address (tcp://HOST:8786) instead.")
@click.option("--batch", type=int, default=1, show_default=True, help="Runs per Dask task.")
@click.option(
    "--out",
    "out",
    type=click.Path(dir_okay=False),
    help="Result table (CSV; default CAMPAIGN_NAME.csv here).",
)
@click.option("--resume", is_flag=True, help="Continue an existing table; finished runs stay.")
@click.option("--force", is_flag=True, help="Overwrite an existing table / report directory.")
@click.option(
    "--report",
    "report",
    type=click.Path(file_okay=False),
    help="Write the report (pass rates, worst runs, drivers, figures) here.",
)
@click.option(
    "--worst",
    type=int,
    default=3,
    show_default=True,
    help="Worst runs per requirement written as scenario files.",
)
@click.option("--json", "as_json", is_flag=True, help="Print the summary as JSON.")
def campaign_cmd(spec: str, runs: int | None, workers: int | None, scheduler: str | None,
                 batch: int, out: str | None, resume: bool, force: bool, report: str | None,
                 worst: int, as_json: bool) -> int:  # fmt: skip
    """Run the verification campaign SPEC (TOML) and write its result table."""
    camp = load_campaign(spec, runs)
    if resume and force:
        raise ConfigError("--resume and --force: expected one of them (continue or start anew)")
    if worst < 0:
        raise ConfigError(f"--worst {worst}: expected 0 or more")
    rep_dir = None
    if report:
        rep_dir = check_folder(report, force)  # before any run: a bad target costs nothing
    path = Path(out) if out else Path(f"{camp.name}.csv")
    table = ResultTable(path, camp, resume=resume, force=force)
    todo = [i for i in range(camp.runs) if i not in table.done]
    n_workers = (os.cpu_count() or 2) if workers is None else workers
    results: list[dict[str, Any]] = []
    bar = progress_bar(camp.runs, camp.runs - len(todo), camp.name)

    def on_result(r: dict[str, Any]) -> None:
        if "error" in r:
            raise ConfigError(r["error"])
        table.append(r["row"])
        results.append(r)
        bar.update(1)

    try:
        stats = execute(camp, todo, on_result, n_workers, scheduler, batch)
    except KeyboardInterrupt:
        table.close(sort=False)
        bar.close()
        click.echo(
            f"ehpv: interrupted: {len(table.done)} of {camp.runs} runs in {path}; "
            "continue with --resume",
            err=True,
        )
        raise SystemExit(130) from None
    except BaseException:
        if not table.discard_if_empty():
            table.close(sort=False)
        bar.close()
        raise
    bar.close()
    table.close(sort=True)
    rows = [r for r in read_table(path, camp) if r["run"] < camp.runs]  # a longer table: its prefix

    doc: dict[str, Any] = {
        "campaign": camp.name,
        "table": str(path),
        "table_sha256": hashlib.sha256(path.read_bytes()).hexdigest(),
        "runs": camp.runs,
        "resumed": table.resumed,
        "done_now": len(results),
        "execution": _execution(stats, results),
        "requirements": pass_rates(camp, rows),
        "report": None,
    }
    if rep_dir is not None:
        with report_folder(rep_dir, force=True) as folder:  # checked above; INCOMPLETE until done
            summary = write_report(camp, rows, folder, worst)
            write_json(folder / "summary.json", {**summary, "execution": doc["execution"]}, True)
        doc["report"] = str(rep_dir)
        doc["sensitivity"] = {
            k: [
                {
                    key: e.get(key)
                    for key in ("quantity", "measure", "share", "rho", "x50", "fail_above")
                }
                for e in v[:3]
            ]
            for k, v in summary["sensitivity"].items()
        }
    if as_json:
        click.echo(json.dumps(doc, indent=2, default=_json_default))
        return 0
    ex = doc["execution"]
    click.echo(
        f"{camp.name}: {len(rows)} runs in {path} ({doc['done_now']} now, {table.resumed} "
        f"resumed) on {ex['workers']} worker(s)"
    )
    if "throughput_runs_per_s" in ex:
        click.echo(
            f"  {ex['throughput_runs_per_s'] * 60:.1f} runs/min, {ex['sim_s_per_run']:.3f} s "
            f"simulation per run, overhead {ex['overhead_pct']:.2f} % in the worker, "
            f"{ex['campaign_overhead_pct']:.2f} % overall"
        )
    for name, r in doc["requirements"].items():
        if r["pass_rate"] is None:
            click.echo(f"  {name:24s} n/a in all {r['n/a']} runs")
            continue
        lo, hi = r["ci95"]
        click.echo(
            f"  {name:24s} {r['pass']}/{r['pass'] + r['fail']} pass "
            f"({100 * r['pass_rate']:.1f} %, 95 % CI {100 * lo:.1f}-{100 * hi:.1f} %)"
        )
    if rep_dir is not None:
        click.echo(f"report: {rep_dir}")
    return 0


def _json_default(o: Any) -> Any:
    if isinstance(o, float) and not math.isfinite(o):
        return None
    return str(o)
