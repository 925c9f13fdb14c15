"""``ehpv inputs RUN...``: what each run file measured, what it did not, and what would be used.

The account of :mod:`tools.data.inputs` for every file, as ``validate`` and ``diagnose`` would read
it: time span, samples per channel, gaps, rejected CAN frames (per message and reason),
channels that start late or end early, implausible values, truncation, and the pieces a
command would use. Without ``--allow-gaps`` an incomplete file is refused in one line, as by
every command that reads runs.
"""

from __future__ import annotations

import click

from tools.data.datafiles import accounts, read_runs
from tools.data.outputs import dumps


@click.command("inputs")
@click.argument("runs", nargs=-1, required=True, type=click.Path(dir_okay=False))
@click.option("--allow-gaps", is_flag=True, help="Account for unmeasured spans, not refuse.")
@click.option("--json", "as_json", is_flag=True, help="Print the accounts as JSON.")
def inputs_cmd(runs: tuple[str, ...], allow_gaps: bool, as_json: bool) -> None:
    """Say what RUN files measured and what of them a command would use."""
    data = read_runs(runs, allow_gaps=allow_gaps)
    pieces = [
        {"name": r.name, "file": r.source, "t0_s": r.t[0], "t1_s": r.t[-1], "samples": len(r.t)}
        for r in data
    ]
    if as_json:
        click.echo(dumps({"inputs": accounts(data), "runs": pieces}, indent=2))
        return
    for line in dict.fromkeys(r.account.summary() for r in data if r.account is not None):
        click.echo(line)
