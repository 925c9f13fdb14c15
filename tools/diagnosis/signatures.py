"""Residual signatures: what the error between measurement and simulation looks like.

Functions over arrays (scipy.signal style, no hidden state). Each names one fingerprint of a
missing effect (the ``signature`` of the effects in :data:`plant.effects.CATALOGUE`):

- :func:`lag` -- pure delay: the cross-correlation of the measured and simulated rates peaks at
  a non-zero lag (ms).
- :func:`spectral_peak` -- pump ripple: a narrow peak of the residual's Welch spectrum at the
  engine order z * n / 60 (and harmonics); its ratio to that order is reported.
- :func:`band_peak` -- priority-valve limit cycle: the strongest narrow peak of the residual
  spectrum in a band below the engine orders (5-100 Hz), whose frequency stays the same across
  runs at different engine speeds.
- :func:`gain_small_large` -- dead band: measured/simulated gain lost only at small commands.
- :func:`direction_offset` -- hysteresis/backlash: an offset that flips with the direction of the
  command's motion.
- :func:`correlation` -- Pearson r of the residual with a regressor (pressure difference,
  temperature, angle): leakage, viscosity and steering load errors.
- :func:`offset_gain` -- sensor offset / gain: residual = a + b * signal in one channel only.
- :func:`noise_floor` -- the white-noise level of a residual from its spectrum's median.
- :func:`derivative_fit` -- sensor lag: residual = -tau d/dt of the channel itself.
- :func:`trend_fit` -- sensor drift: residual growing linearly over the record from its start.
- :func:`ljung_box` -- whiteness of a residual: the Ljung-Box portmanteau statistic.
- :func:`matched_frequency` -- the frequency of an oscillation the model already has, refined
  against the data by the model's own (amplitude-modulated) response.
"""

from __future__ import annotations

import numpy as np
from scipy import signal as sps
from scipy import stats

from plant.sensors import apparent_frequency


def _lowpass(x: np.ndarray, dt: float, fc: float) -> np.ndarray:
    nyq = 0.5 / dt
    if fc >= nyq or len(x) < 30:
        return np.asarray(x, float)
    sos = sps.butter(2, fc / nyq, output="sos")
    return sps.sosfiltfilt(sos, np.asarray(x, float))


def lag(
    measured: np.ndarray, simulated: np.ndarray, dt: float, max_lag: float = 0.25, fc: float = 25.0
) -> tuple[float, float]:
    """Delay of the measurement behind the simulation [s] and the peak's normalised correlation.

    Correlates the time derivatives of the low-passed signals (a ramp's level carries no timing),
    searches lags within +-``max_lag`` and refines the peak by a parabola through three samples.
    Positive lag: the measurement comes later than the simulation.
    """
    x = np.gradient(_lowpass(measured, dt, fc))
    y = np.gradient(_lowpass(simulated, dt, fc))
    x = x - x.mean()
    y = y - y.mean()
    den = float(np.sqrt(np.sum(x * x) * np.sum(y * y)))
    if den == 0.0:
        return 0.0, 0.0
    c = sps.correlate(x, y, mode="full", method="fft") / den
    lags = sps.correlation_lags(len(x), len(y), mode="full")
    k = round(max_lag / dt)
    sel = np.abs(lags) <= k
    c, lags = c[sel], lags[sel]
    i = int(np.argmax(c))
    shift = float(lags[i])
    if 0 < i < len(c) - 1:
        a, b, d = c[i - 1], c[i], c[i + 1]
        den2 = a - 2 * b + d
        if den2 != 0:
            shift += 0.5 * (a - d) / den2
    return shift * dt, float(c[i])


def noise_floor(residual: np.ndarray, dt: float) -> float:
    """Standard deviation of the white part of a residual: median Welch PSD level times the band.

    Narrow spectral peaks and a low-frequency model error fill few bins, so the median PSD over
    the whole band estimates the flat (sensor-noise) level: sigma^2 = S_median * fs / 2.
    """
    r = np.asarray(residual, float)
    nper = int(min(1024, len(r)))
    if nper < 16:
        return float(np.std(r))
    _f, p = sps.welch(r - r.mean(), fs=1.0 / dt, nperseg=nper)
    return float(np.sqrt(np.median(p[1:]) * 0.5 / dt))


