"""Benchmark of the real-time HIL on this host: plant and firmware processes over udp_multicast.

Runs the paper's 1400 rpm, 0.21 rad/s, left case (ramp to 38 deg, then hold) for ``--duration``
seconds (60 by default) with ``ehpv hil run``, runs the same scenario in virtual time, and checks
the targets:

- loop lateness p99 <= 0.5 ms at 1 kHz (both nodes);
- drift of simulated against wall time <= 1 ms at the end;
- every periodic message's period within 10 % of its DBC cycle time at p99;
- final front-axle angle, maximum and mean hydraulic power within 2 % of the virtual-time run.

``python -m tools.bench_hil --json`` prints the figures, the targets and whether each is met;
the exit status is 0 when all are met, 1 otherwise.

The document also holds the load average before and after the run and the machine's CPU shares
over it (``machine_cpu_pct``: busy, idle and steal from /proc/stat), because the figures depend
on what else runs. On this 2-core virtual machine a saturated guest (other jobs using both
cores) is frozen by its host for about 5 ms at a time, always in the last milliseconds before a
100 ms boundary of the wall clock (a CPU quota refilled every 100 ms; steal rises with it):
both nodes then skip about five steps at once (``skip_events``, ``longest_skip``), which no
scheduling inside the guest can prevent, and which the period figures count. Compare figures
only between runs at a similar load.
"""

from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path
from typing import Any

import click

from tools import hil

TARGETS = {
    "lateness_p99_ms": 0.5,
    "drift_ms": 1.0,
    "period_dev_pct_p99": 10.0,
    "result_dev_pct": 2.0,
}
SCENARIO = "paper_1400_021_left"


def bench_hil(
    duration: float = 60.0,
    *,
    rt_priority: int = -1,
    spin_s: float | None = None,
    budget_s: float | None = None,
    pin: bool = False,
    mlock: bool | None = None,
    timeline_dir: Path | None = None,
    interface: str = "udp_multicast",
    compare: bool = True,
) -> dict[str, Any]:
    """Run the benchmark; the ``hil run`` document plus the reference and the verdicts."""
    specs = hil.bus_specs(interface)
    load0 = _loadavg()
    cpu0 = _cpu_times()
    t0 = time.monotonic()
    doc = hil.run_hil(
        SCENARIO,
        specs,
        duration=duration,
        time_scale=1.0,
        rt_priority=rt_priority,
        spin_s=spin_s,
        budget_s=budget_s,
        pin=pin,
        mlock=mlock,
        timeline_dir=timeline_dir,
    )
    doc["wall_s"] = round(time.monotonic() - t0, 2)
    doc["load_average"] = {"before": load0, "after": _loadavg()}
    doc["machine_cpu_pct"] = _cpu_share(cpu0, _cpu_times())
    checks: dict[str, Any] = {
        "lateness_p99_ms": doc["lateness_ms"]["p99"] <= TARGETS["lateness_p99_ms"],
        "drift_ms": abs(doc["drift_ms"]) <= TARGETS["drift_ms"],
        "period_dev_pct_p99": {
            k: v <= TARGETS["period_dev_pct_p99"] for k, v in doc["period_dev_pct_p99"].items()
        },
    }
    if compare:
        sc = hil.load_hil_scenario(SCENARIO, duration)
        t1 = time.monotonic()
        ref = hil.virtual_result(sc)
        doc["virtual_time_result"] = ref
        doc["virtual_time_wall_s"] = round(time.monotonic() - t1, 2)
        dev = hil.result_deviation(doc["result"], ref)
        doc["result_dev_pct"] = dev
        checks["result_dev_pct"] = {k: v <= TARGETS["result_dev_pct"] for k, v in dev.items()}
    doc["targets"] = TARGETS
    doc["checks"] = checks
    doc["all_met"] = _all(checks)
    return doc


def _loadavg() -> list[float] | None:
    try:
        return [round(x, 2) for x in os.getloadavg()]
    except OSError:
        return None


