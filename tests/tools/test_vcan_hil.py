"""SocketCAN (vcan0 = tractor, vcan1 = steering I/O): plant and firmware as separate processes.

Run inside the CI VM (``python3 -m tools.commands.vm test``) or on any Linux box with vcan0/vcan1.
The guest is emulated and slow, so the nodes run at a time scale (simulated s per wall s) chosen
from the preflight's figures measured here, inside the guest (:mod:`tools.hil.preflight`): the
largest scale that holds (each node's wake-up p99 + step work p99 within half the period), at
most 1 (``EHPV_TIME_SCALE`` overrides it). Below the declared
minimum ``MIN_SCALE`` the closed loop cannot be run meaningfully: the test then skips with the
figures, and under CI (``CI=true``) fails instead, because this is the one test of the whole
loop over SocketCAN and a required check that cannot run must not pass. Functional results come
from here, timing figures from the host run.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import subprocess
import sys
import time
import warnings
from pathlib import Path

import can
import numpy as np
import pytest

from dbc import Codec, load_database
from plant.params import load_params
from tools.data.can_log import candump_line
from tools.hil import buses as hil_buses
from tools.hil import nodes as hil_nodes
from tools.hil import run as hil

pytestmark = pytest.mark.vcan

SCENARIO = "paper_1400_021_left"
# Declared minimum (simulated s per wall s): the 5.16 s paper case in about 17 minutes of wall
# time. The emulated guest measured 0.013 here (step work p99 about 36 ms a node).
MIN_SCALE = 0.005
# Of the preflight's largest scale (which keeps half the period free over its 2 s): the guest's
# vCPUs are host threads, and a busier host later in the run stops them for 100 ms and more; at
# 0.038 (the preflight's figure) such stalls overflowed the FIFO of a replaying firmware and
# faulted the paper case (RX_OVERFLOW) in a VM on a host at load average 8 to 14.
SCALE_MARGIN = 0.5
CI = os.environ.get("CI", "").lower() in ("1", "true", "yes")


def _choose_scale() -> tuple[float, dict | None]:
    """The time scale for this guest, and the preflight figures it came from."""
    given = os.environ.get("EHPV_TIME_SCALE")
    if given:
        return float(given), None
    from tools.hil import preflight

    sc = hil_nodes.load_hil_scenario(SCENARIO, None)
    pre = preflight.measure(sc, ("plant", "firmware"), time_scale=1.0)
    scale = min(1.0, SCALE_MARGIN * pre["max_time_scale"])
    return float(f"{scale:.2g}"), pre


# Simulated s of the recorded run replayed into a fresh firmware: engaged at 0.5 s, then 1.5 s
# of the ramp (half of it) to compare; under cangen's flood 1 s of the ramp suffices to show the
# frames counted and every command safe. Each simulated second is about 90 s in the guest.
REPLAY_S = 2.0
REPLAY_NOISE_S = 1.5
STARTUP_S = 900.0  # s for a node process to import and build in the emulated guest
GAP_MS = os.environ.get("EHPV_CANGEN_GAP_MS", "1")  # cangen gap: 1000 frames/s per bus
RANDOM = ("-I", "r", "-L", "r", "-D", "r")
FW_SA = 0x13
FW_STD_IDS = {0x100, 0x120}  # CutoffCommand, SolenoidDrive
VCAN = {n: s.channel for n, s in hil_buses.bus_specs("socketcan").items()}  # bus: device
MARKER_ID = 0x7FF  # the replay's clock marker: in neither DBC, filtered by the firmware
LEAD_S = 3.0  # wall s from the marker to the first replayed frame: time to start the firmware


def _codecs():
    return {
        True: Codec(load_database("tractor"), node=None),
        False: Codec(load_database("steering_io"), node=None),
    }


def _decode_all(frames):
    codecs = _codecs()
    out = []
    for f in frames:
        d = codecs[f.is_extended_id].decode(f, f.timestamp)
        if d is not None:
            out.append((f.timestamp, d))
    return out, codecs


def _is_fw(f: can.Message) -> bool:
    if f.is_extended_id:
        return (f.arbitration_id & 0xFF) == FW_SA
    return f.arbitration_id in FW_STD_IDS


def _series(decoded, name, signal):
    pts = [(t, d[signal]) for t, d in decoded if d.name == name and d[signal] is not None]
    return np.array(pts, dtype=float).reshape(-1, 2)


def _candump(path: Path) -> subprocess.Popen:
    if shutil.which("candump") is None:
        _cannot_run("candump (can-utils) is not installed")
    f = open(path, "w")  # noqa: SIM115 - closed by _stop
    # a receive buffer for seconds of both buses: the real-time nodes can hold candump up
    p = subprocess.Popen(["candump", "-L", "-r", str(8 << 20), "vcan0", "vcan1"], stdout=f)
    p._ehpv_file = f  # type: ignore[attr-defined]
    time.sleep(0.3)
    return p


def _stop(p: subprocess.Popen) -> None:
    time.sleep(0.3)
    p.terminate()
    p.wait(timeout=10)
    p._ehpv_file.close()  # type: ignore[attr-defined]


def _cannot_run(reason: str) -> None:
    """Skip, or under CI fail: a required check that cannot run must not pass."""
    if CI:
        pytest.fail(f"required closed-loop test cannot run: {reason}")
    pytest.skip(reason)


def _say(request, line: str) -> None:
    """``line`` in the CI log whatever the outcome: a warning (the summary lists it on a pass,
    where captured output is not shown) and the terminal."""
    warnings.warn(line, UserWarning, stacklevel=2)
    tr = request.config.pluginmanager.get_plugin("terminalreporter")
    if tr is not None:
        tr.write_line(line)


PAPER_ATTEMPTS = 3
STEP_S = 1e-3  # both nodes' base period [simulated s]


def _paper_attempt(scale: float, d: Path) -> dict:
    dump = _candump(d / "candump.log")
    try:
        return hil.run_hil(
            SCENARIO,
            hil_buses.bus_specs("socketcan"),
            duration=None,
            time_scale=scale,
            log_dir=d,
            log_roles=("firmware",),
            startup_s=STARTUP_S,
        )
    finally:
        _stop(dump)


def _disturbance(longest_skip: dict[str, int], frames: list[can.Message], scale: float) -> dict:
    """What the guest did to a run that faulted: the firmware's input gaps beyond their DBC
    timeouts (as the kernel stamped the frames it received), and the steps each node
    (``longest_skip``: node -> most steps skipped at once) skipped at once where that span
    reaches the LVDT timeout (the shortest the firmware supervises). Empty: nothing in the
    records explains the fault."""
    lvdt_timeout = _codecs()[False].db.message("LVDT").timeout
    stalls = {n: k for n, k in longest_skip.items() if k * STEP_S >= lvdt_timeout}
    gaps = _input_gaps(frames, scale)
    return ({"input_gaps_s": gaps} if gaps else {}) | ({"longest_skip": stalls} if stalls else {})


def _fault_record(
    longest_skip: dict[str, int], frames: list[can.Message], epoch: float, scale: float
) -> dict:
    """What the firmware's log (its ``frames``) says of a run that faulted: :func:`_disturbance`
    (empty: nothing in the
    records explains it, said as ``unexplained``) and the LVDT frames the firmware received
    (how many, first and last in simulated s, the largest interval and the smallest: below zero
    the guest's clock stepped back)."""
    why = _disturbance(longest_skip, frames, scale)
    rx = [f for f in frames if f.is_rx]
    lv = np.array([f.timestamp for f in rx if not f.is_extended_id and f.arbitration_id == 0x110])
    out: dict = why or {"unexplained": True}
    out["log_frames"] = {"rx": len(rx), "tx": len(frames) - len(rx), "lvdt_rx": int(lv.size)}
    if lv.size > 1:
        iv = np.diff(lv) * scale
        out["lvdt_rx"] = {
            "n": int(lv.size),
            "from_s": round(float(lv[0] - epoch) * scale, 4),
            "to_s": round(float(lv[-1] - epoch) * scale, 4),
            "largest_s": round(float(iv.max()), 4),
            "smallest_s": round(float(iv.min()), 4),
        }
    return out


def _log(path: Path) -> list[can.Message]:
    """Every frame of a node's log, read once for all the checks on it."""
    return list(can.LogReader(str(path)))


def _failed_safe(frames: list[can.Message]) -> bool:
    """The run (its firmware's log ``frames``) ended with the cut-off commanded closed and the
    drive neutral."""
    out = [f for f in frames if not f.is_rx]
    decoded, _ = _decode_all(out)
    last_cut = [dd for _, dd in decoded if dd.name == "CutoffCommand"][-1]
    last_drive = [dd for _, dd in decoded if dd.name == "SolenoidDrive"][-1]
    return last_cut["CutoffOpen"] == 0 and last_drive["Drive"] == 0.0


@pytest.fixture(scope="module")
def paper_run(tmp_path_factory, request):
    """The paper case over vcan, at the scale the guest's preflight allows.

    The guest's vCPUs are host threads: a busy host stops one for tens of milliseconds now and
    then, longer than the LVDT timeout at the guest's scale (5 ms simulated is about 45 ms of
    wall time at 0.11), and the firmware then rightly faults (LVDT_TIMEOUT, seen in a CI run
    after passes at 0.12 and 0.14). A run that faulted must have failed safe; it is said in the
    log with what its records show (:func:`_fault_record`: input gaps beyond their timeouts, a
    node that skipped that long at once, or ``unexplained``, and the LVDT frames received) and
    run again at half the scale, at most ``PAPER_ATTEMPTS`` times in all and never below
    ``MIN_SCALE``. A fault in every attempt fails the test.
    """
    scale, pre = _choose_scale()
    fig = None
    if pre is not None:
        fig = {
            "max_time_scale": pre["max_time_scale"],
            "wakeup_p99_ms": pre["wakeup_lateness_ms"]["p99"],
            "work_p99_ms": {n: v["work_ms"]["p99"] for n, v in pre["nodes"].items()},
            "scheduling": pre["scheduling"],
        }
    _say(request, f"ehpv vcan paper case: time scale {scale} chosen from preflight {fig}")
    if scale < MIN_SCALE:
        _cannot_run(
            f"this guest holds time scale {scale} < the declared minimum {MIN_SCALE} "
            f"(preflight {fig})"
        )
    seen: list[dict] = []
    for i in range(PAPER_ATTEMPTS):
        d = tmp_path_factory.mktemp(f"paper{i}")
        doc = _paper_attempt(scale, d)
        fault = doc["result"]["firmware"]["fault"]
        if fault is None:
            if seen:
                _say(request, f"ehpv vcan paper case: attempt {i + 1} at {scale} after {seen}")
            doc["earlier_attempts"] = seen
            return doc, d
        frames = _log(d / "firmware.log")
        assert _failed_safe(frames), ("faulted and did not fail safe", fault)
        skips = {n: doc["nodes"][n]["longest_skip"] for n in ("plant", "firmware")}
        epoch = doc["nodes"]["plant"]["extra"]["epoch"]
        why = _fault_record(skips, frames, epoch, scale)
        fw = doc["result"]["firmware"]
        stopped = {n: doc["nodes"][n]["stopped_by"] for n in ("plant", "firmware")}
        seen.append(
            {"time_scale": scale, "fault": fault, "history": fw["history"], "stopped_by": stopped}
            | {"skipped": {n: doc["nodes"][n]["skipped"] for n in ("plant", "firmware")}}
            | why
        )
        _say(request, f"ehpv vcan paper case: attempt {i + 1} faulted {seen[-1]}")
        scale = float(f"{scale / 2:.2g}")
        if scale < MIN_SCALE:
            break
    pytest.fail(f"the paper case faulted in every run over vcan: {seen}")


def test_paper_case_completes_over_vcan(paper_run):
    doc, d = paper_run
    scale = doc["time_scale"]
    res = doc["result"]
    fw = res["firmware"]
    skipped = {n: doc["nodes"][n]["skipped"] for n in ("plant", "firmware")}
    # the scale was chosen from this guest's own figures: no skip for slowness any more
    assert fw["fault"] is None, (scale, skipped, fw)
    assert any(h[2] == "ENGAGED" for h in fw["history"]), fw["history"]
    # 38 deg left, held: the firmware's test mode reached its target
    assert res["final_angle_deg"] == pytest.approx(38.0, abs=1.5), res
    assert res["max_power_w"] > 50.0
    assert scale >= MIN_SCALE
    # the firmware's log holds what it received as received (every frame made on this host
    # carries MSG_DONTROUTE on vcan, which python-can takes for "sent")
    got = [f for f in can.LogReader(str(d / "firmware.log")) if f.is_rx]
    assert sum(not f.is_extended_id and f.arbitration_id == 0x110 for f in got) > 4000
    assert not any(_is_fw(f) for f in got)
    for node in ("plant", "firmware"):
        assert doc["nodes"][node]["buses"]["tractor"]["channel"] == "vcan0"
        assert doc["nodes"][node]["stopped_by"] == "duration"


def test_candump_of_the_run_decodes_with_no_unknown_frame(paper_run):
    _, d = paper_run
    frames = list(can.LogReader(str(d / "candump.log")))
    assert len(frames) > 5000
    assert {f.channel for f in frames} == {"vcan0", "vcan1"}
    assert all(f.is_extended_id for f in frames if f.channel == "vcan0")
    assert not any(f.is_extended_id for f in frames if f.channel == "vcan1")
    decoded, codecs = _decode_all(frames)
    rej = codecs[True].rejections + codecs[False].rejections
    assert rej["unknown_id"] == 0, rej
    assert len(decoded) >= 0.99 * len(frames), rej
    names = {dd.name for _, dd in decoded}
    assert names >= {
        "LVDT",
        "SolenoidDrive",
        "CutoffCommand",
        "WheelAngleLeft",
        "WheelAngleRight",
        "VDC2",
        "EEC1",
        "EHPV_SpoolSetpoint",
        "SteeringControllerStatus",
        "GuidanceMachineStatus",
    }


def _replay_into_firmware(paper_run, tmp_path, noise: bool = False, replay_s: float | None = None):
    """canplayer plays the plant's side of the recorded run into a fresh firmware process
    (at the recorded timing) for ``replay_s`` simulated s (``REPLAY_S``, with ``noise``
    ``REPLAY_NOISE_S``); with ``noise`` cangen floods both buses meanwhile."""
    if replay_s is None:
        replay_s = REPLAY_NOISE_S if noise else REPLAY_S
    for tool in ("canplayer", "cangen"):
        if shutil.which(tool) is None:
            _cannot_run(f"{tool} (can-utils) is not installed")
    doc, d = paper_run
    scale = doc["time_scale"]
    epoch0 = doc["nodes"]["plant"]["extra"]["epoch"]
    # The plant's side of the recorded run: the frames the firmware received, as its own log
    # has them (every frame handed to it, stamped by the kernel at reception), on the vcan
    # devices they came from. Not candump's recording: candump, which the run's real-time nodes
    # can hold up, dropped frames from its socket's backlog (566 of 5117 LVDT frames in a CI
    # run of the guest) and then wrote one bus's backlog before the other's, out of time order
    # by up to 3.7 s. canplayer plays a file in line order, so a line stamped ahead held back
    # every line after it, and a replay of those lines faulted (LVDT_TIMEOUT, or RX_OVERFLOW on
    # the burst after) in every attempt. Sorted by their stamps, the lines are the inputs as
    # the firmware saw them.
    t_end = epoch0 + replay_s / scale + 1.0
    kept = []
    for f in can.LogReader(str(d / "firmware.log")):
        if not _is_fw(f) and f.timestamp <= t_end:
            f.channel = VCAN[f.channel]
            kept.append((f.timestamp, candump_line(f)))
    kept.sort(key=lambda tl: tl[0])  # stable: frames of one stamp keep their order
    keep = [ln for _, ln in kept]
    tmp_path.mkdir(parents=True, exist_ok=True)
    first_ts = kept[0][0]
    # canplayer keeps the log's timing from its first frame, sent the moment it has started
    # (which in the guest takes a variable tenth of a second or more). A marker frame LEAD s
    # before the first real one is that first frame: its reception time on vcan1 fixes the
    # player's clock, and the firmware's epoch is set from it, so that the replayed frames
    # reach the firmware at their recorded simulated times. The firmware's acceptance filter
    # drops the marker (an identifier of neither DBC).
    lead = LEAD_S + max(0.0, first_ts - epoch0)
    marker = f"({first_ts - lead:.6f}) vcan1 {MARKER_ID:03X}#00"
    replay = tmp_path / "plant_side.log"
    replay.write_text("\n".join([marker, *keep]) + "\n")
    fw_log = tmp_path / "fw_replay.log"
    stats = tmp_path / "fw.json"
    proc = subprocess.Popen(
        [
            *(sys.executable, "-m", "tools", "hil", "firmware", "--interface", "socketcan"),
            *("--scenario", SCENARIO, "--time-scale", repr(scale), "--start-at", "-1"),
            *("--duration", repr(replay_s)),
            *("--log", str(fw_log), "--stats", str(stats), "--skip-preflight"),
        ],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
    )
    gens = []
    player = None
    watch = can.Bus(
        interface="socketcan",
        channel="vcan1",
        can_filters=[{"can_id": MARKER_ID, "can_mask": 0x7FF, "extended": False}],
    )
    try:
        assert proc.stdout.readline().strip() == "ehpv-ready"
        player = subprocess.Popen([*_above_firmware(), "canplayer", "-I", str(replay)])
        seen = watch.recv(timeout=STARTUP_S)
        assert seen is not None, "canplayer sent no marker frame"
        # the frame logged at ts arrives at seen.timestamp + (ts - (first_ts - lead)), and is
        # due at simulated (ts - epoch0) * scale: the firmware's t = 0 is then at epoch1
        epoch1 = seen.timestamp + lead - first_ts + epoch0
        assert epoch1 > time.time() + 0.2, "the marker came too late to start the firmware"
        proc.stdin.write(f"{epoch1!r}\n")
        proc.stdin.flush()
        if noise:
            gens.append(subprocess.Popen(["cangen", "vcan0", "-e", "-g", GAP_MS, *RANDOM]))
            gens.append(subprocess.Popen(["cangen", "vcan1", "-g", GAP_MS, *RANDOM]))
        assert player.wait(timeout=900) == 0
        proc.communicate(timeout=900)
    finally:
        watch.shutdown()
        for g in [*gens, *([player] if player is not None else [])]:
            if g.poll() is None:
                g.terminate()
            g.wait(timeout=10)
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0
    return d, epoch0, epoch1, fw_log, json.loads(stats.read_text())


def _above_firmware() -> list[str]:
    """``chrt`` prefix that runs canplayer at a SCHED_FIFO priority above the firmware's (which
    holds SCHED_FIFO 20 where granted), so the replayed inputs keep their recorded timing while
    the firmware runs; nothing where the priority is not granted."""
    cmd = ["chrt", "-f", "30"]
    if shutil.which("chrt") is None:
        return []
    ok = subprocess.run([*cmd, "true"], check=False, capture_output=True).returncode == 0
    return cmd if ok else []


def _rx_times(frames: list[can.Message]) -> dict[str, tuple[list[float], object]]:
    """Per DBC message the firmware received (of its log's ``frames``): its reception stamps
    [wall s] and its DBC message."""
    decoded, codecs = _decode_all([f for f in frames if f.is_rx])
    out: dict[str, tuple[list[float], object]] = {}
    for t, dd in decoded:
        if dd.name not in out:
            db = codecs[True].db if dd.name in codecs[True].db.message_names() else codecs[False].db
            out[dd.name] = ([], db.message(dd.name))
        out[dd.name][0].append(t)
    return out


def _input_gaps(frames: list[can.Message], scale: float) -> dict[str, float]:
    """Per received message with a DBC timeout, its longest gap where longer than the timeout,
    in the frames the firmware received (of its log's ``frames``) [simulated s]: where the
    machine held the player up."""
    out = {}
    for name, (ts, m) in _rx_times(frames).items():
        tmo = m.timeout
        gap = float(np.max(np.diff(ts))) * scale if len(ts) > 1 else 0.0
        if tmo is not None and gap > tmo:
            out[name] = round(gap, 4)
    return out


REPLAY_ATTEMPTS = 3
# Simulated s a replay must cover to compare outputs: the engagement at 0.5 s and 0.3 s of the
# ramp after it (the comparison leaves out 0.2 s at either end).
REPLAY_MIN_S = 1.0


def _supervised() -> dict[str, float]:
    """Message -> the timeout [s] the firmware of the scenario supervises it with (its
    ``[cutoff_logic]``; in the test mode the GNSS is not supervised)."""
    from tools.cosim.engine import firmware_config_for

    sc = hil_nodes.load_hil_scenario(SCENARIO, None)
    c = firmware_config_for(sc, load_params(sc.plant_params, sc.plant_overrides or None))
    c = c.cutoff_logic
    return {
        "LVDT": c.lvdt_timeout_s,
        "WheelAngleLeft": c.wheel_timeout_s,
        "WheelAngleRight": c.wheel_timeout_s,
        "VDC2": c.column_timeout_s,
        "EEC1": c.engine_timeout_s,
    }


def _edge_gaps(frames: list[can.Message], epoch: float, scale: float) -> list[dict]:
    """The recorded run's input gaps at the edge of the firmware's supervision: per message it
    supervises (:func:`_supervised`), each interval longer than its timeout less half its DBC
    cycle, in the frames the firmware received (of its log's ``frames``), with its start and
    end [simulated s from ``epoch``], first first.

    The recorded firmware came through them (it did not fault), by less than a period: an
    interval of n cycles is seen as an age of up to (n - 1) cycles plus the lead of the
    arrivals before the firmware's check, so one that reaches the timeout is survived only by
    that lead. A replay reproduces the arrivals to within the player's latency (a fraction of
    a period at the guest's scale), so it may rightly fault there: that is the recording's
    edge, not the firmware's difference."""
    timeouts = _supervised()
    out = []
    for name, (ts, m) in _rx_times(frames).items():
        if name not in timeouts:
            continue
        cycle = m.cycle or 0.0
        t = (np.asarray(ts) - epoch) * scale
        iv = np.diff(t)
        for i in np.flatnonzero(iv > timeouts[name] - 0.5 * cycle):
            gap = {"message": name, "from_s": round(float(t[i]), 4)}
            out.append(gap | {"to_s": round(float(t[i + 1]), 4)})
    return sorted(out, key=lambda g: g["from_s"])


def _replay_span(paper_run) -> tuple[float, list[dict]]:
    """How far to replay the recorded run (simulated s) and the edge gaps that set it: up to
    ``REPLAY_S``, or to 0.05 s before its first edge gap (:func:`_edge_gaps`). A recording whose
    first edge gap leaves less than ``REPLAY_MIN_S`` to compare fails the test with the gaps."""
    doc, d = paper_run
    epoch0 = doc["nodes"]["plant"]["extra"]["epoch"]
    edges = _edge_gaps(_log(d / "firmware.log"), epoch0, doc["time_scale"])
    span = REPLAY_S
    if edges and edges[0]["from_s"] - 0.05 < span:
        span = round(edges[0]["from_s"] - 0.05, 4)
    if span < REPLAY_MIN_S:
        pytest.fail(
            f"the recorded run's inputs came within half a cycle of a timeout at "
            f"{edges[0]['from_s']} s (edge gaps {edges[:5]}): less than {REPLAY_MIN_S} s "
            f"before it to replay and compare"
        )
    return span, edges


def _undisturbed_replay(paper_run, tmp_path, request):
    """A replay that the machine did not disturb.

    The firmware is deterministic given its inputs and their times; what varies from one replay
    to the next is how the guest's vCPUs (host threads) are scheduled. A stall of the player
    beyond a message's timeout (5 ms simulated, 30 to 60 ms of wall time at the guest's scale)
    leaves a real gap in the inputs; a stall of the firmware's own process makes it skip steps
    (its report's ``skipped``) and its backlog reach the FIFO at once. The firmware then rightly
    faults. A replay that faulted is not a comparison of outputs: it must have failed safe (the
    run ended with the cut-off closed and the drive neutral), is said in the log with what its
    records show (:func:`_fault_record`) and replayed, at most ``REPLAY_ATTEMPTS`` times. A
    fault in every attempt (a firmware that faults on these inputs) fails the test.
    """
    scale = paper_run[0]["time_scale"]
    span, edges = _replay_span(paper_run)
    if span < REPLAY_S:
        _say(
            request,
            f"ehpv canplayer replay: {span} s of the recorded run, which came within half a "
            f"cycle of a timeout at {edges[0]['from_s']} s (edge gaps {edges[:5]})",
        )
    seen = []
    for i in range(REPLAY_ATTEMPTS):
        got = _replay_into_firmware(paper_run, tmp_path / f"attempt{i}", replay_s=span)
        rep = got[4]
        fw = rep["firmware"]
        if fw["fault"] is None:
            if seen:
                _say(
                    request, f"ehpv canplayer replay: attempt {i + 1} without a fault after {seen}"
                )
            return got
        frames = _log(got[3])
        assert _failed_safe(frames), fw["fault"]  # it faulted: it must have failed safe
        why = _fault_record({"firmware": int(rep.get("longest_skip", 0))}, frames, got[2], scale)
        seen.append(
            {
                "fault": fw["fault"],
                "history": fw["history"],
                "skipped": rep.get("skipped"),
                "codec_rejections": {b: c["codec_rejections"] for b, c in fw["can"].items()},
            }
            | why
        )
        _say(request, f"ehpv canplayer replay: attempt {i + 1} faulted {seen[-1]}")
    pytest.fail(
        f"the firmware faulted in every canplayer replay of {span} s: {seen}; the recorded "
        f"run's edge gaps: {edges[:5]}"
    )


def test_canplayer_replay_into_the_firmware_reproduces_its_outputs(paper_run, tmp_path, request):
    d, epoch0, epoch1, fw_log, rep = _undisturbed_replay(paper_run, tmp_path, request)
    scale = paper_run[0]["time_scale"]
    why = {k: rep["firmware"].get(k) for k in ("history", "fault", "can", "deadline_misses")} | {
        k: rep.get(k) for k in ("skipped", "skip_events", "longest_skip", "tx_late", "lateness_ms")
    }
    orig = [f for f in can.LogReader(str(d / "firmware.log")) if not f.is_rx]
    again = [f for f in can.LogReader(str(fw_log)) if not f.is_rx]
    o, _ = _decode_all(orig)
    a, _ = _decode_all(again)
    # state sequence as broadcast, and the fused angle through the manoeuvre
    so = _series(o, "SteeringControllerStatus", "State")
    sa = _series(a, "SteeringControllerStatus", "State")
    # the states of the original within the replayed span (the replay may end before its last)
    so = so[(so[:, 0] - epoch0) * scale <= (sa[-1, 0] - epoch1) * scale]
    assert [int(x) for x in np.unique(so[:, 1])] == [int(x) for x in np.unique(sa[:, 1])], why
    fo = _series(o, "SteeringControllerStatus", "FusedAngle")
    fa = _series(a, "SteeringControllerStatus", "FusedAngle")
    to = (fo[:, 0] - epoch0) * scale
    ta = (fa[:, 0] - epoch1) * scale
    both = (to > 0.2) & (to < min(to[-1], ta[-1]) - 0.2)
    diff = np.abs(np.interp(to[both], ta, fa[:, 1]) - fo[both, 1])
    assert math.degrees(float(np.max(diff))) < 2.0
    # the spool set-point it commands from the same inputs
    po = _series(o, "EHPV_SpoolSetpoint", "SpoolSetpoint")
    pa = _series(a, "EHPV_SpoolSetpoint", "SpoolSetpoint")
    tpo, tpa = (po[:, 0] - epoch0) * scale, (pa[:, 0] - epoch1) * scale
    sel = (tpo > 0.2) & (tpo < min(tpo[-1], tpa[-1]) - 0.2)
    err = np.interp(tpo[sel], tpa, pa[:, 1]) - po[sel, 1]
    assert float(np.sqrt(np.mean(err**2))) < 0.4 * float(np.max(np.abs(po[:, 1])) + 1e-6)


def test_cangen_random_traffic_beside_a_run_is_survived_and_counted(paper_run, tmp_path):
    # the firmware runs the manoeuvre from the replayed plant side while cangen floods both
    # buses with random identifiers, lengths and data
    _, _, _, fw_log, rep = _replay_into_firmware(paper_run, tmp_path, noise=True)
    fw = rep["firmware"]
    assert rep["stopped_by"] == "duration"
    # the random frames were seen, filtered or rejected, and counted
    fw_rej = sum(sum(c["codec_rejections"].values()) for c in fw["can"].values())
    fw_filtered = sum(c["rx_filtered"] for c in fw["can"].values())
    assert fw_filtered + fw_rej > 100, fw["can"]
    assert rep["extra"]["unknown_frames"] > 100
    # no unsafe command: the cut-off opens only while the firmware says ENGAGED, never in
    # FAULT, every drive within -1..1, and the run ends closed and neutral
    frames = _log(fw_log)
    out = [f for f in frames if not f.is_rx]
    decoded, _ = _decode_all(out)
    state = 0
    for _, dd in decoded:
        if dd.name == "SteeringControllerStatus":
            state = int(dd["State"])
        elif dd.name == "CutoffCommand" and dd["CutoffOpen"]:
            assert state in (1, 2), "cut-off commanded open outside READY/ENGAGED"
        elif dd.name == "SolenoidDrive":
            assert -1.0 <= dd["Drive"] <= 1.0
    assert _failed_safe(frames)