def noise_level(residual: np.ndarray, dt: float) -> float:
    """Like :func:`noise_floor`, without its bias: the median of a Welch PSD estimate with nu
    degrees of freedom is chi2_nu's median / nu times the true level, so the level is divided
    by that factor (Hann segments, 50 % overlap: nu ~ 2 K / 1.056 for K segments, Welch 1967).
    Segments of at most 512 samples and at least eight of them where the record allows."""
    r = np.asarray(residual, float)
    n = r.size
    nper = int(min(512, max(16, n // 8)))
    if n < 32:
        return float(np.std(r))
    _f, p = sps.welch(r - r.mean(), fs=1.0 / dt, nperseg=nper)
    k = max(1, (n - nper) // (nper // 2) + 1)
    nu = 2.0 * k / 1.056 if k > 1 else 2.0
    bias = float(stats.chi2.median(nu) / nu)
    return float(np.sqrt(np.median(p[1:-1]) / bias * 0.5 / dt))


def spectral_peak(
    residual: np.ndarray,
    dt: float,
    engine_speed: float,
    teeth: int,
    fmin: float = 20.0,
) -> dict[str, float]:
    """The residual's strongest narrow spectral peak above ``fmin`` against the engine order.

    Returns ``freq_hz`` (peak), ``order_hz`` = z * n / 60 with n = ``engine_speed`` [rad/s]
    converted to rev/min, ``ratio`` = freq / order, ``prominence`` = peak PSD / median PSD and
    ``order_prominence`` = PSD near the engine order and its harmonics / median PSD (Welch),
    each looked for where the DAQ shows it (its alias above the Nyquist frequency).
    """
    r = np.asarray(residual, float)
    fs = 1.0 / dt
    nper = int(min(1024, len(r)))
    f, p = sps.welch(r - r.mean(), fs=fs, nperseg=nper)
    order = teeth * engine_speed / (2.0 * np.pi)
    band = f >= fmin
    med = float(np.median(p[band])) if np.any(band) else float("nan")
    if not np.any(band) or not np.isfinite(med) or med <= 0:
        return {
            "freq_hz": float("nan"),
            "order_hz": order,
            "ratio": float("nan"),
            "prominence": 0.0,
            "order_prominence": 0.0,
        }
    i = int(np.argmax(np.where(band, p, -np.inf)))
    df = f[1] - f[0]
    op = 0.0

    for h in (1, 2, 3):
        fh = apparent_frequency(h * order, fs)  # the DAQ folds orders above Nyquist
        if fmin <= fh < 0.49 * fs:
            near = np.abs(f - fh) <= max(2.5 * df, 0.02 * fh)
            if np.any(near):
                op = max(op, float(np.max(p[near])) / med)
    return {
        "freq_hz": float(f[i]),
        "order_hz": float(order),
        "ratio": float(f[i] / order) if order > 0 else float("nan"),
        "prominence": float(p[i] / med),
        "order_prominence": op,
    }


def _welch_1s(residual: np.ndarray, dt: float, least: int):
    """Welch PSD of the residual in 1 s segments (1 Hz bins), or None below ``least`` samples."""
    r = np.asarray(residual, float)
    nper = int(min(round(1.0 / dt), len(r)))
    if nper < least:
        return None
    return sps.welch(r - r.mean(), fs=1.0 / dt, nperseg=nper)


def band_peak(
    residual: np.ndarray, dt: float, fmin: float = 10.0, fmax: float = 60.0
) -> dict[str, float]:
    """The residual's strongest narrow spectral peak in [``fmin``, ``fmax``] Hz.

    Returns ``freq_hz`` and ``prominence`` = peak PSD / median PSD of the band (Welch, 1 s
    segments, so the bins are 1 Hz wide). A fixed-frequency oscillation such as a valve's
    limit cycle stands out of the sensor noise here; a slow model error (below ``fmin``) and
    the pump's orders (above ``fmax``) do not.
    """
    fp = _welch_1s(residual, dt, 16)
    if fp is None:
        return {"freq_hz": float("nan"), "prominence": 0.0}
    f, p = fp
    band = (f >= fmin) & (f <= fmax)
    med = float(np.median(p[band])) if np.any(band) else 0.0
    if med <= 0 or not np.isfinite(med):
        return {"freq_hz": float("nan"), "prominence": 0.0}
    i = int(np.argmax(np.where(band, p, -np.inf)))
    return {"freq_hz": float(f[i]), "prominence": float(p[i] / med)}


def narrow_peak(
    residual: np.ndarray, dt: float, fmin: float = 5.0, fmax: float | None = None
) -> dict[str, float]:
    """The residual's strongest *narrow* spectral peak in [``fmin``, ``fmax``] Hz (default up to
    just below Nyquist): Welch PSD in 1 s segments (1 Hz bins) over the running median of the
    21 bins around each (and at least the median of the whole band), so that the red tail of a
    slow error is not taken for a peak. Returns ``freq_hz`` and ``prominence``."""
    fp = _welch_1s(residual, dt, 64)
    if fp is None:
        return {"freq_hz": float("nan"), "prominence": 0.0}
    f, p = fp
    hi = 0.49 / dt if fmax is None else fmax
    band = (f >= fmin) & (f <= hi)
    if not np.any(band):
        return {"freq_hz": float("nan"), "prominence": 0.0}
    local = sps.medfilt(p, 21)
    base = np.maximum(local, float(np.median(p[band])))
    if not np.all(base[band] > 0):
        return {"freq_hz": float("nan"), "prominence": 0.0}
    q = np.where(band, p / np.where(base > 0, base, 1.0), -np.inf)
    i = int(np.argmax(q))
    return {"freq_hz": float(f[i]), "prominence": float(q[i])}


def gain_small_large(
    measured: np.ndarray,
    simulated: np.ndarray,
    command: np.ndarray,
    small: float = 0.35,
    large: float = 0.65,
) -> dict[str, float]:
    """Gain measured/simulated (least squares through the origin) at small and large commands.

    "Small" is |command| below ``small`` times its largest |value| in the record (but not zero),
    "large" above ``large`` times it. A dead band shows as ``small`` << ``large`` ~ 1 with no
    lag; a plain gain error as both away from 1 together.
    """
    m = np.asarray(measured, float)
    s = np.asarray(simulated, float)
    c = np.abs(np.asarray(command, float))
    cmax = float(np.max(c)) if c.size else 0.0
    out = {"small": float("nan"), "large": float("nan"), "ratio": float("nan")}
    if cmax <= 0:
        return out
    for key, sel in (
        ("small", (c > 0.02 * cmax) & (c < small * cmax)),
        ("large", c > large * cmax),
    ):
        ss = float(np.sum(s[sel] * s[sel]))
        if np.sum(sel) > 10 and ss > 0:
            out[key] = float(np.sum(m[sel] * s[sel]) / ss)
    if np.isfinite(out["small"]) and np.isfinite(out["large"]) and out["large"] != 0:
        out["ratio"] = out["small"] / out["large"]
    return out


def direction_offset(
    residual: np.ndarray, command: np.ndarray, dt: float, fc: float = 5.0
) -> dict[str, float]:
    """Half the difference of the mean residual while the command rises and while it falls.

    Also by the sign of the command itself (left against right turn): hysteresis and backlash
    give an offset that flips with the direction of motion.
    """
    r = np.asarray(residual, float)
    c = _lowpass(np.asarray(command, float), dt, fc)
    rate = np.gradient(c) / dt
    thr = 0.05 * (np.max(np.abs(rate)) if rate.size else 0.0)
    up, down = rate > thr, rate < -thr
    out = {"by_motion": float("nan"), "by_sign": float("nan")}
    if np.sum(up) > 10 and np.sum(down) > 10:
        out["by_motion"] = 0.5 * float(np.mean(r[up]) - np.mean(r[down]))
    cmax = np.max(np.abs(c)) if c.size else 0.0
    pos, neg = c > 0.05 * cmax, c < -0.05 * cmax
    if np.sum(pos) > 10 and np.sum(neg) > 10:
        out["by_sign"] = 0.5 * float(np.mean(r[pos]) - np.mean(r[neg]))
    return out


def correlation(residual: np.ndarray, regressor: np.ndarray) -> float:
    """Pearson correlation coefficient of the residual with a regressor (0 if either is flat)."""
    r = np.asarray(residual, float)
    x = np.asarray(regressor, float)
    if r.size < 3 or np.std(r) == 0 or np.std(x) == 0:
        return 0.0
    return float(np.corrcoef(r, x)[0, 1])


def offset_gain(residual: np.ndarray, simulated: np.ndarray) -> dict[str, float]:
    """Least squares residual = offset + gain_error * simulated, and the share of the residual's
    mean square (not its variance: a pure offset explains it all) that this line explains."""
    r = np.asarray(residual, float)
    s = np.asarray(simulated, float)
    A = np.column_stack([np.ones_like(s), s])
    coef, *_ = np.linalg.lstsq(A, r, rcond=None)
    fit = A @ coef
    ms = float(np.mean(r * r))
    share = float(1.0 - np.mean((r - fit) ** 2) / ms) if ms > 0 else 0.0
    return {"offset": float(coef[0]), "gain_error": float(coef[1]), "explained": share}


def derivative_fit(
    residual: np.ndarray, simulated: np.ndarray, dt: float, fc: float = 25.0
) -> dict[str, float]:
    """Least squares residual = -tau * ds/dt of the (low-passed) simulated channel s.

    A first-order lag tau of the sensor makes measured = s - tau ds/dt + O(tau^2) for signals
    slow against 1 / tau. Returns ``tau`` [s] and the share of the residual's mean square the
    line explains.
    """
    r = np.asarray(residual, float)
    d = np.gradient(_lowpass(np.asarray(simulated, float), dt, fc)) / dt
    dd = float(np.dot(d, d))
    ms = float(np.dot(r, r))
    if dd <= 0 or ms <= 0:
        return {"tau": 0.0, "explained": 0.0}
    b = float(np.dot(d, r)) / dd
    return {"tau": -b, "explained": float(b * b * dd / ms)}


def trend_fit(residual: np.ndarray, t: np.ndarray) -> dict[str, float]:
    """Least squares residual = drift * (t - t0) / (t_end - t0) (zero at the record's start).

    Returns ``drift`` (the change over the record, the residual's unit) and the share of the
    residual's mean square it explains.
    """
    r = np.asarray(residual, float)
    t = np.asarray(t, float)
    if r.size < 3 or t[-1] == t[0]:
        return {"drift": 0.0, "explained": 0.0}
    x = (t - t[0]) / (t[-1] - t[0])
    xx, ms = float(np.dot(x, x)), float(np.dot(r, r))
    b = float(np.dot(x, r)) / xx
    return {"drift": b, "explained": float(b * b * xx / ms) if ms > 0 else 0.0}


def ljung_box(residual: np.ndarray, lags: int = 20) -> tuple[float, int]:
    """Ljung-Box statistic Q = n (n + 2) sum_k rho_k^2 / (n - k), k = 1..lags, and its degrees
    of freedom (Ljung & Box 1978): chi-square with ``lags`` dof for white noise."""
    r = np.asarray(residual, float)
    r = r - r.mean()
    n = r.size
    den = float(np.dot(r, r))
    lags = int(min(lags, n // 4))
    if den <= 0 or lags < 1:
        return 0.0, max(lags, 1)
    k = np.arange(1, lags + 1)
    rho = np.array([float(np.dot(r[j:], r[:-j])) / den for j in k])
    return float(n * (n + 2) * np.sum(rho * rho / (n - k))), lags


def envelope(x: np.ndarray, t: np.ndarray, f0: float, fc: float) -> np.ndarray:
    """Complex envelope of ``x`` at ``f0`` [Hz]: ``x e^(-i 2 pi f0 (t - t0))`` low-passed at
    ``fc`` (4th-order Butterworth, forward and backward), so that for ``x = Re(a(t) e^(i 2 pi
    f0 t))`` it is ``a(t) / 2`` with a(t) slower than ``fc``."""
    t = np.asarray(t, float)
    z = np.asarray(x, float) * np.exp(-2j * np.pi * f0 * (t - t[0]))
    sos = sps.butter(4, fc / (0.5 / float(t[1] - t[0])), output="sos")
    return sps.sosfiltfilt(sos, z.real) + 1j * sps.sosfiltfilt(sos, z.imag)


def matched_frequency(
    records: list[tuple[np.ndarray, list[tuple[np.ndarray, np.ndarray, float]]]],
    f0: float,
    fmin: float = 0.0,
    fmax: float = np.inf,
) -> float:
    """Frequency [Hz] of an oscillation near ``f0`` that a model already has, refitted so that
    the model's own response explains the most of the residuals.

    ``records``: one ``(t, [(residual, response, weight), ...])`` per run, the residual of the
    data against the model without the oscillation, the response the oscillation (at ``f0``)
    adds to the model, and each channel's weight (1 / noise variance). With the complex
    envelopes z_r and z_m at ``f0`` (:func:`envelope`, which keeps the response's amplitude
    modulation over the record and rejects other oscillations), an oscillation at f0 + df
    makes z_r ~ c z_m e^(i 2 pi df t) with an unknown c per run (its phase). The least-squares
    explained energy ``sum_runs |sum_t sum_ch w z_r conj(z_m) e^(-i 2 pi df t)|^2 / sum w |z_m|^2``
    is maximised over df on a fine grid within one Rayleigh resolution 1 / T of the shortest
    record, refined by a parabola through three grid points; the result is clipped to
    [``fmin``, ``fmax``]. A coherent fit over the whole record: a periodogram's peak, which
    also carries the other errors near it, is its start.
    """
    fc = min(0.3 * f0, 10.0)
    rows = []
    t_min = np.inf
    for t, chans in records:
        t = np.asarray(t, float)
        dt = float(t[1] - t[0])
        if fc >= 0.5 / dt or len(t) < 64:
            continue
        cross = np.zeros(len(t), complex)
        norm = 0.0
        for r, m, w in chans:
            zm = envelope(m, t, f0, fc)
            cross += w * envelope(r, t, f0, fc) * np.conj(zm)
            norm += w * float(np.sum(np.abs(zm) ** 2))
        if norm <= 0:
            continue
        q = max(1, int(0.125 / (fc * dt)))  # the cross term is slower than fc: 8 samples a cycle
        rows.append((t[::q] - t[0], cross[::q] * q, norm))
        t_min = min(t_min, float(t[-1] - t[0]))
    if not rows or not np.isfinite(t_min):
        return float(min(max(f0, fmin), fmax))
    half = 1.0 / t_min
    df = np.linspace(-half, half, 401)
    score = np.zeros(df.size)
    for tt, c, norm in rows:
        score += np.abs(np.exp(-2j * np.pi * np.outer(df, tt)) @ c) ** 2 / norm
    i = int(np.argmax(score))
    best = float(df[i])
    if 0 < i < df.size - 1:
        a, b, d = score[i - 1 : i + 2]
        den = a - 2 * b + d
        if den != 0:
            best += 0.5 * (a - d) / den * float(df[1] - df[0])
    return float(min(max(f0 + best, fmin), fmax))


def channel_signatures(
    measured: np.ndarray,
    simulated: np.ndarray,
    dt: float,
    *,
    command: np.ndarray,
    engine_speed: float,
    teeth: int,
    regressors: dict[str, np.ndarray],
) -> dict[str, object]:
    """Every signature of one channel of one run, as plain numbers (for JSON)."""
    m = np.asarray(measured, float)
    s = np.asarray(simulated, float)
    r = m - s
    sigma = noise_floor(r, dt)
    lg, lc = lag(m, s, dt)
    return {
        "rms": float(np.sqrt(np.mean(r * r))),
        "bias": float(np.mean(r)),
        "noise": sigma,
        "excess": float(np.sqrt(max(np.mean(r * r) - sigma**2, 0.0))),
        "lag_ms": 1e3 * lg,
        "lag_corr": lc,
        "spectrum": spectral_peak(r, dt, engine_speed, teeth),
        "band": band_peak(r, dt),
        "hum": band_peak(r, dt, 5.0, 0.49 / dt),
        "derivative": derivative_fit(r, s, dt),
        "trend": trend_fit(r, np.arange(r.size) * dt),
        "gain": gain_small_large(m, s, command),
        "direction": direction_offset(r, command, dt),
        "corr": {k: correlation(r, v) for k, v in regressors.items()},
        "offset_gain": offset_gain(r, s),
    }