def _cpu_times() -> list[int] | None:
    """The aggregate ``cpu`` line of /proc/stat (jiffies: user nice system idle iowait irq
    softirq steal ...), or None where there is none."""
    try:
        with open("/proc/stat", encoding="ascii") as f:
            fields = f.readline().split()
    except OSError:
        return None
    return [int(x) for x in fields[1:9]] if fields and fields[0] == "cpu" else None


def _cpu_share(a: list[int] | None, b: list[int] | None) -> dict[str, float] | None:
    """Busy, idle and steal shares [%] of all CPUs between two /proc/stat readings. Steal is
    time the hypervisor ran something else while this machine's CPUs wanted to run."""
    if a is None or b is None:
        return None
    d = [y - x for x, y in zip(a, b, strict=True)]
    total = sum(d)
    if total <= 0:
        return None
    idle = d[3] + d[4]
    return {
        "busy": round(100.0 * (total - idle - d[7]) / total, 1),
        "idle": round(100.0 * idle / total, 1),
        "steal": round(100.0 * d[7] / total, 2),
    }


def _all(x: Any) -> bool:
    if isinstance(x, dict):
        return all(_all(v) for v in x.values())
    return bool(x)


@click.command("hil")
@click.option("--duration", type=float, default=60.0, show_default=True, help="simulated s")
@click.option(
    "--rt-priority",
    type=int,
    default=-1,
    show_default=True,
    help="SCHED_FIFO priority of both nodes and the floor loop (-1: the best granted, 0: off)",
)
@click.option(
    "--spin", type=float, default=None, help="wall s of busy-wait before each output instant"
)
@click.option(
    "--budget", type=float, default=None, help="simulated s from release to output (0: off)"
)
@click.option("--pin", is_flag=True, help="pin the plant and the firmware to a CPU each")
@click.option(
    "--mlock/--no-mlock", default=None, help="lock both nodes' memory [on unless --rt-priority 0]"
)
@click.option(
    "--timeline-dir",
    type=click.Path(file_okay=False, path_type=Path),
    default=None,
    help="keep per-step timing and reception stamps of both nodes (.npz) here",
)
@click.option("--interface", default="udp_multicast", show_default=True)
@click.option("--no-compare", is_flag=True, help="skip the virtual-time reference run")
@click.option("--json", "as_json", is_flag=True)
def bench_hil_cmd(
    duration, rt_priority, spin, budget, pin, mlock, timeline_dir, interface, no_compare, as_json
) -> None:
    """Real-time HIL benchmark: lateness, drift, message periods, result vs virtual time."""
    doc = bench_hil(
        duration,
        rt_priority=rt_priority,
        spin_s=spin,
        budget_s=budget,
        pin=pin,
        mlock=mlock,
        timeline_dir=timeline_dir,
        interface=interface,
        compare=not no_compare,
    )
    if as_json:
        click.echo(json.dumps(doc, indent=1))
    else:
        lat = doc["lateness_ms"]
        click.echo(
            f"lateness p50 {lat['p50']} p99 {lat['p99']} max {lat['max']} ms; overruns "
            f"{doc['overruns']}; drift {doc['drift_ms']} ms"
        )
        click.echo(
            f"skipped steps {doc.get('skipped')}, late outputs {doc.get('tx_late')}; load "
            f"{doc['load_average']}, machine CPU [%] {doc['machine_cpu_pct']}"
        )
        click.echo(f"period deviation p99 [%]: {doc['period_dev_pct_p99']}")
        click.echo(f"result: { {k: v for k, v in doc['result'].items() if k != 'firmware'} }")
        if "result_dev_pct" in doc:
            click.echo(f"vs virtual time [%]: {doc['result_dev_pct']}")
        click.echo(f"all targets met: {doc['all_met']}")
    sys.exit(0 if doc["all_met"] else 1)


if __name__ == "__main__":
    bench_hil_cmd()
