"""Reference solutions of the same circuit through scipy ``solve_ivp``.

The right-hand side is :func:`plant.circuit.evaluate`, the very function the fixed-step loop
uses; inputs are interpolated linearly between the samples, as in the fixed-step loop. Radau at
rtol 1e-8 is the accuracy reference; LSODA in one call is the speed reference of the benchmark.
"""

from __future__ import annotations

import itertools

import numpy as np
from numba import njit
from scipy.integrate import solve_ivp

from dbc.errors import DivergenceError
from plant import circuit
from plant.layout import INPUT, N_INPUTS, N_OUTPUTS, OUTPUT_NAMES, STATE_SCALE
from plant.params import PlantParams
from plant.solve.batch import input_grid, settled_state


@njit(cache=True)
def rhs_at(t, z, tg, U, P, dz, u, aux):
    """dz = f(t, z) with the inputs interpolated linearly on the grid ``tg``."""
    n = tg.shape[0]
    if t <= tg[0]:
        i, fr = 0, 0.0
    elif t >= tg[n - 1]:
        i, fr = n - 2, 1.0
    else:
        lo, hi = 0, n - 1
        while hi - lo > 1:
            mid = (lo + hi) // 2
            if tg[mid] <= t:
                lo = mid
            else:
                hi = mid
        i = lo
        fr = (t - tg[i]) / (tg[i + 1] - tg[i])
    for k in range(U.shape[1]):
        u[k] = U[i, k] + fr * (U[i + 1, k] - U[i, k])
    circuit.evaluate(z, u, P, dz, aux)


@njit(cache=True)
def outputs_on_grid(Z, tg, U, P):
    """Outputs (OUTPUT_NAMES) of the states Z[:, k] at the grid times."""
    n = tg.shape[0]
    out = np.empty((n, N_OUTPUTS))
    dz = np.empty(Z.shape[0])
    aux = np.empty(N_OUTPUTS)
    for k in range(n):
        circuit.evaluate(Z[:, k].copy(), U[k], P, dz, aux)
        circuit.wheel_outputs(aux, P)
        out[k] = aux
    return out


def solve_reference(
    params: PlantParams,
    t,
    spool_setpoint,
    engine_speed,
    oil_temp,
    cutoff_open=None,
    *,
    method: str = "Radau",
    rtol: float = 1e-8,
    atol_scale: float = 1e-6,
    initial_state: np.ndarray | None = None,
    cylinder_position: float = 0.0,
    split_at_inputs: bool = True,
) -> dict[str, np.ndarray]:
    """Solve the circuit with ``solve_ivp`` on the same inputs as ``run_open_loop``.

    ``atol`` per state = atol_scale * the state's scale (1 bar, 1 mm, ...) * rtol / 1e-8. With
    ``split_at_inputs`` the integration restarts at samples where an input jumps (step tests);
    otherwise it is one ``solve_ivp`` call over the whole run (the benchmark's LSODA).
    """
    t = np.asarray(t, dtype=np.float64)
    P = params.array()
    U = input_grid(params, t, spool_setpoint, engine_speed, oil_temp, cutoff_open)
    if initial_state is None:
        z0 = settled_state(
            params, float(U[0, INPUT.engine_speed]), float(np.ravel(oil_temp)[0]),
            cylinder_position, bool(U[0, INPUT.cutoff_target] > 0.5),
        )  # fmt: skip
    else:
        z0 = np.array(initial_state, dtype=np.float64)
    dz = np.empty(z0.shape[0])
    u = np.empty(N_INPUTS)
    aux = np.empty(N_OUTPUTS)

    def fun(tt, z):
        rhs_at(tt, z, t, U, P, dz, u, aux)
        return dz.copy()

    atol = atol_scale * STATE_SCALE * (rtol / 1e-8)
    cuts = [0]
    if split_at_inputs:
        jumps = np.nonzero(
            np.any(
                np.abs(np.diff(U[:, [INPUT.spool_setpoint, INPUT.cutoff_target]], axis=0)) > 0.0,
                axis=1,
            )
        )[0]
        # a jump between samples i and i+1 is a ramp over that interval: restart at both ends
        for j in jumps:
            cuts.extend([int(j), int(j) + 1])
    cuts.append(t.shape[0] - 1)
    cuts = sorted(set(cuts))
    Z = np.empty((z0.shape[0], t.shape[0]))
    Z[:, 0] = z0
    z = z0
    nfev = 0
    for a, b in itertools.pairwise(cuts):
        if b <= a:
            continue
        sol = solve_ivp(
            fun, (t[a], t[b]), z, method=method, t_eval=t[a : b + 1], rtol=rtol, atol=atol
        )
        nfev += sol.nfev
        if sol.status != 0 or sol.y.shape[1] != b - a + 1 or not np.all(np.isfinite(sol.y)):
            raise DivergenceError(
                f"reference solver {method} failed at t = {t[a]:.6f}..{t[b]:.6f} s: {sol.message}"
            )
        Z[:, a : b + 1] = sol.y
        z = sol.y[:, -1]
    out = outputs_on_grid(Z, t, U, P)
    res = {"time": t, "nfev": nfev}
    for k, name in enumerate(OUTPUT_NAMES):
        res[name] = out[:, k].copy()
    return res


def nrmse(reference: np.ndarray, candidate: np.ndarray) -> float:
    """RMSE normalised by the reference's range (max - min): a scale for signals crossing 0."""
    rng = float(np.max(reference) - np.min(reference))
    if rng == 0.0:
        rng = max(float(np.max(np.abs(reference))), 1e-30)
    return float(np.sqrt(np.mean((candidate - reference) ** 2)) / rng)
