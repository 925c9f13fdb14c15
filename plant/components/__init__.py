"""The physical components of the EHPV steering circuit, one per module.

Each module holds a component's equations and its :class:`plant.declare.Declaration` (its
parameters with unit, range and default, and the states and outputs it adds), as
``DECLARATION``. The table :data:`COMPONENTS` names them in the order their slots are laid out
(the order the golden traces were made with: the implicit integrator's LU factorisation is
exact only up to the order of the states); a component module not in it is found in this
package and laid out after them, by name, so a new component is its module alone (plus its
terms in :func:`plant.circuit.evaluate`).
"""

from __future__ import annotations

import importlib
import pkgutil

from plant.declare import Declaration

#: the components in layout order (like python-can's BACKENDS: name -> module of this package)
COMPONENTS: tuple[str, ...] = (
    "oil",
    "orifice",
    "gear_pump",
    "priority_valve",
    "ehpv_valve",
    "hose",
    "cylinder",
    "cutoff_valve",
    "relief_valve",
    "steering_linkage",
    "steering_load",
    "hydrostatic_unit",
    "daq",
)


def names() -> tuple[str, ...]:
    """Every component module's name: :data:`COMPONENTS`, then the others found here by name."""
    found = sorted(m.name for m in pkgutil.iter_modules(__path__) if not m.ispkg)
    return (*COMPONENTS, *(n for n in found if n not in COMPONENTS))


def declarations() -> tuple[Declaration, ...]:
    """Each component's declaration, in layout order."""
    out = []
    for name in names():
        module = importlib.import_module(f"{__name__}.{name}")
        decl = getattr(module, "DECLARATION", None)
        if not isinstance(decl, Declaration):
            raise TypeError(f"component module {module.__name__}: expected a DECLARATION")
        out.append(decl)
    return tuple(out)
