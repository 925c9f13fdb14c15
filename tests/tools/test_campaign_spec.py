"""Campaign files: a strict schema with one-line errors; a run's samples depend on (seed, run)."""

import math
import tomllib

import numpy as np
import pytest

from dbc.errors import ConfigError
from tests.helpers import BASE
from tools.campaign.scenario_file import scenario_toml
from tools.campaign.spec import campaign_from_dict, run_seeds, sample
from tools.cosim.scenario import scenario_from_dict


def _doc(**over):
    d = {
        "campaign": {"name": "t", "scenarios": ["base.toml"], "runs": 8, "seed": 7},
        "vary": [
            {"target": "tractor.oil_temp_c", "dist": "uniform", "low": 0.0, "high": 80.0},
            {
                "target": "effect.leakage.coefficient",
                "dist": "normal",
                "mean": 1.0,
                "std": 0.5,
                "low": 0.0,
                "high": 3.0,
            },
            {
                "target": "fault",
                "dist": "choice",
                "values": [{"kind": "none"}, {"kind": "sensor_timeout", "message": "LVDT"}],
            },
            {"target": "fault.at_s", "dist": "uniform", "low": 0.6, "high": 1.0},
        ],
        "requirement": [{"name": "angle", "metric": "angle_error_deg", "max": 0.5}],
    }
    for k, v in over.items():
        d[k] = v
    return d


@pytest.fixture
def here(tmp_path):
    (tmp_path / "base.toml").write_text(BASE)
    return tmp_path


def _load(here, doc, runs=None):
    return campaign_from_dict(doc, "camp.toml", here, runs)


def test_sample_depends_on_seed_and_run_only(here):
    camp = _load(here, _doc())
    docs = [sample(camp, i) for i in (3, 0, 3)]
    assert docs[0] == docs[2]
    assert docs[0] != docs[1]
    # the plant and GNSS seeds are the run's SeedSequence child, as documented
    ss = np.random.SeedSequence(7, spawn_key=(3,))
    assert list(ss.spawn(2)[0].generate_state(2)) == [docs[0][1]["seed"], docs[0][1]["gnss_seed"]]
    assert run_seeds(camp, 3)[:2] == (docs[0][1]["seed"], docs[0][1]["gnss_seed"])
    # a larger run count leaves the first runs as they were
    more = _load(here, _doc(), runs=50)
    assert sample(more, 3) == docs[0]


def test_samples_follow_their_distributions(here):
    camp = _load(here, _doc())
    rows = [sample(camp, i)[1] for i in range(400)]
    oil = np.array([r["tractor.oil_temp_c"] for r in rows])
    leak = np.array([r["effect.leakage.coefficient"] for r in rows])
    assert oil.min() >= 0.0 and oil.max() < 80.0 and abs(oil.mean() - 40.0) < 4.0
    assert leak.min() >= 0.0 and leak.max() <= 3.0 and abs(np.median(leak) - 1.0) < 0.1
    faults = {r["fault"] for r in rows}
    assert faults == {"none", "sensor_timeout(message=LVDT)"}


def test_sampled_document_is_a_valid_scenario_and_round_trips_through_toml(here):
    camp = _load(here, _doc())
    for i in range(8):
        doc, row = sample(camp, i)
        sc = scenario_from_dict(doc)
        assert sc.oil_temp == pytest.approx(row["tractor.oil_temp_c"] + 273.15)
        assert sc.plant_overrides == {"effects.leakage": row["effect.leakage.coefficient"]}
        assert (len(sc.faults) == 1) == (row["fault"] != "none")
        assert tomllib.loads(scenario_toml(doc, "a\nb")) == doc  # floats exactly


