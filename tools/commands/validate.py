"""``ehpv validate RUN...``: replay runs with their measured inputs and score the model."""

from __future__ import annotations

import click

from plant.params import load_params
from tools.data import outputs
from tools.data.datafiles import read_runs
from tools.diagnosis.replay import PlantReplay
from tools.diagnosis.validation import WINDOWS, validate_runs, write_validation_report


def _table(result: dict) -> str:
    lines = [
        f"{'run':<28} {'channel':<18} {'MAPE %':>8} {'NRMSE':>7} {'R2':>7} "
        f"{'slope':>6} {'t p':>6} {'U p':>6}"
    ]
    for r in result["runs"]:
        for c, m in r["channels"].items():
            lines.append(
                f"{r['name'][:28]:<28} {c:<18} {m['mape_pct']:8.2f} {m['nrmse']:7.4f} "
                f"{m['r2']:7.4f} {m['slope']:6.3f} {m['t_p']:6.3f} {m['u_p']:6.3f}"
            )
    hp = result["summary"].get("hydraulic_power")
    if hp:
        lines.append(
            f"hydraulic power over {len(result['runs'])} runs: MAPE {hp['mape_pct'][0]:.2f} to "
            f"{hp['mape_pct'][1]:.2f} %, R2 {hp['r2'][0]:.3f} to {hp['r2'][1]:.3f}, "
            f"Mann-Whitney p {hp['u_p'][0]:.3f} to {hp['u_p'][1]:.3f}"
        )
    return "\n".join(lines)


@click.command("validate")
@click.argument("runs", nargs=-1, required=True, type=click.Path(dir_okay=False))
@click.option("--json", "as_json", is_flag=True, help="Print the result as JSON.")
@click.option("--report", type=click.Path(file_okay=False), help="Write figures and JSON here.")
@click.option("--force", is_flag=True, help="Write into a non-empty report directory.")
@click.option(
    "--allow-gaps",
    is_flag=True,
    help="Leave unmeasured spans (gaps, rejected frames, channels ending early) out of every "
    "metric instead of refusing the run; they are listed in the JSON and the report.",
)
@click.option(
    "--window",
    type=click.Choice(WINDOWS),
    default="record",
    show_default=True,
    help="Score the whole record, or (to-peak) up to the largest measured hydraulic power.",
)
@click.option(
    "--model",
    type=click.Path(dir_okay=False),
    help="Plant parameter file to validate (default: the nominal model), e.g. a diagnosed one.",
)
def validate_cmd(
    runs: tuple[str, ...],
    as_json: bool,
    report: str | None,
    force: bool,
    window: str,
    model: str | None,
    allow_gaps: bool,
) -> None:
    """Replay RUN files with their measured inputs and score the model per channel.

    With ``--model`` the model is that parameter file; the phases of its oscillating effects
    (pump ripple, limit cycle), unknown in any record, are fitted per run
    (:meth:`tools.diagnosis.replay.PlantReplay.base_phases`)."""
    if report:
        outputs.check_folder(report, force)
    replay = PlantReplay(load_params(model) if model else None)
    data = read_runs(runs, allow_gaps=allow_gaps)
    result, sims = validate_runs(data, replay, window=window)
    result["model"] = model or "nominal"
    if report:
        with outputs.report_folder(report, force) as out:
            write_validation_report(out, data, sims, result)
    if as_json:
        click.echo(outputs.dumps(result, indent=2))
    else:
        click.echo(_table(result))
        for line in dict.fromkeys(r.account.summary() for r in data if r.account is not None):
            click.echo(f"input: {line}")
        if report:
            click.echo(f"report: {report}")
