"""ehpv effects: the catalogue with parameters, ranges and signatures."""

import json

from tools.cli import main

NAMES = {"delay", "deadband", "hysteresis", "pump_ripple", "leakage", "oil_temperature", "air",
         "steering_load", "sensor_offset", "sensor_gain"}  # fmt: skip


def test_effects_json(capsys):
    assert main(["effects", "--json"]) == 0
    cat = json.loads(capsys.readouterr().out)
    assert {e["name"] for e in cat} >= NAMES
    for e in cat:
        assert e["signature"] and e["parameters"]
        for p in e["parameters"]:
            assert set(p) == {"name", "unit", "min", "max"} and p["min"] < p["max"]


def test_effects_text(capsys):
    assert main(["effects"]) == 0
    assert "pump_ripple" in capsys.readouterr().out
