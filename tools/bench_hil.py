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
"""

from __future__ import annotations

import json
import sys
import time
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
    rt_priority: int = 0,
    spin_s: float = 0.0,
    interface: str = "udp_multicast",
    compare: bool = True,
) -> dict[str, Any]:
    """Run the benchmark; the ``hil run`` document plus the reference and the verdicts."""
    specs = hil.bus_specs(interface)
    t0 = time.monotonic()
    doc = hil.run_hil(
        SCENARIO, specs, duration=duration, time_scale=1.0, rt_priority=rt_priority, spin_s=spin_s
    )
    doc["wall_s"] = round(time.monotonic() - t0, 2)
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


def _all(x: Any) -> bool:
    if isinstance(x, dict):
        return all(_all(v) for v in x.values())
    return bool(x)


@click.command("hil")
@click.option("--duration", type=float, default=60.0, show_default=True, help="simulated s")
@click.option("--rt-priority", type=int, default=0, help="SCHED_FIFO priority of both nodes")
@click.option("--spin", type=float, default=0.0, help="s of busy-wait before each deadline")
@click.option("--interface", default="udp_multicast", show_default=True)
@click.option("--no-compare", is_flag=True, help="skip the virtual-time reference run")
@click.option("--json", "as_json", is_flag=True)
def bench_hil_cmd(duration, rt_priority, spin, interface, no_compare, as_json) -> None:
    """Real-time HIL benchmark: lateness, drift, message periods, result vs virtual time."""
    doc = bench_hil(
        duration, rt_priority=rt_priority, spin_s=spin, interface=interface, compare=not no_compare
    )
    if as_json:
        click.echo(json.dumps(doc, indent=1))
    else:
        lat = doc["lateness_ms"]
        click.echo(
            f"lateness p50 {lat['p50']} p99 {lat['p99']} max {lat['max']} ms; overruns "
            f"{doc['overruns']}; drift {doc['drift_ms']} ms"
        )
        click.echo(f"period deviation p99 [%]: {doc['period_dev_pct_p99']}")
        click.echo(f"result: { {k: v for k, v in doc['result'].items() if k != 'firmware'} }")
        if "result_dev_pct" in doc:
            click.echo(f"vs virtual time [%]: {doc['result_dev_pct']}")
        click.echo(f"all targets met: {doc['all_met']}")
    sys.exit(0 if doc["all_met"] else 1)


if __name__ == "__main__":
    bench_hil_cmd()
