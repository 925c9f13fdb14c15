"""What the selected model leaves unexplained: the residual, channel by channel, against noise.

After the diagnosis has selected its model (an effect, or none), every run is replayed with it
and each channel's residual r = measured - simulated is accounted for (:func:`account`):

- its size against the sensor noise the data show: the white level of the residual's spectrum
  (its median Welch PSD, bias-corrected, :func:`tools.diagnosis.signatures.noise_level`, which a
  slow model error or a narrow peak does not move), ``ratio`` = rms / noise; a channel a slower
  sensor holds between its samples is first reduced to those samples; a channel the model
  declares lagged (a sensor lag, whose noise passed through the lag too) is first whitened by
  the inverse lag;
- whiteness: the Ljung-Box statistic over 20 lags, summed over runs (chi-square);
- spectral peaks: the strongest narrow peak of each run's residual spectrum, with its frequency,
  whether it stays at one frequency in every run or follows an engine order (as the DAQ shows
  it: folded at the Nyquist frequency), and its prominence over the noise;
- shape: the share of the residual explained by a slow trend from the record's start, by a
  constant, by a line in the simulated channel (gain) and by its rate of change (lag-like);
- where: rms / noise during the rest before the manoeuvre, the ramp and the hold.

The verdict's rule (:func:`explained_share`): on the held-out runs, the share of the residual's
excess over the sensor noise (mean square minus noise variance, in units of each channel's noise
variance, summed over channels) that the selected model removes against its base model. An
effect that removes at least BULK of it is the verdict, and what it leaves that is significant is
reported beside it as the rest; one that removes less is reported as the part explained of an
``unexplained`` residual. The share is a ratio of two held-out figures, so it needs no knowledge
of which effect made the data.

A channel's residual is ``significant`` when it is material (rms at least RATIO_MIN times the
noise) and not noise-like (Ljung-Box p, or that of its mean against the noise, below P_WHITE, or a
narrow peak PEAK_MIN times the spectrum around it). RATIO_MIN is a bound on size, not on
chance: with N samples of white noise the rms ratio is sqrt(chi2_N / N), whose standard
deviation is 1 / sqrt(2 N), 0.007 for three 4 s records at 1 kHz, so 1.10 lies far beyond what
noise reaches; what it admits is an excess of up to 0.46 sigma rms (1.10^2 - 1 = 0.21 of the
noise variance). A residual of a replay that is not exact for the record (e.g. an input the
record does not carry) passes it and is reported, as it should be. The account's
``unexplained`` rows group
the significant channels: one sensor only, or
channels that are physically linked (the two hoses, the steering's motion), each with what its
residual looks like.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np
from scipy import stats

from plant.sensors import apparent_frequency
from tools.data.datafiles import Run
from tools.diagnosis import signatures as sg

BULK = 0.5  # share of the held-out excess residual an effect must explain to be the verdict
RATIO_MIN = 1.10  # rms / noise below which a residual is immaterial
P_WHITE = 1e-3  # Ljung-Box p-value below which a residual is not white
PEAK_MIN = 10.0  # narrow peak prominence (PSD / median PSD) that is not noise
LB_LAGS = 20
HIGH_ORDER = 60  # engine orders looked at for a peak (gear teeth and their harmonics)
SENSOR_CHANNELS = ("pressure_a", "pressure_b", "flow_a", "flow_b")
UNIT = {
    "spool_position": ("mm", 1e3),
    "pressure_a": ("bar", 1e-5),
    "pressure_b": ("bar", 1e-5),
    "flow_a": ("L/min", 6e4),
    "flow_b": ("L/min", 6e4),
    "wheel_angle_left": ("deg", 180.0 / math.pi),
    "wheel_angle_right": ("deg", 180.0 / math.pi),
}


def hold_step(residual: np.ndarray) -> int:
    """Samples per reading of a channel held between its samples (1 for a 1 kHz channel): the
    greatest common divisor of the distances between the residual's changes."""
    idx = np.flatnonzero(np.diff(residual) != 0)
    if idx.size < 3:
        return 1
    return max(int(np.gcd.reduce(np.diff(idx))), 1)


