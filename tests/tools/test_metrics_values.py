"""Agreement metrics against values worked out by hand and against scipy.stats."""

import numpy as np
import pytest
from scipy import stats

from tools.diagnosis import metrics


def test_hand_values():
    m = np.array([100.0, 200.0, 300.0, 400.0])
    s = np.array([110.0, 190.0, 330.0, 400.0])
    assert metrics.mape(m, s) == pytest.approx(100 * (0.1 + 0.05 + 0.1 + 0) / 4)
    assert metrics.rmse(m, s) == pytest.approx(np.sqrt((100 + 100 + 900) / 4))
    assert metrics.nrmse(m, s) == pytest.approx(np.sqrt(1100 / 4) / 250)
    assert metrics.r_squared(m, s) == pytest.approx(1 - 1100 / 50000)


def test_identity_fit_recovers_line():
    m = np.linspace(0, 1000, 200)
    slope, icpt = metrics.identity_fit(m, 1.05 * m + 12.0)
    assert slope == pytest.approx(1.05) and icpt == pytest.approx(12.0)


def test_mape_floor_ignores_near_zero_samples():
    m = np.array([0.001, 100.0, 100.0])
    s = np.array([1.0, 110.0, 90.0])
    assert metrics.mape(m, s) == pytest.approx(10.0)
    assert metrics.mape(m, s, floor=0.0) > 1000


def test_tests_match_scipy():
    rng = np.random.default_rng(1)
    m, s = rng.normal(0, 1, 300), rng.normal(0.2, 1, 300)
    out = metrics.compare(m, s)
    ref = stats.ttest_ind(m, s, equal_var=False)
    assert out["t_stat"] == pytest.approx(ref.statistic) and out["t_p"] == pytest.approx(ref.pvalue)
    ref = stats.mannwhitneyu(m, s, alternative="two-sided")
    assert out["u_stat"] == pytest.approx(ref.statistic) and out["u_p"] == pytest.approx(ref.pvalue)
    assert set(out) >= {"mape_pct", "rmse", "nrmse", "r2", "slope", "intercept", "n"}
