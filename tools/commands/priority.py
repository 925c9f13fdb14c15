"""``ehpv priority``: the paper's priority-valve control flow against engine speed and oil
temperature (Fig. 6 and 7), with the full-stroke points."""

from __future__ import annotations

import json

import click

from plant.params import load_params
from tools.data.outputs import check_figure, save_figure


@click.command("priority")
@click.option("--json", "as_json", is_flag=True, help="Print the figures as JSON.")
@click.option("--plot", "plot_file", type=click.Path(dir_okay=False), help="Write a PNG plot.")
@click.option("--force", is_flag=True, help="Overwrite an existing --plot file.")
@click.option(
    "--params", "params_file", type=click.Path(dir_okay=False), help="Plant parameter file."
)
@click.option("--speed-step", default=100.0, show_default=True, help="rpm between points.")
def priority_cmd(
    as_json: bool, plot_file: str | None, params_file: str | None, speed_step, force: bool
):
    """Priority-valve control flow (CF) vs engine speed at 25/50/75 % EHPV spool opening
    (600-2800 rpm) and vs oil temperature (20-100 C, full opening, 2200 rpm).

    Paper targets: full-stroke points 2091/2494/2697 rpm; CF 24.33 L/min at 40 C rising to
    about 25.4 L/min at 100 C.
    """
    # lazy: the numba plant: loaded when the test runs, not for --help
    from plant.paper_runs import priority_report

    if not speed_step > 0:
        raise click.BadParameter("expected a positive number of rpm", param_hint="--speed-step")
    if plot_file:
        check_figure(plot_file, force)
    rep = priority_report(load_params(params_file), speed_step=float(speed_step))
    if plot_file:
        _plot(rep, plot_file, force)
    if as_json:
        click.echo(json.dumps(rep, indent=2))
    else:
        fs = rep["full_stroke_rpm"]
        click.echo("full-stroke points [rpm] (paper 2091 / 2494 / 2697):")
        for k, v in fs.items():
            click.echo(f"  spool {k:>3} %: {v:7.1f}")
        click.echo("control flow vs oil temperature [L/min] (paper 24.33 @40 C, ~25.4 @100 C):")
        for row in rep["flow_vs_temperature"]:
            click.echo(f"  {row['oil_temp_c']:5.0f} C: {row['control_flow_lpm']:7.3f}")


def _plot(rep: dict, path: str, force: bool = False) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4.2))
    for s, fs in rep["full_stroke_rpm"].items():
        rows = [r for r in rep["flow_vs_speed"] if f"{r['spool_pct']:.0f}" == s]
        a1.plot([r["engine_rpm"] for r in rows], [r["control_flow_lpm"] for r in rows],
                label=f"spool {s} %")  # fmt: skip
        a1.axvline(fs, ls=":", lw=0.8, color=a1.lines[-1].get_color())
    a1.set_xlabel("engine speed [rpm]")
    a1.set_ylabel("control flow [L/min]")
    a1.set_title("CF vs engine speed (dotted: full stroke)")
    a1.legend()
    a1.grid(alpha=0.3)
    rows = rep["flow_vs_temperature"]
    a2.plot([r["oil_temp_c"] for r in rows], [r["control_flow_lpm"] for r in rows], "o-")
    a2.set_xlabel("oil temperature [C]")
    a2.set_ylabel("control flow [L/min]")
    a2.set_title("CF vs oil temperature (100 % spool, 2200 rpm)")
    a2.grid(alpha=0.3)
    fig.tight_layout()
    save_figure(fig, path, force, dpi=110)
    plt.close(fig)
