"""Names of the circuit's state, input and output vectors, and the output vector of the 1 kHz
loop; no numerics here, so a module that only needs the layout loads no compiled code.

Every slot is reached by its name, never by its number: :data:`STATE`, :data:`INPUT`,
:data:`OUTPUT` and :data:`LOOP` are named tuples of the slot numbers generated from the names
below (``z[STATE.pressure_a]``, ``u[INPUT.engine_speed]``, ``aux[OUTPUT.flow_a]``), and
:func:`key_slots` does the same for the parameter array's dotted keys
(``P[PARAM.oil.walther_a]``, :data:`plant.params.PARAM`). numba freezes a global named tuple and
folds its attributes into constants, so a compiled kernel indexes by name at the cost of a
literal.
"""

from __future__ import annotations

from collections import namedtuple
from collections.abc import Sequence
from typing import Any

STATE_NAMES = (
    "pump_pressure",  # 0 pump outlet / priority inlet [Pa]
    "priority_spool",  # 1 [m]
    "priority_spool_velocity",  # 2 [m/s]
    "pilot_pressure",  # 3 priority pilot chamber (CF end) [Pa]
    "ls_pressure",  # 4 priority spring chamber = dynamic LS chamber [Pa]
    "control_pressure",  # 5 CF line, EHPV P port [Pa]
    "spool_position",  # 6 EHPV spool [m]
    "spool_velocity",  # 7 [m/s]
    "pressure_a",  # 8 hose + chamber A [Pa]
    "pressure_b",  # 9 hose + chamber B [Pa]
    "cylinder_position",  # 10 [m], 0 = centre, + = left
    "cylinder_velocity",  # 11 [m/s]
    "cutoff_opening",  # 12 [-]
    "priority_oscillation_phase",  # 13 phase of the priority-valve limit cycle [rad]
)
N_STATES = len(STATE_NAMES)

INPUT_NAMES = (
    "spool_setpoint",  # 0 [m] after delay and backlash
    "engine_speed",  # 1 [rad/s]
    "nu",  # 2 kinematic viscosity [m^2/s]
    "rho",  # 3 density [kg/m^3]
    "mu_ref",  # 4 dynamic viscosity at the leakage reference temperature [Pa s]
    "cutoff_target",  # 5 0/1
    "hsu_flow",  # 6 operator's steering-unit flow into A [m^3/s]
    "vehicle_speed",  # 7 [m/s]
    "shaft_angle",  # 8 pump shaft angle [rad] (ripple phase)
)
N_INPUTS = len(INPUT_NAMES)

OUTPUT_NAMES = (
    "spool_position",
    "pressure_a",
    "pressure_b",
    "flow_a",
    "flow_b",
    "cylinder_position",
    "cylinder_velocity",
    "front_axle_angle",
    "wheel_angle_left",
    "wheel_angle_right",
    "hydraulic_power",
    "control_flow",
    "pump_flow",
    "excess_flow",
    "relief_flow",
    "pump_pressure",
    "control_pressure",
    "ls_pressure",
    "priority_spool",
    "cutoff_opening",
    "steering_torque",
)
N_OUTPUTS = len(OUTPUT_NAMES)

# What Plant.output_vector() returns: the compiled model's first outputs, then the steering wheel.
N_VECTOR_OUTPUTS = 12
VECTOR_NAMES: tuple[str, ...] = (*OUTPUT_NAMES[:N_VECTOR_OUTPUTS], "steering_wheel_angle")


def slots(kind: str, names: Sequence[str]) -> Any:
    """A named tuple ``kind`` of the slot numbers of ``names``: ``.name`` is its position."""
    return namedtuple(kind, names)(*range(len(names)))


def key_slots(kind: str, keys: Sequence[str]) -> Any:
    """Dotted keys (``"oil.walther_a"``) -> a named tuple of one named tuple per section:
    ``.oil.walther_a`` is the key's position in ``keys``."""
    sections: dict[str, dict[str, int]] = {}
    for i, key in enumerate(keys):
        section, _, name = key.partition(".")
        sections.setdefault(section, {})[name] = i
    return namedtuple(kind, sections)(
        *(namedtuple(section, fields)(**fields) for section, fields in sections.items())
    )


STATE = slots("StateSlots", STATE_NAMES)
INPUT = slots("InputSlots", INPUT_NAMES)
OUTPUT = slots("OutputSlots", OUTPUT_NAMES)  # the aux vector the right-hand side fills
LOOP = slots("LoopSlots", VECTOR_NAMES)  # Plant.output_vector()
