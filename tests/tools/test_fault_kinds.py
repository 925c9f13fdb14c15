"""Fault kinds: one table; every kind's injections are ones both executors stage."""

from types import SimpleNamespace

import pytest

from dbc.errors import ConfigError
from plant.can_node import PlantNode
from tools.cosim.faults import (
    KINDS,
    Babbler,
    MainLoopHang,
    PlantFault,
    WireFault,
    bus_fault,
    injections,
)
from tools.cosim.scenario import scenario_from_dict


def _args(kind: str) -> dict:
    """Each field at its default, or its first choice when it has none."""
    return {
        name: default if default is not None else choices[0]
        for name, (_, _, default, choices) in KINDS[kind].fields.items()
    }


@pytest.mark.parametrize("kind", sorted(KINDS))
def test_every_kind_has_injections_the_executors_know(kind):
    injs = injections(kind, _args(kind))
    assert injs
    for inj in injs:
        assert isinstance(inj, PlantFault | WireFault | MainLoopHang | Babbler)
        if isinstance(inj, WireFault):
            bus, fault = bus_fault(inj, 1.0, 2.0)
            assert bus in ("tractor", "steering_io") and fault.start == 1.0
        if isinstance(inj, Babbler):  # the real-time HIL runs no extra node
            assert KINDS[kind].realtime_refused


@pytest.mark.parametrize("kind", sorted(KINDS))
def test_plant_faults_are_ones_the_plant_node_switches(kind):
    node = SimpleNamespace(wheel_offset={"left": 0.0, "right": 0.0}, frozen={})
    for inj in injections(kind, _args(kind)):
        if isinstance(inj, PlantFault):
            PlantNode.set_fault(node, inj.kind, True, **inj.args)
            PlantNode.set_fault(node, inj.kind, False, **inj.args)


def test_e2e_failure_is_a_corrupt_frame_or_a_frozen_counter():
    (wire,) = injections("e2e_failure", {"message": "LVDT", "how": "checksum"})
    assert wire.action == "corrupt" and bus_fault(wire, 0.0, 1.0)[0] == "steering_io"
    (plant,) = injections("e2e_failure", {"message": "WheelAngleLeft", "how": "counter"})
    assert plant == PlantFault("counter_freeze", {"message": "WheelAngleLeft"})


def test_a_kind_that_needs_a_steering_mode_is_refused_in_another():
    doc = {
        "scenario": {"name": "x", "duration_s": 2.0},
        "steering": {"mode": "idle"},
        "fault": [{"kind": "stale_guidance", "at_s": 1.0}],
    }
    with pytest.raises(ConfigError, match=r"needs steering\.mode = 'guidance'"):
        scenario_from_dict(doc)
