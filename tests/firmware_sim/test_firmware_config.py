"""Bad firmware configuration: one ConfigError naming the key; nothing half-configured."""

import pytest

from dbc.errors import ConfigError
from firmware_sim.config import DEFAULT_PATH, load_firmware_config, read_config_dict
from firmware_sim.node import FirmwareNode


def test_default_loads():
    cfg = load_firmware_config()
    assert cfg.tasks["lvdt_loop"].period_s == 1e-3
    assert cfg.vehicle.track_m == 1.68


@pytest.mark.parametrize(
    ("overrides", "match"),
    [
        ({"mcu": {"clock_mhz": 80}}, r"unknown key 'mcu\.clock_mhz'"),
        ({"tasks": {"lvdt_loop": {"period_s": -1.0}}}, r"tasks\.lvdt_loop\.period_s = -1\.0"),
        ({"tasks": {"lvdt_loop": {"cycles": 1.5}}}, r"tasks\.lvdt_loop\.cycles must be an int"),
        ({"tasks": {"lvdt_loop": {"period_s": 0.00105}}}, "not a multiple of mcu.tick_s"),
        (
            {"tasks": {"lvdt_loop": {"priority": 3}}},
            r"priority = 3 is already used by tasks\.lvdt_loop",
        ),
        ({"tasks": {"gps_target": {"offset_s": 0.02}}}, "must be less than its period_s"),
        ({"guidance": {"mode": "autopilot"}}, r"guidance\.mode = 'autopilot', expected one of"),
        ({"guidance": {"path": {"points_deg": [[37.0, 127.0]]}}}, "needs at least 2"),
        ({"guidance": {"path": {"points_deg": [[97.0, 1.0], [1.0, 1.0]]}}}, "not a \\[lat, lon\\]"),
        ({"guidance": {"test_ramp": {"target_deg": 60.0}}}, "exceeds vehicle.max_angle_deg"),
        ({"mcu": {"watchdog_timeout_s": 0.005}}, "must exceed tasks.background.period_s"),
        ({"sasa_filter": {"gate_nis": "high"}}, r"sasa_filter\.gate_nis must be a number"),
        ({"can": {"tractor": {"rx_messages": "EEC1"}}}, "must be a list"),
        ({"cutoff_logic": {"tracking_limit": 2.0}}, r"out of range \[0\.0, 1\.0\]"),
    ],
)
def test_bad_values_name_the_key(overrides, match):
    with pytest.raises(ConfigError, match=match):
        load_firmware_config(overrides=overrides)


def test_missing_field_in_a_file(tmp_path):
    text = DEFAULT_PATH.read_text().replace("track_m = 1.68", "")
    p = tmp_path / "fw.toml"
    p.write_text(text)
    with pytest.raises(ConfigError, match=r"missing field 'vehicle\.track_m'"):
        load_firmware_config(p)


def test_missing_task_and_unknown_task(tmp_path):
    data = read_config_dict()
    text = DEFAULT_PATH.read_text()
    start = text.index("[tasks.status_tx]")
    end = text.index("[tasks.background]")
    p = tmp_path / "fw.toml"
    p.write_text(text[:start] + text[end:])
    with pytest.raises(ConfigError, match=r"missing field 'tasks\.status_tx'"):
        load_firmware_config(p)
    p.write_text(text + "\n[tasks.logger]\nperiod_s=0.1\noffset_s=0.0\npriority=9\ncycles=1\n")
    with pytest.raises(ConfigError, match=r"unknown key 'tasks\.logger'"):
        load_firmware_config(p)
    assert "tasks" in data


def test_file_errors(tmp_path):
    with pytest.raises(ConfigError, match="not found"):
        load_firmware_config(tmp_path / "nope.toml")
    p = tmp_path / "bad.toml"
    p.write_text("[mcu\nclock_hz = 1")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_firmware_config(p)


def test_unschedulable_task_set_refused_by_the_node_with_numbers():
    cfg = load_firmware_config(
        overrides={"tasks": {"gps_target": {"cycles": 700000}, "background": {"cycles": 200000}}}
    )
    with pytest.raises(ConfigError, match=r"not schedulable.*U = 1\.\d+.*gps_target: C=8750\.0 us"):
        FirmwareNode(cfg)


def test_unknown_rx_message_is_a_config_error():
    cfg = load_firmware_config(overrides={"can": {"tractor": {"rx_messages": ["EEC9"]}}})
    with pytest.raises(ConfigError, match="EEC9"):
        FirmwareNode(cfg)
