"""``ehpv step``: the paper's EHPV spool step responses (Fig. 8, Table 8): rise time, settling
time, overshoot and steady state of flow, pressure and hydraulic power."""

from __future__ import annotations

import json

import click

from plant.paper_matrix import STEP_OPENINGS, STEP_SPEEDS
from plant.params import load_params
from tools.data.outputs import check_figure, save_figure


@click.command("step")
@click.option("--json", "as_json", is_flag=True, help="Print the figures as JSON.")
@click.option("--plot", "plot_file", type=click.Path(dir_okay=False), help="Write a PNG plot.")
@click.option("--force", is_flag=True, help="Overwrite an existing --plot file.")
@click.option(
    "--params", "params_file", type=click.Path(dir_okay=False), help="Plant parameter file."
)
def step_cmd(as_json: bool, plot_file: str | None, params_file: str | None, force: bool):
    """Spool steps to 25/50/75 % of 4 mm at 900/1400/2200 rpm (oil 40 C, constant axial load).

    Flow and pressure are those of the hose EHPV -> cylinder A; hydraulic power by the paper's
    Eq. 1 (eta 0.9); overshoot by Eq. 2; rise time 10-90 %, settling time 5 % band.
    """
    # lazy: the numba plant: loaded when the test runs, not for --help
    from plant.paper_runs import step_report

    if plot_file:
        check_figure(plot_file, force)
    params = load_params(params_file)
    rep = step_report(params)
    if plot_file:
        _plot(params, plot_file, force)
    if as_json:
        click.echo(json.dumps(rep, indent=2))
        return
    click.echo(f"{'rpm':>5} {'spool':>5} | {'flow [L/min]':^28} | {'pressure [bar]':^28} | "
               f"{'power [W]':^28}")  # fmt: skip
    click.echo(f"{'':>5} {'%':>5} | " + " | ".join(["   ss    os%   tr[s]  ts[s] "] * 3))
    for c in rep["cases"]:
        cells = []
        for k in ("flow", "pressure", "power"):
            m = c[k]
            tr = m["rise_time_s"] if m["rise_time_s"] is not None else float("nan")
            ts = m["settling_time_s"] if m["settling_time_s"] is not None else float("nan")
            cells.append(f"{m['steady_state']:6.1f} {m['overshoot_pct']:5.1f} {tr:6.3f} {ts:6.3f}")
        click.echo(f"{c['engine_rpm']:5.0f} {c['spool_pct']:5.0f} | " + " | ".join(cells))


def _plot(params, path: str, force: bool = False) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    # lazy: the numba plant: loaded when the test runs, not for --help
    from plant.paper_runs import LPM, step_run

    fig, axes = plt.subplots(3, 3, figsize=(13, 9), sharex=True)
    for j, rpm in enumerate(STEP_SPEEDS):
        for s in STEP_OPENINGS:
            r = step_run(params, rpm, s)
            t = r["time"] - r["t_step"]
            axes[0, j].plot(t, r["flow_a"] * LPM, label=f"{s:.0f} %")
            axes[1, j].plot(t, r["pressure_a"] * 1e-5)
            axes[2, j].plot(t, r["hydraulic_power"])
        axes[0, j].set_title(f"{rpm:.0f} rpm")
        axes[2, j].set_xlabel("time after step [s]")
    axes[0, 0].set_ylabel("flow A [L/min]")
    axes[1, 0].set_ylabel("pressure A [bar]")
    axes[2, 0].set_ylabel("hydraulic power [W]")
    axes[0, 0].legend(title="spool")
    for ax in axes.flat:
        ax.grid(alpha=0.3)
        ax.set_xlim(-0.02, 0.5)
    fig.tight_layout()
    save_figure(fig, path, force, dpi=110)
    plt.close(fig)
