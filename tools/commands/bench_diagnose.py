"""``ehpv bench diagnose``: the diagnosis of the paper's matrix against its time budget."""

from __future__ import annotations

import json

import click

from tools.bench.diagnose import BUDGET_S, bench


@click.command("diagnose")
@click.option("--json", "as_json", is_flag=True, help="Print the result as JSON.")
@click.option("--duration", type=float, default=8.0, show_default=True, help="Run length [s].")
@click.option("--workers", type=int, default=None, help="Worker processes (default: cores).")
def bench_diagnose_cmd(as_json: bool, duration: float, workers: int | None) -> None:
    """Time the diagnosis of the paper's 18 cases (8 s at 1 kHz each) against 120 s."""
    res = bench(duration, workers)
    if as_json:
        click.echo(json.dumps(res, indent=2))
        return
    click.echo(
        f"diagnose {res['runs']} runs x {res['duration_s']:g} s at 1 kHz: "
        f"{res['diagnose_s']:.1f} s "
        f"(budget {BUDGET_S:g} s: {'ok' if res['within_budget'] else 'OVER'}), half the data "
        f"{res['diagnose_half_data_s']:.1f} s, ratio {res['time_ratio_full_to_half']:.2f}; one "
        f"replay of all runs {res['replay_all_runs_s']:.2f} s vs "
        f"{res['replay_half_data_s']:.2f} s"
        f" ({'linear' if res['linear_in_length'] else 'not linear'}); verdict {res['verdict']}: "
        f"{res['top_effect']} {res['top_parameters']}"
    )
