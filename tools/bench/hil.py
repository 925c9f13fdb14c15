"""Benchmark of the real-time HIL on this host, judged against this machine's own floor.

Runs the paper's 1400 rpm, 0.21 rad/s, left case (ramp to 38 deg, then hold) for ``--duration``
seconds (60 by default) with ``ehpv hil run`` (plant and firmware processes on the host's
default buses: ``ehpv_shm`` without vcan, or ``--interface``), and beside it, from the same
epoch, with the same scheduling and under the same load, the bare 1 kHz loop of
:mod:`tools.hil.rt_floor` (30 us of work a period, at a phase of the period where neither node
wakes). ``--load N`` starts N CPU-bound processes at normal priority
for the run and stops them after. Then the same scenario in virtual time, and the targets:

- the firmware never faulted;
- skipped steps at most 0.1 % of the steps (both nodes); ``floor_beyond_skipped_target`` says
  when the bare loop beside the run skipped more than that itself (the verdict stands);
- loop lateness p99 (the worse node) at most the floor's lateness p99 + 0.1 ms;
- every periodic message's period deviation p99 at most the floor's interval deviation p99 +
  10 points (for a 1 ms message 10 points are 0.1 ms);
- drift of simulated against wall time at most 1 ms at the end;
- final front-axle angle, maximum and mean hydraulic power within 2 % of the virtual-time run.

Beside the last (``seed_spread``, with ``--seeds N``): the same scenario in virtual time with
the sensor-noise seeds after the scenario's, each figure's deviation from the reference run
(signed, %) at its least and most, and whether the HIL's signed deviation lies between them
(``result_within_seed_spread``). The maximum power is one sample of a noisy signal: the
microseconds by which frames arrive later than in virtual time move it by as much as another
seed does (``docs/realtime.md``), so a miss of the 2 % target there says more when it is set
beside the spread of equally valid runs. It is context, not a target.

Beside them (``step_work``, ``work_target_met``): each node's own work per step (its frames'
reception and delivery, the step, packing and sending; :mod:`tools.hil.realtime` ``work_ms``)
p50/p99/max in ms and as a fraction of the period, on the wall clock and on the thread's CPU
clock, against the budget of 10 % of the period at p99; ``by_phase`` folds it by the step's
phase in the 10 ms cycle (:func:`tools.hil.realtime.work_by_phase`): what one more frame in a
step costs, and whether the p99 is one phase's or the tail of all of them; ``by_stage`` splits
it into its stages (:func:`tools.hil.realtime.work_by_stage`: reception in the wait, at the
release and off the modelled wire, the step, packing, sending), each with its share of the
costliest 1 % of steps: the run's own profile of where a step's time goes.

``python -m tools bench hil --json`` prints the figures, the targets and whether each is met;
the exit status is 0 when all are met, 1 otherwise.

The document also holds the load average before and after the run and the machine's CPU shares
over it (``machine_cpu_pct``: busy, idle and steal from /proc/stat), because the figures depend
on what else runs. On this 2-core virtual machine a saturated guest is frozen by its host for
about 5 ms at a time (a CPU quota refilled every 100 ms; steal rises with it), which no
scheduling inside the guest can prevent: the floor shows it too, which is why the HIL is judged
against the floor measured at the same time.
"""

from __future__ import annotations

import os
import tempfile
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

from tools.hil import buses as hil_buses
from tools.hil import nodes as hil_nodes
from tools.hil import run as hil
from tools.hil.rt_floor import CpuLoad, FloorProcess

TARGETS = {
    "skipped_pct": 0.1,
    "lateness_p99_over_floor_ms": 0.1,
    "period_dev_over_floor_points": 10.0,
    "drift_ms": 1.0,
    "result_dev_pct": 2.0,
    "step_work_frac_p99": 0.10,
}
SCENARIO = "paper_1400_021_left"
FLOOR_PHASE_S = 0.75e-3  # the floor loop wakes here in each period: after both nodes' outputs