def spans(run: Run) -> dict[str, np.ndarray]:
    """Masks of the rest before the manoeuvre, the ramp and the hold, from the measured wheel
    angles (their mean, low-passed at 5 Hz): the ramp is where its rate exceeds a quarter of
    the largest."""
    ang = 0.5 * (run["wheel_angle_left"] + run["wheel_angle_right"])
    rate = np.abs(np.gradient(sg._lowpass(ang, run.dt, 5.0)))
    moving = rate > 0.25 * float(np.max(rate)) if rate.size and np.max(rate) > 0 else rate > 1
    n = len(ang)
    if not np.any(moving):
        return {"rest": np.ones(n, bool), "ramp": np.zeros(n, bool), "hold": np.zeros(n, bool)}
    first, last = int(np.argmax(moving)), n - 1 - int(np.argmax(moving[::-1]))
    k = np.arange(n)
    return {"rest": k < first, "ramp": (k >= first) & (k <= last), "hold": k > last}


def _order(freqs: Sequence[float], shaft: Sequence[float], fs: float) -> int | None:
    """The engine order m whose alias at the DAQ rate matches every run's peak (within 1.5 Hz
    or 2 %), or None."""
    for m in range(1, HIGH_ORDER + 1):
        if all(
            abs(apparent_frequency(m * f0, fs) - f) <= max(1.5, 0.02 * f)
            for f, f0 in zip(freqs, shaft, strict=True)
        ):
            return m
    return None


