"""Model-discrepancy diagnosis: from residual signatures to the named effect and its measured gain.

Procedure (``docs/architecture.md``, "One diagnosis"):

1. Replay every run with its measured inputs through the nominal model.
2. Split the runs into training and held-out runs (:func:`split_runs`); the fit never sees the
   held-out runs.
3. Prescreen of the full effect catalogue: the signatures of the training residuals
   (:mod:`tools.diagnosis.signatures`) give each candidate a plausibility, and a score test inside
   the simulator (one finite-difference run per training run: the linearised fit, see
   :func:`probe_job`) gives the share of the residual it can explain and a start value.
4. "No effect", the three best prescreened candidates and any other candidate that both its
   signature and its score test support are fitted in full with scipy.optimize (bounded Brent
   for one parameter, Nelder-Mead in the unit box for several) on the training runs. A base
   model with two or more effects also has the joint candidate: all their levels refitted
   together (a refit one effect at a time, as iterated passes do, is a block coordinate
   descent that stops short where the effects' residuals overlap); it is always fitted in full.
5. Model selection. With unknown noise variance per channel the Gaussian log-likelihood gives
   ``BIC = sum_c N_c ln(RSS_c / N_c) + k ln N`` (Schwarz 1978), N_c counted as *effective*
   samples (AR(1) correction of the residual autocorrelation, so coloured noise is not taken
   for evidence). A candidate is supported when its BIC drop against "no effect" is strong
   (> 10) on the training runs *and* its held-out log-likelihood gain is strong (> 10) on runs
   the fit did not see *and* it lowers the held-out NRMSE of the channels it changes by at
   least 2 % (a gain worth a parameter). Supported candidates rank by the sum of the two
   log-likelihood figures; "no effect" is a real
   candidate and wins when nothing is supported.
6. The winner's extended model goes to a parameter file; its gain is the held-out NRMSE and
   MAPE before and after, over the channels the effect changes.

Nothing here knows which effect made the data: every run is a file of channels, and every
catalogue effect is always a candidate.
"""

from __future__ import annotations

import concurrent.futures as cf
import math
import sys
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from functools import partial
from typing import Protocol

import numpy as np
from scipy import optimize

from dbc.errors import DivergenceError
from plant.effects import CATALOGUE
from tools.data.datafiles import Run
from tools.diagnosis import metrics
from tools.diagnosis import residual_account as ra
from tools.diagnosis import signatures as sg

FIT_CHANNELS: tuple[str, ...] = (
    "spool_position",
    "pressure_a",
    "pressure_b",
    "flow_a",
    "flow_b",
    "wheel_angle_left",
    "wheel_angle_right",
)
STRONG = 10.0  # BIC / log-likelihood difference taken as strong evidence (Kass & Raftery 1995)
TOP_ALWAYS = 3  # best prescreened candidates always fitted in full
MAX_FULL = 3  # at most this many full fits of plant effects
SENSOR_FULL = 4  # and at most this many of sensor effects (cheap: no plant replay)
TOUCH = 2.0  # a channel is changed by an effect when the change exceeds 2 sigma of its noise
MATERIAL = 0.02  # least relative held-out NRMSE reduction worth an extra model parameter


@dataclass(frozen=True)
class Param:
    """A fitted parameter of an effect: name, unit (as in the catalogue) and its range."""

    name: str
    unit: str
    lo: float
    hi: float
    neutral: float = 0.0  # the value at which the effect is off


@dataclass(frozen=True)
class Candidate:
    """One candidate extension: a catalogue effect, its free parameters, fixed choices."""

    effect: str
    params: tuple[Param, ...]
    signature: str = ""
    fixed: tuple[tuple[str, str], ...] = ()  # e.g. (("channel", "pressure_a"),) for a sensor

    @property
    def key(self) -> str:
        if not self.fixed:
            return self.effect
        return self.effect + "[" + ",".join(f"{v}" for _, v in self.fixed) + "]"

    @property
    def k(self) -> int:
        return len(self.params)

    @property
    def effects(self) -> tuple[str, ...]:
        """The catalogue effects the candidate sets: its own, or a joint refit's members (its
        parameters are named ``effect.parameter``)."""
        if self.effect != JOINT:
            return (self.effect,)
        return tuple(dict.fromkeys(q.name.split(".", 1)[0] for q in self.params))

    def neutral_u(self) -> list[float]:
        """Unit-box coordinates of the effect switched off."""
        return [(p.neutral - p.lo) / (p.hi - p.lo) for p in self.params]

    def values(self, u: Sequence[float]) -> dict[str, float]:
        """Parameter values from unit-box coordinates ``u`` (clipped to [0, 1])."""
        return {
            p.name: float(p.lo + (p.hi - p.lo) * min(max(x, 0.0), 1.0))
            for p, x in zip(self.params, u, strict=True)
        }