@pytest.mark.parametrize(
    ("change", "words"),
    [
        ({"bogus": {}}, ["[bogus]", "unknown"]),
        ({"campaign": {"name": "t", "scenarios": ["base.toml"], "seed": 1}}, ["campaign.runs"]),
        (
            {"campaign": {"name": "t", "scenarios": ["nope.toml"], "runs": 1, "seed": 1}},
            ["campaign.scenarios[0]", "not found"],
        ),
        ({"requirement": []}, ["at least one [[requirement]]"]),
        (
            {"requirement": [{"name": "a", "metric": "speediness", "max": 1.0}]},
            ["requirement[0].metric", "expected one of"],
        ),
        (
            {"requirement": [{"name": "a", "metric": "xte_rms_m", "max": 1.0, "min": 0.0}]},
            ["requirement[0]", "exactly one of max or min"],
        ),
        (
            {"vary": [{"target": "tractor.oil_temp_c", "dist": "uniform", "low": 0.0}]},
            ["vary[0].high", "missing"],
        ),
        (
            {"vary": [{"target": "tractor.oil_temp_c", "dist": "beta", "low": 0, "high": 1}]},
            ["vary[0].dist", "uniform, normal, choice"],
        ),
        (
            {"vary": [{"target": "tractor.oil_temp_c", "dist": "uniform", "low": 0, "high": 500}]},
            ["vary[0]", "tractor.oil_temp_c", "-30.0 to 120.0"],
        ),
        (
            {"vary": [{"target": "plant.oil.bogus", "dist": "uniform", "low": 0, "high": 1}]},
            ["vary[0].target", "unknown plant parameter"],
        ),
        (
            {
                "vary": [
                    {"target": "plant.oil.air_fraction", "dist": "uniform", "low": 0, "high": 1}
                ]
            },
            ["vary[0]", "expected within 0 to 0.2"],
        ),
        (
            {"vary": [{"target": "effect.air.amount", "dist": "uniform", "low": 0, "high": 0.01}]},
            ["vary[0].target", "no parameter 'amount'", "fraction"],
        ),
        (
            {
                "vary": [
                    {
                        "target": "effect.sensor_offset.offset",
                        "dist": "uniform",
                        "low": 0,
                        "high": 1,
                    }
                ]
            },
            ["vary[0].channel", "pressure_a"],
        ),
        (
            {"vary": [{"target": "gnss.seed", "dist": "choice", "values": [1, 2]}]},
            ["vary[0].target", "seeds come from the campaign seed"],
        ),
        (
            {"vary": [{"target": "fault", "dist": "choice", "values": [{"kind": "meteor"}]}]},
            ["vary[0].values[0]", "kind"],
        ),
        (
            {"vary": [{"target": "fault", "dist": "choice", "values": [{"kind": "watchdog"}]}]},
            ["fault.at_s"],
        ),
        (
            {
                "vary": [
                    {"target": "fault", "dist": "choice", "values": [{"kind": "stale_guidance"}]},
                    {"target": "fault.at_s", "dist": "uniform", "low": 0.5, "high": 1.0},
                ]
            },
            ["sampled values", "stale_guidance needs steering.mode = 'guidance'"],
        ),
        (
            {"vary": [{"target": "steering.target_deg", "dist": "uniform", "low": 10, "high": 60}]},
            ["vary[0] steering.target_deg at its high", "0.0 to 54.0"],
        ),
        (
            {
                "vary": [
                    {
                        "target": "gnss.noise_m",
                        "dist": "normal",
                        "mean": 0.0,
                        "std": 0.01,
                        "low": 1.0,
                        "high": 2.0,
                    }
                ]
            },
            ["vary[0]", "normal"],
        ),
        (
            {
                "vary": [
                    {"target": "gnss.noise_m", "dist": "uniform", "low": 0.0, "high": 0.1},
                    {"target": "gnss.noise_m", "dist": "uniform", "low": 0.0, "high": 0.1},
                ]
            },
            ["vary name 'gnss.noise_m' appears twice"],
        ),
    ],
)
def test_bad_campaign_names_the_input_in_one_line(here, change, words):
    with pytest.raises(ConfigError) as exc:
        _load(here, _doc(**change))
    msg = str(exc.value)
    assert "\n" not in msg
    assert msg.startswith("camp.toml")
    for w in words:
        assert w in msg, (w, msg)


def test_normal_without_bounds_is_truncated_at_four_sigma(here):
    doc = _doc(vary=[{"target": "gnss.noise_m", "dist": "normal", "mean": 0.1, "std": 0.01}])
    camp = _load(here, doc)
    (v,) = camp.varies
    assert (v.low, v.high) == pytest.approx((0.06, 0.14))
    assert all(math.isfinite(sample(camp, i)[1]["gnss.noise_m"]) for i in range(20))