def channel_account(
    runs: Sequence[Run],
    sims: Sequence[Mapping[str, np.ndarray]],
    channel: str,
    lag_tau: float = 0.0,
) -> dict:
    """The residual account of one channel over ``runs`` (see the module docstring)."""
    # lazy: scipy: loaded when the account is computed
    from plant.sensor_effects import inverse_lag

    unit, scale = UNIT.get(channel, ("SI", 1.0))
    rms2 = noise2 = 0.0
    n_tot = 0
    q_sum, dof = 0.0, 0
    z2_sum = 0.0
    peaks, shaft = [], []
    share = {"trend": [], "offset": [], "gain": [], "lag": []}
    tau, drift, offset = [], [], []
    span_rms = {"rest": [], "ramp": [], "hold": []}
    for run, sim in zip(runs, sims, strict=True):
        m, s = np.asarray(run[channel], float), np.asarray(sim[channel], float)
        r = m - s
        if lag_tau > 0.0:  # the sensor noise went through the lag: whiten it back
            r = inverse_lag(r, run.dt, lag_tau)
        step = hold_step(r)
        sel = slice(0, None, step)
        rd, dt = r[sel], run.dt * step
        sigma = sg.noise_level(rd, dt)
        rms2 += float(np.dot(rd, rd))
        noise2 += sigma**2 * rd.size
        n_tot += rd.size
        q, k = sg.ljung_box(rd, LB_LAGS)
        q_sum, dof = q_sum + q, dof + k
        if sigma > 0:  # the mean against the noise: an offset is white once it is removed
            z2_sum += (float(np.mean(rd)) / sigma) ** 2 * rd.size
        pk = sg.narrow_peak(rd, dt, 5.0)
        peaks.append(pk)
        shaft.append(float(np.mean(run["engine_speed"])) / (2.0 * math.pi))
        r_raw = m - s
        tr = sg.trend_fit(r_raw, run.t)
        og = sg.offset_gain(r_raw, s)
        dv = sg.derivative_fit(r_raw, s, run.dt)
        ms = float(np.mean(r_raw * r_raw))
        share["trend"].append(tr["explained"])
        share["offset"].append(float(np.mean(r_raw)) ** 2 / ms if ms > 0 else 0.0)
        share["gain"].append(og["explained"])
        share["lag"].append(dv["explained"])
        tau.append(dv["tau"])
        drift.append(tr["drift"])
        offset.append(float(np.mean(r_raw)))
        for name, mask in spans(run).items():
            mk = mask[sel]
            if np.sum(mk) > 20 and sigma > 0:
                span_rms[name].append(float(np.sqrt(np.mean(rd[mk] ** 2))) / sigma)
    noise = math.sqrt(noise2 / n_tot) if n_tot else 0.0
    rms = math.sqrt(rms2 / n_tot) if n_tot else 0.0
    ratio = rms / noise if noise > 0 else (math.inf if rms > 0 else 1.0)
    p_white = float(stats.chi2.sf(q_sum, dof)) if dof else 1.0
    p_mean = float(stats.chi2.sf(z2_sum, len(runs)))
    best = max(peaks, key=lambda p: p["prominence"])
    prom = float(np.median([p["prominence"] for p in peaks]))
    freqs = [p["freq_hz"] for p in peaks]
    fs = 1.0 / runs[0].dt
    strong = prom >= PEAK_MIN
    # frequency and order from the runs that show the peak (an oscillation may die out at
    # some operating points)
    on = [k for k, p in enumerate(peaks) if p["prominence"] >= PEAK_MIN]
    f_on, n_on = [freqs[k] for k in on], [shaft[k] for k in on]
    spread = float(np.ptp(f_on)) if len(f_on) > 1 else 0.0
    order = _order(f_on, n_on, fs) if strong else None
    fixed = strong and spread <= 1.5 and (len(set(np.round(n_on, 1))) > 1 or order is None)
    significant = ratio >= RATIO_MIN and (min(p_white, p_mean) < P_WHITE or strong)
    shares = {k: float(np.median(v)) for k, v in share.items()}
    return {
        "channel": channel,
        "unit": unit,
        "rms": rms * scale,
        "noise": noise * scale,
        "ratio": ratio,
        "excess": math.sqrt(max(rms**2 - noise**2, 0.0)) * scale,
        "ljung_box": {"q": q_sum, "dof": dof, "p": p_white},
        "mean_p": p_mean,
        "peak": {
            "freq_hz": float(best["freq_hz"]),
            "freq_per_run_hz": freqs,
            "prominence": prom,
            "engine_order": order,
            "fixed_frequency": bool(fixed),
        },
        "shape_share": shares,
        "lag_like_ms": 1e3 * float(np.median(tau)),
        "drift": float(np.median(drift)) * scale,
        "offset": float(np.median(offset)) * scale,
        "spans": {k: float(np.median(v)) if v else None for k, v in span_rms.items()},
        "whitened_by_lag_ms": 1e3 * lag_tau if lag_tau > 0 else None,
        "significant": bool(significant),
    }


LINKS = (
    ("pressure_a", "flow_a"),  # hose A
    ("pressure_b", "flow_b"),  # hose B
    ("spool_position", "flow_a", "flow_b", "wheel_angle_left", "wheel_angle_right"),  # motion
)