NONE = Candidate("none", ())
JOINT = "joint"  # a refit of the levels of every effect already in the base model, together
JOINT_EVALS = 8  # its evaluations per parameter and max_evals: it follows correlated valleys


class Replay(Protocol):
    """What the diagnosis needs from a simulator: the catalogue and a replay of one run."""

    teeth: int

    def candidates(self) -> list[Candidate]: ...

    def simulate(
        self, run: Run, candidate: Candidate, values: Mapping[str, float]
    ) -> dict[str, np.ndarray]: ...


# ----------------------------------------------------------------------------- scores


def split_runs(runs: Sequence[Run]) -> tuple[list[Run], list[Run]]:
    """Training and held-out runs: every third record file (the 2nd, 5th, ...) is held out,
    every piece of one file on the same side (with --allow-gaps a file gives several pieces,
    which share the file's account: held out apart they would be their own held-out data).

    With a single file, its last third is held out (split in time): a single run at 2/3 of its
    samples, several pieces at the piece boundary nearest to 2/3 of them.
    """
    files: dict[int, list[Run]] = {}
    for r in runs:
        files.setdefault(id(r.account) if r.account is not None else id(r), []).append(r)
    groups = list(files.values())
    if len(groups) >= 2:
        held = [r for i, g in enumerate(groups) if i % 3 == 1 for r in g]
        train = [r for i, g in enumerate(groups) if i % 3 != 1 for r in g]
        return train, held
    if len(groups[0]) >= 2:
        size = np.cumsum([len(p.t) for p in groups[0]])
        k = int(np.argmin(np.abs(size[:-1] - size[-1] * 2 / 3))) + 1
        return groups[0][:k], groups[0][k:]
    r = runs[0]
    k = int(len(r.t) * 2 / 3)
    a = Run(r.name + "[train]", r.t[:k], {c: v[:k] for c, v in r.data.items()}, r.source)
    b = Run(r.name + "[held]", r.t[k:], {c: v[k:] for c, v in r.data.items()}, r.source)
    return [a], [b]


def channel_rss(
    runs: Sequence[Run], sims: Sequence[Mapping[str, np.ndarray]], channels: Sequence[str]
) -> dict[str, tuple[float, int]]:
    """Residual sum of squares and sample count per channel, pooled over runs."""
    out = {}
    for c in channels:
        rss, n = 0.0, 0
        for run, sim in zip(runs, sims, strict=True):
            r = run[c] - sim[c]
            rss += float(np.dot(r, r))
            n += r.size
        out[c] = (rss, n)
    return out


def log_score(rss: Mapping[str, tuple[float, int]], neff: Mapping[str, float]) -> float:
    """-2 ln L up to a constant: sum_c Neff_c ln(RSS_c / N_c) (unknown variance per channel)."""
    s = 0.0
    for c, (r, n) in rss.items():
        if not math.isfinite(r):
            return math.inf
        s += neff.get(c, n) * math.log(max(r, 1e-300) / n)
    return s


def effective_fraction(
    runs: Sequence[Run], sims: Sequence[Mapping[str, np.ndarray]], channels: Sequence[str]
) -> dict[str, float]:
    """N_eff / N per channel from the lag-1 autocorrelation rho of the residual: (1-rho)/(1+rho)."""
    out = {}
    for c in channels:
        num = den = 0.0
        for run, sim in zip(runs, sims, strict=True):
            r = run[c] - sim[c]
            r = r - r.mean()
            num += float(np.dot(r[1:], r[:-1]))
            den += float(np.dot(r, r))
        rho = num / den if den > 0 else 0.0
        rho = min(max(rho, 0.0), 0.98)
        out[c] = (1.0 - rho) / (1.0 + rho)
    return out


def headline(
    runs: Sequence[Run], sims: Sequence[Mapping[str, np.ndarray]], channels: Sequence[str]
) -> dict[str, float]:
    """NRMSE and MAPE of a run set: per run and channel (Eq. 3 and 5), then the quadratic mean
    of the NRMSEs and the mean of the MAPEs (per run, because a left and a right turn have
    means of opposite sign)."""
    nr, mp = [], []
    for run, sim in zip(runs, sims, strict=True):
        for c in channels:
            nr.append(metrics.nrmse(run[c], sim[c]))
            mp.append(metrics.mape(run[c], sim[c]))
    nr_a = np.asarray(nr)
    mp_a = np.asarray(mp)
    return {
        "nrmse": float(np.sqrt(np.mean(nr_a[np.isfinite(nr_a)] ** 2))),
        "mape_pct": float(np.mean(mp_a[np.isfinite(mp_a)])),
    }


