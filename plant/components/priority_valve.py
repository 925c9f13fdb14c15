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
