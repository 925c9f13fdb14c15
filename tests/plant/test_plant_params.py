"""Plant parameter file: every entry has unit and source; bad files end in one ConfigError."""

import re
import tomllib

import pytest

from dbc.errors import ConfigError
from plant.params import DEFAULT_PATH, SCHEMA, load_params
from tools.cli import main


@pytest.fixture(scope="module")
def text():
    return DEFAULT_PATH.read_text()


def test_default_file_loads_and_cites_every_value(text):
    p = load_params()
    doc = tomllib.loads(text)
    for section, table in doc.items():
        for name, item in table.items():
            assert item["source"].strip(), f"{section}.{name} has no source"
            assert item["unit"]
    required = [e.key for e in SCHEMA if e.default is None]
    assert all(k in p.values for k in required)
    assert p["pump.displacement"] == pytest.approx(21e-6)
    assert p["linkage.track_width"] == pytest.approx(1.68)


def test_calibrated_values_name_the_figure(text):
    calibrated = [x for x in text.splitlines() if "calibrated" in x and not x.startswith("#")]
    assert calibrated and all(re.search(r"Fig\. \d|field power", x) for x in calibrated)


def _write(tmp_path, text):
    f = tmp_path / "plant.toml"
    f.write_text(text)
    return f


@pytest.mark.parametrize(
    ("edit", "needle"),
    [
        (lambda s: s.replace("displacement = { value = 21.0", "displacement = { value = -3.0"),
         "'pump.displacement' = -3 cm^3/rev: expected 1 to 200 cm^3/rev"),
        (lambda s: s.replace('unit = "cm^3/rev", source = "paper: steering', 'unit = "L", '
                             'source = "paper: steering'), "unit 'L': expected 'cm^3/rev'"),
        (lambda s: s.replace("[pump]\n", "[pump]\nturbo = { value = 1, unit = \"-\", "
                             "source = \"x\" }\n"), "unknown parameter 'pump.turbo'"),
        (lambda s: "\n".join(x for x in s.splitlines() if not x.startswith("bore =")),
         "missing parameter 'cylinder.bore'"),
        (lambda s: s.replace("[oil]", "[oil"), "not valid TOML"),
        (lambda s: s.replace("bore = { value = 70.0", "bore = { value = \"wide\""),
         "'cylinder.bore' = 'wide': expected a number in mm"),
        (lambda s: s.replace("rod = { value = 35.0", "rod = { value = 80.0"),
         "'cylinder.rod' = 80 mm: expected less than cylinder.bore"),
    ],
)  # fmt: skip
def test_bad_file_names_key_value_expected(tmp_path, text, edit, needle):
    f = _write(tmp_path, edit(text))
    with pytest.raises(ConfigError) as exc:
        load_params(f)
    assert needle in str(exc.value)
    assert "\n" not in str(exc.value)


def test_missing_file_and_bad_override(tmp_path):
    with pytest.raises(ConfigError, match="cannot read"):
        load_params(tmp_path / "nope.toml")
    with pytest.raises(ConfigError, match=re.escape("'ehpv.stroke' = 40 mm: expected 1 to 10 mm")):
        load_params(overrides={"ehpv.stroke": 40.0})
    with pytest.raises(ConfigError, match=re.escape("unknown plant parameter 'ehpv.strok'")):
        load_params(overrides={"ehpv.strok": 4.0})


def test_cli_prints_one_line_and_exits_2(tmp_path, text, capsys):
    f = _write(tmp_path, text.replace("stroke = { value = 4.0", "stroke = { value = 0.0"))
    assert main(["step", "--params", str(f), "--json"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "'ehpv.stroke' = 0 mm" in err
