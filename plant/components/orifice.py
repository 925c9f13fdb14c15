"""Flow through sharp-edged restrictions and laminar gaps, shared by every valve of the circuit."""

from __future__ import annotations

import math

from numba import njit

from plant.declare import Declaration, Param

DECLARATION = Declaration(
    "orifice",
    params=(  # the AMESim-type Cq(lambda) law of orifice_flow
        Param("orifice.cq_max", "-", 1.0, 0.5, 0.8),
        Param("orifice.critical_flow_number", "-", 1.0, 10.0, 5000.0),
    ),
)


@njit(cache=True)
def orifice_flow(
    dp: float, area: float, d_h: float, rho: float, nu: float, cq_max: float, lam_crit: float
) -> float:
    """Volume flow [m^3/s] through an orifice of ``area`` at pressure drop ``dp`` [Pa].

    Q = Cq A sqrt(2|dp|/rho) sign(dp) with the laminar-turbulent discharge coefficient
    Cq = Cq_max tanh(2 lambda / lambda_crit), flow number lambda = d_h sqrt(2|dp|/rho) / nu
    (the form used by AMESim). Near dp = 0 the flow becomes linear in dp (laminar), so the
    square root never makes the circuit infinitely stiff; at low viscosity Cq -> Cq_max.
    """
    if area <= 0.0:
        return 0.0
    a = abs(dp)
    s = math.sqrt(2.0 * a / rho)
    lam = d_h * s / nu
    q = cq_max * math.tanh(2.0 * lam / lam_crit) * area * s
    return q if dp >= 0.0 else -q


@njit(cache=True)
def series_area(a1: float, a2: float) -> float:
    """Equivalent area of two turbulent orifices in series: 1/A^2 = 1/A1^2 + 1/A2^2."""
    if a1 <= 0.0 or a2 <= 0.0:
        return 0.0
    return a1 * a2 / math.sqrt(a1 * a1 + a2 * a2)


@njit(cache=True)
def laminar_flow(dp: float, coefficient: float, mu_ref: float, mu: float) -> float:
    """Laminar leakage [m^3/s]: Q = C dp mu_ref / mu (C in m^3/s/Pa at viscosity mu_ref)."""
    return coefficient * dp * mu_ref / mu


@njit(cache=True)
def softplus(u: float, eps: float) -> float:
    """Smooth max(u, 0) with rounding width ``eps``: eps ln(1 + exp(u/eps))."""
    r = u / eps
    if r > 30.0:
        return u
    if r < -30.0:
        return eps * math.exp(r)
    return eps * math.log1p(math.exp(r))
