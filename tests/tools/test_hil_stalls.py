"""A node process stopped for a while (a vCPU preempted by its host, a laptop under load) and
then resumed finds a backlog on both buses; the firmware must take it in reception order, as
its two CAN controllers would have, and not stack one bus's frames into one instant (which
overflowed the 8-frame steering I/O FIFO: RX_OVERFLOW, LVDT_TIMEOUT)."""

import json
import os
import random
import signal
import subprocess
import sys
import threading
import time
import warnings
from pathlib import Path

import pytest

from dbc.bus.virtual_time import restamped
from tools.hil import nodes as hil_nodes

REPO = Path(__file__).resolve().parents[2]


def test_backlog_of_both_buses_handed_over_bus_after_bus_is_taken_in_time_order():
    sc = hil_nodes.load_hil_scenario("paper_1400_021_left", 1.2)
    nodes = hil_nodes.build_nodes(sc)
    pn, fn = nodes["plant_node"], nodes["firmware_node"]
    fw_out: list = []
    held: list = []
    for k in range(1200):
        t = k * 1e-3
        for m in fw_out:
            pn.receive(restamped(m, t, m.channel, is_rx=True), t)
        frames = [(restamped(m, t, m.channel, is_rx=True), t) for m in pn.step(t)]
        if 700 <= k < 720:  # the firmware's process stopped for 20 ms: frames wait
            held += frames
            fw_out = []
            continue
        if held:  # resumed: one bus's backlog, then the other's (each in its own order)
            held.sort(key=lambda e: e[0].channel != "tractor")
            frames = held + frames
            held = []
        for m, ta in frames:
            fn.receive(m, ta)
        fw_out = fn.step(t + fn.offset)
    rep = fn.report()
    io = rep["can"]["steering_io"]
    assert io["rx_overflow"] == 0 and io["rx_max_fill"] <= 2, io
    assert rep["fault"] is None, rep["history"]
    assert any(h[2] == "ENGAGED" for h in rep["history"])


def _stall(parent: int, stop: threading.Event, seen: list[int]) -> None:
    """SIGSTOP / SIGCONT the firmware process of the ``hil run`` ``parent``: 80 to 220 ms
    stopped, every 250 to 750 ms (seeded)."""
    rng = random.Random(7)
    pid = None
    while pid is None and not stop.is_set():
        out = subprocess.run(
            ["pgrep", "-P", str(parent), "-f", "hil firmware"], capture_output=True, text=True
        ).stdout.split()
        pid = int(out[0]) if out else None
        time.sleep(0.05)
    time.sleep(3.0)  # past the start handshake
    while not stop.is_set():
        time.sleep(rng.uniform(0.25, 0.75))
        try:
            os.kill(pid, signal.SIGSTOP)
            time.sleep(rng.uniform(0.08, 0.22))
            os.kill(pid, signal.SIGCONT)
            seen.append(1)
        except ProcessLookupError:
            return


@pytest.mark.slow
def test_firmware_process_stopped_again_and_again_keeps_the_loop_safe_and_whole(tmp_path):
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    argv = [sys.executable, "-m", "tools", "hil", "run", "--duration", "2.5", "--json"]
    argv += [
        "--time-scale",
        "0.1",
        "--ignore-preflight",
    ]  # the stalls are the test, not the machine
    p = subprocess.Popen(argv, cwd=tmp_path, env=env, stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True)  # fmt: skip
    stop, seen = threading.Event(), []
    th = threading.Thread(target=_stall, args=(p.pid, stop, seen), daemon=True)
    th.start()
    try:
        out, err = p.communicate(timeout=600)
    finally:
        stop.set()
        th.join(timeout=5)
    assert p.returncode == 0, err
    doc = json.loads(out)
    fw = doc["nodes"]["firmware"]
    assert len(seen) >= 10 and fw["skipped"] > 100, (len(seen), fw["skipped"])  # it did stall
    res = doc["result"]["firmware"]
    io = res["can"]["steering_io"]
    # the backlog after each stop taken in reception order: no FIFO overflow, whatever else
    assert io["rx_overflow"] == 0, io
    plant = doc["nodes"]["plant"]
    # The stops injected are 80 to 220 ms of wall time: at most 22 steps at this scale. A longer
    # skip, or a plant that skipped steps, means the machine stopped a node as well (other jobs
    # beside the test), and then failing safe is the right outcome; with only the injected
    # stops the loop must stay engaged.
    only_injected = fw["longest_skip"] <= 25 and plant["skipped"] == 0
    figures = {"fw_longest_skip": fw["longest_skip"], "plant_skipped": plant["skipped"]}
    if only_injected:
        assert res["fault"] is None, (res["history"], figures)
        assert any(h[2] == "ENGAGED" for h in res["history"])
    else:
        # a fault, if any, is latched: the valve stays cut off to the end of the run
        assert res["fault"] is None or res["state"] == "FAULT", res["history"]
        warnings.warn(
            f"hil stalls: the machine stopped the nodes beyond the injection {figures}; "
            f"fault {res['fault']}",
            UserWarning,
            stacklevel=1,
        )
