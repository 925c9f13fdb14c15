"""The message schedule: cycles and phases from the DBC (GenMsgCycleTime, GenMsgStartDelayTime)."""

import pytest

from dbc import load_database
from dbc.database import BUS_NAMES
from dbc.errors import ConfigError
from dbc.schedule import slot, timetable


def _phased():
    return [
        (bus, m) for bus in BUS_NAMES for m in load_database(bus).messages if m.phase is not None
    ]


def test_every_phase_is_inside_its_dbc_cycle():
    phased = _phased()
    assert len(phased) >= 18  # every message a simulated node sends periodically
    for bus, m in phased:
        s = slot(m.name)
        assert (s.bus, s.cycle, s.phase) == (bus, m.cycle, m.phase)
        assert m.cycle is not None and 0.0 <= m.phase < m.cycle, m.name


def test_phases_are_the_documented_spread():
    # the plant's 10 ms tractor sensors at 1, 6, 3 and 8 ms of their cycle
    got = {
        n: round(slot(n).phase * 1e3) for n in ("WheelAngleLeft", "WheelAngleRight", "VDC2", "EEC1")
    }
    assert got == {"WheelAngleLeft": 1, "WheelAngleRight": 6, "VDC2": 3, "EEC1": 8}


def test_steps_in_a_sender_period():
    assert slot("WheelAngleRight").steps(1e-3) == (10, 6)
    assert slot("CutoffCommand").steps(5e-3) == (2, 1)  # every second cut-off job from the 2nd
    assert slot("DM1").steps(0.1) == (10, 9)
    with pytest.raises(ConfigError, match="not a whole number"):
        slot("EEC1").steps(3e-3)


def test_message_without_cycle_or_phase_is_refused():
    with pytest.raises(ConfigError, match="no GenMsgStartDelayTime"):
        slot("EHPV_SpoolStatus")
    with pytest.raises(ConfigError, match="in no DBC"):
        slot("NoSuchMessage")


def test_timetable_keeps_the_given_order_over_the_hyperperiod():
    table = timetable(("LVDT", "GNSSCogSogRapid", "WheelAngleLeft"), 1e-3)
    assert len(table) == 250
    assert table[0] == ("LVDT",)
    assert table[51] == ("LVDT", "WheelAngleLeft")
    assert table[50] == ("LVDT", "GNSSCogSogRapid")
    assert sum("WheelAngleLeft" in due for due in table) == 25
