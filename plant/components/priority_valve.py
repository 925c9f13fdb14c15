"""Priority valve: controlled flow (CF) to the EHPV first, the excess flow (EF) onward.

A spool of area A_s is pushed towards "EF open / CF closing" (+y) by the CF pressure in its
pilot chamber (fed through a damping orifice) and back by a spring plus the spring-chamber
pressure. The spring chamber is the dynamic load-sense (LS) chamber: fed from CF through the
dynamic orifice and drained through the LS line to the EHPV's LS pick-up. In steady state the
spool holds p_CF - p_LS = (F0 + k y)/A_s + R_LS mu q_pilot over the EHPV metering edge, so the
EHPV is pressure-compensated; when the spool hits its stroke the valve stops regulating (the
paper's full-stroke point, Fig. 6).

Limit cycle (the ``priority_instability`` effect, off by default): a priority / load-sense
compensator spool can run into a self-sustained oscillation at its own frequency (set by the
spool mass, the spring, the damping orifice and the LS line, not by the engine speed). At
describing-function level it is a harmonic of constant amplitude and frequency in the spool's
force balance, F0 (1 + a sin phi) in place of F0, so the regulated load-sense margin
p_CF - p_LS oscillates by the fraction a about its mean; the pressure-compensated EHPV flow,
Q ~ sqrt(margin), then fluctuates by about a / 2 of itself: proportional to the flow.
"""

from __future__ import annotations

import math

from numba import njit

from plant.declare import Declaration, Param, Slot

DECLARATION = Declaration(
    "priority_valve",
    params=(
        Param("priority_valve.spool_diameter", "mm", 1e-3, 5.0, 40.0),
        Param("priority_valve.spool_mass", "g", 1e-3, 1.0, 500.0),
        Param("priority_valve.spring_preload", "N", 1.0, 1.0, 2000.0),
        Param("priority_valve.spring_rate", "N/mm", 1e3, 0.1, 200.0),
        Param("priority_valve.stroke", "mm", 1e-3, 0.5, 20.0),
        Param("priority_valve.viscous_damping", "N*s/m", 1.0, 0.0, 1e4),
        Param("priority_valve.cf_area_max", "mm^2", 1e-6, 1.0, 500.0),
        Param("priority_valve.cf_area_min", "mm^2", 1e-6, 0.0, 500.0),
        Param("priority_valve.cf_closing_length", "mm", 1e-3, 0.5, 30.0),
        Param("priority_valve.ef_overlap", "mm", 1e-3, -2.0, 10.0),
        Param("priority_valve.ef_width", "mm", 1e-3, 0.1, 100.0, doc="EF area gradient"),
        Param("priority_valve.edge_hydraulic_diameter", "mm", 1e-3, 0.1, 20.0),
        Param("priority_valve.damping_orifice_diameter", "mm", 1e-3, 0.1, 5.0),
        Param("priority_valve.dynamic_orifice_diameter", "mm", 1e-3, 0.1, 5.0),
        Param("priority_valve.ls_line_length", "m", 1.0, 0.01, 10.0),
        Param("priority_valve.ls_line_diameter", "mm", 1e-3, 0.2, 10.0),
        Param("priority_valve.pilot_chamber_volume", "cm^3", 1e-6, 0.05, 100.0),
        Param("priority_valve.spring_chamber_volume", "cm^3", 1e-6, 0.05, 100.0),
        Param("priority_valve.ef_back_pressure", "bar", 1e5, 0.0, 50.0),
        Param("priority_valve.cf_line_volume", "L", 1e-3, 0.005, 5.0),
    ),
    states=(
        Slot("priority_spool", "m", "spool travel, + = EF opening", 1e-3),
        Slot("priority_spool_velocity", "m/s", "", 1e-2),
        Slot("pilot_pressure", "Pa", "pilot chamber (CF end)", 1e5, 5e5),
        Slot("ls_pressure", "Pa", "spring chamber = dynamic LS chamber", 1e5, 5e5),
        Slot("control_pressure", "Pa", "CF line, EHPV P port", 1e5, 5e5),
    ),
    outputs=(
        Slot("control_flow", "m^3/s", "CF edge flow"),
        Slot("excess_flow", "m^3/s", "EF edge flow"),
        Slot("control_pressure", "Pa"),
        Slot("ls_pressure", "Pa"),
        Slot("priority_spool", "m"),
    ),
)


@njit(cache=True)
def cf_area(y: float, area_max: float, area_min: float, closing_length: float) -> float:
    """CF metering-edge area [m^2]: closes linearly with the spool travel to a residual."""
    a = area_max * (1.0 - y / closing_length)
    return a if a > area_min else area_min


@njit(cache=True)
def spool_force(
    y: float,
    vy: float,
    p_pilot: float,
    p_spring: float,
    area: float,
    preload: float,
    rate: float,
    damping: float,
) -> float:
    """Net force [N] on the priority spool, + towards EF open: (p_pc - p_sc) A - F0 - k y - b v."""
    return (p_pilot - p_spring) * area - preload - rate * y - damping * vy


@njit(cache=True)
def ls_line_resistance(length: float, diameter: float) -> float:
    """Hagen-Poiseuille resistance of the LS line [1/m^3]: dp = R mu Q, R = 128 L/(pi d^4)."""
    return 128.0 * length / (math.pi * diameter**4)


@njit(cache=True)
def limit_cycle_force(phase: float, amplitude: float, preload: float) -> float:
    """Oscillating part [N] of the regulating force, a F0 sin(phi) (+ opposes the spring)."""
    return amplitude * preload * math.sin(phase)