def bench_hil(
    duration: float = 60.0,
    *,
    load: int = 0,
    rt_priority: int = -1,
    spin_s: float | None = None,
    budget_s: float | None = None,
    pin: bool | None = None,
    mlock: bool | None = None,
    timeline_dir: Path | None = None,
    interface: str | None = None,
    compare: bool = True,
    force: bool = False,
    seeds: int = 0,
    trace_path: Path | None = None,
) -> dict[str, Any]:
    """Run the benchmark; the ``hil run`` document plus the floor, the reference and the
    verdicts. ``trace_path``: the plant's trace, as ``hil run --trace``."""
    hil.check_run_outputs(None, timeline_dir, force=force)  # before the load and the floor
    hil.check_node_outputs(None, trace_path, None, None, force)
    specs = hil_buses.bus_specs(interface)
    with tempfile.TemporaryDirectory(prefix="ehpv-bench-") as tmp, CpuLoad(load):
        floor_proc = FloorProcess(duration, FLOOR_PHASE_S, rt_priority, str(Path(tmp) / "f.json"))
        load0 = _loadavg()
        cpu0 = _cpu_times()
        t0 = time.monotonic()
        try:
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
                on_start=floor_proc.start,
                preflight=True,
                ignore_preflight=True,
                force=force,
                trace_path=trace_path,
            )
        finally:
            floor = floor_proc.result()
        doc["wall_s"] = round(time.monotonic() - t0, 2)
        doc["load_average"] = {"before": load0, "after": _loadavg()}
        doc["machine_cpu_pct"] = _cpu_share(cpu0, _cpu_times())
    doc["load"] = load
    doc["floor"] = floor
    doc["scheduling"] = {n: v.get("scheduling") for n, v in doc["nodes"].items()}
    # what the idle CPUs did (PM QoS, tools.hil.rt_floor.hold_cpu_idle_poll): the nodes' and
    # the floor loop's own requests, one system-wide state while any of them holds
    doc["cpu_idle"] = {n: v.get("cpu_idle") for n, v in doc["nodes"].items()} | {
        "floor": (floor or {}).get("cpu_idle")
    }
    doc["step_work"] = step_work(doc)
    checks = judge(doc, floor)
    if compare:
        sc = hil_nodes.load_hil_scenario(SCENARIO, duration)
        t1 = time.monotonic()
        ref = hil.virtual_result(sc)
        doc["virtual_time_result"] = ref
        doc["virtual_time_wall_s"] = round(time.monotonic() - t1, 2)
        dev = hil.result_deviation(doc["result"], ref)
        doc["result_dev_pct"] = dev
        checks["result_dev_pct"] = {k: v <= TARGETS["result_dev_pct"] for k, v in dev.items()}
        if seeds > 0:
            doc["seed_spread"] = seed_spread(sc, ref, doc["result"], seeds)
    doc["targets"] = TARGETS
    doc["checks"] = checks
    doc["all_met"] = _all(checks)
    doc["work_target_met"] = all(
        w["wall_frac_p99"] is not None and w["wall_frac_p99"] <= TARGETS["step_work_frac_p99"]
        for w in doc["step_work"].values()
    )
    return doc


