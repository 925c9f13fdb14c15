"""The fixed-step BDF2 plant against scipy Radau (rtol 1e-8) on the paper's step tests."""

import numpy as np
import pytest

from plant import paper_runs as pt
from plant.params import load_params
from plant.solve.batch import run_open_loop, settled_state
from plant.solve.reference import nrmse, solve_reference

CHANNELS = ("pressure_a", "pressure_b", "flow_a", "flow_b", "cylinder_position")


@pytest.fixture(scope="module")
def params():
    return pt.paper_load(load_params())


@pytest.mark.parametrize("rpm", pt.STEP_SPEEDS)
@pytest.mark.parametrize("spool", pt.STEP_OPENINGS)
def test_step_nrmse_below_one_percent(params, rpm, spool):
    n = rpm * pt.RPM
    z0 = settled_state(params, n, pt.PAPER_OIL_TEMP, -0.5 * params["cylinder.stroke"] + 0.01)
    t = np.arange(0.0, 0.6 + 1e-9, 1e-3)
    x = np.where(t >= 0.1 - 1e-12, spool / 100 * params["ehpv.stroke"], 0.0)
    fast = run_open_loop(params, t, x, n, pt.PAPER_OIL_TEMP, initial_state=z0)
    ref = solve_reference(params, t, x, n, pt.PAPER_OIL_TEMP, initial_state=z0)
    for ch in CHANNELS:
        assert nrmse(ref[ch], fast[ch]) <= 0.01, ch
