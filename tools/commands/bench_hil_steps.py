"""``ehpv bench hil-steps``: the cost of each stage of one real-time node step."""

from __future__ import annotations

import json

import click

from tools.bench.hil_steps import measure
from tools.hil.rt_floor import normal_scheduling, scheduling_for


@click.command("hil-steps")
@click.option("--steps", type=click.IntRange(400, 100_000), default=4000, show_default=True)
@click.option(
    "--pause-us",
    type=click.FloatRange(0.0, 900.0),
    default=200.0,
    show_default=True,
    help="sleep between steps [us], as a run sleeps the rest of each period; 0: back to back "
    "(caches and the CPU kept warm: what the same code costs hot)",
)
@click.option(
    "--rt-priority",
    type=int,
    default=0,
    show_default=True,
    help="scheduling of the measurement, as a run's --rt-priority: 0 plain SCHED_OTHER with "
    "halting idle CPUs (the figures of docs/realtime.md's tables), -1 what a run gets (the best "
    "this machine grants, idle CPUs polling where granted), N > 0 SCHED_FIFO at N",
)
@click.option("--json", "as_json", is_flag=True)
def bench_hil_steps_cmd(steps: int, pause_us: float, rt_priority: int, as_json: bool) -> None:
    """Per-stage cost of one real-time step of each node: python-can, dbc.bus.wire on
    udp_multicast, and ehpv_shm (dbc.bus.shm)."""
    sched = scheduling_for(rt_priority, mlock=False)
    try:
        doc = measure(steps, pause_s=pause_us * 1e-6)
    finally:
        normal_scheduling()
    doc["scheduling"] = sched["policy"]
    doc["cpu_idle"] = sched["cpu_idle"]
    fault = doc["firmware_fault"]
    if fault is not None:
        click.echo(
            f"ehpv: the firmware faulted at step {fault['step']} ({fault['reason']}): its "
            "figures after that are of its safe state, not of a run; measure again",
            err=True,
        )
    if as_json:
        click.echo(json.dumps(doc, indent=1))
        return
    click.echo(f"scheduling {doc['scheduling']}; idle CPUs {doc['cpu_idle']}")
    for role, paths in doc["nodes"].items():
        for path, fig in paths.items():
            cells = ", ".join(
                f"{s} {v['cpu_p50_us']:.0f}/{v['cpu_p99_us']:.0f}" for s, v in fig.items()
            )
            click.echo(f"{role:8s} {path:10s} cpu p50/p99 [us]: {cells}")
    for role, ph in doc["phases"].items():
        cells = "; ".join(
            f"k%{n}: " + ", ".join(f"{r} {m:.0f}" for r, m in top) for n, top in ph["top"].items()
        )
        click.echo(f"{role:8s} step by phase, median cpu [us]: all {ph['median_us']:.0f}; {cells}")
    for key in ("transport", "transport_shm"):
        tr = doc[key]
        if "error" in tr:
            click.echo(f"transport floor: {tr['error']}")
            continue
        cells = ", ".join(
            f"{s} {tr[s]['cpu_p50_us']:.0f}/{tr[s]['cpu_p99_us']:.0f}"
            for s in ("send", "select", "recv", "total")
            if s in tr
        )
        click.echo(
            f"transport floor (one frame in, one out; {tr['interface']}) cpu p50/p99 [us]: {cells}"
        )
