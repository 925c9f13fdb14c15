"""``ehpv bench can``: encode and decode throughput of the DBC codecs on the buses' frame mix."""

from __future__ import annotations

import json

import click

from tools.bench.can import measure


@click.command("can")
@click.option("--json", "as_json", is_flag=True, help="Print the result as JSON.")
@click.option("--frames", default=20_000, show_default=True, help="Frames per pass.")
@click.option("--repeats", default=3, show_default=True, help="Passes; the best counts.")
def bench_can_cmd(as_json: bool, frames: int, repeats: int) -> None:
    """Time encode + CRC/counter protection + decode per frame (target <= 10 us)."""
    res = measure(frames=frames, repeats=repeats)
    if as_json:
        click.echo(json.dumps(res))
    else:
        click.echo(
            f"{res['us_per_frame']:.2f} us per frame (encode + protection + decode), "
            f"best of {repeats} x {frames} frames of the shipped schedule"
        )
