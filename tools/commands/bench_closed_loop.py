"""``ehpv bench closed-loop``: the real-time factor of the virtual-time co-simulation."""

from __future__ import annotations

import json

import click

from tools.bench.closed_loop import measure_rtf


@click.command("closed-loop")
@click.option("--json", "as_json", is_flag=True, help='Print {"rtf": n} as JSON.')
@click.option("--detail", is_flag=True, help="Also give the rtf of each benchmark scenario.")
@click.option("--daq", is_flag=True, help="Include the DAQ's 1 kHz frames on the steering I/O bus.")
def bench_closed_loop_cmd(as_json: bool, detail: bool, daq: bool) -> int:
    """Real-time factor of firmware + plant + both CAN buses in virtual time (target >= 20)."""
    r = measure_rtf(daq=daq)
    doc = r if detail else {"rtf": r["rtf"]}
    if as_json:
        click.echo(json.dumps(doc))
    else:
        for k, v in r.items():
            click.echo(f"{k:24s} rtf {v}")
    return 0
