"""``ehpv validate RUN...``: replay every run with its measured inputs, score it, draw the report.

Each run's spool command, engine speed and oil temperature drive the nominal plant model
(:class:`tools.diagnosis.replay.PlantReplay`); every output channel is then scored with the
reference study's metrics (:func:`tools.diagnosis.metrics.compare`: MAPE, RMSE, NRMSE, R^2,
identity-line slope and intercept, Welch t-test, Mann-Whitney U). ``--report DIR`` writes the
study's kinds of figures (PNG, matplotlib Agg): measured and simulated over time per run (its Fig.
10) and the identity plot of hydraulic power (its Fig. 11), plus ``validate.json``.

``--window to-peak`` scores each run only from its start to the end of its power ramp: the
study "evaluated [the hydraulic power] up to the point where the EHPV reached its maximum
power" (its Section 3.2). In the paper's test the power grows along the steering ramp and
collapses when the target angle is reached, so the window ends at the last sample whose
measured power is still at least half its maximum (a start-up spike cannot cut it short); the
hold after the ramp, where the power is small and a percentage error says little, is left
out. The default scores the whole record.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
from scipy import signal as sps

from dbc.errors import DataError
from tools.data import channels as ch
from tools.data import outputs
from tools.data.datafiles import Run, accounts
from tools.diagnosis import metrics
from tools.diagnosis.engine import NONE
from tools.diagnosis.replay import PlantReplay

_PLOT = ("hydraulic_power", "pressure_a", "pressure_b", "flow_a", "flow_b", "wheel_angle_left")


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def write_json(path: Path, payload: object) -> Path:
    """Strict JSON into a report folder (:func:`tools.data.outputs.write_json`)."""
    return outputs.write_json(path, payload, force=True)


def _save(fig, path: Path) -> Path:
    """A report figure (the folder was checked when the report began)."""
    return outputs.save_figure(fig, path, force=True, dpi=90)


def time_figure(run: Run, sims: Mapping[str, Mapping[str, np.ndarray]], path: Path) -> Path:
    """Measured and simulated channels of one run over time (engineering units)."""
    plt = _plt()
    fig, axes = plt.subplots(len(_PLOT), 1, figsize=(8, 2.0 * len(_PLOT)), sharex=True)
    for ax, c in zip(axes, _PLOT, strict=True):
        ax.plot(run.t, ch.from_si(c, run[c]), color="0.3", lw=0.6, label="measured")
        for label, sim in sims.items():
            ax.plot(run.t, ch.from_si(c, sim[c]), lw=1.0, label=label)
        ax.set_ylabel(f"{c}\n[{ch.file_unit(c)}]", fontsize=8)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8, loc="upper left")
    axes[0].set_title(run.name)
    axes[-1].set_xlabel("time [s]")
    fig.tight_layout()
    _save(fig, path)
    plt.close(fig)
    return path


def identity_figure(
    runs: Sequence[Run],
    sims: Sequence[Mapping[str, np.ndarray]],
    path: Path,
    channel: str = "hydraulic_power",
    stats: Sequence[Mapping[str, float]] | None = None,
) -> Path:
    """Identity plot per run: simulated against measured, 1:1 dashed, linear fit in red."""
    plt = _plt()
    n = len(runs)
    cols = min(3, n)
    rows = int(np.ceil(n / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(3.3 * cols, 3.1 * rows), squeeze=False)
    for k, (run, sim) in enumerate(zip(runs, sims, strict=True)):
        ax = axes[k // cols][k % cols]
        m = ch.from_si(channel, run[channel])
        s = ch.from_si(channel, sim[channel])
        ax.plot(m[::5], s[::5], ".", ms=1.5, color="tab:blue", alpha=0.5)
        lo, hi = float(min(m.min(), s.min())), float(max(m.max(), s.max()))
        ax.plot([lo, hi], [lo, hi], "k--", lw=1)
        if np.ptp(m) > 0:
            a, b = np.polyfit(m, s, 1)
            ax.plot([lo, hi], [a * lo + b, a * hi + b], "r-", lw=1)
        title = run.name
        if stats is not None:
            st = stats[k]
            title += f"\nMAPE {st['mape_pct']:.2f} %  R2 {st['r2']:.3f}"
        ax.set_title(title, fontsize=8)
        ax.set_xlabel(f"measured [{ch.file_unit(channel)}]", fontsize=8)
        ax.set_ylabel(f"simulated [{ch.file_unit(channel)}]", fontsize=8)
        ax.tick_params(labelsize=7)
    for k in range(n, rows * cols):
        axes[k // cols][k % cols].axis("off")
    fig.tight_layout()
    _save(fig, path)
    plt.close(fig)
    return path


def spectrum_figure(
    run: Run, sim: Mapping[str, np.ndarray], teeth: int, path: Path, channel: str = "pressure_a"
) -> Path:
    """Welch spectrum of one channel's residual with the engine order z n / 60 and harmonics."""
    plt = _plt()
    r = run[channel] - sim[channel]
    f, p = sps.welch(r - r.mean(), fs=1.0 / run.dt, nperseg=min(1024, len(r)))
    order = teeth * float(np.mean(run["engine_speed"])) / (2 * np.pi)
    fig, ax = plt.subplots(figsize=(7, 3))
    ax.semilogy(f, p)
    for h in (1, 2, 3):
        ax.axvline(h * order, color="r", ls=":", lw=1)
    ax.set_xlabel("frequency [Hz]")
    ax.set_ylabel(f"PSD of {channel} residual")
    ax.set_title(f"{run.name}: engine order z n/60 = {order:.1f} Hz (dotted, and harmonics)")
    fig.tight_layout()
    _save(fig, path)
    plt.close(fig)
    return path