# ----------------------------------------------------------------------------- signatures


def training_signatures(
    runs: Sequence[Run], sims: Sequence[Mapping[str, np.ndarray]], teeth: int
) -> dict[str, dict]:
    """Signatures per channel pooled over runs (median lag, strongest order peak, mean gains,
    correlations over the concatenated record, offset/gain fit over all runs)."""
    per_run = []
    for run, sim in zip(runs, sims, strict=True):
        dp = run["pressure_a"] - run["pressure_b"]
        angle = 0.5 * (run["wheel_angle_left"] + run["wheel_angle_right"])
        regs = {"pressure": np.abs(dp), "angle": np.abs(angle)}
        per_run.append(
            {
                c: sg.channel_signatures(
                    run[c],
                    sim[c],
                    run.dt,
                    command=run["spool_command"],
                    engine_speed=float(np.mean(run["engine_speed"])),
                    teeth=teeth,
                    regressors=regs,
                )
                for c in FIT_CHANNELS
            }
        )
    out: dict[str, dict] = {}
    for c in FIT_CHANNELS:
        rows = [p[c] for p in per_run]
        res = np.concatenate([r[c] - s[c] for r, s in zip(runs, sims, strict=True)])
        simc = np.concatenate([np.asarray(s[c]) for s in sims])
        temp = np.concatenate([r["oil_temp"] for r in runs])
        dp = np.concatenate([np.abs(r["pressure_a"] - r["pressure_b"]) for r in runs])
        pres = np.concatenate([r["pressure_a"] + r["pressure_b"] for r in runs])
        ang = np.concatenate(
            [np.abs(r["wheel_angle_left"] + r["wheel_angle_right"]) / 2 for r in runs]
        )
        best_spec = max(rows, key=lambda x: x["spectrum"]["order_prominence"])["spectrum"]
        # a fixed-frequency peak: how strong, and does it stay put across engine speeds?
        bands = [x["band"] for x in rows]
        strong = [b["freq_hz"] for b in bands if b["prominence"] >= 4.0]
        best_band = max(bands, key=lambda b: b["prominence"])
        n_run = [float(np.mean(r["engine_speed"])) for r in runs]
        noise = float(np.sqrt(np.mean([x["noise"] ** 2 for x in rows])))
        rms = float(np.sqrt(np.mean([x["rms"] ** 2 for x in rows])))
        out[c] = {
            "rms": rms,
            "noise": noise,
            "excess_ratio": rms / noise if noise > 0 else float("inf"),
            "lag_ms": float(np.median([x["lag_ms"] for x in rows])),
            "lag_corr": float(np.median([x["lag_corr"] for x in rows])),
            "spectral_peak_hz": best_spec["freq_hz"],
            "engine_order_hz": best_spec["order_hz"],
            "peak_to_order_ratio": best_spec["ratio"],
            "order_prominence": best_spec["order_prominence"],
            "band_peak_hz": best_band["freq_hz"],
            "band_prominence": float(np.median([b["prominence"] for b in bands])),
            "band_peak_spread_hz": float(np.ptp(strong)) if len(strong) >= 2 else float("nan"),
            "band_peak_engine_speed_span": float(max(n_run) / min(n_run))
            if min(n_run) > 0
            else 1.0,
            "gain_small": _nanmean([x["gain"]["small"] for x in rows]),
            "gain_large": _nanmean([x["gain"]["large"] for x in rows]),
            "direction_offset": _nanmean([x["direction"]["by_motion"] for x in rows]),
            "corr_pressure_diff": sg.correlation(res, dp),
            "corr_pressure": sg.correlation(res, pres),
            "corr_temperature": sg.correlation(res, temp),
            "corr_angle": sg.correlation(res, ang),
            **{f"sensor_{k}": v for k, v in sg.offset_gain(res, simc).items()},
            "lag_like_tau_ms": 1e3 * float(np.median([x["derivative"]["tau"] for x in rows])),
            "lag_like_explained": float(np.median([x["derivative"]["explained"] for x in rows])),
            "trend_drift": float(np.median([x["trend"]["drift"] for x in rows])),
            "trend_explained": float(np.median([x["trend"]["explained"] for x in rows])),
            "hum_peak_hz": float(np.median([x["hum"]["freq_hz"] for x in rows])),
            "hum_prominence": float(np.median([x["hum"]["prominence"] for x in rows])),
        }
    return out


def _nanmean(xs) -> float:
    a = np.asarray(xs, float)
    a = a[np.isfinite(a)]
    return float(a.mean()) if a.size else float("nan")


