"""Effects: inert when off, and each changes the output the way its residual signature says."""

import math

import numpy as np
import pytest

from dbc.errors import ConfigError
from plant.effects import CATALOGUE, apply_effects
from plant.params import load_params
from plant.solve.batch import run_open_loop, settled_state

RPM = math.pi / 30
N = 1400 * RPM
T = 313.15


@pytest.fixture(scope="module")
def params():
    return load_params()


@pytest.fixture(scope="module")
def z0(params):
    return settled_state(params, N, T)


def _run(p, x, t, z0, n=N, temp=T):
    return run_open_loop(p, t, x, n, temp, initial_state=z0)


T1 = np.arange(0.0, 1.0 + 1e-9, 1e-3)
STEP = np.where(T1 >= 0.1, 0.3 * 4e-3, 0.0)


def test_catalogue_is_documented():
    names = ("delay", "deadband", "hysteresis", "pump_ripple", "leakage", "oil_temperature",
             "air", "steering_load", "sensor_offset", "sensor_gain")  # fmt: skip
    for name in names:
        eff = CATALOGUE[name]
        assert eff.meaning and eff.signature and eff.params
        for p in eff.params:
            assert p.min <= p.default <= p.max and p.unit


def test_off_is_bit_identical(params, z0):
    base = _run(params, STEP, T1, z0)
    for name, eff in CATALOGUE.items():
        values = {p.name: p.default for p in eff.params}
        if eff.channels:
            values["channel"] = eff.channels[0]
        r = _run(apply_effects(params, {name: values}), STEP, T1, z0)
        for ch in ("pressure_a", "flow_a", "cylinder_position", "hydraulic_power"):
            np.testing.assert_array_equal(r[ch], base[ch], err_msg=name)


def test_bad_effects_raise_config_error(params):
    with pytest.raises(ConfigError, match="unknown effect 'wobble'"):
        apply_effects(params, {"wobble": {}})
    with pytest.raises(ConfigError, match=r"'amplitude' = 2.*expected 0 to 0\.3"):
        apply_effects(params, {"pump_ripple": {"amplitude": 2.0}})
    with pytest.raises(ConfigError, match="channel 'pressure_c'"):
        apply_effects(params, {"sensor_gain": {"channel": "pressure_c", "gain": 1.1}})
    with pytest.raises(ConfigError, match="parameter 'tim'"):
        apply_effects(params, {"delay": {"tim": 0.1}})


def test_delay_shifts_the_cross_correlation_peak(params, z0):
    t = np.arange(0.0, 2.0 + 1e-9, 1e-3)
    x = 1e-3 * (1.5 + 0.5 * np.sin(2 * np.pi * 1.3 * t) + 0.3 * np.sin(2 * np.pi * 3.7 * t))
    base = _run(params, x, t, z0)["flow_a"]
    late = _run(apply_effects(params, {"delay": {"time": 0.05}}), x, t, z0)["flow_a"]
    a, b = base[200:] - base[200:].mean(), late[200:] - late[200:].mean()
    lags = np.arange(-100, 101)
    xc = [np.dot(a[100:-100], np.roll(b, -k)[100:-100]) for k in lags]
    assert abs(lags[int(np.argmax(xc))] - 50) <= 3


def test_deadband_loses_gain_at_small_commands(params, z0):
    p = apply_effects(params, {"deadband": {"overlap": 0.3}})
    for frac, lost in ((0.2, 0.5), (0.7, 0.2)):
        x = np.where(T1 >= 0.1, frac * 4e-3, 0.0)
        q0 = _run(params, x, T1, z0)["flow_a"][-200:].mean()
        q1 = _run(p, x, T1, z0)["flow_a"][-200:].mean()
        if frac < 0.5:
            assert q1 < (1 - lost) * q0
        else:
            assert q1 > (1 - lost) * q0


def test_hysteresis_gives_direction_dependent_offset(params, z0):
    t = np.arange(0.0, 2.0 + 1e-9, 1e-3)
    x = 1e-3 * (1.0 + 0.8 * np.sin(2 * np.pi * 1.0 * t))
    p = apply_effects(params, {"hysteresis": {"width": 0.4}})
    base, hyst = _run(params, x, t, z0)["spool_position"], _run(p, x, t, z0)["spool_position"]
    rising = np.cos(2 * np.pi * t) > 0.5
    falling = np.cos(2 * np.pi * t) < -0.5
    d = hyst - base
    assert d[rising & (t > 0.5)].mean() < -0.1e-3 and d[falling & (t > 0.5)].mean() > 0.1e-3


def test_pump_ripple_peak_at_engine_order(params, z0):
    p = apply_effects(params, {"pump_ripple": {"amplitude": 0.2, "teeth": 11}})
    t = np.arange(0.0, 1.0 + 1e-9, 5e-4)
    x = np.where(t >= 0.05, 0.3 * 4e-3, 0.0)
    r0 = run_open_loop(params, t, x, N, T, initial_state=z0)["pressure_a"][1000:]
    r1 = run_open_loop(p, t, x, N, T, initial_state=z0)["pressure_a"][1000:]
    d = r1 - r0
    spec = np.abs(np.fft.rfft(d - d.mean()))
    f = np.fft.rfftfreq(d.size, 5e-4)
    spec[f < 20] = 0.0  # the slow part is the steering motion, not the pump
    assert f[np.argmax(spec)] == pytest.approx(11 * 1400 / 60, abs=3.0)
    assert np.ptp(d) > 0.02e5  # above the DAQ noise floor in a 1 s spectrum


