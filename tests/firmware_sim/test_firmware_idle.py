"""FirmwareNode.idle: slow tasks run between steps give exactly the outputs of running them in
the next step (the real-time runner's wait calls it as each job falls due)."""

import numpy as np
import pytest

from dbc.bus.virtual_time import restamped
from tools.hil import nodes as hil_nodes
from tools.hil.realtime import IDLE_GUARD_S


def _closed_loop(idle_after: float | str | None, steps: int = 1500):
    """The paper case in lock-step; the firmware's slow tasks run in its next step (None), in
    one idle call ``idle_after`` s after each step, or (``"events"``) each job as it falls due
    until ``IDLE_GUARD_S`` before the loop's release, as the real-time runner's wait runs
    them."""
    sc = hil_nodes.load_hil_scenario("paper_1400_021_left", steps * 1e-3)
    nodes = hil_nodes.build_nodes(sc)
    pn, fn = nodes["plant_node"], nodes["firmware_node"]
    sent = []
    fw_out: list = []
    response = hil_nodes.firmware_response_s(fn)
    for k in range(steps):
        t = k * 1e-3
        for m in fw_out:
            pn.receive(restamped(m, t, m.channel, is_rx=True), t)
        for m in pn.step(t):
            fn.receive(restamped(m, t, m.channel, is_rx=True), t)
        tf = t + fn.offset
        if idle_after == "events":
            while (t_ev := fn.next_event()) <= tf - response - IDLE_GUARD_S:
                fn.idle(t_ev)
        fw_out = fn.step(tf)
        sent += [(m.timestamp, m.arbitration_id, bytes(m.data)) for m in fw_out]
        if isinstance(idle_after, float):
            fn.idle(tf + idle_after)
    return sent, fn.report()["history"], pn.trace()["front_axle_angle"]


@pytest.mark.parametrize("idle_after", [0.25e-3, "events"])
def test_idle_between_steps_changes_no_frame_and_no_state(idle_after):
    a = _closed_loop(None)
    b = _closed_loop(idle_after)
    assert a[0] == b[0]  # every frame: time, id and bytes
    assert a[1] == b[1] and any(h[2] == "ENGAGED" for h in a[1])
    assert np.array_equal(a[2], b[2])


def test_idle_runs_the_slow_tasks_before_the_step():
    sc = hil_nodes.load_hil_scenario("paper_1400_021_left", 0.1)
    fn = hil_nodes.build_firmware_node(sc)
    fn.step(fn.offset)
    before = list(fn.mcu.jobs)
    fn.idle(fn.offset + 0.9e-3)  # past the 10 ms tasks' releases at 0.3 ms, before the next loop
    assert sum(fn.mcu.jobs) > sum(before)
    assert fn.step(1e-3 + fn.offset)  # the loop's drive still leaves at its step
