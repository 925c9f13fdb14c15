"""``ehpv dbc check``: lint the DBC files and compute each bus's worst-case load."""

from __future__ import annotations

import json

import click

from dbc.database import BUS_NAMES
from dbc.lint import check_database


@click.command("check")
@click.argument("dbc_files", nargs=-1)
@click.option("--json", "as_json", is_flag=True, help="Print the report as JSON.")
@click.option(
    "--max-load",
    default=50.0,
    show_default=True,
    help="Worst-case bus load [%] above which the check fails.",
)
def check_cmd(dbc_files: tuple[str, ...], as_json: bool, max_load: float) -> int:
    """Lint DBC_FILES (default: the shipped tractor and steering_io databases).

    Exit status 0 when every database is clean and at or under --max-load, 1 otherwise.
    """
    reports = [check_database(f) for f in (dbc_files or BUS_NAMES)]
    failed = False
    for r in reports:
        if r.load_pct > max_load:
            r.problems.append(f"worst-case bus load {r.load_pct:.2f} % > {max_load:g} %")
        failed |= bool(r.problems)
    if as_json:
        click.echo(json.dumps({"buses": [r.as_dict() for r in reports]}, indent=2))
    else:
        for r in reports:
            status = "ok" if not r.problems else f"{len(r.problems)} problem(s)"
            click.echo(
                f"{r.name}: {r.messages} messages, {r.bitrate} bit/s, worst-case load "
                f"{r.load_pct:.2f} % - {status}"
            )
            for p in r.problems:
                click.echo(f"  - {p}")
    return 1 if failed else 0
