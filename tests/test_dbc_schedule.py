"""The message schedule: cycles from the DBC, phases from one table, read by every sender."""

import pytest

from dbc import load_database
from dbc.errors import ConfigError
from dbc.schedule import PHASE_MS, slot, timetable


def test_every_phase_is_inside_its_dbc_cycle():
    for name, phase_ms in PHASE_MS.items():
        s = slot(name)
        assert s.cycle == load_database(s.bus).message(name).cycle
        assert 0 <= phase_ms < s.cycle * 1e3, name


def test_steps_in_a_sender_period():
    assert slot("WheelAngleRight").steps(1e-3) == (10, 6)
    assert slot("CutoffCommand").steps(5e-3) == (2, 1)  # every second cut-off job from the 2nd
    assert slot("DM1").steps(0.1) == (10, 9)
    with pytest.raises(ConfigError, match="not a whole number"):
        slot("EEC1").steps(3e-3)


def test_message_without_cycle_or_phase_is_refused():
    with pytest.raises(ConfigError, match="no phase"):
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
