"""``ehpv simulate``: write a field-like run of the paper's test (rate tracker or the firmware)."""

from __future__ import annotations

import click

from tools.cosim.field_runs import write_simulated_run

# ----------------------------------------------------------------------------- CLI


@click.command("simulate")
@click.option(
    "--scenario", required=True, help="paper:RPM:RATE:left|right, e.g. paper:1400:0.21:left"
)
@click.option("--effect", "effects", multiple=True, help="NAME:param=value,... (catalogue units)")
@click.option(
    "--noise", type=click.Choice(["default", "none"]), default="default", show_default=True
)
@click.option("--seed", type=int, default=0, show_default=True)
@click.option(
    "--duration", type=float, default=None, help="Record length [s] (default: ramp + 1 s)."
)
@click.option("--oil-temp", "oil_temp", type=float, default=50.0, show_default=True, help="[degC]")
@click.option(
    "--controller",
    type=click.Choice(["tracker", "firmware"]),
    default="tracker",
    show_default=True,
    help="tracker: 100 Hz rate tracker over the batch plant; firmware: the firmware model "
    "over the virtual CAN buses.",
)
@click.option("--out", "out", required=True, type=click.Path(dir_okay=False))
@click.option("--force", is_flag=True, help="Overwrite an existing output file.")
def simulate_cmd(
    scenario, effects, noise, seed, duration, oil_temp, controller, out, force
) -> None:
    """Write a field-like run of the paper's test (1 kHz DAQ record with sensor noise)."""
    path, run = write_simulated_run(
        scenario,
        effects,
        out=out,
        seed=seed,
        noise=noise == "default",
        duration=duration,
        oil_temp_c=oil_temp,
        controller=controller,
        force=force,
    )
    click.echo(f"{path}: {run.name}, {run.duration:.3f} s at 1 kHz")
