"""The plant node's usual millisecond as one compiled call.

Most of :class:`plant.can_node.PlantNode`'s 1 ms steps do the same few things: advance the
circuit by the period at a constant spool set-point (:func:`plant.solve.integrator.advance_steps`),
form the output vector (:meth:`plant.model.Plant.output_vector`: the compiled model's first
outputs, the hydraulic power by paper Eq. 1 from the hose channels, the steering-wheel angle),
read the LVDT (:func:`plant.can_node.read_channel`: sample and hold at the channel's rate,
Gaussian noise, round-half-even to its resolution) and write the trace row. Done in Python that
is a few hundred interpreted operations around a compiled kernel of a few microseconds; here it
is one call with the same floating-point operations in the same order, so the results are
bit-identical to the Python path's (``tests/plant/test_node_step.py``: traces and frames equal
array for array and byte for byte). The frame itself is still encoded by the node's codec (one
place for the DBC's scaling, counters and CRCs).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from plant.layout import INPUT, LOOP, N_VECTOR_OUTPUTS
from plant.solve.integrator import advance_steps

_SPOOL, _PA, _PB = LOOP.spool_position, LOOP.pressure_a, LOOP.pressure_b
_QA, _QB = LOOP.flow_a, LOOP.flow_b
_POWER, _QCF, _SWA = LOOP.hydraulic_power, LOOP.control_flow, LOOP.steering_wheel_angle
_XC, _VC, _DELTA = LOOP.cylinder_position, LOOP.cylinder_velocity, LOOP.front_axle_angle
_LEFT, _RIGHT = LOOP.wheel_angle_left, LOOP.wheel_angle_right


@njit(cache=True)
def lvdt_step(
    z, z_prev, lu, piv, meta, work, aux, u, P, backup, vec, noise, rows,
    h, nsub, setpoint, theta, t_plant, eta, swa,
    t, t_next, value, period, sigma, res, i_noise,
    row, drive, cutoff, onoff, fw_setpoint, left_m, right_m, sasa_m, vx, vy, vpsi,
):  # fmt: skip
    """One plant millisecond: advance, output vector into ``vec``, LVDT reading, trace row.

    The advance is ``nsub`` integrator steps of ``h`` at ``setpoint`` from shaft angle
    ``theta`` and plant time ``t_plant`` (each completed step adds ``h``, as
    :meth:`plant.model.Plant.advance` counts); ``eta`` the power's efficiency, ``swa`` the
    steering-wheel angle after the step. The LVDT channel's state is ``t_next``, ``value``
    (its held sample), ``period``, ``sigma``, ``res``; ``noise[i_noise]`` is the next normal
    number of the node's block. With ``row >= 0`` the trace row ``rows[row]`` is written
    (:data:`plant.can_node.TRACE_CHANNELS`, from the other arguments and ``vec``).

    Returns ``(code, theta, t_plant, t_next, value, i_noise)``; on ``code != 0`` (the
    integrator's: divergence) nothing after the advance was done.
    """
    u[INPUT.spool_setpoint] = setpoint
    u[INPUT.shaft_angle] = theta
    code, done = advance_steps(z, z_prev, lu, piv, meta, work, aux, h, nsub, u, P, backup)
    theta = u[INPUT.shaft_angle]
    for _ in range(done):
        t_plant += h
    if code != 0:
        return code, theta, t_plant, t_next, value, i_noise
    for i in range(N_VECTOR_OUTPUTS):
        vec[i] = aux[i]
    qa, qb = vec[_QA], vec[_QB]
    qa = qa if qa > 0.0 else 0.0
    qb = qb if qb > 0.0 else 0.0
    vec[_POWER] = (vec[_PA] * qa + vec[_PB] * qb) / eta
    vec[_SWA] = swa
    # read_channel: sample and hold, noise, round half to even (np.round, as Python's round)
    if t + 1e-12 >= t_next:
        v = vec[_SPOOL]
        if sigma > 0.0:
            v = v + sigma * noise[i_noise]
            i_noise += 1
        if res > 0.0:
            value = np.round(v / res) * res
            if value == 0.0:
                value = 0.0  # Python's round() gives the integer 0: no negative zero
        else:
            value = v
        nxt = (t_next if t_next != -np.inf else t) + period
        t_next = nxt if nxt > t else t + period
    if row >= 0:
        r = rows[row]
        r[0] = t
        r[1] = drive
        r[2] = cutoff
        r[3] = onoff
        r[4] = fw_setpoint
        r[5] = vec[_SPOOL]
        r[6] = value
        r[7] = vec[_PA]
        r[8] = vec[_PB]
        r[9] = vec[_QA]
        r[10] = vec[_QB]
        r[11] = vec[_XC]
        r[12] = vec[_VC]
        r[13] = vec[_DELTA]
        r[14] = vec[_LEFT]
        r[15] = vec[_RIGHT]
        r[16] = left_m
        r[17] = right_m
        r[18] = vec[_SWA]
        r[19] = sasa_m
        r[20] = vec[_POWER]
        r[21] = vec[_QCF]
        r[22] = vx
        r[23] = vy
        r[24] = vpsi
    return code, theta, t_plant, t_next, value, i_noise
