"""Batch open-loop runs: the whole run in one compiled loop (numba, cached on disk).

Inputs are sampled on the output time grid ``t`` and interpolated linearly between samples; the
integrator takes ceil(dt / h) equal sub-steps per sample interval (h = integrator.step).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from dbc.errors import ConfigError, DivergenceError
from plant import circuit, command_path
from plant.components import hydrostatic_unit
from plant.layout import INPUT, N_INPUTS, N_OUTPUTS, OUTPUT_NAMES, STATE, STATE_NAMES
from plant.params import PlantParams, ix
from plant.sensors import apply_calibration
from plant.solve import integrator
from plant.solve.initial_state import initial_state

SETTLE_TIME = 0.5  # s of neutral-spool run that makes the default initial state

_IX_STEP = ix("integrator.step")
M_CODE = integrator.M_THETA + 1  # spare meta slot: why the run stopped
_IX_HSU = ix("hydrostatic_unit.displacement")
_IX_RIP, _IX_RIPZ = ix("effects.pump_ripple"), ix("effects.pump_ripple_teeth")
_IX_RIP0, _IX_RIPZ0 = ix("pump.ripple_amplitude"), ix("pump.teeth")


@njit(cache=True)
def oil_columns(temp: np.ndarray, P: np.ndarray, U: np.ndarray) -> None:
    """Fill the nu, rho, mu_ref input columns from the measured oil temperature [K]."""
    for i in range(temp.shape[0]):
        nu, rho, mu_ref = circuit.oil_inputs(temp[i], P)
        U[i, INPUT.nu] = nu
        U[i, INPUT.rho] = rho
        U[i, INPUT.mu_ref] = mu_ref


@njit(cache=True)
def run_loop(z, z_prev, lu, piv, meta, work, aux, backup, t, U, P, h_max, out, u):
    """Integrate over the grid ``t``; out[:, k] = outputs at t[k]. Returns failing index or -1."""
    nt = t.shape[0]
    n_in = U.shape[1]
    # resolve the pump ripple when it is on (16 steps per ripple period)
    amp = P[_IX_RIP] + P[_IX_RIP0]
    if amp > 0.0:
        z_teeth = P[_IX_RIPZ] if P[_IX_RIP] > 0.0 else P[_IX_RIPZ0]
        n_max = 0.0
        for k in range(nt):
            if U[k, INPUT.engine_speed] > n_max:
                n_max = U[k, INPUT.engine_speed]
        if n_max > 0.0:
            h_rip = 2.0 * math.pi / (16.0 * z_teeth * n_max)
            if h_rip < h_max:
                h_max = h_rip
    for k in range(n_in):
        u[k] = U[0, k]
    circuit.evaluate(z, u, P, work[0], aux)
    circuit.wheel_outputs(aux, P)
    for k in range(aux.shape[0]):
        out[k, 0] = aux[k]
    for i in range(nt - 1):
        dt = t[i + 1] - t[i]
        nsub = math.ceil(dt / h_max - 1e-9)
        if nsub < 1:
            nsub = 1
        h = dt / nsub
        for j in range(nsub):
            fr = (j + 1.0) / nsub
            for k in range(n_in):
                u[k] = U[i, k] + fr * (U[i + 1, k] - U[i, k])
            st = integrator.advance(z, z_prev, lu, piv, meta, work, aux, h, u, P, backup)
            if st != 0:
                meta[M_CODE] = st
                return i + 1
        for k in range(aux.shape[0]):
            out[k, i + 1] = aux[k]
    return -1


def _column(name: str, value, n: int) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim == 0:
        arr = np.full(n, float(arr))
    if arr.shape != (n,):
        raise ConfigError(f"input {name!r}: expected a scalar or an array of {n} samples")
    if not np.all(np.isfinite(arr)):
        raise ConfigError(f"input {name!r}: expected finite values")
    return arr


def input_grid(
    params: PlantParams,
    t: np.ndarray,
    spool_setpoint,
    engine_speed,
    oil_temp,
    cutoff_open=None,
    steering_wheel_rate=0.0,
    vehicle_speed=0.0,
) -> np.ndarray:
    """The sampled input matrix U (len(t) x N_INPUTS), the set-point through the command path
    (:mod:`plant.command_path`)."""
    n = t.shape[0]
    P = params.array()
    x = _column("spool_setpoint", spool_setpoint, n)
    n_eng = _column("engine_speed", engine_speed, n)
    temp = _column("oil_temp", oil_temp, n)
    if np.any(temp < 233.15) or np.any(temp > 423.15):
        raise ConfigError("input 'oil_temp': expected 233 to 423 K (-40 to 150 C)")
    if np.any(n_eng < 0.0) or np.any(n_eng > 400.0):
        raise ConfigError("input 'engine_speed': expected 0 to 400 rad/s")
    x = command_path.apply_batch(t, x, P)
    U = np.zeros((n, N_INPUTS))
    U[:, INPUT.spool_setpoint] = x
    U[:, INPUT.engine_speed] = n_eng
    oil_columns(temp, P, U)
    if cutoff_open is None:
        U[:, INPUT.cutoff_target] = 1.0
    else:
        cutoff = _column("cutoff_open", np.asarray(cutoff_open, dtype=float), n) > 0.5
        U[:, INPUT.cutoff_target] = cutoff
    sw_rate = _column("steering_wheel_rate", steering_wheel_rate, n)
    U[:, INPUT.hsu_flow] = sw_rate * hydrostatic_unit.flow_per_rate(P[_IX_HSU])
    U[:, INPUT.vehicle_speed] = _column("vehicle_speed", vehicle_speed, n)
    # pump shaft angle = integral of engine speed (trapezoid), the ripple phase
    theta = np.zeros(n)
    if n > 1:
        theta[1:] = np.cumsum(0.5 * (n_eng[1:] + n_eng[:-1]) * np.diff(t))
    U[:, INPUT.shaft_angle] = theta
    return U


def step_for_ripple(P: np.ndarray, h: float, engine_speed_max: float) -> float:
    """Integrator step that resolves the pump ripple (16 steps per period) when it is on.

    The ripple runs at z n / (2 pi) Hz (150-500 Hz); a 0.5 ms implicit step would damp it
    numerically, so runs with the ripple effect take the finer step they need.
    """
    amp = P[_IX_RIP] + P[_IX_RIP0]
    if amp <= 0.0 or engine_speed_max <= 0.0:
        return h
    z = P[_IX_RIPZ] if P[_IX_RIP] > 0.0 else P[_IX_RIPZ0]
    f = z * engine_speed_max / (2.0 * math.pi)
    return min(h, 1.0 / (16.0 * f))


def divergence_message(t: float, st: dict, code: int) -> str:
    """The one-line message of a diverged run: time, the state that failed, the last state."""
    last = ", ".join(f"{n}={v:.4g}" for n, v in zip(STATE_NAMES, st["z"], strict=True))
    if code == 2:
        bad = [STATE_NAMES[i] for i, v in enumerate(st["work"][3]) if not np.isfinite(v)]
        what = f"non-finite state {', '.join(bad)}"
    else:
        what = "the implicit step did not converge even at 1/1024 of the step"
    return f"plant diverged at t = {t:.6f} s: {what} (last finite state: {last})"


def integrate_chunk(st: dict, t: np.ndarray, U: np.ndarray, P: np.ndarray) -> np.ndarray:
    """Integrate over the grid ``t`` (inputs ``U``, one row per sample) from the integrator
    memory ``st`` (:func:`plant.solve.integrator.new_state`), which it advances: consecutive chunks
    continue one run. Returns the outputs as ``out[output, sample]`` (OUTPUT_NAMES order).
    """
    out = np.empty((N_OUTPUTS, t.shape[0]))  # one contiguous row per output: no copies later
    u = np.empty(N_INPUTS)
    fail = run_loop(
        st["z"], st["z_prev"], st["lu"], st["piv"], st["meta"], st["work"], st["aux"],
        st["backup"], t, U, P, P[_IX_STEP], out, u,
    )  # fmt: skip
    if fail >= 0:
        raise DivergenceError(divergence_message(t[fail], st, int(st["meta"][M_CODE])))
    return out


def _integrate(params: PlantParams, z0: np.ndarray, t: np.ndarray, U: np.ndarray, P=None):
    P = params.array() if P is None else P
    st = integrator.new_state(z0)
    return integrate_chunk(st, t, U, P), st


def settled_state(
    params: PlantParams,
    engine_speed: float,
    oil_temp: float,
    cylinder_position: float = 0.0,
    cutoff_open: bool = True,
    duration: float = SETTLE_TIME,
    oscillation_phase: float = 0.0,
) -> np.ndarray:
    """State after ``duration`` s at rest (spool neutral), the default start of every run.

    With the priority-valve limit cycle on, its phase at the end of the settling run is
    ``oscillation_phase`` [rad] (the oscillation runs through the settling, so the run starts
    in its steady oscillation).
    """
    t = np.arange(0.0, duration + 1e-12, 1e-3)
    U = input_grid(params, t, 0.0, engine_speed, oil_temp, float(cutoff_open))
    z0 = initial_state(params, cylinder_position)
    z0[STATE.cutoff_opening] = 1.0 if cutoff_open else 0.0
    if params["effects.priority_instability"] > 0.0:
        f = params["effects.priority_instability_frequency"]
        z0[STATE.priority_oscillation_phase] = oscillation_phase - 2.0 * math.pi * f * t[-1]
    _, st = _integrate(params, z0, t, U)
    return st["z"].copy()


def run_open_loop(
    params: PlantParams,
    t,
    spool_setpoint,
    engine_speed,
    oil_temp,
    cutoff_open=None,
    *,
    steering_wheel_rate=0.0,
    vehicle_speed=0.0,
    initial_state: np.ndarray | None = None,
    cylinder_position: float = 0.0,
) -> dict[str, np.ndarray]:
    """Drive the plant with sampled inputs on the time grid ``t`` [s] (SI units throughout).

    spool_setpoint [m], engine_speed [rad/s], oil_temp [K] (measured; the oil-temperature effect
    adds its offset), cutoff_open (bool per sample, None = open), steering_wheel_rate [rad/s],
    vehicle_speed [m/s]: scalars or arrays of len(t). The run starts from ``initial_state`` or,
    by default, from the state settled at rest with the first samples' engine speed and oil
    temperature and the cylinder at ``cylinder_position`` [m].

    Returns the arrays of ``plant.layout.OUTPUT_NAMES`` plus "time" and "spool_setpoint". The DAQ
    channels pressure_a/b, flow_a/b (and hydraulic_power computed from them) are as the DAQ reports
    them with the sensor offset/gain effects (no noise); "*_true" keys hold the physical values.
    Raises DivergenceError naming the time and state if the run goes non-finite.
    """
    t = np.asarray(t, dtype=np.float64)
    if t.ndim != 1 or t.shape[0] < 2 or np.any(np.diff(t) <= 0.0) or not np.all(np.isfinite(t)):
        raise ConfigError("input 't': expected at least 2 strictly increasing finite times [s]")
    U = input_grid(
        params, t, spool_setpoint, engine_speed, oil_temp, cutoff_open,
        steering_wheel_rate, vehicle_speed,
    )  # fmt: skip
    if initial_state is None:
        z0 = settled_state(
            params,
            float(U[0, INPUT.engine_speed]),
            float(np.asarray(oil_temp, dtype=float).ravel()[0]),
            cylinder_position,
            bool(U[0, INPUT.cutoff_target] > 0.5),
        )
    else:
        z0 = np.array(initial_state, dtype=np.float64)
    out, st = _integrate(params, z0, t, U)
    res = {"time": t, "spool_setpoint": U[:, INPUT.spool_setpoint].copy()}
    for k, name in enumerate(OUTPUT_NAMES):
        res[name] = out[k]
    res.update(apply_calibration(params, res))
    res["final_state"] = st["z"].copy()
    res["stats"] = st["meta"].copy()
    return res