# ----------------------------------------------------------------------------- validation


WINDOWS = ("record", "to-peak")


def scored_samples(run: Run, window: str = "record") -> int:
    """Number of leading samples of ``run`` that ``window`` scores (see the module docstring)."""
    if window not in WINDOWS:
        raise DataError(f"window {window!r}: expected one of {', '.join(WINDOWS)}")
    n = len(run.t)
    if window == "to-peak" and "hydraulic_power" in run.data:
        p = np.asarray(run["hydraulic_power"], float)
        n = int(np.nonzero(p >= 0.5 * np.max(p))[0][-1]) + 1
    return max(n, 2)


def validate_runs(
    runs: Sequence[Run],
    replay=None,
    channels: Sequence[str] = ch.OUTPUT_CHANNELS,
    window: str = "record",
) -> tuple[dict, list[dict[str, np.ndarray]]]:
    """Replay ``runs`` through the nominal model and score every channel of every run
    (over the samples that ``window`` selects; the replay always covers the whole record)."""
    if replay is None:
        replay = PlantReplay()
    sims = [replay.simulate(r, NONE, {}) for r in runs]
    out_runs = []
    for run, sim in zip(runs, sims, strict=True):
        k = scored_samples(run, window)
        out_runs.append(
            {
                "name": run.name,
                "file": run.source,
                "duration_s": run.duration,
                "window": window,
                "scored_s": float(run.t[k - 1] - run.t[0]),
                "channels": {c: metrics.compare(run[c][:k], sim[c][:k]) for c in channels},
            }
        )
    hp = [r["channels"]["hydraulic_power"] for r in out_runs if "hydraulic_power" in r["channels"]]
    hp = [x for x in hp if all(np.isfinite(x[k]) for k in ("mape_pct", "nrmse", "r2"))]
    summary = {}
    if hp:
        summary["hydraulic_power"] = {
            k: [float(min(x[k] for x in hp)), float(max(x[k] for x in hp))]
            for k in ("mape_pct", "nrmse", "r2", "u_p", "t_p")
        }
    return {"runs": out_runs, "summary": summary, "inputs": accounts(runs)}, sims


def write_validation_report(
    out: Path, runs: Sequence[Run], sims: Sequence[Mapping[str, np.ndarray]], result: dict
) -> list[Path]:
    """Figures and ``validate.json`` into ``out``."""
    files = [write_json(out / "validate.json", result)]
    for run, sim in zip(runs, sims, strict=True):
        files.append(time_figure(run, {"simulated": sim}, out / f"{_safe(run.name)}_time.png"))
    stats = [r["channels"]["hydraulic_power"] for r in result["runs"]]
    files.append(identity_figure(runs, sims, out / "identity_hydraulic_power.png", stats=stats))
    return files


def _safe(name: str) -> str:
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in name)
