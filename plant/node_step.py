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
from plant.layout import INPUT, LOOP, N_VECTOR_OUTPUTS, VECTOR_NAMES
from plant.solve.integrator import advance_steps, state_views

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


#: The node's state array ``S`` (:func:`millisecond`): what the call reads besides its
#: arguments, kept from step to step while the node's steps take the compiled way (the node
#: fills it from its objects when it enters that way, :meth:`plant.can_node.PlantNode._fill_fast`,
#: and writes the call's results back to them after each call). Its first six slots are the
#: results: the shaft angle, the plant time, the LVDT channel's next sample time and held
#: value, those of the step's other sensor. Then per channel (:data:`CHANNELS`) its
#: ``t_next``, ``value``, ``period``, ``noise`` (sigma) and ``resolution``; the held readings of
#: the wheel-angle and column sensors; the wheel-angle sensors' offsets; the vehicle's x, y,
#: heading, yaw rate, speed; the engine speed; the power's efficiency; the cut-off and on/off
#: commands (1.0 = on); the output vector (:data:`plant.layout.VECTOR_NAMES`).
CHANNELS = ("lvdt", "left", "right", "sasa")  # kind 0 .. 3 (kind 0: the LVDT itself)
S_THETA, S_T, S_T_NEXT, S_VALUE, S_T_NEXT2, S_VALUE2 = range(6)
S_CH = 6  # channel c's fields at S_CH + 5 c + (0 t_next, 1 value, 2 period, 3 noise, 4 res)
S_MEAS = S_CH + 5 * len(CHANNELS)  # + 0 left, 1 right, 2 sasa (the held readings)
S_OFF = S_MEAS + 3  # + 0 left, 1 right
S_VEH = S_OFF + 2  # + 0 x, 1 y, 2 psi, 3 yaw rate, 4 speed
S_ENGINE = S_VEH + 5
S_ETA = S_ENGINE + 1
S_CUTOFF = S_ETA + 1
S_ONOFF = S_CUTOFF + 1
S_VEC = S_ONOFF + 1
S_SIZE = S_VEC + len(VECTOR_NAMES)

#: The pack tables of every frame the call can pack, stacked: ``row_all[f]`` frame ``f``'s
#: message row (:func:`dbc.compiled.pack_spec`) and then its first signal's index in the
#: signal tables and its number of signals.
R_FIRST = 6
R_COUNT = 7


@njit(cache=True, inline="always")
def _pack(f, x, sig_all, row_all, src_all, vals_all, counter):
    """Frame ``f`` of the stacked tables packed from the source values ``x``."""
    o = row_all[f, R_FIRST]
    n = row_all[f, R_COUNT]
    vals = vals_all[o : o + n]
    _fill(vals, src_all[o : o + n], x)
    return pack_payload(vals, sig_all[o : o + n], row_all[f], counter)


