"""``ehpv bench hil``: the real-time HIL against its targets, with the machine's timing floor."""

from __future__ import annotations

import json
import sys
from typing import Any

import click

from tools.bench.hil import bench_hil
from tools.hil import run as hil
from tools.hil.nodes import output_timing_options, pin_option
from tools.hil.rt_floor import mlock_option, rt_priority_option


@click.command("hil")
@click.option("--duration", type=float, default=60.0, show_default=True, help="simulated s")
@click.option(
    "--load",
    type=click.IntRange(0, 64),
    default=0,
    show_default=True,
    help="CPU-bound processes at normal priority to run beside the benchmark",
)
@rt_priority_option
@output_timing_options
@pin_option
@mlock_option
@hil.timeline_dir_option
@hil.run_trace_option
@click.option(
    "--force", is_flag=True, help="overwrite plant.npz, firmware.npz in --timeline-dir, --trace"
)
@click.option(
    "--interface",
    default=None,
    help="python-can interface of both buses [default: vcan where it exists, else ehpv_shm]",
)
@click.option("--no-compare", is_flag=True, help="skip the virtual-time reference run")
@click.option(
    "--seeds",
    type=click.IntRange(0, 64),
    default=8,
    show_default=True,
    help="virtual-time runs with the next N sensor-noise seeds: the spread of equally valid "
    "results beside the HIL's deviation (0: none)",
)
@click.option("--json", "as_json", is_flag=True)
def bench_hil_cmd(
    duration,
    load,
    rt_priority,
    spin,
    budget,
    pin,
    mlock,
    timeline_dir,
    interface,
    no_compare,
    seeds,
    trace_path,
    as_json,
    force,
) -> None:
    """Real-time HIL benchmark: lateness, drift, message periods, result vs virtual time."""
    doc = bench_hil(
        duration,
        load=load,
        rt_priority=rt_priority,
        spin_s=spin,
        budget_s=budget,
        pin=pin,
        mlock=mlock,
        timeline_dir=timeline_dir,
        interface=interface,
        compare=not no_compare,
        force=force,
        seeds=seeds,
        trace_path=trace_path,
    )
    if as_json:
        click.echo(json.dumps(doc, indent=1))
    else:
        for line in summary_lines(doc):
            click.echo(line)
    sys.exit(0 if doc["all_met"] else 1)


def summary_lines(doc: dict[str, Any]) -> list[str]:
    """The text report: the HIL's figures beside the floor's, then the verdicts."""
    lat = doc["lateness_ms"]
    fl = doc.get("floor") or {}
    fll = fl.get("lateness_ms", {})
    out = [
        f"load {doc['load']} processes; scheduling {doc['scheduling']}; idle CPUs "
        f"{doc.get('cpu_idle')}; load average "
        f"{doc['load_average']}, machine CPU [%] {doc['machine_cpu_pct']}",
        f"lateness p50 {lat['p50']} p99 {lat['p99']} max {lat['max']} ms; floor p50 "
        f"{fll.get('p50')} p99 {fll.get('p99')} max {fll.get('max')} ms",
        f"skipped {doc['skipped']} steps ({doc.get('skipped_pct')} %; floor "
        f"{doc.get('floor_skipped_pct')} %"
        f"{', beyond the 0.1 % target itself' if doc.get('floor_beyond_skipped_target') else ''}"
        f"), overruns "
        f"{doc['overruns']}, late outputs {doc.get('tx_late')}; drift {doc['drift_ms']} ms",
        f"period deviation p99 [%]: {doc['period_dev_pct_p99']}; floor interval deviation "
        f"p99 {fl.get('interval_dev_pct_p99')} %",
    ]
    for n, w in doc["step_work"].items():
        out.append(
            f"{n} step work [ms] wall {w['wall_ms']} cpu {w['cpu_ms']}; p99 = "
            f"{w['wall_frac_p99']} (cpu {w['cpu_frac_p99']}) of the period"
        )
        bp = w.get("by_phase") or {}
        if bp.get("phases"):
            med = " ".join(f"{ph['p50']:.3f}" for ph in bp["phases"])
            top = " ".join(f"{ph['top1_share']:.2f}" for ph in bp["phases"])
            out.append(
                f"{n} by phase of the {bp['cycle_steps']} ms cycle: work p50 [ms] {med}; "
                f"share of the costliest 1 % {top}; p99 / p50 {bp['p99_over_p50']}"
            )
        bs = w.get("by_stage") or {}
        if bs:
            st = ", ".join(f"{k} {v['p50'] * 1e3:.0f}/{v['p99'] * 1e3:.0f}" for k, v in bs.items())
            tail = " ".join(f"{k} {v['top1_share']:.2f}" for k, v in bs.items())
            out.append(
                f"{n} by stage, p50/p99 [us]: {st}; share of the costliest 1 % steps' work: {tail}"
            )
    out.append(f"result: { {k: v for k, v in doc['result'].items() if k != 'firmware'} }")
    if "result_dev_pct" in doc:
        out.append(f"vs virtual time [%]: {doc['result_dev_pct']}")
    sp = doc.get("seed_spread")
    if sp:
        out.append(
            f"vs virtual time, signed [%]: {sp['hil_dev_pct']}; seeds {sp['seeds'][0]} to "
            f"{sp['seeds'][-1]} span {sp['dev_pct']} (within: {sp['result_within_seed_spread']})"
        )
    out.append(f"checks: {doc['checks']}")
    out.append(
        f"all targets met: {doc['all_met']}; step work within 10 %: {doc['work_target_met']}"
    )
    return out


if __name__ == "__main__":
    bench_hil_cmd()
