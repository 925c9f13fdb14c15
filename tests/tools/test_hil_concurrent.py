"""Two `ehpv hil run` on one host at once, with the default bus options: neither hears the other."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]


@pytest.mark.slow
@pytest.mark.parametrize("interface", [None, "udp_multicast"], ids=["default", "udp_multicast"])
def test_two_concurrent_default_hil_runs_complete_without_cross_talk(tmp_path, interface):
    """With the default buses (``ehpv_shm`` on a host without vcan: a channel per run) and on
    udp_multicast given no group or port (a group and a port per run)."""
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    # --ignore-preflight: this test is about the buses, not about whether a loaded machine
    # holds the time scale (the preflight still runs and its figures are in the report)
    # --time-scale 0.5: two runs put four real-time nodes on this machine's cores; at half speed
    # each keeps its steps on a slow shared machine, so a missing frame means a wrong bus
    argv = [sys.executable, "-m", "tools", "hil", "run", "--duration", "1.5", "--json"]
    argv += ["--ignore-preflight", "--time-scale", "0.5"]
    if interface is not None:
        argv += ["--interface", interface]
    procs = [
        subprocess.Popen(
            argv, cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
        )
        for _ in range(2)
    ]
    docs, errs = [], []
    for p in procs:
        out, err = p.communicate(timeout=600)
        assert p.returncode == 0, err
        docs.append(json.loads(out))
        errs.append(err)
    buses = [d["nodes"]["plant"]["buses"] for d in docs]
    want = interface or "ehpv_shm"  # the host's default
    for name in ("tractor", "steering_io"):
        a, b = (bs[name] for bs in buses)
        assert a["interface"] == b["interface"] == want
        if want == "udp_multicast":
            assert (a["channel"], a["kwargs"]["port"]) != (b["channel"], b["kwargs"]["port"])
        else:
            assert a["channel"] != b["channel"]  # a channel of each run's own
    for d, err in zip(docs, errs, strict=True):
        assert f"ehpv: buses: --interface {want} --tractor-channel " in err  # how to join
        assert "preflight" in d
        plant, fw = d["nodes"]["plant"], d["nodes"]["firmware"]
        # each firmware heard one plant: one LVDT frame per plant step, not two (a firmware
        # step after skipped ones runs the missed loop jobs: a drive frame for each)
        assert 0.9 * plant["steps"] < fw["rx_counts"]["LVDT"] <= plant["steps"] + 2
        fw_loops = fw["steps"] + fw["skipped"]
        assert 0.9 * fw["steps"] < plant["rx_counts"]["SolenoidDrive"] <= 1.05 * fw_loops + 10
        # on ehpv_shm the plant's command frames took the 1 ms lane (tools.hil.lane), each
        # counted once, beside the Python path's frames (with four real-time nodes on two
        # cores, the lane leaves some to it: their causes are counted); elsewhere no lane
        c = plant["counters"]
        lane = c.get("rx_lane", 0)
        commands = plant["rx_counts"]["SolenoidDrive"] + plant["rx_counts"]["CutoffCommand"]
        if want == "ehpv_shm":
            assert 0.5 * commands <= lane <= commands, (lane, commands, c)
        else:
            assert lane == 0
        # every frame heard is a DBC message or a J1939 protocol frame of this run's nodes
        for node in (plant, fw):
            assert node["extra"]["unknown_frames"] == 0, node["extra"]["unknown_ids"]
        # no frame failed the end-to-end check: a second sender's rolling counters would
        rejections = [b["codec_rejections"] for b in d["result"]["firmware"]["can"].values()]
        rejections += list(plant["codec_rejections"].values())
        for rej in rejections:
            assert sum(rej.get(r, 0) for r in ("counter_repeat", "counter_jump")) <= 20, rej