def plausibility(cand: Candidate, sig: Mapping[str, Mapping[str, float]]) -> tuple[float, dict]:
    """Signature score of a candidate (larger = more plausible) and the numbers behind it.

    The rule is the effect's own, in its catalogue entry (``plant.effects.CATALOGUE[...].screen``,
    after the residual signature table of hydraulics_facts.md); the score is only a prescreen,
    the decision is made by the fits. A non-finite score counts as 0.
    """
    if cand.effect == JOINT:  # a refit of effects already in the model: fitted in full always
        return 0.0, {}
    rule = CATALOGUE[cand.effect].screen
    assert rule is not None  # an Effect without one cannot be made
    score, ev = rule(sig, dict(cand.fixed).get("channel"))
    return float(score if np.isfinite(score) else 0.0), ev


# ----------------------------------------------------------------------------- fitting jobs


@dataclass
class Fit:
    """A candidate fitted on the training runs, scored on the held-out runs."""

    candidate: Candidate
    values: dict[str, float]
    train_rss: dict[str, tuple[float, int]]
    held_rss: dict[str, tuple[float, int]] | None = None
    held_headline: dict[str, dict[str, float]] = field(default_factory=dict)
    touched: list[str] = field(default_factory=list)
    evals: int = 0
    grid: list[tuple[dict[str, float], float]] = field(default_factory=list)
    neff_fraction: dict[str, float] = field(default_factory=dict)
    held_power: dict[str, list[float]] = field(default_factory=dict)


def _score(replay: Replay, cand: Candidate, values, runs, channels) -> dict[str, tuple[float, int]]:
    sims = [replay.simulate(r, cand, values) for r in runs]
    return channel_rss(runs, sims, channels)


PROBE_STEP = 0.1  # fraction of the range: the finite-difference step of the score test
PROBE_LARGE = 0.5  # the second probe step


def probe_job(
    replay: Replay,
    cand: Candidate,
    runs: Sequence[Run],
    base: Sequence[Mapping[str, np.ndarray]],
    channels: Sequence[str],
) -> Fit:
    """Prescreen: the linearised fit of a candidate (a score test, one simulation per run).

    With J = d(sim)/d(theta) by a forward difference from the effect switched off and the
    residual r, each channel weighted by 1/mean(r_c^2) (the gradient of sum N_c ln RSS_c), the
    linearised optimum is theta* = sum w J.r / sum w J.J and the fraction of the weighted
    residual it removes is (sum w J.r)^2 / (sum w J.J * sum w r.r). Returns that as the Fit's
    ``gain`` (in units of -2 ln L) and theta* as its start value. A second, large step
    (PROBE_LARGE of the range) catches effects that are negligible when small.
    """
    u0 = np.asarray(cand.neutral_u(), dtype=float)

    def project(u1: np.ndarray) -> tuple[float, float]:
        jr = jj = rr = 0.0
        v1 = cand.values(u1)
        for run, b in zip(runs, base, strict=True):
            try:
                s1 = replay.simulate(run, cand, v1)
            except DivergenceError:  # the model breaks at this step: no evidence from it
                return 0.0, 0.0
            for c in channels:
                r = run[c] - b[c]
                d = np.asarray(s1[c]) - b[c]
                w = r.size / max(float(np.dot(r, r)), 1e-300)
                jr += w * float(np.dot(d, r))
                jj += w * float(np.dot(d, d))
                rr += w * float(np.dot(r, r))
        frac = (jr * jr) / (jj * rr) if jj > 0 and rr > 0 else 0.0
        return frac, (jr / jj if jj > 0 else 0.0)

    n_tot = sum(len(r.t) for r in runs) * len(channels)
    best_frac, u_star = 0.0, u0.copy()
    if cand.k:
        s = 1.0 if u0[0] < 0.5 else -1.0
        u1 = u0.copy()
        u1[0] += s * PROBE_STEP
        frac, a = project(u1)
        best_frac, u_star = frac, u0 + a * (u1 - u0)
        # a second, large step in the direction the first one points to (effects that
        # only show when they are large)
        d = s * (1.0 if a >= 0 else -1.0)
        u2 = u0.copy()
        u2[0] = float(np.clip(u0[0] + d * PROBE_LARGE, 0.0, 1.0))
        if abs(u2[0] - u0[0]) > 1e-6:
            frac2, a2 = project(u2)
            if frac2 > best_frac:
                best_frac, u_star = frac2, u0 + a2 * (u2 - u0)
        u_star = np.clip(u_star, 0.0, 1.0)
    gain = -float(n_tot) * math.log(max(1.0 - best_frac, 1e-12))
    fit = Fit(cand, cand.values(u_star), {}, evals=2 * len(runs))
    fit.grid = [(cand.values(u_star), gain)]
    return fit