def step_work(doc: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """Each node's own work per step, in ms and as a fraction of its (wall) period."""
    out = {}
    for name, n in doc["nodes"].items():
        period_ms = n["period_s"] / n["time_scale"] * 1e3
        wall, cpu = n.get("work_ms") or {}, n.get("work_cpu_ms") or {}

        def frac(q: dict[str, Any], key: str, period_ms: float = period_ms) -> float | None:
            v = q.get(key)
            return None if v is None else round(v / period_ms, 4)

        out[name] = {
            "wall_ms": wall,
            "cpu_ms": cpu,
            "wall_frac_p99": frac(wall, "p99"),
            "cpu_frac_p99": frac(cpu, "p99"),
            "step_only_ms": n.get("compute_ms"),
            # where the p99 comes from: the work by the step's phase in the 10 ms cycle
            "by_phase": n.get("work_by_phase") or {},
            # what it is made of: reception, step, packing, sending (WORK_STAGES)
            "by_stage": n.get("work_by_stage") or {},
        }
    return out


FIGURES = ("final_angle_deg", "max_power_w", "mean_power_w")


def signed_dev_pct(res: dict[str, Any], ref: dict[str, Any]) -> dict[str, float]:
    """``(res - ref) / |ref|`` [%] of each figure both hold."""
    out = {}
    for k in FIGURES:
        a, b = res.get(k), ref.get(k)
        if isinstance(a, int | float) and isinstance(b, int | float) and b != 0:
            out[k] = round((a - b) / abs(b) * 100.0, 3)
    return out


def seed_spread(sc: Any, ref: dict[str, Any], result: dict[str, Any], n: int) -> dict[str, Any]:
    """The virtual-time runs of ``sc`` with the ``n`` sensor-noise seeds after its own: each
    figure's least and most signed deviation from ``ref`` [%] (the reference's own, 0,
    included), and whether ``result``'s lies between them (module docstring)."""
    seeds = [sc.seed + i for i in range(1, n + 1)]
    devs = [signed_dev_pct(hil.virtual_result(replace(sc, seed=s)), ref) for s in seeds]
    hil_dev = signed_dev_pct(result, ref)
    # the reference is one of the equally valid runs: its own deviation, 0, is in the span
    spread = {
        k: [min(0.0, *(d[k] for d in devs)), max(0.0, *(d[k] for d in devs))]
        for k in FIGURES
        if all(k in d for d in devs)
    }
    return {
        "seeds": seeds,
        "dev_pct": spread,
        "hil_dev_pct": hil_dev,
        "result_within_seed_spread": {
            k: lo <= hil_dev[k] <= hi for k, (lo, hi) in spread.items() if k in hil_dev
        },
    }


def judge(doc: dict[str, Any], floor: dict[str, Any] | None) -> dict[str, Any]:
    """The targets of the module docstring, each True or False (floor-relative ones False
    when the floor could not be measured)."""
    fw = doc["result"].get("firmware", {})
    steps = sum(n["steps"] + n.get("skipped", 0) for n in doc["nodes"].values())
    skipped_pct = 100.0 * doc["skipped"] / steps if steps else 100.0
    doc["skipped_pct"] = round(skipped_pct, 4)
    checks: dict[str, Any] = {
        "no_firmware_fault": not fw.get("fault"),
        "skipped_pct": skipped_pct <= TARGETS["skipped_pct"],
        "drift_ms": abs(doc["drift_ms"] or 0.0) <= TARGETS["drift_ms"],
    }
    if floor is not None and floor.get("wakeups"):
        n = floor["wakeups"] + floor["skipped"]
        doc["floor_skipped_pct"] = round(100.0 * floor["skipped"] / n, 4)
        # the skipped-steps target is absolute: where the bare loop itself skipped more, the
        # machine missed it before the HIL could (said beside the verdict, which stands)
        doc["floor_beyond_skipped_target"] = doc["floor_skipped_pct"] > TARGETS["skipped_pct"]
    if floor is None or floor["lateness_ms"]["p99"] is None:
        checks["lateness_p99_vs_floor"] = False
        checks["period_dev_vs_floor"] = False
        return checks
    lat_limit = floor["lateness_ms"]["p99"] + TARGETS["lateness_p99_over_floor_ms"]
    dev_limit = floor["interval_dev_pct_p99"] + TARGETS["period_dev_over_floor_points"]
    doc["limits"] = {"lateness_p99_ms": round(lat_limit, 4), "period_dev_pct_p99": dev_limit}
    checks["lateness_p99_vs_floor"] = doc["lateness_ms"]["p99"] <= lat_limit
    checks["period_dev_vs_floor"] = {
        k: v <= dev_limit for k, v in doc["period_dev_pct_p99"].items()
    }
    return checks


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
