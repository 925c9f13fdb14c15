"""PlantNode pieces: fast outputs equal Plant.outputs(), sensor sampling, plant-side faults."""

import itertools
import math

import numpy as np
import pytest

from dbc import Codec, load_database
from plant.can_node import SPOOL, TRACE_CHANNELS, PlantNode, _Gauss, read_channel
from plant.gnss import GnssReceiver
from plant.model import Plant
from plant.params import load_params
from plant.sensors import Sensors
from plant.vehicle import LocalFrame, Vehicle


@pytest.fixture(scope="module")
def params():
    return load_params()


def test_read_channel_samples_at_the_sensor_rate_with_its_resolution(params):
    s = Sensors(params, seed=0)
    ch = s.wheel_left  # 100 Hz, 0.1 deg resolution
    g = _Gauss(0)
    vals = [read_channel(ch, 0.3, k * 1e-3, g) for k in range(100)]
    # held for 10 ms, new sample every 10 ms
    changes = sum(1 for a, b in itertools.pairwise(vals) if a != b)
    assert changes <= 10
    step = ch.resolution
    assert all(abs(v / step - round(v / step)) < 1e-9 for v in vals)
    assert abs(np.mean(vals) - 0.3) < 3 * ch.noise + step


def _node(params, **kw):
    return PlantNode(
        Plant(params), Vehicle(), None, engine_speed=150.0, oil_temp=320.0, sensors=None, **kw
    )


def test_faults_switch_on_and_off(params):
    n = _node(params)
    n.set_fault("wheel_disagreement", True, side="right", offset_deg=8.0)
    assert n.wheel_offset["right"] == pytest.approx(math.radians(8.0))
    n.set_fault("wheel_disagreement", False, side="right")
    assert n.wheel_offset["right"] == 0.0
    n.set_fault("lvdt_out_of_range", True, value_mm=6.0)
    n.step(0.0)
    assert n.step(0.001)[0].arbitration_id == 0x110
    assert n._meas["lvdt"] == pytest.approx(6e-3)
    with pytest.raises(ValueError):
        n.set_fault("meteor", True)


def test_frozen_counter_repeats_the_frame_and_the_receiver_rejects_it(params):
    n = _node(params)
    rx = Codec(load_database("steering_io"), node="SteeringController")
    n.set_fault("counter_freeze", True, message="LVDT")
    frames = [n.step(k * 1e-3)[0] for k in range(3)]
    assert bytes(frames[1].data) == bytes(frames[2].data)
    assert rx.decode(frames[0], 0.0) is not None
    assert rx.decode(frames[1], 0.001) is None
    assert rx.rejections["counter_repeat"] == 1


def test_commands_through_the_codec_drive_the_plant(params):
    n = _node(params)
    tx = Codec(load_database("steering_io"), node="SteeringController")
    n.receive(tx.encode("CutoffCommand", {"CutoffOpen": 1, "OnOffSolenoid": 1}, 0.0), 0.0)
    n.receive(tx.encode("SolenoidDrive", {"Drive": 0.4}, 0.0), 0.0)
    assert n.cutoff_open and n.onoff_on and n.drive == pytest.approx(0.4)
    for k in range(200):
        n.step(k * 1e-3)
    tr = n.trace()
    assert set(tr) == set(TRACE_CHANNELS)
    assert tr["t"].size == 200
    assert tr["spool_position"][-1] > 1e-3  # the spool followed the drive towards 1.6 mm
    # a corrupted command is ignored
    bad = tx.encode("SolenoidDrive", {"Drive": -0.9}, 0.2)
    bad.data[0] ^= 0xFF
    n.receive(bad, 0.2)
    assert n.drive == pytest.approx(0.4)