def _line_search(cost, un: float, u0: float, max_evals: int, f_un: float | None = None) -> float:
    """1-D minimum in [0, 1] from the effect-off point ``un`` and a start ``u0``.

    Steps outwards from ``un`` through ``u0`` (doubling) until the cost rises, which brackets
    the minimum, then bounded Brent (scipy.optimize.minimize_scalar) inside the bracket.
    """
    f = {un: cost(un) if f_un is None else f_un}
    if abs(u0 - un) < 1e-3:
        u0 = un + (0.1 if un < 0.5 else -0.1)
    side = 1.0 if u0 > un else -1.0
    edge = 1.0 if side > 0 else 0.0
    u = u0
    prev = un
    while True:
        f[u] = cost(u)
        if f[u] >= f[prev] or abs(u - edge) < 1e-9:
            break
        nxt = un + 2.0 * (u - un)
        nxt = min(nxt, 1.0) if side > 0 else max(nxt, 0.0)
        prev, u = u, nxt
    pts = sorted(f)
    best = min(pts, key=lambda x: f[x])
    k = pts.index(best)
    lo = pts[max(k - 1, 0)]
    hi = pts[min(k + 1, len(pts) - 1)]
    if hi - lo > 2e-3:
        res = optimize.minimize_scalar(
            cost,
            bounds=(lo, hi),
            method="bounded",
            options={"xatol": 3e-3, "maxiter": max_evals},
        )
        if res.fun < f[best]:
            return float(res.x)
    return float(best)


def _simulate_one(replay: Replay, cand: Candidate, values, run: Run) -> dict[str, np.ndarray]:
    return replay.simulate(run, cand, values)


def refine_job(
    replay: Replay,
    cand: Candidate,
    start: Mapping[str, float],
    train: Sequence[Run],
    held: Sequence[Run],
    channels: Sequence[str],
    baseline_held: Sequence[Mapping[str, np.ndarray]],
    max_evals: int = 6,
    none_rss: Mapping[str, tuple[float, int]] | None = None,
    run_map: Callable | None = None,
) -> Fit:
    """Full fit inside the simulator on the training runs, then the held-out replay.

    ``none_rss`` (the nominal model's training RSS) saves the effect-off evaluation.
    ``run_map`` (e.g. an executor's ``map``) spreads each evaluation's replays of the training
    runs; the default replays them here, one after the other.
    """
    seen: dict[tuple, tuple] = {}
    mapper = run_map if run_map is not None else map

    def cost_u(u) -> float:
        key = tuple(round(float(x), 12) for x in np.atleast_1d(u))
        if key not in seen:
            v = cand.values(list(key))
            try:
                sims = list(mapper(partial(_simulate_one, replay, cand, v), train))
            except DivergenceError:  # this parameter value breaks the model: not a fit
                seen[key] = ({c: (math.inf, 1) for c in channels}, {c: 1.0 for c in channels})
                return math.inf
            seen[key] = (
                channel_rss(train, sims, channels),
                effective_fraction(train, sims, channels),
            )
        return log_score(seen[key][0], {})

    u0 = np.array([(start[p.name] - p.lo) / (p.hi - p.lo) for p in cand.params], dtype=float)
    if cand.k == 1:
        f_un = log_score(none_rss, {}) if none_rss is not None else None
        u = [
            _line_search(lambda x: cost_u([x]), cand.neutral_u()[0], float(u0[0]), max_evals, f_un)
        ]
    else:
        simplex = [u0] + [
            u0 + np.eye(cand.k)[i] * 0.08 * (1 - 2 * (u0[i] > 0.5)) for i in range(cand.k)
        ]
        res = optimize.minimize(
            lambda x: cost_u(np.clip(x, 0, 1)),
            u0,
            method="Nelder-Mead",
            options={
                "initial_simplex": np.array(simplex),
                "maxfev": max_evals * cand.k * (JOINT_EVALS if cand.effect == JOINT else 2),
                "xatol": 3e-3,
                "fatol": 0.5,
            },
        )
        u = list(np.clip(res.x, 0, 1))
    cost_u(u)
    key = tuple(round(float(x), 12) for x in u)
    values = cand.values(list(key))
    fit = Fit(cand, values, seen[key][0], evals=len(seen))
    fit.neff_fraction = seen[key][1]
    _held_out(fit, replay, held, channels, baseline_held)
    return fit


