"""Agreement between a measured and a simulated signal: the reference study's Eq. 3 to 6 and tests.

- MAPE (Eq. 3) = 100/n sum |m - s| / |m|, over the samples where |m| is above a floor (a
  percentage error of a value near zero says nothing about the model; the floor is stated).
- RMSE (Eq. 4) = sqrt(mean((m - s)^2)).
- NRMSE (Eq. 5) = RMSE / mean(m) (absolute value of the mean, so a right turn's negative angle
  gives a positive number).
- R^2 (Eq. 6) = 1 - sum (m - s)^2 / sum (m - mean m)^2.
- Identity-line fit: least squares s = slope * m + intercept (measured on x, simulated on y, as
  in the study's identity plot).
- Welch's t-test (scipy.stats.ttest_ind, equal_var=False) and the two-sided Mann-Whitney U test
  (scipy.stats.mannwhitneyu) between the two samples, each with its statistic and p-value.
"""

from __future__ import annotations

import numpy as np
from scipy import stats

MAPE_FLOOR_FRACTION = 0.05  # samples with |m| below 5 % of max |m| are left out of MAPE


def _pair(measured, simulated) -> tuple[np.ndarray, np.ndarray]:
    m = np.asarray(measured, dtype=float).ravel()
    s = np.asarray(simulated, dtype=float).ravel()
    if m.shape != s.shape:
        raise ValueError(f"measured has {m.size} samples, simulated {s.size}")
    return m, s


def mape(measured, simulated, floor: float | None = None) -> float:
    """Mean absolute percentage error [%] over samples with |m| > floor.

    ``floor`` defaults to ``MAPE_FLOOR_FRACTION * max|m|``.
    """
    m, s = _pair(measured, simulated)
    if floor is None:
        floor = MAPE_FLOOR_FRACTION * float(np.max(np.abs(m))) if m.size else 0.0
    keep = np.abs(m) > floor
    if not np.any(keep):
        return float("nan")
    return float(100.0 * np.mean(np.abs(m[keep] - s[keep]) / np.abs(m[keep])))


def rmse(measured, simulated) -> float:
    """Root-mean-square error, in the signal's unit."""
    m, s = _pair(measured, simulated)
    return float(np.sqrt(np.mean((m - s) ** 2)))


def nrmse(measured, simulated) -> float:
    """RMSE / |mean(measured)|, dimensionless (Eq. 5)."""
    m, s = _pair(measured, simulated)
    mu = abs(float(np.mean(m)))
    return float(rmse(m, s) / mu) if mu > 0 else float("inf")


def r_squared(measured, simulated) -> float:
    """Coefficient of determination of the simulation against the measurement (Eq. 6)."""
    m, s = _pair(measured, simulated)
    ss_tot = float(np.sum((m - m.mean()) ** 2))
    if ss_tot == 0.0:
        return float("nan")
    return float(1.0 - np.sum((m - s) ** 2) / ss_tot)


def identity_fit(measured, simulated) -> tuple[float, float]:
    """Slope and intercept of the least-squares line simulated = slope * measured + intercept."""
    m, s = _pair(measured, simulated)
    if np.ptp(m) == 0.0:
        return float("nan"), float("nan")
    slope, intercept = np.polyfit(m, s, 1)
    return float(slope), float(intercept)


def t_test(measured, simulated) -> tuple[float, float]:
    """Welch's two-sample t-test: (t statistic, two-sided p)."""
    m, s = _pair(measured, simulated)
    res = stats.ttest_ind(m, s, equal_var=False)
    return float(res.statistic), float(res.pvalue)


def mann_whitney(measured, simulated) -> tuple[float, float]:
    """Two-sided Mann-Whitney U test: (U statistic of the measured sample, p)."""
    m, s = _pair(measured, simulated)
    res = stats.mannwhitneyu(m, s, alternative="two-sided")
    return float(res.statistic), float(res.pvalue)


def compare(measured, simulated, mape_floor: float | None = None) -> dict[str, float]:
    """All the study's agreement numbers for one channel of one run, as a flat dict."""
    m, s = _pair(measured, simulated)
    slope, intercept = identity_fit(m, s)
    t, p_t = t_test(m, s)
    u, p_u = mann_whitney(m, s)
    return {
        "mape_pct": mape(m, s, mape_floor),
        "rmse": rmse(m, s),
        "nrmse": nrmse(m, s),
        "r2": r_squared(m, s),
        "slope": slope,
        "intercept": intercept,
        "t_stat": t,
        "t_p": p_t,
        "u_stat": u,
        "u_p": p_u,
        "n": int(m.size),
    }