def test_output_vector_matches_outputs_by_name(params):
    from plant.can_node import VECTOR, output_vector

    p = Plant(params)
    vec = output_vector(p)
    p.set_inputs(solenoid_drive=-0.2, steering_wheel_rate=0.3)
    p.advance(0.03)
    o = p.outputs()
    assert vec() == [o[n] for n in VECTOR]
    cal = Plant(params.replace({"effects.sensor_offset_flow_a": 0.5}, si=False))
    cal.set_inputs(solenoid_drive=-0.2, steering_wheel_rate=0.3)
    cal.advance(0.03)
    oc = cal.outputs()
    assert output_vector(cal)() == [oc[n] for n in VECTOR]
    assert oc["flow_a"] != oc["flow_a_true"]  # the calibration effect is in the vector


def _noisy_node(params, seed=3):
    gnss = GnssReceiver(LocalFrame(math.radians(50.0), math.radians(8.0)), seed=seed, tau=30.0)
    return PlantNode(
        Plant(params),
        Vehicle(),
        gnss,
        engine_speed=150.0,
        oil_temp=320.0,
        sensors=Sensors(params, seed=seed),
        seed=seed,
        daq_frames=True,
        speed=1.0,
    )


def _draws(n):
    """Where a node's random streams stand: the sensors' block draw, the GNSS receiver's
    generator, each sampled channel's next sample instant."""
    s = n.sensors
    chans = [s.lvdt, s.wheel_left, s.wheel_right, s.sasa, *n._daq]
    return (
        n._gauss._i,
        n._gauss._buf[:8],
        n.gnss._rng.bit_generator.state["state"]["state"],
        n.gnss.sid,
        [round(c.t_next, 9) for c in chans],
    )


def test_a_skipped_step_takes_its_sensor_draws_so_later_noise_is_unshifted(params):
    """A real-time runner that skips steps (the machine stalled) must leave the sensors'
    noise where virtual time has it: the skipped steps' readings are taken, not dropped, or
    every later sample is another noise draw and the run another noise realisation."""
    every, gappy = _noisy_node(params), _noisy_node(params)
    skipped = set(range(95, 105)) | set(range(190, 460))  # 10 ms, 100 ms and 250 ms frames
    for k in range(600):
        every.step(k * 1e-3)
        if k not in skipped:
            gappy.step(k * 1e-3)
    assert gappy.realigned == 2 and every.realigned == 0
    assert _draws(gappy) == _draws(every)
    # the sample after the gaps: the same noise on (almost) the same true spool position
    lvdt = [n._meas["lvdt"] - n._out[SPOOL] for n in (every, gappy)]
    assert lvdt[0] == pytest.approx(lvdt[1], abs=2 * every.sensors.lvdt.resolution)


def test_trace_rows_go_into_blocks_allocated_ahead_and_read_back_whole(params):
    # declared 0.05 s, run 1.2 s: the first block holds the declared duration, then blocks of
    # TRACE_BLOCK_S; no block is grown or replaced once allocated (a grown buffer is copied
    # and, under mlockall, faulted in at once inside a step)
    from plant import can_node

    short = _node(params, duration=0.05)
    long = _node(params, duration=2.0)
    first = short._trace._blocks[0]
    assert len(first) == can_node._ROW.size * (int(0.05 / 1e-3) + 2)
    seen: list[bytearray] = []
    for k in range(1200):
        t = k * 1e-3
        short.drive = long.drive = 0.3 * math.sin(t * 20.0)
        short.step(t)
        long.step(t)
        for b in short._trace._blocks:
            if all(b is not s for s in seen):
                seen.append(b)
    # 52 rows, then 1000 and 148 of 1000
    assert short._trace._blocks[0] is first and len(short._trace._blocks) == 3
    assert len(long._trace._blocks) == 1
    assert all(len(b) == can_node._ROW.size * 1000 for b in short._trace._blocks[1:])
    assert [id(b) for b in seen] == [id(b) for b in short._trace._blocks]  # none replaced
    a, b = short.trace(), long.trace()
    assert len(a["t"]) == 1200
    for name in TRACE_CHANNELS:
        assert np.array_equal(a[name], b[name]), name
    assert np.array_equal(a["t"], np.arange(1200) * 1e-3)