def _held_out(fit: Fit, replay: Replay, held, channels, baseline_held) -> None:
    """Held-out error of a fitted candidate, and the channels it changes."""
    if fit.candidate.effect == "none":
        held_sims = list(baseline_held)
    else:
        try:
            held_sims = [replay.simulate(r, fit.candidate, fit.values) for r in held]
        except DivergenceError:  # the fitted model breaks on unseen data: it cannot win
            fit.held_rss = {c: (math.inf, 1) for c in channels}
            fit.touched = list(channels)
            same = headline(held, baseline_held, channels)
            fit.held_headline = {"before": same, "after": same}
            return
    fit.held_rss = channel_rss(held, held_sims, channels)
    # the channels on which the candidate's change stands out of the sensor noise
    touched, ratio = [], {}
    for c in channels:
        d = np.concatenate(
            [
                np.asarray(a[c]) - np.asarray(b[c])
                for a, b in zip(held_sims, baseline_held, strict=True)
            ]
        )
        noise = np.sqrt(
            np.mean(
                [
                    sg.noise_floor(h[c] - np.asarray(b[c]), h.dt) ** 2
                    for h, b in zip(held, baseline_held, strict=True)
                ]
            )
        )
        ratio[c] = float(np.sqrt(np.mean(d * d)) / max(noise, 1e-300))
        if ratio[c] > TOUCH:
            touched.append(c)
    if not touched and fit.candidate.effect != "none":
        touched = [max(ratio, key=lambda c: ratio[c])]
    fit.touched = touched or list(channels)
    fit.held_headline = {
        "before": headline(held, baseline_held, fit.touched),
        "after": headline(held, held_sims, fit.touched),
    }
    if not all(
        "hydraulic_power" in h.data and "hydraulic_power" in s
        for h, s in zip(held, held_sims, strict=True)
    ):
        return
    fit.held_power = {  # the reference study's metric on the held-out runs, per run
        "before": [
            metrics.mape(h["hydraulic_power"], b["hydraulic_power"])
            for h, b in zip(held, baseline_held, strict=True)
        ],
        "after": [
            metrics.mape(h["hydraulic_power"], s["hydraulic_power"])
            for h, s in zip(held, held_sims, strict=True)
        ],
    }


# ----------------------------------------------------------------------------- the procedure


@dataclass
class Diagnosis:
    """Everything ``ehpv diagnose`` reports (see :meth:`to_json`)."""

    baseline: dict[str, float]
    verdict: str
    findings: list[dict]
    signatures: dict[str, dict]
    train: list[str]
    held: list[str]
    best: Fit | None
    fits: list[Fit]
    considered: list[str] = field(default_factory=list)  # every candidate prescreened
    model_file: str | None = None
    base_model: str | None = None  # the parameter file diagnosed against (None: nominal)
    residual: dict = field(default_factory=dict)  # tools.diagnosis.residual_account.account

    def partial(self) -> dict | None:
        """The selected effect when it explains less than the bulk of the residual (the verdict
        is then ``unexplained``): its name, parameters and share explained; else None."""
        if self.best is None or self.verdict == "effect":
            return None
        top = self.findings[0]
        share = self.residual.get("explained", {}).get("share")
        return {"effect": top["effect"], "parameters": top["parameters"], "share": share}

    def to_json(self) -> dict:
        """The result as plain JSON data (non-finite numbers become null)."""
        return _finite(
            {
                "baseline": self.baseline,
                "verdict": self.verdict,
                "effect": self.findings[0]["effect"] if self.verdict == "effect" else None,
                "partial": self.partial(),
                "explained": self.residual.get("explained", {}),
                "unexplained": self.residual.get("unexplained", []),
                "residual": self.residual.get("channels", {}),
                "findings": self.findings,
                "model_file": self.model_file,
                "base_model": self.base_model,
            }
        )


