"""``ehpv demo``: the paper's 18-case field test closed loop, its figures and the targets met."""

from __future__ import annotations

import json

import click

from tools.cosim.demo import check_cases, plot_demo, run_demo
from tools.data.outputs import check_figure


@click.command("demo")
@click.option("--json", "as_json", is_flag=True, help="Print the figures as JSON.")
@click.option("--plot", "plot_path", type=click.Path(dir_okay=False), help="Write a PNG figure.")
@click.option(
    "--jobs",
    type=click.IntRange(1, 64),
    default=1,
    show_default=True,
    help="Worker processes (the cases are independent; results do not depend on it).",
)
@click.option("--force", is_flag=True, help="Overwrite an existing --plot file.")
def demo_cmd(as_json: bool, plot_path: str | None, jobs: int, force: bool) -> int:
    """The paper's 18-case steering test, firmware and plant closed over CAN in virtual time."""
    if plot_path:
        check_figure(plot_path, force)
    doc, results = run_demo(progress=not as_json, jobs=jobs)
    if plot_path:
        plot_demo(results, plot_path, force)
    bad = check_cases(doc["cases"])
    if as_json:
        click.echo(json.dumps(doc, indent=2))
    else:
        click.echo(
            f"{len(doc['cases'])} cases, {doc['sim_seconds']:.1f} s simulated in "
            f"{doc['wall_seconds']:.1f} s"
        )
        if bad:
            click.echo("targets missed:")
            for line in bad:
                click.echo(f"  {line}")
        else:
            click.echo("all targets met")
        if plot_path:
            click.echo(f"plot: {plot_path}")
    return 0
