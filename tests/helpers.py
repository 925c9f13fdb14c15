"""Helpers the tests share (one module: no test imports another test)."""

import numpy as np

from tools import channels as ch
from tools.datafiles import Run

# A short ramp scenario, the base of the campaign tests.
BASE = """
[scenario]
name = "ramp_short"
duration_s = 2.0
[tractor]
engine_rpm = 1400
speed_m_s = 0.0
[steering]
mode = "ramp"
engage_s = 0.2
target_deg = 16.0
rate_rad_s = 0.26
direction = "left"
"""


def synthetic_run(n: int = 2000, name: str = "synthetic", seed: int = 0) -> Run:
    """A plausible left-turn record on the schema in SI (for tests; no physics)."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) * 1e-3
    x = np.clip(t / t[-1], 0, 1)
    d = {
        "engine_speed": np.full(n, 1400 * 2 * np.pi / 60),
        "oil_temp": np.full(n, 313.15),
        "spool_command": 1.2e-3 * np.sin(np.pi * x),
        "spool_position": 1.2e-3 * np.sin(np.pi * x) + rng.normal(0, 1e-6, n),
        "pressure_a": 3e6 + 1e6 * x + rng.normal(0, 2e4, n),
        "pressure_b": 3e5 + rng.normal(0, 2e4, n),
        "flow_a": 1e-4 * np.sin(np.pi * x),
        "flow_b": -1e-4 * np.sin(np.pi * x),
        "wheel_angle_left": 0.5 * x,
        "wheel_angle_right": 0.45 * x,
    }
    d["hydraulic_power"] = ch.hydraulic_power(
        d["pressure_a"], d["pressure_b"], d["flow_a"], d["flow_b"]
    )
    return Run(name, t, d)
