"""``ehpv bench hil-steps``: every stage of both nodes and the transport floor beside them.

Only the shape and the sense of the figures are checked (machines are noisy; the figures are
for the benchmark to print): each stage measured, p99 not below p50, every floor frame crossed,
and a step's work above the floor of the one frame in and out that it contains.
"""

from __future__ import annotations

import json

from tools.bench.hil_steps import PATHS, STAGES, firmware_fault
from tools.cli import main


def test_hil_steps_reports_every_stage_and_the_transport_floor(capsys):
    assert main(["bench", "hil-steps", "--steps", "400", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    # by default a plain process with halting idle CPUs, as the tables of docs/realtime.md
    assert doc["scheduling"] == "SCHED_OTHER"
    assert doc["cpu_idle"].startswith("halt (not requested")
    for role in ("plant", "firmware"):
        for path in PATHS:
            fig = doc["nodes"][role][path]
            assert set(fig) == set(STAGES)
            for v in fig.values():
                assert 0.0 <= v["cpu_p50_us"] <= v["cpu_p99_us"], (role, path, v)
    tr = doc["transport"]
    assert tr["interface"] == "udp_multicast"
    assert tr["not_one_frame"] == 0, tr
    for k in ("send", "select", "recv", "total"):
        assert 0.0 < tr[k]["cpu_p50_us"] <= tr[k]["cpu_p99_us"], (k, tr[k])
    # a node step receives and sends at least the floor's one frame each way
    assert doc["nodes"]["plant"]["wire"]["total"]["cpu_p50_us"] > tr["total"]["cpu_p50_us"]
    # the step cost by phase: every cycle's costliest residues, none cheaper than the next
    for role in ("plant", "firmware"):
        ph = doc["phases"][role]
        assert ph["median_us"] > 0.0
        for n, top in ph["top"].items():
            assert len(top) == 3 and all(0 <= r < int(n) for r, _ in top), (role, n, top)
            assert [m for _, m in top] == sorted((m for _, m in top), reverse=True)
    # the firmware went through its start-up as in a run, and a fault would be said
    assert doc["firmware_history"], doc["firmware_history"]
    assert doc["firmware_fault"] == firmware_fault(doc["firmware_history"])


def test_a_firmware_fault_in_the_history_is_found():
    hist = [[0.015, "OFF", "READY", "NONE"], [0.5, "READY", "ENGAGED", "NONE"]]
    assert firmware_fault(hist) is None
    hist.append([0.615, "ENGAGED", "FAULT", "WHEEL_DISAGREEMENT"])
    hist.append([0.9, "FAULT", "OFF", "NONE"])
    assert firmware_fault(hist) == {"t_s": 0.615, "reason": "WHEEL_DISAGREEMENT", "step": 615}


def test_hil_steps_text_names_the_transport_floor(capsys):
    assert main(["bench", "hil-steps", "--steps", "400"]) == 0
    out = capsys.readouterr().out
    assert "plant    wire" in out and "firmware wire" in out
    assert "firmware step by phase, median cpu [us]: all " in out and "k%100: " in out
    assert "transport floor (one frame in, one out; udp_multicast)" in out


def test_hil_steps_measures_under_a_run_s_scheduling_and_gives_it_back(capsys):
    import os

    from tools.hil import rt_floor

    assert main(["bench", "hil-steps", "--steps", "400", "--rt-priority", "-1", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["scheduling"].startswith(("SCHED_FIFO 20", "SCHED_OTHER")), doc["scheduling"]
    assert doc["cpu_idle"].startswith(("poll (PM QoS 0 us", "halt (")), doc["cpu_idle"]
    # after the measurement this process is plain again and holds no PM QoS request
    assert os.sched_getscheduler(0) == os.SCHED_OTHER
    assert rt_floor._idle_fd is None