def _finite(x):
    if isinstance(x, dict):
        return {k: _finite(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_finite(v) for v in x]
    if isinstance(x, float | np.floating):
        return float(x) if math.isfinite(x) else None
    if isinstance(x, np.integer):
        return int(x)
    return x


def _submit_all(executor, jobs, progress: Callable[[int], None] | None):
    if executor is None:
        out = []
        for fn, args in jobs:
            out.append(fn(*args))
            if progress:
                progress(1)
        return out
    futs = {executor.submit(fn, *args): i for i, (fn, args) in enumerate(jobs)}
    out = [None] * len(jobs)
    for f in cf.as_completed(futs):
        out[futs[f]] = f.result()
        if progress:
            progress(1)
    return out


def diagnose(
    runs: Sequence[Run],
    replay: Replay,
    *,
    executor: cf.Executor | None = None,
    progress: bool | None = None,
    channels: Sequence[str] = FIT_CHANNELS,
    probe_runs: int | None = None,
) -> Diagnosis:
    """Run the whole procedure of this module's docstring on ``runs``."""
    train, held = split_runs(list(runs))
    channels = list(channels)
    if hasattr(replay, "warm"):  # the base replays, side by side with an executor
        replay.warm([*train, *held], executor.map if executor is not None else map)
    base_train = [replay.simulate(r, NONE, {}) for r in train]
    base_held = [replay.simulate(r, NONE, {}) for r in held]
    if hasattr(replay, "prepare"):  # data-derived choices: tooth count, per-run phases
        replay.prepare(train, held, base_train + base_held)
    sig = training_signatures(train, base_train, getattr(replay, "ripple_teeth", replay.teeth))
    cands = replay.candidates()
    plaus = {c.key: plausibility(c, sig) for c in cands}
    # sensor candidates: one channel each; keep the channel that its signature points at
    by_effect: dict[str, list[Candidate]] = {}
    for c in cands:
        by_effect.setdefault(c.effect, []).append(c)
    screened: list[Candidate] = []
    for _e, cs in by_effect.items():
        if len(cs) > 1:
            cs = sorted(cs, key=lambda c: -plaus[c.key][0])[:2]
        screened.extend(cs)
    use_tty = sys.stderr.isatty() if progress is None else progress
    bar = None
    if use_tty:
        from tqdm import tqdm

        n_full = MAX_FULL + SENSOR_FULL + 1 + sum(c.effect == JOINT for c in screened)
        bar = tqdm(total=len(screened) + n_full, desc="diagnose", unit="fit", file=sys.stderr)
    tick = bar.update if bar else None
    if probe_runs is None:  # one run in three for the score test, 1 to 4 of them
        probe_runs = min(4, max(1, len(train) // 3))
    sub_idx = _spread(len(train), probe_runs)
    sub = [train[i] for i in sub_idx]
    sub_base = [base_train[i] for i in sub_idx]
    probes = _submit_all(
        executor, [(probe_job, (replay, c, sub, sub_base, channels)) for c in screened], tick
    )
    gain = {g.candidate.key: g.grid[0][1] for g in probes}
    # rank: the linearised gain, with a strong signature worth a factor of two
    rank = {k: gain[k] * (2.0 if plaus[k][0] >= 1.0 else 1.0) for k in gain}
    order = sorted(probes, key=lambda g: -rank[g.candidate.key])
    plant_order = [g for g in order if not g.candidate.fixed]
    full = list(plant_order[:TOP_ALWAYS])
    for g in plant_order[TOP_ALWAYS:]:
        if len(full) >= MAX_FULL:
            break
        if plaus[g.candidate.key][0] >= 1.0 and gain[g.candidate.key] > STRONG:
            full.append(g)
    # sensor candidates act on the DAQ's view of the cached replay, no plant run per evaluation:
    # each one its score test supports is fitted in full besides the plant's (a sensor's own
    # feature must never be left to a plant effect that merely overlaps it)
    sensor = [g for g in order if g.candidate.fixed and gain[g.candidate.key] > STRONG]
    full += sensor[:SENSOR_FULL]
    # the joint refit has no signature of its own and a one-sided score test: always in full
    full += [g for g in order if g.candidate.effect == JOINT and g not in full]
    none_fit = Fit(NONE, {}, channel_rss(train, base_train, channels))

    def refine_args(g: Fit) -> tuple:
        return (replay, g.candidate, g.values, train, held, channels, base_held, 6)

    jobs = [
        (refine_job, (*refine_args(g), none_fit.train_rss))
        for g in full
        if g.candidate.effect != JOINT
    ]
    none_fit.neff_fraction = effective_fraction(train, base_train, channels)
    _held_out(none_fit, replay, held, channels, base_held)
    fits: list[Fit] = [none_fit, *_submit_all(executor, jobs, tick)]
    # the joint refit is the longest fit by far: its replays go to the executor run by run
    run_map = executor.map if executor is not None else None
    for g in full:
        if g.candidate.effect == JOINT:
            fits.append(refine_job(*refine_args(g), none_fit.train_rss, run_map))
            if tick:
                tick(1)
    if bar:
        bar.close()
    # effective sample counts from the best training residual (closest to pure noise)
    best_train = min(fits, key=lambda f: log_score(f.train_rss, {}))
    frac = best_train.neff_fraction
    neff_tr = {c: frac[c] * n for c, (_, n) in none_fit.train_rss.items()}
    neff_he = {c: frac[c] * n for c, (_, n) in none_fit.held_rss.items()}  # type: ignore[union-attr]
    n_tot = sum(neff_tr.values())
    bic_none = log_score(none_fit.train_rss, neff_tr)
    held_none = log_score(none_fit.held_rss, neff_he)  # type: ignore[arg-type]
    rows = []
    for f in fits:
        k = f.candidate.k
        if hasattr(replay, "extra_dof") and f.candidate.effect != "none":
            k += replay.extra_dof(f.candidate, len(train))
        bic = log_score(f.train_rss, neff_tr) + k * math.log(n_tot)
        dbic = bic - bic_none
        dheld = log_score(f.held_rss, neff_he) - held_none  # type: ignore[arg-type]
        h = f.held_headline
        gain_rel = 1.0 - h["after"]["nrmse"] / h["before"]["nrmse"] if h["before"]["nrmse"] else 0.0
        supported = (
            f.candidate.effect != "none"
            and dbic < -STRONG
            and dheld < -STRONG
            and gain_rel >= MATERIAL
        )
        rows.append((f, dbic, dheld, supported))
    # supported candidates rank by their total evidence: the training BIC drop plus the
    # held-out log-likelihood gain (both in units of -2 ln L)
    sup = sorted([r for r in rows if r[3]], key=lambda r: r[1] + r[2])
    rest = sorted(
        [r for r in rows if not r[3] and r[0].candidate.effect != "none"], key=lambda r: r[2]
    )
    ranked = [*sup, rows[0], *rest]
    findings = []
    for f, dbic, dheld, supported in ranked:
        p_score, p_ev = plaus.get(f.candidate.key, (0.0, {}))
        findings.append(
            {
                "effect": f.candidate.effect,
                "parameters": {**dict(f.candidate.fixed), **_reported(replay, f)},
                "evidence": {
                    "signature": f.candidate.signature,
                    "signature_numbers": p_ev,
                    "signature_score": p_score,
                    "prescreen_gain": gain.get(f.candidate.key, 0.0),
                    "heldout_delta_loglik": dheld,
                    "supported": supported,
                    "k": f.candidate.k,
                    "evaluations": f.evals,
                    "channels": f.touched,
                    "heldout_hydraulic_power_mape_pct": f.held_power,
                },
                "delta_bic": dbic,
                "heldout": f.held_headline,
            }
        )
    best = sup[0][0] if sup else None
    allsim = base_train + base_held
    residual = residual_account(
        replay, list(train) + list(held), allsim, best, channels, [r.name for r in held], run_map
    )
    verdict = _verdict(best, residual)
    return Diagnosis(
        baseline=headline(list(train) + list(held), allsim, channels),
        verdict=verdict,
        findings=findings,
        signatures=sig,
        train=[r.name for r in train],
        held=[r.name for r in held],
        best=best,
        fits=fits,
        considered=sorted({c.effect for c in cands}),
        residual=residual,
    )


def _verdict(best: Fit | None, residual: Mapping) -> str:
    """``effect`` when the selected effect removes the bulk of the held-out excess residual
    (:func:`tools.diagnosis.residual_account.explained_share`; a significant rest is reported
    beside it), ``unexplained`` when a significant residual remains that no selected effect
    explains for the most part, ``none`` when the base model leaves noise."""
    if best is not None and residual["explained"]["share"] >= residual["explained"]["bulk"]:
        return "effect"
    return "unexplained" if residual["unexplained"] or best is not None else "none"


def residual_account(
    replay: Replay,
    runs: Sequence[Run],
    base_sims: Sequence[Mapping[str, np.ndarray]],
    best: Fit | None,
    channels: Sequence[str],
    held: Sequence[str] = (),
    run_map: Callable | None = None,
) -> dict:
    """The account of what the selected model (``best``, or the base model) leaves in every
    run, channel by channel (:func:`tools.diagnosis.residual_account.account`), and the share of the
    base model's excess residual it removes on the held-out runs named ``held``
    (:func:`tools.diagnosis.residual_account.explained_share`). ``run_map`` (an executor's ``map``)
    spreads the selected model's replays."""
    cand, values = (NONE, {}) if best is None else (best.candidate, best.values)
    lags = replay.sensor_lags(cand, values) if hasattr(replay, "sensor_lags") else {}
    mapper = run_map if run_map is not None else map
    sims = (
        list(base_sims)
        if best is None
        else list(mapper(partial(_simulate_one, replay, cand, values), runs))
    )
    out = ra.account(runs, sims, channels, lags)
    k = [i for i, r in enumerate(runs) if r.name in set(held)] or list(range(len(runs)))
    out["explained"] = ra.explained_share(
        [runs[i] for i in k], [base_sims[i] for i in k], [sims[i] for i in k], channels, lags
    )
    return out


def _reported(replay: Replay, f: Fit) -> dict[str, float]:
    if hasattr(replay, "reported") and f.candidate.effect != "none":
        return replay.reported(f.candidate, f.values)
    return dict(f.values)


def _spread(n_runs: int, n: int) -> list[int]:
    if n_runs <= n:
        return list(range(n_runs))
    return [int(i) for i in np.unique(np.linspace(0, n_runs - 1, n).round().astype(int))]
