"""Scenario files: every shipped one loads; every bad input names itself in one ConfigError."""

import math

import pytest

from dbc.errors import ConfigError
from plant.paper_matrix import CLOSED_LOOP
from tools.cosim.scenario import SCENARIO_DIR, load_scenario, paper_case, scenario_from_dict

BASE = {
    "scenario": {"name": "t", "duration_s": 5.0},
    "steering": {"mode": "ramp", "target_deg": 16.0, "rate_rad_s": 0.16, "direction": "left"},
}


def _with(**sections):
    d = {k: dict(v) for k, v in BASE.items()}
    for k, v in sections.items():
        d[k] = v
    return d


@pytest.mark.parametrize("path", sorted(SCENARIO_DIR.glob("*.toml")), ids=lambda p: p.stem)
def test_every_shipped_scenario_loads(path):
    sc = load_scenario(path)
    assert sc.name == path.stem
    assert sc.duration > 0


def test_ab_line_scenario_is_the_issue_case():
    sc = load_scenario("ab_line")
    assert sc.speed == 2.5
    assert sc.gnss["noise_m"] == 0.02
    assert abs(sc.path.cross_track(sc.start_x, sc.start_y)) == pytest.approx(1.0)
    assert sc.start_heading == pytest.approx(0.0)  # compass 90 deg = east


def test_units_are_converted_to_si():
    sc = scenario_from_dict(_with(tractor={"engine_rpm": 1400, "oil_temp_c": 40}))
    assert sc.engine_speed == pytest.approx(1400 * math.pi / 30)
    assert sc.oil_temp == pytest.approx(313.15)
    assert sc.target_angle == pytest.approx(math.radians(16.0))


def test_paper_case_right_is_negative():
    sc = paper_case(900, 0.26, 54.0, "right")
    assert sc.target_angle == pytest.approx(-math.radians(54.0))
    assert sc.duration > math.radians(54) / 0.26


RAMP = {"mode": "ramp", "target_deg": 16.0, "rate_rad_s": 0.16, "direction": "left"}


def test_a_ramp_given_its_hold_lasts_the_wait_the_ramp_and_the_hold():
    sc = scenario_from_dict(
        {"scenario": {"name": "h"}, "steering": {**RAMP, "engage_s": 0.3, "hold_s": 2.0}}
    )
    assert sc.duration == pytest.approx(0.3 + math.radians(16.0) / 0.16 + 2.0, abs=1e-12)
    assert "hold_s" not in sc.ramp  # the duration carries it: one fact, one place
    # the paper case's hold is the paper matrix's, to the last bit
    for rpm, rate, target, side in [(900, 0.16, 16.0, "left"), (2200, 0.26, 54.0, "right")]:
        assert paper_case(rpm, rate, target, side).duration == CLOSED_LOOP.duration(target, rate)
    # the shipped paper scenarios carry the same duration, rounded to 10 ms
    for name, (rate, target) in {
        "paper_900_016_left": (0.16, 16.0),
        "paper_1400_021_left": (0.21, 38.0),
        "paper_2200_026_right": (0.26, 54.0),
    }.items():
        assert load_scenario(name).duration == pytest.approx(
            CLOSED_LOOP.duration(target, rate), abs=0.005
        )


def test_the_hold_is_the_end_of_the_run(tmp_path):
    """The runner holds the target for hold_s after the ramp: the trace ends there, at the
    target."""
    from tools.cosim.engine import run_scenario

    f = tmp_path / "hold.toml"
    f.write_text(
        '[scenario]\nname = "hold"\n[steering]\nmode = "ramp"\nengage_s = 0.2\n'
        'target_deg = 4.0\nrate_rad_s = 0.2\ndirection = "right"\nhold_s = 0.5\n'
    )
    sc = load_scenario(f)
    ramp_end = 0.2 + math.radians(4.0) / 0.2
    assert sc.duration == pytest.approx(ramp_end + 0.5, abs=1e-12)
    tr = run_scenario(sc).trace
    t = tr["t"]
    assert t[-1] == pytest.approx(sc.duration, abs=2e-3)
    axle = 0.5 * (tr["wheel_angle_left"] + tr["wheel_angle_right"])
    held = t >= ramp_end + 0.3  # the last 0.2 s of the hold, after the in-position settling
    assert held.sum() > 100
    assert math.degrees(float(axle[held].mean())) == pytest.approx(-4.0, abs=0.5)


