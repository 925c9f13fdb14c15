"""Coloured finite-difference Jacobian (Curtis-Powell-Reid) against column-by-column."""

import numpy as np
import pytest

from plant import circuit, layout
from plant.params import ix, load_params
from plant.solve import integrator
from plant.solve.initial_state import initial_state


def test_colouring_is_valid():
    pat = integrator.jacobian_pattern(n_probe=16)
    col = integrator.column_colouring(pat)
    n = pat.shape[1]
    for j in range(n):
        for k in range(j):
            if col[j] == col[k]:
                assert not np.any(pat[:, j] & pat[:, k]), (j, k)
    assert col.max() + 1 < n  # the circuit is sparse enough to save evaluations


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_coloured_jacobian_equals_column_by_column(seed):
    p = load_params()
    P = p.array()
    rng = np.random.default_rng(seed)
    n = layout.N_STATES
    z = initial_state(p) + layout.STATE_SCALE * rng.normal(0.0, 3.0, n)
    z[12] = rng.uniform(0.2, 1.0)
    u = np.zeros(layout.N_INPUTS)
    u[0], u[1] = 1e-3, 150.0
    u[2], u[3], u[4] = circuit.oil_inputs(313.15, P)
    u[5] = 1.0
    st = integrator.new_state(z)
    dense = {k: np.array(v, copy=True) for k, v in st.items()}
    dense["work"][integrator.W_COLOUR] = 0.0  # no colouring: one column at a time
    out = {}
    for name, s in (("coloured", st), ("dense", dense)):
        w = s["work"]
        integrator._refactor(
            z.copy(), u, P, 2.5e-4, s["lu"], s["piv"], w[0], w[4], w[5], s["aux"], w
        )
        out[name] = (s["lu"].copy(), s["piv"].copy())
    assert np.array_equal(out["coloured"][0], out["dense"][0])
    assert np.array_equal(out["coloured"][1], out["dense"][1])


def test_a_failed_first_attempt_with_a_fresh_jacobian_is_not_repeated():
    """A step refactored at its predictor whose Newton iteration fails is not restarted from
    the same predictor with the same Jacobian (the restart would repeat it): one Jacobian for
    the simplified iteration, then the full Newton iteration's one an iterate (it fails too
    on this step, five times the integrator's), the state untouched, failure reported, so that
    advance() goes on to sub-steps."""
    p = load_params()
    P = p.array()
    z = initial_state(p)
    u = np.zeros(layout.N_INPUTS)
    u[layout.INPUT.engine_speed] = 150.0
    u[2], u[3], u[4] = circuit.oil_inputs(313.15, P)
    u[layout.INPUT.cutoff_target] = 1.0
    u[layout.INPUT.spool_setpoint] = 4e-3  # a full-stroke step over ten integrator steps
    st = integrator.new_state(z)
    args = (st["z"], st["z_prev"], st["lu"], st["piv"], st["meta"], st["work"], st["aux"])
    z0 = st["z"].copy()
    code = integrator.step(*args, 5e-3, u, P)
    assert code in (1, 2)
    full = 2 * P[ix("integrator.max_newton")]  # the full Newton iteration's iterations
    assert 2.0 <= st["meta"][integrator.M_NJAC] <= 1.0 + full  # at the predictor, then on demand
    assert st["meta"][integrator.M_NFULL] == 0.0
    assert np.array_equal(st["z"], z0)
    # advance() still gets there, in sub-steps
    assert integrator.advance(*args, 5e-3, u, P, st["backup"]) == 0
    assert st["meta"][integrator.M_NSTEP] > 1


def test_the_hold_after_the_ramp_has_no_newton_failure():
    """In the hold after the paper case's ramp (the EHPV spool dithering about neutral, the
    priority spool onto and off its stroke stop) the simplified iteration cycles between two
    points in some steps; the full Newton iteration solves nine in ten of them or more at the
    full step (29 of 30 here), the rest are retried in sub-steps. Before it all were: 52 in
    these 4.5 s, the first at 3.756 s."""
    from tools.cosim import engine
    from tools.hil import run as hil
    from tools.hil.nodes import load_hil_scenario

    sc = load_hil_scenario("paper_1400_021_left", 4.5)
    hil.warm_up_plant(sc)
    parts = engine.build(sc)
    meta = parts["plant_node"].plant._st["meta"]
    parts["executor"].run(sc.duration)
    rescued, failed = meta[integrator.M_NFULL], meta[integrator.M_NFAIL]
    assert rescued >= 10  # the simplified iteration did fail
    assert failed <= 0.1 * (rescued + failed)
