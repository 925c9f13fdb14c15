"""The channel schema: names, units and the one place where file units become SI."""

import numpy as np
import pytest

from dbc.errors import DataError
from tools.data import channels as ch


def test_schema_has_the_issue_channels():
    assert ch.CHANNEL_NAMES == (
        "time", "engine_speed", "oil_temp", "spool_command", "cutoff_open", "spool_position",
        "pressure_a", "pressure_b", "flow_a", "flow_b", "wheel_angle_left", "wheel_angle_right",
        "hydraulic_power",
    )  # fmt: skip
    assert set(ch.INPUT_CHANNELS) == {"engine_speed", "oil_temp", "spool_command", "cutoff_open"}
    assert ch.OPTIONAL_CHANNELS == ("cutoff_open",)  # a record without it: open throughout


@pytest.mark.parametrize(
    "name,value,si",
    [
        ("engine_speed", 60.0, 2 * np.pi),
        ("oil_temp", 40.0, 313.15),
        ("spool_command", 4.0, 4e-3),
        ("pressure_a", 100.0, 1e7),
        ("flow_a", 60.0, 1e-3),
        ("wheel_angle_left", 180.0, np.pi),
        ("hydraulic_power", 5.0, 5.0),
    ],
)
def test_round_trip_conversion(name, value, si):
    assert ch.to_si(name, value) == pytest.approx(si)
    assert ch.from_si(name, ch.to_si(name, value)) == pytest.approx(value)


def test_unit_aliases_and_wrong_unit():
    ch.check_unit("flow_a", "l/min", "f.csv")
    ch.check_unit("oil_temp", "°C", "f.csv")
    with pytest.raises(DataError, match=r"f\.csv.*'pressure_a'.*'psi'.*'bar'"):
        ch.check_unit("pressure_a", "psi", "f.csv")


def test_hydraulic_power_is_eq1():
    # 100 bar, 10 L/min, eta 0.9 -> 100 * 10 / (600 * 0.9) kW
    p = ch.to_si("pressure_a", 100.0)
    q = ch.to_si("flow_a", 10.0)
    w = ch.hydraulic_power(p, 2e5, q, -q)
    assert w == pytest.approx(100 * 10 / (600 * 0.9) * 1000)
