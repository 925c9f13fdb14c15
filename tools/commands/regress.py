"""``ehpv regress``: the firmware regression suite against the golden traces (``--update``)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import click

from dbc.errors import ConfigError
from tools.cosim.regress import GOLDEN_DIR, SUITE, run_suite


@click.command("regress")
@click.option("--update", is_flag=True, help="Rewrite the golden traces from the current code.")
@click.option("--json", "as_json", is_flag=True, help="Print the summary as JSON.")
@click.option(
    "--scenario",
    "only",
    multiple=True,
    help="Run only this suite scenario (repeatable).",
)
@click.option(
    "--golden-dir",
    type=click.Path(file_okay=False, path_type=Path),
    default=GOLDEN_DIR,
    show_default=True,
    help="Directory of the golden traces.",
)
def regress_cmd(update: bool, as_json: bool, only: tuple[str, ...], golden_dir: Path) -> int:
    """Run the firmware regression suite against the golden traces in tools/cosim/golden/."""
    names = list(only) if only else list(SUITE)
    for n in names:
        if n not in SUITE:
            raise ConfigError(f"--scenario {n!r}: expected one of {', '.join(SUITE)}")
    echo = (lambda s: click.echo(s, err=True)) if as_json else click.echo
    doc = run_suite(names, update=update, golden_dir=golden_dir, echo=echo)
    if as_json:
        click.echo(
            json.dumps(
                {"scenarios": doc["scenarios"], "passed": doc["passed"], "failed": doc["failed"]}
            )
        )
    else:
        click.echo(f"{doc['passed']} of {doc['scenarios']} passed")
    if doc["failed"]:
        sys.stdout.flush()
        return 1
    return 0
