"""Each residual signature finds its fingerprint in synthetic arrays with a known answer."""

import numpy as np
import pytest

from tools.diagnosis import signatures as sg

DT = 1e-3


def _ramp(n=6000):
    t = np.arange(n) * DT
    return t, np.clip(t - 0.5, 0, None) * 0.2 + 0.05 * np.sin(2 * np.pi * 0.7 * t)


def test_lag_finds_delay():
    rng = np.random.default_rng(0)
    t, s = _ramp()
    m = np.interp(t - 0.037, t, s) + rng.normal(0, 1e-4, t.size)
    lag, c = sg.lag(m, s, DT)
    assert lag * 1e3 == pytest.approx(37.0, abs=1.5)
    assert c > 0.5


def test_spectral_peak_at_engine_order():
    rng = np.random.default_rng(1)
    t = np.arange(5000) * DT
    rpm = 1400.0
    order = 9 * rpm / 60
    r = 0.5 * np.sin(2 * np.pi * order * t) + rng.normal(0, 0.3, t.size)
    sp = sg.spectral_peak(r, DT, rpm * 2 * np.pi / 60, teeth=9)
    assert sp["ratio"] == pytest.approx(1.0, abs=0.01)
    assert sp["prominence"] > 20 and sp["order_prominence"] > 20
    white = sg.spectral_peak(rng.normal(0, 0.3, t.size), DT, rpm * 2 * np.pi / 60, teeth=9)
    assert white["order_prominence"] < 10


def test_band_peak_finds_fixed_frequency_oscillation():
    rng = np.random.default_rng(4)
    t = np.arange(6000) * DT
    env = np.clip(t - 1.0, 0, None)  # grows with the flow, as a limit cycle's swing does
    r = 0.3 * env * np.sin(2 * np.pi * 37.0 * t + 1.0) + rng.normal(0, 0.2, t.size)
    bp = sg.band_peak(r, DT)
    assert bp["freq_hz"] == pytest.approx(37.0, abs=1.0)
    assert bp["prominence"] > 20
    assert sg.band_peak(rng.normal(0, 0.2, t.size), DT)["prominence"] < 6


def test_noise_floor_ignores_peak():
    rng = np.random.default_rng(2)
    t = np.arange(8000) * DT
    r = np.sin(2 * np.pi * 210 * t) + rng.normal(0, 0.1, t.size)
    assert sg.noise_floor(r, DT) == pytest.approx(0.1, rel=0.15)


def test_gain_lost_only_at_small_commands():
    cmd = np.linspace(0, 1, 4000)
    sim = cmd.copy()
    meas = np.where(cmd < 0.2, 0.0, (cmd - 0.2) / 0.8)
    g = sg.gain_small_large(meas, sim, cmd)
    assert g["small"] < 0.6 < 0.9 < g["large"] < 1.3
    g = sg.gain_small_large(1.1 * sim, sim, cmd)
    assert g["small"] == pytest.approx(1.1) and g["large"] == pytest.approx(1.1)


def test_direction_offset_flips_with_motion():
    t = np.arange(6000) * DT
    cmd = np.sin(2 * np.pi * 0.5 * t)
    res = 0.3 * np.sign(np.cos(2 * np.pi * 0.5 * t))
    d = sg.direction_offset(res, cmd, DT)
    assert d["by_motion"] == pytest.approx(0.3, abs=0.03)


def test_offset_gain_and_correlation():
    rng = np.random.default_rng(3)
    s = np.linspace(0, 10, 1000)
    r = 0.5 + 0.02 * s + rng.normal(0, 0.01, s.size)
    og = sg.offset_gain(r, s)
    assert og["offset"] == pytest.approx(0.5, abs=0.01)
    assert og["gain_error"] == pytest.approx(0.02, abs=0.002)
    assert sg.correlation(r, s) > 0.9
    assert sg.correlation(r, np.ones_like(s)) == 0.0