def test_command_changes_are_kept_in_blocks_allocated_ahead(params):
    # every change of the drive or the cut-off command, in order, as (t, drive, cutoff_open);
    # stored in rows allocated for the declared duration, not in a list that grows a tuple a
    # frame (a fresh page costs microseconds to milliseconds inside a real-time step)
    fw = Codec(load_database("steering_io"), node="SteeringController")
    n = _node(params, duration=0.5)
    want = []
    drive, cutoff = n.drive, n.cutoff_open
    for k in range(400):
        t = k * 1e-3
        d = round(0.2 * math.sin(k / 30.0), 2)
        n.receive(fw.encode("SolenoidDrive", {"Drive": d}, t), t)
        if n.drive != drive:
            drive = n.drive
            want.append((t, drive, cutoff))
        if k in (100, 300):
            c = k == 100
            n.receive(fw.encode("CutoffCommand", {"CutoffOpen": c, "OnOffSolenoid": c}, t), t)
            assert n.cutoff_open == c != cutoff
            cutoff = c
            want.append((t, drive, c))
        n.step(t)
    assert n.cmd_log == want and len(want) > 100
    assert all(isinstance(c, bool) for _, _, c in n.cmd_log)
    assert n._cmds.blocks == 1  # the declared duration's rows were there from the start


def test_a_steady_step_keeps_no_new_memory(params):
    """After the first steps, stepping the node with a drive that changes every millisecond
    keeps (next to nothing) allocated: the trace and the command log write into rows
    allocated ahead, the noise comes in blocks drawn ahead."""
    import tracemalloc

    fw = Codec(load_database("steering_io"), node="SteeringController")
    n = PlantNode(
        Plant(params), Vehicle(), None, engine_speed=150.0, oil_temp=320.0,
        sensors=Sensors(params, seed=1), duration=5.0,
    )  # fmt: skip
    frames = [
        fw.encode("SolenoidDrive", {"Drive": round(0.3 * math.sin(k / 40.0), 3)}, k * 1e-3)
        for k in range(3500)
    ]

    def run(k0, k1):
        for k in range(k0, k1):
            t = k * 1e-3
            n.receive(frames[k], t)
            n.step(t)

    run(0, 500)
    tracemalloc.start()
    before = tracemalloc.take_snapshot()
    run(500, 3500)
    after = tracemalloc.take_snapshot()
    tracemalloc.stop()
    kept = sum(s.size_diff for s in after.compare_to(before, "filename") if s.size_diff > 0)
    # a list of (t, drive, cutoff) tuples kept about 100 bytes a change: 300 kB here
    assert kept < 16_000, kept


def test_the_next_trace_block_is_made_in_the_wait_not_in_a_step(params):
    # declared 0.05 s, run 0.3 s with a real-time executor's wait between the steps
    # (next_event / idle): every block after the first was made by idle(), none by a step
    from plant import can_node

    n = _node(params, duration=0.05)
    made_in_step = 0
    for k in range(300):
        t = k * 1e-3
        if n.next_event() <= t:  # as RealtimeRunner._idle_until does
            n.idle(t)
        spare = n._trace._spare
        blocks = n._trace.blocks
        n.drive = 0.2 * math.sin(k / 20.0)
        n.step(t)
        if n._trace.blocks > blocks and n._trace._blocks[-1] is not spare:
            made_in_step += 1
    assert n._trace.blocks == 2 and made_in_step == 0  # 52 rows, then 248 of 1000
    assert n.next_event() == math.inf  # the next block is far off
    assert len(n.trace()["t"]) == 300
    # without the wait the step still makes its block: nothing is lost either way
    m = _node(params, duration=0.05)
    for k in range(300):
        m.drive = 0.2 * math.sin(k / 20.0)
        m.step(k * 1e-3)
    for name in TRACE_CHANNELS:
        assert np.array_equal(m.trace()[name], n.trace()[name]), name
    assert can_node.TRACE_BLOCK_S == 1.0