@pytest.mark.parametrize(
    ("data", "words"),
    [
        (
            {"scenario": {"name": "x", "duration_s": 5.0}, "steering": {**RAMP, "hold_s": 1.0}},
            ["scenario.duration_s", "steering.hold_s", "both given"],
        ),
        ({"scenario": {"name": "x"}, "steering": RAMP}, ["scenario.duration_s", "hold_s"]),
        (
            {"scenario": {"name": "x"}, "steering": {"mode": "idle", "hold_s": 1.0}},
            ["steering.hold_s", "not used by mode 'idle'"],
        ),
        (
            {"scenario": {"name": "x"}, "steering": {**RAMP, "engage_s": 7000.0, "hold_s": 600}},
            ["steering.hold_s", "7200"],
        ),
        (_with(tractor={"engine_rmp": 900}), ["tractor.engine_rmp", "unknown"]),
        (_with(bogus={}), ["[bogus]", "unknown"]),
        ({"scenario": {"name": "x"}, "steering": {"mode": "idle"}}, ["scenario.duration_s"]),
        ({"scenario": {"name": "x", "duration_s": 1.0}}, ["[steering]"]),
        (_with(tractor={"engine_rpm": -5}), ["tractor.engine_rpm", "-5"]),
        (_with(tractor={"engine_rpm": "fast"}), ["tractor.engine_rpm", "number"]),
        (
            _with(
                steering={"mode": "ramp", "target_deg": 70, "rate_rad_s": 0.2, "direction": "up"}
            ),
            ["steering.target_deg"],
        ),
        (
            _with(steering={"mode": "ramp", "target_deg": 7, "rate_rad_s": 0.2, "direction": "up"}),
            ["steering.direction", "left"],
        ),
        (_with(steering={"mode": "warp"}), ["steering.mode"]),
        (
            _with(steering={"mode": "path", "path": "ab_line", "a_m": [0, 0]}),
            ["steering.b_m"],
        ),
        (
            _with(steering={"mode": "path", "path": "circle", "centre_m": [0, 0], "radius_m": 30}),
            ["speed_m_s"],
        ),
        (
            _with(
                steering={
                    "mode": "ramp",
                    "target_deg": 7,
                    "rate_rad_s": 0.2,
                    "direction": "left",
                    "radius_m": 3,
                }
            ),
            ["steering.radius_m", "not used"],
        ),
        (_with(fault=[{"kind": "meteor", "at_s": 1.0}]), ["fault[0].kind", "meteor"]),
        (_with(fault=[{"kind": "watchdog"}]), ["fault[0].at_s"]),
        (_with(fault=[{"kind": "watchdog", "at_s": 9.0}]), ["fault[0].at_s", "duration_s"]),
        (
            _with(fault=[{"kind": "sensor_timeout", "at_s": 1.0, "message": "Radar"}]),
            ["fault[0].message", "Radar"],
        ),
        (
            _with(fault=[{"kind": "watchdog", "at_s": 1.0, "side": "left"}]),
            ["fault[0].side", "unknown"],
        ),
        (_with(fault=[{"kind": "stale_guidance", "at_s": 1.0}]), ["guidance"]),
        (_with(plant={"params": "no/such/file.toml"}), ["no/such/file.toml", "not found"]),
        (_with(plant={"overrides": {"pump.nope": 1.0}}), ["[plant]", "pump.nope"]),
        (
            _with(plant={"overrides": {"pump.displacement": -3.0}}),
            ["[plant]", "pump.displacement"],
        ),
        (
            _with(firmware={"overrides": {"steering_angle_loop": {"kq": 1.0}}}),
            ["[firmware]", "kq"],
        ),
        (
            _with(firmware={"overrides": {"steering_angle_loop": {"kp": -1.0}}}),
            ["[firmware]", "kp"],
        ),
    ],
)
def test_bad_input_names_the_key(data, words):
    with pytest.raises(ConfigError) as exc:
        scenario_from_dict(data, source="bad.toml")
    msg = str(exc.value)
    assert "\n" not in msg
    for w in words:
        assert w in msg, msg


def test_missing_file_and_bad_toml(tmp_path):
    with pytest.raises(ConfigError, match="not found"):
        load_scenario(tmp_path / "nope.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[scenario\nname = 1")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_scenario(bad)


def test_cli_reports_bad_scenario_in_one_line(tmp_path, capsys):
    from tools.cli import main

    bad = tmp_path / "bad.toml"
    bad.write_text('[scenario]\nname = "x"\nduration_s = 1.0\n[steering]\nmode = "idle"\nfoo = 1\n')
    pytest.importorskip("tools.cosim.run_metrics")
    assert main(["run", str(bad)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "steering.foo" in err[0]
