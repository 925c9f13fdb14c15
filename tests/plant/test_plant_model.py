"""The stepwise Plant and the batch run share physics; divergence is reported, never NaN."""

import math

import numpy as np
import pytest

from dbc.errors import ConfigError, DivergenceError
from plant import layout
from plant.model import Plant
from plant.params import load_params
from plant.solve.batch import run_open_loop, settled_state

RPM = math.pi / 30


@pytest.fixture(scope="module")
def params():
    return load_params()


def test_pump_flow_matches_the_paper(params):
    from plant.components.gear_pump import pump_flow

    for rpm, lpm in ((900, 18.9), (1400, 29.4), (2200, 46.2)):
        q = pump_flow(rpm * RPM, 0.0, 0.0, params["pump.displacement"], 1.0, 0.0, 1.0, 1.0, 0, 9)
        assert q * 60000 == pytest.approx(lpm, abs=0.05)


def test_oil_viscosity_walther(params):
    from plant.components.oil import kinematic_viscosity

    a, b = params["oil.walther_a"], params["oil.walther_b"]
    for c, cst in ((0, 577), (20, 134), (40, 46.0), (60, 20.6), (80, 11.1), (100, 6.8)):
        assert kinematic_viscosity(c + 273.15, a, b) * 1e6 == pytest.approx(cst, rel=0.02)


def test_bulk_modulus_collapses_with_air():
    from plant.components.oil import bulk_modulus

    assert bulk_modulus(5e5, 1.6e9, 0.01, 1.4, 1.013e5) == pytest.approx(0.2e9, rel=0.35)
    assert bulk_modulus(100e5, 1.6e9, 0.01, 1.4, 1.013e5) == pytest.approx(1.5e9, rel=0.15)


def test_ackermann_and_track(params):
    from plant.components.steering_linkage import wheel_angles

    left, right = wheel_angles(math.radians(30), 1.68, params["linkage.wheelbase"])
    assert left > math.radians(30) > right  # inner (left) wheel turns more in a left turn
    lr, rr = wheel_angles(-math.radians(30), 1.68, params["linkage.wheelbase"])
    assert lr == pytest.approx(-right) and rr == pytest.approx(-left)


def test_plant_matches_run_open_loop(params):
    n, T = 1400 * RPM, 313.15
    z0 = settled_state(params, n, T)
    t = np.arange(0.0, 0.6 + 1e-9, 1e-3)
    drive = np.where(t >= 0.1, 0.4, 0.0)
    batch = run_open_loop(params, t, drive * params["ehpv.stroke"], n, T, initial_state=z0)
    plant = Plant(params, engine_speed=n, oil_temp=T, initial_state=z0)
    got = {"pressure_a": [], "flow_a": [], "cylinder_position": []}
    for k in range(1, t.size):
        # the batch loop interpolates inputs between samples: hold the sample that ends the step
        plant.set_inputs(solenoid_drive=float(drive[k]))
        plant.advance(1e-3)
        o = plant.outputs()
        for key in got:
            got[key].append(o[key])
    for key, vals in got.items():
        ref = batch[key][1:]
        err = np.sqrt(np.mean((np.array(vals) - ref) ** 2)) / (np.ptp(ref) + 1e-12)
        assert err < 0.02, key
    o = plant.outputs()
    for key in ("wheel_angle_left", "wheel_angle_right", "steering_wheel_angle", "control_flow"):
        assert math.isfinite(o[key])


def test_cutoff_closed_holds_the_cylinder(params):
    plant = Plant(params, engine_speed=1400 * RPM)
    plant.set_inputs(solenoid_drive=0.5, cutoff_open=False)
    plant.advance(0.5)
    assert abs(plant.outputs()["cylinder_velocity"]) < 1e-3
    plant.set_inputs(cutoff_open=True, onoff_solenoid_on=False)
    plant.advance(0.3)
    assert abs(plant.outputs()["cylinder_velocity"]) < 1e-3
    plant.set_inputs(onoff_solenoid_on=True)
    plant.advance(0.3)
    assert plant.outputs()["cylinder_velocity"] > 0.01


def test_operator_steering_through_the_hydrostatic_unit(params):
    plant = Plant(params, engine_speed=900 * RPM)
    plant.set_inputs(steering_wheel_rate=2.0)
    plant.advance(0.5)
    o = plant.outputs()
    assert o["steering_wheel_angle"] == pytest.approx(1.0)
    assert o["front_axle_angle"] > 0.01


def test_divergence_names_time_and_state(params):
    z0 = settled_state(params, 1400 * RPM, 313.15)
    z0[layout.STATE_NAMES.index("pressure_a")] = np.inf
    t = np.arange(0.0, 0.01, 1e-3)
    with pytest.raises(DivergenceError, match=r"t = 0\.001000 s: non-finite state .*pressure_a"):
        run_open_loop(params, t, 0.0, 1400 * RPM, 313.15, initial_state=z0)
    plant = Plant(params, initial_state=z0)
    with pytest.raises(DivergenceError, match="pressure_a"):
        plant.advance(1e-3)


def test_bad_inputs(params):
    t = np.arange(0.0, 0.01, 1e-3)
    with pytest.raises(ConfigError, match="oil_temp"):
        run_open_loop(params, t, 0.0, 100.0, 40.0)  # Celsius by mistake
    with pytest.raises(ConfigError, match="spool_setpoint"):
        run_open_loop(params, t, np.zeros(3), 100.0, 313.15)
    with pytest.raises(ConfigError, match="'t'"):
        run_open_loop(params, t[::-1], 0.0, 100.0, 313.15)
    with pytest.raises(ConfigError, match="advance"):
        Plant(params).advance(-1.0)
