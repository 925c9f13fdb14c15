"""The assembled EHPV steering circuit: state vector, inputs and the one right-hand side.

Every integrator of the project (the fixed-step BDF2 loop, the stepwise :class:`Plant`, the
scipy reference) calls :func:`evaluate`, so they cannot disagree in physics.

States z (SI): see ``plant.layout.STATE_NAMES``. Inputs u: see ``plant.layout.INPUT_NAMES`` (oil
properties are computed from the true oil temperature once per step by :func:`oil_inputs`).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from plant.components import (
    cutoff_valve,
    cylinder,
    ehpv_valve,
    gear_pump,
    hose,
    oil,
    priority_valve,
)
from plant.components.orifice import laminar_flow, orifice_flow, series_area
from plant.components.relief_valve import relief_flow
from plant.components.steering_linkage import front_axle_angle, wheel_angles
from plant.components.steering_load import steering_torque
from plant.layout import INPUT, OUTPUT, STATE
from plant.params import PARAM


@njit(cache=True)
def oil_inputs(temperature_measured: float, P: np.ndarray) -> tuple:
    """(nu, rho, mu_ref) at the true oil temperature = measured + the oil-temperature effect."""
    T = temperature_measured + P[PARAM.effects.oil_temperature]
    nu = oil.kinematic_viscosity(T, P[PARAM.oil.walther_a], P[PARAM.oil.walther_b])
    rho = oil.density(T, P[PARAM.oil.density_15c], P[PARAM.oil.thermal_expansion])
    t_ref = P[PARAM.oil.reference_temperature] + 273.15
    mu_ref = oil.kinematic_viscosity(
        t_ref, P[PARAM.oil.walther_a], P[PARAM.oil.walther_b]
    ) * oil.density(t_ref, P[PARAM.oil.density_15c], P[PARAM.oil.thermal_expansion])
    return nu, rho, mu_ref


@njit(cache=True)
def evaluate(z: np.ndarray, u: np.ndarray, P: np.ndarray, dz: np.ndarray, aux: np.ndarray):
    """Right-hand side dz = f(z, u) of the circuit; fills ``aux`` with OUTPUT_NAMES."""
    p_in = z[STATE.pump_pressure]
    y, vy = z[STATE.priority_spool], z[STATE.priority_spool_velocity]
    p_pc, p_sc, p_cf = z[STATE.pilot_pressure], z[STATE.ls_pressure], z[STATE.control_pressure]
    xs, vs = z[STATE.spool_position], z[STATE.spool_velocity]
    p_a, p_b = z[STATE.pressure_a], z[STATE.pressure_b]
    xc, vc = z[STATE.cylinder_position], z[STATE.cylinder_velocity]
    c = z[STATE.cutoff_opening]
    x_ref, n_eng = u[INPUT.spool_setpoint], u[INPUT.engine_speed]
    nu, rho, mu_ref = u[INPUT.nu], u[INPUT.rho], u[INPUT.mu_ref]
    c_target, q_hsu = u[INPUT.cutoff_target], u[INPUT.hsu_flow]
    v_veh, theta = u[INPUT.vehicle_speed], u[INPUT.shaft_angle]
    mu = nu * rho
    cq, lamc = P[PARAM.orifice.cq_max], P[PARAM.orifice.critical_flow_number]
    p_t = P[PARAM.hose.tank_pressure]
    x_air = P[PARAM.oil.air_fraction] + P[PARAM.effects.air]
    beta0, npoly, patm = (
        P[PARAM.oil.bulk_modulus],
        P[PARAM.oil.polytropic_index],
        P[PARAM.oil.atmospheric_pressure],
    )

    # --- pump -------------------------------------------------------------------------------
    q_pump = gear_pump.pump_flow(
        n_eng,
        theta,
        p_in,
        P[PARAM.pump.displacement],
        P[PARAM.pump.volumetric_efficiency],
        P[PARAM.pump.leakage],
        mu_ref,
        mu,
        P[PARAM.pump.ripple_amplitude] + P[PARAM.effects.pump_ripple],
        P[PARAM.effects.pump_ripple_teeth]
        if P[PARAM.effects.pump_ripple] > 0.0
        else P[PARAM.pump.teeth],
    )

    # --- priority valve ----------------------------------------------------------------------
    a_s = math.pi / 4.0 * P[PARAM.priority_valve.spool_diameter] ** 2
    a_cf = priority_valve.cf_area(
        y,
        P[PARAM.priority_valve.cf_area_max],
        P[PARAM.priority_valve.cf_area_min],
        P[PARAM.priority_valve.cf_closing_length],
    )
    a_ef = ehpv_valve.edge_area(
        y, P[PARAM.priority_valve.ef_width], P[PARAM.priority_valve.ef_overlap], 1e-5
    )
    q_cf = orifice_flow(
        p_in - p_cf, a_cf, P[PARAM.priority_valve.edge_hydraulic_diameter], rho, nu, cq, lamc
    )
    q_ef = orifice_flow(
        p_in - P[PARAM.priority_valve.ef_back_pressure],
        a_ef,
        P[PARAM.priority_valve.edge_hydraulic_diameter],
        rho,
        nu,
        cq,
        lamc,
    )
    d_damp, d_dyn = (
        P[PARAM.priority_valve.damping_orifice_diameter],
        P[PARAM.priority_valve.dynamic_orifice_diameter],
    )
    q_damp = orifice_flow(p_cf - p_pc, math.pi / 4.0 * d_damp**2, d_damp, rho, nu, cq, lamc)
    q_dyn = orifice_flow(p_cf - p_sc, math.pi / 4.0 * d_dyn**2, d_dyn, rho, nu, cq, lamc)

    # --- cut-off valve and EHPV --------------------------------------------------------------
    a_cut = cutoff_valve.area(c, P[PARAM.cutoff_valve.area_open])
    stroke = P[PARAM.ehpv.stroke]
    db = P[PARAM.effects.deadband]
    eps = P[PARAM.ehpv.edge_smoothing]
    a_pa = series_area(
        ehpv_valve.edge_area(xs, P[PARAM.ehpv.width_pa], P[PARAM.ehpv.overlap_pa] + db, eps), a_cut
    )
    a_bt = series_area(
        ehpv_valve.edge_area(xs, P[PARAM.ehpv.width_bt], P[PARAM.ehpv.overlap_bt] + db, eps), a_cut
    )
    a_pb = series_area(
        ehpv_valve.edge_area(-xs, P[PARAM.ehpv.width_pb], P[PARAM.ehpv.overlap_pb] + db, eps), a_cut
    )
    a_at = series_area(
        ehpv_valve.edge_area(-xs, P[PARAM.ehpv.width_at], P[PARAM.ehpv.overlap_at] + db, eps), a_cut
    )
    dh = P[PARAM.ehpv.edge_hydraulic_diameter]
    q_pa = orifice_flow(p_cf - p_a, a_pa, dh, rho, nu, cq, lamc)
    q_bt = orifice_flow(p_b - p_t, a_bt, dh, rho, nu, cq, lamc)
    q_pb = orifice_flow(p_cf - p_b, a_pb, dh, rho, nu, cq, lamc)
    q_at = orifice_flow(p_a - p_t, a_at, dh, rho, nu, cq, lamc)
    # radial clearance leakage of the closed edges (through the cut-off valve when it is open)
    lk = P[PARAM.ehpv.clearance_leakage] * (c if c > 0.0 else 0.0)
    q_pa += laminar_flow(p_cf - p_a, lk, mu_ref, mu)
    q_pb += laminar_flow(p_cf - p_b, lk, mu_ref, mu)
    q_at += laminar_flow(p_a - p_t, lk, mu_ref, mu)
    q_bt += laminar_flow(p_b - p_t, lk, mu_ref, mu)
    q_pt = laminar_flow(p_cf - p_t, P[PARAM.ehpv.clearance_leakage], mu_ref, mu)
    # LS gallery: picks up A or B through the (open) cut-off valve, else drains to tank
    wa, wb = ehpv_valve.ls_weights(xs, P[PARAM.ehpv.ls_pickup_travel])
    cc = c if c > 0.0 else 0.0
    cc = cc if cc < 1.0 else 1.0
    wa *= cc
    wb *= cc
    p_ls_pick = wa * p_a + wb * p_b + (1.0 - wa - wb) * p_t
    r_ls = priority_valve.ls_line_resistance(
        P[PARAM.priority_valve.ls_line_length], P[PARAM.priority_valve.ls_line_diameter]
    )
    q_ls = (p_sc - p_ls_pick) / (r_ls * mu)
    q_rel = relief_flow(
        p_cf,
        P[PARAM.relief_valve.cracking_pressure],
        P[PARAM.relief_valve.gradient],
        P[PARAM.relief_valve.smoothing],
    )

    flow_a = q_pa - q_at + wa * q_ls
    flow_b = q_pb - q_bt + wb * q_ls

    # --- cylinder, linkage, load -------------------------------------------------------------
    area = math.pi / 4.0 * (P[PARAM.cylinder.bore] ** 2 - P[PARAM.cylinder.rod] ** 2)
    half = 0.5 * P[PARAM.cylinder.stroke]
    lever = half / P[PARAM.linkage.max_angle]
    delta = front_axle_angle(xc, lever)
    omega = vc / lever
    m_load = steering_torque(
        delta,
        omega,
        P[PARAM.steering_load.scrub_torque],
        P[PARAM.steering_load.scrub_gradient] + P[PARAM.effects.steering_load],
        P[PARAM.steering_load.centring_stiffness],
        P[PARAM.steering_load.scrub_rate],
        P[PARAM.steering_load.speed_factor],
        v_veh,
        P[PARAM.steering_load.breakaway_ratio],
        P[PARAM.steering_load.breakaway_rate],
    )
    f_load = m_load / lever
    f_fric = cylinder.friction_force(
        vc,
        P[PARAM.cylinder.coulomb_friction],
        P[PARAM.cylinder.viscous_friction],
        P[PARAM.cylinder.friction_velocity],
    )
    f_stop = cylinder.end_stop_force(
        xc, vc, half, P[PARAM.cylinder.end_stop_stiffness], P[PARAM.cylinder.end_stop_damping]
    )
    q_leak = laminar_flow(
        p_a - p_b, P[PARAM.cylinder.seal_leakage] + P[PARAM.effects.leakage], mu_ref, mu
    )
    v_a = P[PARAM.hose.volume_a] + P[PARAM.cylinder.dead_volume] + area * (half + xc)
    v_b = P[PARAM.hose.volume_b] + P[PARAM.cylinder.dead_volume] + area * (half - xc)
    v_a = v_a if v_a > P[PARAM.cylinder.dead_volume] else P[PARAM.cylinder.dead_volume]
    v_b = v_b if v_b > P[PARAM.cylinder.dead_volume] else P[PARAM.cylinder.dead_volume]

    # --- state equations ---------------------------------------------------------------------
    bw = P[PARAM.hose.wall_bulk_modulus]
    dz[STATE.pump_pressure] = hose.node_rate(
        oil.bulk_modulus(p_in, beta0, x_air, npoly, patm),
        P[PARAM.pump.outlet_volume],
        P[PARAM.pump.outlet_volume],
        bw,
        q_pump - q_cf - q_ef,
    )
    dz[STATE.priority_spool] = vy
    f_y = priority_valve.spool_force(
        y,
        vy,
        p_pc,
        p_sc,
        a_s,
        P[PARAM.priority_valve.spring_preload],
        P[PARAM.priority_valve.spring_rate],
        P[PARAM.priority_valve.viscous_damping],
    )
    a_pv = P[PARAM.effects.priority_instability]
    if a_pv > 0.0:  # limit cycle of the priority spool (effect; off: no term, phase frozen)
        f_y -= priority_valve.limit_cycle_force(
            z[STATE.priority_oscillation_phase], a_pv, P[PARAM.priority_valve.spring_preload]
        )
        dz[STATE.priority_oscillation_phase] = (
            2.0 * math.pi * P[PARAM.effects.priority_instability_frequency]
        )
    else:
        dz[STATE.priority_oscillation_phase] = 0.0
    ys = P[PARAM.priority_valve.stroke]
    k_stop = 1e3 * P[PARAM.priority_valve.spring_rate] + 1e6
    if y < 0.0:
        f_y -= k_stop * y + 50.0 * vy
    elif y > ys:
        f_y -= k_stop * (y - ys) + 50.0 * vy
    dz[STATE.priority_spool_velocity] = f_y / P[PARAM.priority_valve.spool_mass]
    v_pc = P[PARAM.priority_valve.pilot_chamber_volume] + a_s * y
    v_sc = P[PARAM.priority_valve.spring_chamber_volume] - a_s * y
    v_min = 0.1 * P[PARAM.priority_valve.spring_chamber_volume]
    v_sc = v_sc if v_sc > v_min else v_min
    v_pc = (
        v_pc
        if v_pc > 0.1 * P[PARAM.priority_valve.pilot_chamber_volume]
        else 0.1 * P[PARAM.priority_valve.pilot_chamber_volume]
    )
    dz[STATE.pilot_pressure] = hose.pressure_rate(
        oil.bulk_modulus(p_pc, beta0, x_air, npoly, patm), v_pc, q_damp - a_s * vy
    )
    dz[STATE.ls_pressure] = hose.pressure_rate(
        oil.bulk_modulus(p_sc, beta0, x_air, npoly, patm), v_sc, q_dyn - q_ls + a_s * vy
    )
    dz[STATE.control_pressure] = hose.pressure_rate(
        oil.bulk_modulus(p_cf, beta0, x_air, npoly, patm),
        P[PARAM.priority_valve.cf_line_volume],
        q_cf - q_damp - q_dyn - q_pa - q_pb - q_pt - q_rel,
    )
    dz[STATE.spool_position] = vs
    dz[STATE.spool_velocity] = ehpv_valve.spool_acceleration(
        xs,
        vs,
        x_ref,
        stroke,
        P[PARAM.ehpv.natural_frequency],
        P[PARAM.ehpv.damping_ratio],
        P[PARAM.ehpv.overtravel],
    )
    dz[STATE.pressure_a] = hose.node_rate(
        oil.bulk_modulus(p_a, beta0, x_air, npoly, patm),
        v_a,
        P[PARAM.hose.volume_a],
        bw,
        flow_a + q_hsu - area * vc - q_leak,
    )
    dz[STATE.pressure_b] = hose.node_rate(
        oil.bulk_modulus(p_b, beta0, x_air, npoly, patm),
        v_b,
        P[PARAM.hose.volume_b],
        bw,
        flow_b - q_hsu + area * vc + q_leak,
    )
    dz[STATE.cylinder_position] = vc
    dz[STATE.cylinder_velocity] = ((p_a - p_b) * area - f_fric - f_load + f_stop) / P[
        PARAM.cylinder.mass
    ]
    dz[STATE.cutoff_opening] = cutoff_valve.opening_rate(
        c, c_target, P[PARAM.cutoff_valve.switching_time]
    )

    # --- outputs -----------------------------------------------------------------------------
    qa_in = flow_a if flow_a > 0.0 else 0.0
    qb_in = flow_b if flow_b > 0.0 else 0.0
    aux[OUTPUT.spool_position] = xs
    aux[OUTPUT.pressure_a] = p_a
    aux[OUTPUT.pressure_b] = p_b
    aux[OUTPUT.flow_a] = flow_a
    aux[OUTPUT.flow_b] = flow_b
    aux[OUTPUT.cylinder_position] = xc
    aux[OUTPUT.cylinder_velocity] = vc
    aux[OUTPUT.front_axle_angle] = delta
    # the wheel angles are filled once per accepted step by wheel_outputs
    # paper Eq. 1 on the supply-side hose
    aux[OUTPUT.hydraulic_power] = (p_a * qa_in + p_b * qb_in) / P[PARAM.power.efficiency]
    aux[OUTPUT.control_flow] = q_cf
    aux[OUTPUT.pump_flow] = q_pump
    aux[OUTPUT.excess_flow] = q_ef
    aux[OUTPUT.relief_flow] = q_rel
    aux[OUTPUT.pump_pressure] = p_in
    aux[OUTPUT.control_pressure] = p_cf
    aux[OUTPUT.ls_pressure] = p_sc
    aux[OUTPUT.priority_spool] = y
    aux[OUTPUT.cutoff_opening] = c
    aux[OUTPUT.steering_torque] = m_load


@njit(cache=True)
def wheel_outputs(aux: np.ndarray, P: np.ndarray) -> None:
    """Fill the left/right wheel angles of ``aux`` from its front-axle angle (Ackermann)."""
    left, right = wheel_angles(
        aux[OUTPUT.front_axle_angle], P[PARAM.linkage.track_width], P[PARAM.linkage.wheelbase]
    )
    aux[OUTPUT.wheel_angle_left] = left
    aux[OUTPUT.wheel_angle_right] = right
