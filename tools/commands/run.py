"""``ehpv run SCENARIO``: one scenario closed loop in virtual time, its figures and safety
summary."""

from __future__ import annotations

import json
from typing import Any

import click
import numpy as np

from tools.cosim.run_metrics import plot_run, run_metrics
from tools.cosim.scenario import load_scenario
from tools.data.outputs import check_figure


@click.command("run")
@click.argument("scenario", type=str)
@click.option("--json", "as_json", is_flag=True, help="Print the figures as JSON.")
@click.option("--plot", "plot_path", type=click.Path(dir_okay=False), help="Write a PNG figure.")
@click.option("--force", is_flag=True, help="Overwrite an existing --plot file.")
def run_cmd(scenario: str, as_json: bool, plot_path: str | None, force: bool) -> int:
    """Run SCENARIO (a TOML file, or a shipped name such as ab_line) closed loop in virtual time."""
    # lazy: the closed loop loads the numba plant, the firmware and python-can
    from tools.cosim.engine import run_scenario

    if plot_path:
        check_figure(plot_path, force)
    sc = load_scenario(scenario)
    res = run_scenario(sc)
    doc = run_metrics(res)
    if plot_path:
        plot_run(res, plot_path, force)
    if as_json:
        click.echo(json.dumps(doc, indent=2, default=_json_default))
        return 0
    click.echo(
        f"{sc.name}: {doc['sim_seconds']} s simulated in {doc['wall_seconds']} s (rtf {doc['rtf']})"
    )
    for k, v in doc["metrics"].items():
        click.echo(f"  {k:24s} {v}")
    s = doc["safety"]
    click.echo(f"  final state {s['final_state']}, exit reason {s['exit_reason']}")
    for h in s["transitions"]:
        click.echo(f"    t={h['t']:9.4f} s  {h['from']} -> {h['to']}  ({h['reason']})")
    for d in doc["firmware"]["defects"]:
        click.echo(f"  defect: {d}")
    if plot_path:
        click.echo(f"plot: {plot_path}")
    return 0


def _json_default(o: Any) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, tuple | set):
        return list(o)
    return getattr(o, "name", str(o))
