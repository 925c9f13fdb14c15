"""``ehpv bench closed-loop``: real-time factor of the whole closed loop in virtual time.

Firmware (MCU model and every task) + plant (hydraulics, sensors, vehicle, GNSS) + both virtual
CAN buses with every frame encoded, protected and decoded, on one core. A short warm-up run
compiles and caches what is compiled; the timed runs are the paper's 1400 rpm / 38 deg /
0.21 rad/s left case and 20 s of the AB-line field run (GNSS and path following included).
``rtf`` = simulated seconds / wall seconds over both.
"""

from __future__ import annotations

import json
import time
from dataclasses import replace

import click

from tools.scenario import load_scenario, paper_case


def measure_rtf(field_seconds: float = 20.0) -> dict[str, float]:
    """Run the benchmark scenarios; return rtf overall and per scenario."""
    from tools.cosim import run_scenario

    warm = paper_case(900.0, 0.16, 16.0, "left")
    run_scenario(replace(warm, duration=0.6))
    runs = {
        "paper_1400_021_left": paper_case(1400.0, 0.21, 38.0, "left"),
        "ab_line_20s": replace(load_scenario("ab_line"), duration=field_seconds),
    }
    sim = wall = 0.0
    out: dict[str, float] = {}
    for name, sc in runs.items():
        t0 = time.perf_counter()
        res = run_scenario(sc)
        w = time.perf_counter() - t0
        sim += res.sim_seconds
        wall += w
        out[name] = round(res.sim_seconds / w, 2)
    out["rtf"] = round(sim / wall, 2)
    return out


@click.command("closed-loop")
@click.option("--json", "as_json", is_flag=True, help='Print {"rtf": n} as JSON.')
@click.option("--detail", is_flag=True, help="Also give the rtf of each benchmark scenario.")
def bench_closed_loop_cmd(as_json: bool, detail: bool) -> int:
    """Real-time factor of firmware + plant + both CAN buses in virtual time (target >= 20)."""
    r = measure_rtf()
    doc = r if detail else {"rtf": r["rtf"]}
    if as_json:
        click.echo(json.dumps(doc))
    else:
        for k, v in r.items():
            click.echo(f"{k:24s} rtf {v}")
    return 0
