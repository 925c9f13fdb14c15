"""The circuit's state, input and output vectors, the output vector of the 1 kHz loop and the
parameter array, generated from what the parts of the plant declare.

:data:`DECLARATIONS` is every :class:`plant.declare.Declaration` in layout order: the
components (:func:`plant.components.declarations`, the DAQ's sensors among them), the
solver, then the effects of the catalogue. The states are theirs in that order, with each
state's Newton scale (:data:`STATE_SCALE`) and rest value (:data:`STATE_REST`);
:mod:`plant.params` makes the parameter schema from their parameters the same way.

Every slot is reached by its name, never by its number: :data:`STATE`, :data:`INPUT`,
:data:`OUTPUT` and :data:`LOOP` are named tuples of the slot numbers generated from the names
(``z[STATE.pressure_a]``, ``u[INPUT.engine_speed]``, ``aux[OUTPUT.flow_a]``), and
:func:`key_slots` does the same for the parameter array's dotted keys
(``P[PARAM.oil.walther_a]``, :data:`plant.params.PARAM`). numba freezes a global named tuple and
folds its attributes into constants, so a compiled kernel indexes by name at the cost of a
literal. Loading the layout imports the component modules (numba, not compiled code: a kernel
compiles or loads its cache at its first call).
"""

from __future__ import annotations

from collections import namedtuple
from collections.abc import Sequence
from typing import Any

import numpy as np

from plant import components, solve
from plant.declare import Declaration, Slot
from plant.effects import CATALOGUE

DECLARATIONS: tuple[Declaration, ...] = (
    *components.declarations(),
    solve.DECLARATION,
    *(e.declaration() for e in CATALOGUE.values()),
)


def _unique(kind: str, slots: Sequence[Slot]) -> tuple[Slot, ...]:
    seen: dict[str, Slot] = {}
    for s in slots:
        if s.name in seen:
            raise ValueError(f"{kind} slot {s.name!r} declared twice")
        seen[s.name] = s
    return tuple(seen.values())


STATES = _unique("state", [s for d in DECLARATIONS for s in d.states])
STATE_NAMES = tuple(s.name for s in STATES)
N_STATES = len(STATE_NAMES)
#: Newton / tolerance scale of each state (its unit's typical size)
STATE_SCALE = np.array([s.scale for s in STATES], dtype=np.float64)
#: the rough rest state (tank pressures, spools centred, cut-off open) a settling run starts from
STATE_REST = np.array([s.rest for s in STATES], dtype=np.float64)

# the circuit's inputs: what the batch runner's input grid and the stepwise plant feed it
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

_DECLARED_OUTPUTS = _unique("output", [s for d in DECLARATIONS for s in d.outputs])
# the channels of every run's results and files, in this order (the loop vector is the first
# N_VECTOR_OUTPUTS of them); an output a component adds beyond them follows, in layout order
_CHANNELS = (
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
_undeclared = set(_CHANNELS) - {s.name for s in _DECLARED_OUTPUTS}
if _undeclared:
    raise ValueError(f"outputs {sorted(_undeclared)}: expected a component declaring each")
OUTPUT_NAMES: tuple[str, ...] = (
    *_CHANNELS,
    *(s.name for s in _DECLARED_OUTPUTS if s.name not in _CHANNELS),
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
