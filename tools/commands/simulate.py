"""``ehpv simulate``: write a field-like run of the paper's test (rate tracker or the firmware)."""

from __future__ import annotations

from pathlib import Path

import click

from dbc.errors import ConfigError
from plant.effects import apply_effects
from plant.params import load_params
from tools.cosim.field_runs import field_run, firmware_field_run, parse_effects, parse_scenario
from tools.data.datafiles import write_run
from tools.data.outputs import check_file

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
    case = parse_scenario(scenario)
    eff = parse_effects(effects)
    if duration is not None and not 1.0 <= duration <= 600.0:
        raise ConfigError(f"--duration {duration:g}: expected 1 to 600 s")
    if seed < 0:
        raise ConfigError(f"--seed {seed}: expected a whole number >= 0")
    if Path(out).suffix.lower() not in (".csv", ".mf4", ".mdf", ".asc", ".blf", ".log", ".trc"):
        raise ConfigError(
            f"--out {out}: unknown suffix {Path(out).suffix!r}; expected .csv, .mf4, .asc, "
            ".blf, .log or .trc"
        )
    check_file(out, force, "run file")
    apply_effects(load_params(), eff)  # every effect checked before the run is simulated
    make = firmware_field_run if controller == "firmware" else field_run
    run = make(
        case, eff, noise=noise == "default", seed=seed, duration=duration, oil_temp_c=oil_temp
    )
    path = write_run(run, out, force=force)
    click.echo(f"{path}: {case.name}, {run.duration:.3f} s at 1 kHz")