@njit(cache=True)
def millisecond(
    mb, piv, u, P, S, noise, rows, sig_all, row_all, src_all, vals_all,
    t, h, nsub, setpoint, swa, i_noise, kind, row, drive, fw_setpoint,
    fa, a_counter, fb, b_counter,
):  # fmt: skip
    """One plant millisecond: advance, output vector, sensor readings, trace row, frames.

    The advance is ``nsub`` integrator steps of ``h`` at ``setpoint`` on the model's arrays
    (``mb``: :func:`plant.solve.integrator.new_state`'s buffer, ``piv``, inputs ``u``,
    parameters ``P``) from the shaft angle and plant time in ``S`` (each completed step adds
    ``h``, as :meth:`plant.model.Plant.advance` counts); ``swa`` the steering-wheel angle
    after the step. The output vector goes into ``S`` (the model's first outputs, the
    hydraulic power by paper Eq. 1 from the hose channels with ``S[S_ETA]``, ``swa``). The
    LVDT is read on every step, then at most one more sensor whose frame is due (``kind`` 1
    the left wheel angle, 2 the right, 3 the steering column (SASA), 0 none), in the order of
    :meth:`plant.can_node.PlantNode._measure`, each by :func:`_read` with its channel's state
    in ``S``, drawing its noise from ``noise`` from ``i_noise`` on (the caller leaves two
    numbers in the block when ``kind`` is not 0). With ``row >= 0`` the trace row
    ``rows[row]`` is written (:data:`TRACE_CHANNELS`; ``drive``, ``fw_setpoint`` as received).
    Then the step's frames are packed by the codec's rules (:func:`dbc.compiled.pack_payload`):
    frame ``fa`` (the LVDT's) of the stacked tables and, with ``fb >= 0``, frame ``fb`` (the
    step's other frame of ``plant.can_node.FRAME_SIGNALS``), each with the counter last sent.

    The results go into ``S``'s first six slots (:data:`S_THETA` ..) and the channels'
    state; returns ``(code, i_noise, payload A, counter A, clamped A, payload B, counter B,
    clamped B)``. On ``code != 0`` (the integrator's: divergence) nothing after the advance was
    done (no payloads: 0), and ``S`` holds the shaft angle and plant time of the steps done.
    """
    z, z_prev, lu, meta, work, aux, backup = state_views(mb)
    u[INPUT.spool_setpoint] = setpoint
    u[INPUT.shaft_angle] = S[S_THETA]
    code, done = advance_steps(z, z_prev, lu, piv, meta, work, aux, h, nsub, u, P, backup)
    S[S_THETA] = u[INPUT.shaft_angle]
    t_plant = S[S_T]
    for _ in range(done):
        t_plant += h
    S[S_T] = t_plant
    if code != 0:
        return code, i_noise, 0, a_counter, 0, 0, b_counter, 0
    vec = S[S_VEC:]
    for i in range(N_VECTOR_OUTPUTS):
        vec[i] = aux[i]
    qa, qb = vec[_QA], vec[_QB]
    qa = qa if qa > 0.0 else 0.0
    qb = qb if qb > 0.0 else 0.0
    vec[_POWER] = (vec[_PA] * qa + vec[_PB] * qb) / S[S_ETA]
    vec[_SWA] = swa
    c = S_CH
    value, t_next, i_noise = _read(
        vec[_SPOOL], t, S[c], S[c + 1], S[c + 2], S[c + 3], S[c + 4], noise, i_noise
    )
    S[c], S[c + 1] = t_next, value
    S[S_T_NEXT], S[S_VALUE] = t_next, value
    if kind > 0:
        true = vec[_LEFT] if kind == 1 else (vec[_RIGHT] if kind == 2 else vec[_SWA])
        c = S_CH + 5 * kind
        value2, t_next2, i_noise = _read(
            true, t, S[c], S[c + 1], S[c + 2], S[c + 3], S[c + 4], noise, i_noise
        )
        S[c], S[c + 1] = t_next2, value2
        S[S_T_NEXT2], S[S_VALUE2] = t_next2, value2
        S[S_MEAS + kind - 1] = value2
    left_m = S[S_MEAS] + S[S_OFF]
    right_m = S[S_MEAS + 1] + S[S_OFF + 1]
    sasa_m = S[S_MEAS + 2]
    yaw = S[S_VEH + 3]
    if row >= 0:
        r = rows[row]
        r[_R_T] = t
        r[_R_SOLENOID_DRIVE] = drive
        r[_R_CUTOFF_CMD] = S[S_CUTOFF]
        r[_R_ONOFF_CMD] = S[S_ONOFF]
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
        r[_R_WHEEL_ANGLE_LEFT_MEAS] = left_m
        r[_R_WHEEL_ANGLE_RIGHT_MEAS] = right_m
        r[_R_STEERING_WHEEL_ANGLE] = vec[_SWA]
        r[_R_SASA_MEAS] = sasa_m
        r[_R_HYDRAULIC_POWER] = vec[_POWER]
        r[_R_CONTROL_FLOW] = vec[_QCF]
        r[_R_X] = S[S_VEH]
        r[_R_Y] = S[S_VEH + 1]
        r[_R_PSI] = S[S_VEH + 2]
    x = (value, left_m, right_m, sasa_m, yaw, yaw * S[S_VEH + 4], S[S_ENGINE])
    pa, ca, cla = _pack(fa, x, sig_all, row_all, src_all, vals_all, a_counter)
    pb, cb, clb = 0, b_counter, 0
    if fb >= 0:
        pb, cb, clb = _pack(fb, x, sig_all, row_all, src_all, vals_all, b_counter)
    return code, i_noise, pa, ca, cla, pb, cb, clb
