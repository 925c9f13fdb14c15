"""CAN controller: acceptance filters, RX FIFO overflow, TX priority; ADC and PWM quantisation."""

import can
import pytest

from dbc import Codec, load_database
from firmware_sim.adc import Adc
from firmware_sim.can_controller import CanController
from firmware_sim.node import acceptance_filters
from firmware_sim.pwm import Pwm


def _std(i):
    return can.Message(arbitration_id=i, is_extended_id=False, data=b"\0" * 4)


def test_filters_pass_only_matching_ids():
    c = CanController("io", [(0x110, 0x7FF, False), (0x200, 0x700, False)], 8, 8)
    assert c.accepts(_std(0x110))
    assert not c.accepts(_std(0x111))
    assert c.accepts(_std(0x2AB))  # mask 0x700
    assert not c.accepts(can.Message(arbitration_id=0x110, is_extended_id=True))
    assert not c.accepts(
        can.Message(arbitration_id=0x110, is_remote_frame=True, is_extended_id=False)
    )
    c.push(_std(0x300), 0.0)
    assert c.rx_filtered == 1 and len(c) == 0


def test_j1939_filters_match_any_source_address_and_priority():
    codec = Codec(load_database("tractor"), node="SteeringController")
    c = CanController("tractor", acceptance_filters(codec, ("EEC1", "GuidanceSystemCmd")), 8, 8)
    eec1 = codec.encode("EEC1", {"EngineSpeed": 100.0}, sa=0x05, priority=6)
    assert c.accepts(eec1)
    cmd = Codec(load_database("tractor"), node="NavigationController").encode(
        "GuidanceSystemCmd", {"Curvature": 0.0, "CurvatureCmdStatus": 1}
    )
    assert c.accepts(cmd)  # PDU1 addressed to 0x13
    other = codec.encode("GuidanceSystemCmd", {"Curvature": 0.0}, da=0x20)
    assert not c.accepts(other)  # addressed to somebody else
    assert not c.accepts(codec.encode("VDC2", {}))


def test_rx_fifo_overflow_is_counted_and_frames_lost():
    c = CanController("io", [(0, 0, False)], 3, 8)
    for i in range(5):
        c.push(_std(i), i * 1e-4)
    assert c.rx_overflow == 2 and c.rx_accepted == 3 and c.rx_max_fill == 3
    got = c.drain()
    assert [m.arbitration_id for _, m in got] == [0, 1, 2]
    assert len(c) == 0
    c.push(_std(9), 1.0)
    assert len(c) == 1


def test_tx_queue_leaves_lowest_id_first_and_drops_when_full():
    c = CanController("io", [], 8, 3)
    for i in (0x300, 0x100, 0x200, 0x050):
        c.queue(_std(i))
    assert c.tx_dropped == 1
    assert [m.arbitration_id for m in c.transmit()] == [0x100, 0x200, 0x300]
    assert c.transmit() == [] and c.tx_sent == 3


def test_adc_quantises_and_flags_the_rails():
    adc = Adc(12, 0.005)
    lsb = 0.01 / 4096
    v, rail = adc.read(0.0)
    assert v == 0.0 and not rail
    v, _ = adc.read(0.001)
    assert abs(v - 0.001) <= lsb / 2
    assert adc.read(0.006)[1] and adc.read(-0.006)[1]
    assert adc.read(float("nan"))[1]


def test_pwm_duty_resolution_is_one_timer_count():
    pwm = Pwm(80e6, 20e3)
    assert pwm.counts == 4000
    assert pwm.quantise(0.12345) == pytest.approx(round(0.12345 * 4000) / 4000)
    assert pwm.quantise(1.7) == 1.0 and pwm.quantise(-3) == -1.0
