"""The plant node's usual millisecond as one compiled call.

Most of :class:`plant.can_node.PlantNode`'s 1 ms steps do the same few things: advance the
circuit by the period at a constant spool set-point (:func:`plant.solve.integrator.advance_steps`),
form the output vector (:meth:`plant.model.Plant.output_vector`: the compiled model's first
outputs, the hydraulic power by paper Eq. 1 from the hose channels, the steering-wheel angle),
read the LVDT and the one other sensor whose frame is due, if any (a wheel angle or the steering
column: :func:`plant.can_node.read_channel`, sample and hold at the channel's rate, Gaussian
noise, round-half-even to its resolution) and write the trace row. Done in Python that is a few
hundred interpreted operations around a compiled kernel of a few microseconds; here it is one
call with the same floating-point operations in the same order, so the results are
bit-identical to the Python path's (``tests/plant/test_node_step.py``: traces and frames equal
array for array and byte for byte). The LVDT frame's payload is packed in the same call by the
codec's rules (:mod:`dbc.compiled`: scaling, limits, rolling counter, CRC), and so is the step's
one other frame of ``plant.can_node.FRAME_SIGNALS`` (a wheel angle, ``VDC2``, ``EEC1``); the
codec makes the frames of them and keeps their counters. Any other frame is encoded by the codec.
The same compiled code packs every step's frames: the 10 ms frames no longer run Python code
that is cold by the time it runs again (``docs/realtime.md``).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from dbc.compiled import pack_payload
from plant.layout import INPUT, LOOP, N_VECTOR_OUTPUTS
from plant.solve.integrator import advance_steps

_SPOOL, _PA, _PB = LOOP.spool_position, LOOP.pressure_a, LOOP.pressure_b
_QA, _QB = LOOP.flow_a, LOOP.flow_b
_POWER, _QCF, _SWA = LOOP.hydraulic_power, LOOP.control_flow, LOOP.steering_wheel_angle
_XC, _VC, _DELTA = LOOP.cylinder_position, LOOP.cylinder_velocity, LOOP.front_axle_angle
_LEFT, _RIGHT = LOOP.wheel_angle_left, LOOP.wheel_angle_right

# Channels of the trace, SI units, in the column order of the packed rows.
TRACE_CHANNELS = (
    "t",
    "solenoid_drive",  # -1..1 as received
    "cutoff_cmd",  # 1 = open commanded
    "onoff_cmd",
    "spool_setpoint",  # m, the firmware's EHPV_SpoolSetpoint as last received
    "spool_position",  # m, true
    "lvdt",  # m, measured (as sent)
    "pressure_a",
    "pressure_b",
    "flow_a",
    "flow_b",
    "cylinder_position",
    "cylinder_velocity",
    "front_axle_angle",  # rad, true, + = left
    "wheel_angle_left",
    "wheel_angle_right",
    "wheel_angle_left_meas",
    "wheel_angle_right_meas",
    "steering_wheel_angle",
    "sasa_meas",
    "hydraulic_power",  # W, paper Eq. 1 with eta = 0.9
    "control_flow",
    "x",  # m, vehicle rear-axle centre, local east
    "y",  # m, local north
    "psi",  # rad, heading from east, counter-clockwise
)
_C = {name: i for i, name in enumerate(TRACE_CHANNELS)}  # the row's columns, by name
_R_T = _C["t"]
_R_SOLENOID_DRIVE = _C["solenoid_drive"]
_R_CUTOFF_CMD = _C["cutoff_cmd"]
_R_ONOFF_CMD = _C["onoff_cmd"]
_R_SPOOL_SETPOINT = _C["spool_setpoint"]
_R_SPOOL_POSITION = _C["spool_position"]
_R_LVDT = _C["lvdt"]
_R_PRESSURE_A = _C["pressure_a"]
_R_PRESSURE_B = _C["pressure_b"]
_R_FLOW_A = _C["flow_a"]
_R_FLOW_B = _C["flow_b"]
_R_CYLINDER_POSITION = _C["cylinder_position"]
_R_CYLINDER_VELOCITY = _C["cylinder_velocity"]
_R_FRONT_AXLE_ANGLE = _C["front_axle_angle"]
_R_WHEEL_ANGLE_LEFT = _C["wheel_angle_left"]
_R_WHEEL_ANGLE_RIGHT = _C["wheel_angle_right"]
_R_WHEEL_ANGLE_LEFT_MEAS = _C["wheel_angle_left_meas"]
_R_WHEEL_ANGLE_RIGHT_MEAS = _C["wheel_angle_right_meas"]
_R_STEERING_WHEEL_ANGLE = _C["steering_wheel_angle"]
_R_SASA_MEAS = _C["sasa_meas"]
_R_HYDRAULIC_POWER = _C["hydraulic_power"]
_R_CONTROL_FLOW = _C["control_flow"]
_R_X = _C["x"]
_R_Y = _C["y"]
_R_PSI = _C["psi"]
if len(_C) != 25:  # millisecond writes each column of a row by its name
    raise RuntimeError(f"millisecond writes 25 trace columns, TRACE_CHANNELS has {len(_C)}")

#: What a packed frame's signal can carry besides a constant, in the order of the indices in the
#: frames' source tables (plant.can_node.FRAME_SIGNALS, source_plan): the LVDT's, the left and
#: the right wheel-angle sensors' (their offsets added) and the column's readings, the
#: vehicle's yaw rate and lateral acceleration (yaw rate x speed), the engine speed.
SOURCES = ("lvdt", "left", "right", "sasa", "yaw_rate", "lateral_acceleration", "engine_speed")


@njit(cache=True, inline="always")
def _fill(vals, src, x):
    """``vals[i]`` = ``x[src[i]]`` (the values of :data:`SOURCES`) where ``src[i]`` names one."""
    for i in range(src.shape[0]):
        if src[i] >= 0:
            vals[i] = x[src[i]]


@njit(cache=True, inline="always")
def _read(true, t, t_next, value, period, sigma, res, noise, i_noise):
    """:func:`plant.can_node.read_channel` of one channel: sample and hold at its ``period``,
    Gaussian noise ``sigma`` (``noise[i_noise]`` the next normal number), round half to even to
    its resolution ``res`` (np.round, as Python's round). Returns ``(value, t_next, i_noise)``."""
    if t + 1e-12 >= t_next:
        v = true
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
    return value, t_next, i_noise


@njit(cache=True)
def millisecond(
    z, z_prev, lu, piv, meta, work, aux, u, P, backup, vec, noise, rows,
    h, nsub, setpoint, theta, t_plant, eta, swa,
    t, t_next, value, period, sigma, res, i_noise,
    kind, t_next2, value2, period2, sigma2, res2,
    row, drive, cutoff, onoff, fw_setpoint, left_m, right_m, sasa_m, left_off, right_off,
    vx, vy, vpsi, yaw, vspeed, engine_speed,
    a_src, a_vals, a_sig, a_row, a_counter, nb, b_src, b_vals, b_sig, b_row, b_counter,
):  # fmt: skip
    """One plant millisecond: advance, output vector into ``vec``, sensor readings, trace row.

    The advance is ``nsub`` integrator steps of ``h`` at ``setpoint`` from shaft angle
    ``theta`` and plant time ``t_plant`` (each completed step adds ``h``, as
    :meth:`plant.model.Plant.advance` counts); ``eta`` the power's efficiency, ``swa`` the
    steering-wheel angle after the step. The LVDT is read on every step (its channel's state
    ``t_next``, ``value`` (the held sample), ``period``, ``sigma``, ``res``), then at most one
    more sensor whose frame is due (``kind`` 1 the left wheel angle, 2 the right, 3 the
    steering column (SASA), 0 none; its state ``t_next2`` .. ``res2``), in the order of
    :meth:`plant.can_node.PlantNode._measure`, each drawing its noise from ``noise`` from
    ``i_noise`` on (the caller leaves two numbers in the block when ``kind`` is not 0).
    ``left_m``, ``right_m``, ``sasa_m`` are the held readings of the sensors, ``left_off``,
    ``right_off`` the wheel-angle sensors' offsets (a plant fault). With ``row >= 0`` the trace
    row ``rows[row]`` is written (:data:`TRACE_CHANNELS`, from the other arguments and ``vec``).
    Then the step's frames are packed by the codec's rules (:func:`dbc.compiled.pack_payload`):
    frame A (the LVDT's) and, with ``nb`` 1, frame B (the step's other frame of
    ``plant.can_node.FRAME_SIGNALS``), each from its source table ``src`` (:data:`SOURCES`:
    the readings, the vehicle's ``yaw`` rate and ``vspeed``, the ``engine_speed``) into its
    values ``vals`` (the constants in place), its pack tables ``sig``, ``row`` and the counter
    last sent.

    Returns ``(code, theta, t_plant, t_next, value, t_next2, value2, i_noise, payload A,
    counter A, clamped A, payload B, counter B, clamped B)``; on ``code != 0`` (the integrator's:
    divergence) nothing after the advance was done (no payloads: 0).
    """
    u[INPUT.spool_setpoint] = setpoint
    u[INPUT.shaft_angle] = theta
    code, done = advance_steps(z, z_prev, lu, piv, meta, work, aux, h, nsub, u, P, backup)
    theta = u[INPUT.shaft_angle]
    for _ in range(done):
        t_plant += h
    if code != 0:
        return (code, theta, t_plant, t_next, value, t_next2, value2, i_noise,
                0, a_counter, 0, 0, b_counter, 0)  # fmt: skip
    for i in range(N_VECTOR_OUTPUTS):
        vec[i] = aux[i]
    qa, qb = vec[_QA], vec[_QB]
    qa = qa if qa > 0.0 else 0.0
    qb = qb if qb > 0.0 else 0.0
    vec[_POWER] = (vec[_PA] * qa + vec[_PB] * qb) / eta
    vec[_SWA] = swa
    value, t_next, i_noise = _read(
        vec[_SPOOL], t, t_next, value, period, sigma, res, noise, i_noise
    )
    if kind == 1:
        value2, t_next2, i_noise = _read(
            vec[_LEFT], t, t_next2, value2, period2, sigma2, res2, noise, i_noise
        )
        left_m = value2
    elif kind == 2:
        value2, t_next2, i_noise = _read(
            vec[_RIGHT], t, t_next2, value2, period2, sigma2, res2, noise, i_noise
        )
        right_m = value2
    elif kind == 3:
        value2, t_next2, i_noise = _read(
            vec[_SWA], t, t_next2, value2, period2, sigma2, res2, noise, i_noise
        )
        sasa_m = value2
    if row >= 0:
        r = rows[row]
        r[_R_T] = t
        r[_R_SOLENOID_DRIVE] = drive
        r[_R_CUTOFF_CMD] = cutoff
        r[_R_ONOFF_CMD] = onoff
        r[_R_SPOOL_SETPOINT] = fw_setpoint
        r[_R_SPOOL_POSITION] = vec[_SPOOL]
        r[_R_LVDT] = value
        r[_R_PRESSURE_A] = vec[_PA]
        r[_R_PRESSURE_B] = vec[_PB]
        r[_R_FLOW_A] = vec[_QA]
        r[_R_FLOW_B] = vec[_QB]
        r[_R_CYLINDER_POSITION] = vec[_XC]
        r[_R_CYLINDER_VELOCITY] = vec[_VC]
        r[_R_FRONT_AXLE_ANGLE] = vec[_DELTA]
        r[_R_WHEEL_ANGLE_LEFT] = vec[_LEFT]
        r[_R_WHEEL_ANGLE_RIGHT] = vec[_RIGHT]
        r[_R_WHEEL_ANGLE_LEFT_MEAS] = left_m + left_off
        r[_R_WHEEL_ANGLE_RIGHT_MEAS] = right_m + right_off
        r[_R_STEERING_WHEEL_ANGLE] = vec[_SWA]
        r[_R_SASA_MEAS] = sasa_m
        r[_R_HYDRAULIC_POWER] = vec[_POWER]
        r[_R_CONTROL_FLOW] = vec[_QCF]
        r[_R_X] = vx
        r[_R_Y] = vy
        r[_R_PSI] = vpsi
    x = (value, left_m + left_off, right_m + right_off, sasa_m, yaw, yaw * vspeed, engine_speed)
    _fill(a_vals, a_src, x)
    pa, ca, cla = pack_payload(a_vals, a_sig, a_row, a_counter)
    pb, cb, clb = 0, b_counter, 0
    if nb:
        _fill(b_vals, b_src, x)
        pb, cb, clb = pack_payload(b_vals, b_sig, b_row, b_counter)
    return code, theta, t_plant, t_next, value, t_next2, value2, i_noise, pa, ca, cla, pb, cb, clb