def test_priority_instability_fixed_frequency_proportional_to_flow(params):
    """The limit cycle: one frequency whatever the engine speed, flow swing ~ the flow."""
    p = apply_effects(params, {"priority_instability": {"amplitude": 0.2, "frequency": 25.0}})
    t = np.arange(0.0, 1.5 + 1e-9, 1e-3)
    for rpm in (900, 1400):
        n = rpm * RPM
        swings = []
        for stroke in (0.2, 0.3):
            x = np.where(t >= 0.1, stroke * 4e-3, 0.0)
            r0 = run_open_loop(params, t, x, n, T)["flow_a"][500:]
            r1 = run_open_loop(p, t, x, n, T)["flow_a"][500:]
            d = r1 - r0
            spec = np.abs(np.fft.rfft(d - d.mean()))
            f = np.fft.rfftfreq(d.size, 1e-3)
            assert f[np.argmax(spec)] == pytest.approx(25.0, abs=1.0)  # not an engine order
            swings.append(np.std(d) / np.mean(r0))
        # relative swing about the same at both openings: the amplitude follows the flow
        assert swings[0] > 0.02 and swings[1] == pytest.approx(swings[0], rel=0.35)


def test_priority_instability_acts_in_the_stepwise_plant(params):
    from plant.model import Plant

    p = apply_effects(params, {"priority_instability": {"amplitude": 0.3, "frequency": 30.0}})
    flows = {}
    for name, pp in (("off", params), ("on", p)):
        plant = Plant(pp, engine_speed=N, oil_temp=T)
        plant.set_inputs(solenoid_drive=0.3, engine_speed=N, oil_temp=T)
        q = []
        for _ in range(800):
            plant.advance(1e-3)
            q.append(plant.outputs()["flow_a"])
        flows[name] = np.array(q[300:])
    assert np.std(flows["on"] - flows["off"]) > 0.02 * np.mean(flows["off"])


def test_leakage_costs_cylinder_speed(params, z0):
    p = apply_effects(params, {"leakage": {"coefficient": 3.0}})
    v0 = _run(params, STEP, T1, z0)["cylinder_velocity"][-200:].mean()
    v1 = _run(p, STEP, T1, z0)["cylinder_velocity"][-200:].mean()
    assert v1 < 0.97 * v0


def test_oil_temperature_offset_acts_like_warmer_oil(params):
    cold = 293.15
    z = settled_state(params, N, cold)
    q0 = _run(params, STEP * 2, T1, z, temp=cold)["flow_a"][-200:].mean()
    warm = apply_effects(params, {"oil_temperature": {"offset": 20.0}})
    q1 = _run(warm, STEP * 2, T1, z, temp=cold)["flow_a"][-200:].mean()
    assert q1 > 1.05 * q0


def test_air_softens_low_pressure_dynamics(params, z0):
    p = apply_effects(params, {"air": {"fraction": 0.03}})
    pa0 = _run(params, STEP, T1, z0)["pressure_a"]
    pa1 = _run(p, STEP, T1, z0)["pressure_a"]
    i = np.searchsorted(T1, 0.1)

    def t_half(pa):
        target = 0.5 * (pa[-1] + pa[i])
        return np.argmax(pa[i:] >= target)

    assert t_half(pa1) > t_half(pa0) + 2


def test_steering_load_pressure_grows_with_angle(params, z0):
    p = apply_effects(params, {"steering_load": {"gradient": 5000.0}})
    t = np.arange(0.0, 2.0 + 1e-9, 1e-3)
    x = np.where(t >= 0.1, 0.3 * 4e-3, 0.0)
    r0, r1 = _run(params, x, t, z0), _run(p, x, t, z0)
    d = r1["pressure_a"] - r0["pressure_a"]
    early, late = (t > 0.4) & (t < 0.6), t > 1.6
    assert d[late].mean() > d[early].mean() + 2e5
    assert r1["front_axle_angle"][late].mean() > r1["front_axle_angle"][early].mean()


def test_sensor_offset_and_gain_touch_one_channel_only(params, z0):
    base = _run(params, STEP, T1, z0)
    p = apply_effects(
        params,
        {"sensor_offset": {"channel": "pressure_b", "offset": 2.0},
         "sensor_gain": {"channel": "flow_a", "gain": 1.1}},
    )  # fmt: skip
    r = _run(p, STEP, T1, z0)
    np.testing.assert_allclose(r["pressure_b"] - base["pressure_b"], 2e5)
    np.testing.assert_allclose(r["flow_a"], 1.1 * base["flow_a"])
    np.testing.assert_array_equal(r["pressure_a"], base["pressure_a"])
    np.testing.assert_array_equal(r["flow_b"], base["flow_b"])
    np.testing.assert_array_equal(r["flow_a_true"], base["flow_a"])
