"""``ehpv regress``: the firmware regression suite, closed loop in virtual time, golden traces.

Each scenario of :data:`SUITE` runs through :func:`tools.cosim.engine.run_scenario` and is compared
with its golden file ``tools/cosim/golden/<scenario>.npz``:

- channels (:data:`CHANNELS`) decimated to 10 ms and quantised to a fixed step, stored as
  int32 first differences (they compress to a few kB per scenario), each compared within its
  absolute tolerance;
- the steering controller's state transitions (from, to, exit reason; time within 2 ms);
- the sha256 of the full-resolution trace: equal hashes mean the rerun is bit-identical
  (reported, and required between two runs on the same machine; a different numeric library
  build may change the last bits, which the tolerances absorb).

A failing scenario prints, per channel, the largest deviation, when it happened and the
tolerance. ``--update`` rewrites the golden files from the current code. Exit status: 0 all
passed, 1 any failed (or a golden file is missing).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from tools.cosim.scenario import SCENARIO_DIR, load_scenario
from tools.data.outputs import write_with

GOLDEN_DIR = Path(__file__).with_name("golden")
DECIMATE_S = 0.01  # s between stored samples
TIME_TOL = 0.002  # s, state-transition times

SUITE = (
    "paper_900_016_left",
    "paper_1400_021_left",
    "paper_2200_026_right",
    "ab_line",
    "curve_30m",
    "guidance_ab_line",
    "fault_wheel_disagreement",
    "fault_lvdt_timeout",
    "fault_operator_override",
    "fault_spool_stuck",
)


@dataclass(frozen=True)
class Channel:
    """A stored channel: quantisation step and comparison tolerance (SI, absolute)."""

    name: str
    quantum: float
    tol: float
    unit: str  # for the diff, with the factor from SI
    factor: float


CHANNELS = (
    Channel("front_axle_angle", 1e-5, math.radians(0.05), "deg", 180.0 / math.pi),
    Channel("spool_position", 1e-7, 5e-5, "mm", 1e3),
    Channel("solenoid_drive", 1e-4, 0.05, "", 1.0),
    Channel("cutoff_cmd", 1.0, 0.5, "", 1.0),
    Channel("pressure_a", 1e3, 3e5, "bar", 1e-5),
    Channel("pressure_b", 1e3, 3e5, "bar", 1e-5),
    Channel("flow_a", 1e-7, 3e-6, "L/min", 6e4),
    Channel("flow_b", 1e-7, 3e-6, "L/min", 6e4),
    Channel("hydraulic_power", 0.1, 25.0, "W", 1.0),
    Channel("x", 1e-4, 0.02, "m", 1.0),
    Channel("y", 1e-4, 0.02, "m", 1.0),
)


def _decimated(trace: dict[str, np.ndarray]) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    t = trace["t"]
    dt = float(np.median(np.diff(t))) if t.size > 1 else DECIMATE_S
    step = max(1, round(DECIMATE_S / dt))
    idx = np.arange(0, t.size, step)
    return t[idx], {c.name: trace[c.name][idx] for c in CHANNELS}


def _quantise(x: np.ndarray, q: float) -> np.ndarray:
    return np.round(np.nan_to_num(x, nan=0.0) / q).astype(np.int64)


def _transitions(fw: dict[str, Any]) -> list[tuple[float, str, str, str]]:
    return [(float(h[0]), _name(h[1]), _name(h[2]), _name(h[3])) for h in fw.get("history", [])]


def _name(v: Any) -> str:
    return str(getattr(v, "name", v))


def write_golden(name: str, res: Any, golden_dir: Path = GOLDEN_DIR) -> Path:
    """Store the compact golden record of run ``res`` as ``<golden_dir>/<name>.npz``."""
    golden_dir.mkdir(parents=True, exist_ok=True)
    t, ch = _decimated(res.trace)
    arrays: dict[str, np.ndarray] = {}
    for c in CHANNELS:
        qv = _quantise(ch[c.name], c.quantum)
        arrays[c.name] = np.diff(qv, prepend=0).astype(np.int32)
    meta = {
        "scenario": name,
        "n": int(t.size),
        "t0": float(t[0]) if t.size else 0.0,
        "dt": DECIMATE_S,
        "quantum": {c.name: c.quantum for c in CHANNELS},
        "sha256": res.trace_hash(),
        "transitions": _transitions(res.firmware),
    }
    arrays["meta"] = np.array(json.dumps(meta))
    path = golden_dir / f"{name}.npz"
    # --update replaces the golden on purpose; atomically, so an interrupted update keeps it
    return write_with(path, lambda tmp: np.savez_compressed(tmp, **arrays), force=True)


def read_golden(path: Path) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """(metadata, channels in SI) of a golden file."""
    with np.load(path, allow_pickle=False) as z:
        meta = json.loads(str(z["meta"]))
        chans = {
            c.name: np.cumsum(z[c.name].astype(np.int64)) * meta["quantum"][c.name]
            for c in CHANNELS
            if c.name in z
        }
    return meta, chans


def compare(name: str, res: Any, golden_dir: Path = GOLDEN_DIR) -> dict[str, Any]:
    """Compare run ``res`` with its golden file: ``{"ok", "bit_identical", "diffs": [...]}``."""
    path = golden_dir / f"{name}.npz"
    if not path.is_file():
        return {"ok": False, "bit_identical": False, "diffs": [f"no golden file {path}"]}
    meta, gold = read_golden(path)
    t, cur = _decimated(res.trace)
    diffs: list[str] = []
    if t.size != meta["n"]:
        diffs.append(f"trace length {t.size} samples, golden {meta['n']}")
    n = min(t.size, meta["n"])
    for c in CHANNELS:
        if c.name not in gold:
            continue
        a = _quantise(cur[c.name][:n], c.quantum) * c.quantum
        err = np.abs(a - gold[c.name][:n])
        if n and float(np.max(err)) > c.tol:
            i = int(np.argmax(err))
            diffs.append(
                f"{c.name}: max |diff| {err[i] * c.factor:.4g} {c.unit} at t = {t[i]:.3f} s "
                f"(now {a[i] * c.factor:.4g}, golden {gold[c.name][i] * c.factor:.4g}; "
                f"tolerance {c.tol * c.factor:.4g} {c.unit}); "
                f"{int(np.sum(err > c.tol))} of {n} samples out"
            )
    now = _transitions(res.firmware)
    was = [tuple(x) for x in meta["transitions"]]
    if [x[1:] for x in now] != [x[1:] for x in was] or any(
        abs(a[0] - b[0]) > TIME_TOL for a, b in zip(now, was, strict=False)
    ):
        diffs.append(f"state transitions differ: now {now}, golden {was}")
    return {"ok": not diffs, "bit_identical": res.trace_hash() == meta["sha256"], "diffs": diffs}


def run_suite(
    names: tuple[str, ...] | list[str] = SUITE,
    *,
    update: bool = False,
    golden_dir: Path = GOLDEN_DIR,
    firmware_extra: dict | None = None,
    echo=None,
) -> dict[str, Any]:
    """Run (and compare or update) the named scenarios; the JSON document of ``ehpv regress``."""
    # lazy: the closed loop loads the numba plant, the firmware and python-can
    from tools.cosim.engine import run_scenario

    failed: list[str] = []
    details: dict[str, Any] = {}
    passed = 0
    for name in names:
        sc = load_scenario(SCENARIO_DIR / f"{name}.toml")
        res = run_scenario(sc, firmware_extra=firmware_extra)
        if update:
            write_golden(name, res, golden_dir)
            passed += 1
            details[name] = {"ok": True, "updated": True, "sha256": res.trace_hash()}
        else:
            r = compare(name, res, golden_dir)
            details[name] = r
            if r["ok"]:
                passed += 1
            else:
                failed.append(name)
        if echo is not None:
            d = details[name]
            tag = "updated" if update else ("ok" if d["ok"] else "FAILED")
            same = "" if update else (", bit-identical" if d["bit_identical"] else ", hash differs")
            echo(f"{name:28s} {tag}{same} ({res.wall_seconds:.1f} s)")
            for line in d.get("diffs", []):
                echo(f"    {line}")
    return {
        "scenarios": len(names),
        "passed": passed,
        "failed": failed,
        "details": details,
    }