def describe(acc: Mapping) -> str:
    """What a channel's residual looks like, in words (the strongest of its shapes)."""
    c, u = acc["channel"], acc["unit"]
    sh = acc["shape_share"]
    pk = acc["peak"]
    words = []
    if pk["prominence"] >= PEAK_MIN:
        f = pk["freq_hz"]
        if pk["engine_order"] is not None:
            words.append(f"periodic at {f:.1f} Hz, engine order {pk['engine_order']} (as sampled)")
        elif pk["fixed_frequency"]:
            words.append(f"periodic at {f:.2f} Hz in every run showing it, not an engine order")
        else:
            words.append(
                f"narrow peaks at {', '.join(f'{x:.1f}' for x in pk['freq_per_run_hz'])} Hz"
            )
    # the simplest shape that explains about as much as the best (a line in the signal also
    # fits a constant)
    top = max(sh.values())
    kind = next(k for k in ("offset", "trend", "lag", "gain") if sh[k] >= top - 0.05)
    if sh[kind] >= 0.3:
        if kind == "lag":
            words.append(
                f"lag-like, the residual correlates with d/dt of {c}, {acc['lag_like_ms']:.0f} ms "
                f"({100 * sh['lag']:.0f} % of it)"
            )
        elif kind == "trend":
            words.append(
                f"drift-like, growing from the record's start by {acc['drift']:+.3g} {u} "
                f"({100 * sh['trend']:.0f} %)"
            )
        elif kind == "offset":
            words.append(f"offset-like, {acc['offset']:+.3g} {u} ({100 * sh['offset']:.0f} %)")
        else:
            words.append(f"proportional to the signal ({100 * sh['gain']:.0f} %)")
    if not words:
        words.append("broadband, not white")
    sp = {k: v for k, v in acc["spans"].items() if v is not None}
    if sp:
        words.append("rms/noise " + ", ".join(f"{k} {v:.1f}" for k, v in sp.items()))
    return "; ".join(words)


def account(
    runs: Sequence[Run],
    sims: Sequence[Mapping[str, np.ndarray]],
    channels: Sequence[str],
    lags: Mapping[str, float] | None = None,
) -> dict:
    """The residual account of every channel and the ``unexplained`` rows (module docstring).

    ``lags``: channels the model declares lagged by a sensor lag [s] (their residual is
    whitened by the inverse lag first).
    """
    lags = dict(lags or {})
    per = {c: channel_account(runs, sims, c, lags.get(c, 0.0)) for c in channels}
    sig = [c for c in channels if per[c]["significant"]]
    rows = []
    left = list(sig)
    while left:  # the significant channels that physical links join, transitively
        group = [left.pop(0)]
        grew = True
        while grew:
            grew = False
            for o in list(left):
                if any(o in link and any(g in link for g in group) for link in LINKS):
                    group.append(o)
                    left.remove(o)
                    grew = True
        where = group[0] + " only" if len(group) == 1 else ", ".join(group) + " together"
        rows.append(
            {
                "channels": group,
                "scope": "one sensor" if len(group) == 1 else "linked channels",
                "size": {g: {"rms_over_noise": per[g]["ratio"], "excess": per[g]["excess"],
                             "unit": per[g]["unit"]} for g in group},
                "looks_like": f"{where}: " + " | ".join(describe(per[g]) for g in group),
            }
        )  # fmt: skip
    return {"channels": per, "unexplained": rows}


def explained_share(
    runs: Sequence[Run],
    before: Sequence[Mapping[str, np.ndarray]],
    after: Sequence[Mapping[str, np.ndarray]],
    channels: Sequence[str],
    lags: Mapping[str, float] | None = None,
) -> dict:
    """Share of the excess residual of ``before`` (the base model) that ``after`` (the selected
    model) removes on ``runs`` (the held-out runs): ``1 - sum_c E_after,c / sum_c E_before,c``
    with ``E_c = max(rms_c^2 / sigma_c^2 - 1, 0)``, sigma_c the sensor noise that the selected
    model's residual shows (the white level of its spectrum, as in :func:`channel_account`, which
    the base model's slow or narrow errors do not move). Also each channel's share."""
    lags = dict(lags or {})
    num = den = 0.0
    per = {}
    for c in channels:
        a = channel_account(runs, after, c, lags.get(c, 0.0))
        b = channel_account(runs, before, c, lags.get(c, 0.0))
        sigma = a["noise"]
        if sigma <= 0:
            continue
        ea = max((a["rms"] / sigma) ** 2 - 1.0, 0.0)
        eb = max((b["rms"] / sigma) ** 2 - 1.0, 0.0)
        num, den = num + ea, den + eb
        per[c] = 1.0 - ea / eb if eb > 0 else None
    share = 1.0 - num / den if den > 0 else 0.0
    return {"share": share, "bulk": BULK, "channels": per}
