"""The plant node's compiled millisecond (plant.node_step) against its Python path: the same
run, byte for byte, with the compiled call where it applies and without it; and the steps it
takes: the LVDT alone and with each other sensor whose frame is due."""

import pytest

import plant.can_node as can_node
from tools.cosim import engine
from tools.cosim.regress import SCENARIO_DIR
from tools.cosim.scenario import load_scenario


def _run(name: str, fast: bool, monkeypatch) -> tuple[dict, list, list[int]]:
    if not fast:
        monkeypatch.setattr(can_node.PlantNode, "_fast_setup", lambda self: None)
    calls = []
    step_fast = can_node.PlantNode._step_fast

    def counted(self, *args):
        calls.append(args[3])  # the sensor it reads besides the LVDT (0: none)
        return step_fast(self, *args)

    monkeypatch.setattr(can_node.PlantNode, "_step_fast", counted)
    sent = []
    step = can_node.PlantNode.step

    def recorded(self, t):
        frames = step(self, t)
        sent.extend((f.arbitration_id, bytes(f.data), f.timestamp) for f in frames)
        return frames

    monkeypatch.setattr(can_node.PlantNode, "step", recorded)
    scenario, _, side = name.partition(":")
    sc = load_scenario(SCENARIO_DIR / f"{scenario}.toml")
    for f in sc.faults:
        if side:  # the same fault on the other wheel-angle sensor
            f.args["side"] = side
    res = engine.run_scenario(sc)
    monkeypatch.undo()
    return res.trace, sent, calls


@pytest.mark.parametrize(
    ("name", "share"),
    [
        ("paper_1400_021_left", 0.9),  # noisy sensors, the ramp and the hold
        ("fault_spool_stuck", 0.2),  # a drive stuck for a while: the Python path then
        ("fault_operator_override", 0.2),  # the valves change, the steering wheel turns
        ("fault_wheel_disagreement", 0.5),  # the right wheel-angle sensor's offset
        ("fault_wheel_disagreement:left", 0.5),  # the left one's
    ],
)
def test_the_compiled_millisecond_is_the_python_one_byte_for_byte(name, share, monkeypatch):
    fast_trace, fast_frames, kinds = _run(name, True, monkeypatch)
    slow_trace, slow_frames, slow_kinds = _run(name, False, monkeypatch)
    assert slow_kinds == []
    steps = len(fast_trace["t"])
    n_fast = len(kinds)
    assert n_fast >= share * steps, (n_fast, steps)  # it did apply
    # the LVDT alone, with the left and the right wheel angle, with the column (VDC2)
    assert set(kinds) == {0, 1, 2, 3}, sorted(set(kinds))
    assert n_fast < steps  # the first step, the faults' and a full noise block's go the Python way
    assert sorted(fast_trace) == sorted(slow_trace)
    # bytes, not values: an LVDT reading rounded to zero from below is +0.0 in Python
    # (round() gives the integer 0) and was -0.0 in the first compiled version
    for ch in fast_trace:
        assert fast_trace[ch].tobytes() == slow_trace[ch].tobytes(), ch
    assert fast_frames == slow_frames


def test_the_10_ms_frames_are_packed_in_the_call():
    """Every step's LVDT frame and its one other sensor or engine frame are the call's (the
    frames above are then the kernel's, compared byte for byte with the codec's)."""
    from tools.hil.nodes import build_nodes, load_hil_scenario

    node = build_nodes(load_hil_scenario("paper_1400_021_left", 0.1))["plant_node"]
    fast = node._fast
    assert fast is not None
    packed = {b for b, _, _ in fast.plans if b is not None}
    assert packed == {"WheelAngleLeft", "WheelAngleRight", "VDC2", "EEC1"}
    assert all(can_node._PACKED_A in plan for _, _, plan in fast.plans)
    for b, fb, plan in fast.plans:
        assert (can_node._PACKED_B in plan) == (b is not None)
        assert (fb >= 0) == (b is not None)
