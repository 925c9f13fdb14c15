"""``ehpv bench plant``: the batch plant's real-time factor and peak memory of a 60 s run."""

from __future__ import annotations

import json

import click

from tools.bench.plant import bench, peak_rss_60s


@click.command("plant")
@click.option("--json", "as_json", is_flag=True, help="Print the figures as JSON.")
@click.option("--seconds", default=10.0, show_default=True, help="Simulated time [s].")
def bench_plant_cmd(as_json: bool, seconds: float) -> None:
    """Real-time factor of the plant (10 s field-like replay) vs one scipy LSODA call.

    Targets: rtf >= 200, speedup >= 5, peak RSS of a 60 s run at 1 kHz < 300 MB.
    """
    if not seconds > 0:
        raise click.BadParameter("expected a positive duration", param_hint="--seconds")
    rep = bench(float(seconds))
    rep["peak_rss_mb"] = round(peak_rss_60s(), 1)
    if as_json:
        click.echo(json.dumps(rep))
    else:
        click.echo(
            f"plant rtf {rep['rtf']} | LSODA rtf {rep['reference']['rtf']} "
            f"(nrmse {rep['reference']['nrmse']:.2%}) | speedup {rep['speedup']}x | "
            f"peak RSS (60 s @ 1 kHz) {rep['peak_rss_mb']} MB"
        )
