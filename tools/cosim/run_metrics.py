"""``ehpv run SCENARIO.toml``: one closed-loop scenario in virtual time, with its figures.

Figures by steering mode:

- ``ramp`` (the paper's test mode): the demo's per-case figures
  (:func:`tools.cosim.ramp.ramp_metrics`).
- ``path`` / ``guidance`` (field runs): cross-track error of the true rear-axle centre against
  the path. ``convergence_distance_m`` is the distance driven after engagement until the error
  stays within ``CONVERGED_M`` for the rest of the run; ``xte_rms_m`` / ``xte_max_m`` are taken
  after the first ``SETTLE_DISTANCE_M`` (30 m, the convergence budget of the guidance
  requirement) so they measure holding, not the approach.
- every mode: the steering controller's state transitions (time, from, to, exit reason), safety
  trips, the first cut-off command, CPU load, deadline misses and defects (a value clamped to
  its DBC range in operation), bus loads.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from tools.cosim.ramp import ramp_metrics
from tools.cosim.scenario import Scenario
from tools.data.outputs import save_figure

CONVERGED_M = 0.10  # m, |cross-track| bound that counts as converged
SETTLE_DISTANCE_M = 30.0  # m after engagement before the holding figures start


def cross_track(sc: Scenario, trace: dict[str, np.ndarray]) -> np.ndarray:
    """Signed cross-track error [m] (+ = left of the path) of the rear-axle centre."""
    assert sc.path is not None
    return sc.path.cross_track(trace["x"], trace["y"])


def path_metrics(sc: Scenario, trace: dict[str, np.ndarray]) -> dict[str, float]:
    """Convergence distance and holding cross-track figures of a field run."""
    t = trace["t"]
    e = cross_track(sc, trace)
    dist = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(trace["x"]), np.diff(trace["y"])))])
    i0 = int(np.searchsorted(t, sc.engage_s))
    d_eng = dist - dist[i0]
    outside = np.nonzero(np.abs(e[i0:]) > CONVERGED_M)[0]
    if outside.size == 0:
        conv = 0.0
    elif outside[-1] + i0 + 1 >= len(t):
        conv = math.inf
    else:
        conv = float(d_eng[outside[-1] + i0 + 1])
    hold = d_eng >= SETTLE_DISTANCE_M
    e_hold = e[hold]
    return {
        "initial_xte_m": float(e[i0]),
        "convergence_distance_m": conv,
        "xte_rms_m": float(np.sqrt(np.mean(e_hold**2))) if e_hold.size else math.nan,
        "xte_max_m": float(np.max(np.abs(e_hold))) if e_hold.size else math.nan,
        "xte_mean_m": float(np.mean(e_hold)) if e_hold.size else math.nan,
        "distance_m": float(d_eng[-1]),
    }


def safety_summary(res: Any) -> dict[str, Any]:
    """State transitions, trips and the first safe command after the first trip."""
    fw = res.firmware
    history = [
        {"t": round(float(h[0]), 6), "from": _name(h[1]), "to": _name(h[2]), "reason": _name(h[3])}
        for h in fw.get("history", [])
    ]
    trips = [h for h in history if h["to"] == "FAULT" or (h["from"] == "ENGAGED")]
    out: dict[str, Any] = {
        "transitions": history,
        "trips": len(trips),
        "first_trip": trips[0] if trips else None,
        "final_state": fw.get("state"),
        "exit_reason": fw.get("exit_reason"),
        "exit_reason_code": fw.get("exit_reason_code"),
        "dtc": fw.get("dtc"),
    }
    if trips:
        t_trip = trips[0]["t"]
        closed = [c for c in res.commands if c[0] >= t_trip - 1e-9 and not c[2]]
        neutral = [c for c in res.commands if c[0] >= t_trip - 1e-9 and c[1] == 0.0]
        out["cutoff_closed_at_plant_s"] = round(closed[0][0], 6) if closed else None
        out["spool_neutral_at_plant_s"] = round(neutral[0][0], 6) if neutral else None
    return out


def _finite(v: float) -> float | None:
    """Rounded for JSON; None for inf/nan (e.g. never converged), which JSON cannot carry."""
    return round(v, 5) if math.isfinite(v) else None


def _name(v: Any) -> Any:
    return getattr(v, "name", v)


def run_metrics(res: Any) -> dict[str, Any]:
    """All figures of one run (mode-dependent, see the module docstring)."""
    sc = res.scenario
    doc: dict[str, Any] = {
        "scenario": sc.name,
        "mode": sc.mode,
        "sim_seconds": round(res.sim_seconds, 3),
        "wall_seconds": round(res.wall_seconds, 3),
        "rtf": round(res.rtf, 2),
    }
    if sc.mode == "ramp":
        doc["metrics"] = {k: _finite(v) for k, v in ramp_metrics(sc, res.trace).items()}
    elif sc.mode in ("path", "guidance"):
        doc["metrics"] = {k: _finite(v) for k, v in path_metrics(sc, res.trace).items()}
    else:
        doc["metrics"] = {}
    doc["safety"] = safety_summary(res)
    fw = res.firmware
    doc["firmware"] = {
        "cpu_load": round(float(fw.get("cpu_load", math.nan)), 4),
        "deadline_misses": fw.get("deadline_misses"),
        "e2e_errors": fw.get("e2e_errors"),
        "defects": fw.get("defects", []),  # e.g. a value clamped to its DBC range
    }
    doc["buses"] = {
        name: {"load_pct": round(100.0 * b["load"], 2), "frames": b.get("frames_delivered", 0)}
        for name, b in res.buses.items()
    }
    doc["trace_sha256"] = res.trace_hash()
    return doc


def plot_run(res: Any, path: str, force: bool = False) -> None:
    """Angle, spool and power over time; for field runs also the path and the cross-track."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    sc = res.scenario
    tr = res.trace
    field = sc.mode in ("path", "guidance")
    fig, axes = plt.subplots(4 if field else 3, 1, figsize=(10, 11 if field else 8))
    t = tr["t"]
    axes[0].plot(t, np.degrees(tr["front_axle_angle"]), label="front-axle angle (true)")
    axes[0].set_ylabel("angle [deg]")
    axes[1].plot(t, tr["spool_position"] * 1e3, label="spool (true)")
    axes[1].plot(t, tr["spool_setpoint"] * 1e3, lw=0.7, label="set-point (drive x stroke)")
    axes[1].set_ylabel("spool [mm]")
    axes[2].plot(t, tr["hydraulic_power"])
    axes[2].set_ylabel("hydraulic power [W]")
    if field:
        e = cross_track(sc, tr)
        axes[3].plot(t, e * 100.0)
        axes[3].set_ylabel("cross-track [cm]")
        axes[3].set_ylim(-20, 110)
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.set_xlabel("time [s]")
    axes[0].legend(fontsize=8)
    axes[1].legend(fontsize=8)
    fig.suptitle(f"ehpv run {sc.name}")
    fig.tight_layout()
    save_figure(fig, path, force, dpi=110)
    plt.close(fig)
