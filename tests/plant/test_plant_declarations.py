"""The layout and the parameter schema are generated from what the components and the effects
declare: one declaration per component module, every slot and key from exactly one of them."""

import pkgutil

import numpy as np
import pytest

from plant import components, layout, params
from plant.declare import Declaration
from plant.effects import CATALOGUE, Effect, EffectParam


def test_every_component_module_declares_itself_in_layout_order():
    found = {m.name for m in pkgutil.iter_modules(components.__path__)}
    assert found == set(components.names())
    decls = components.declarations()
    assert [d.name for d in decls] == list(components.names())
    assert all(isinstance(d, Declaration) for d in decls)


def test_a_component_outside_the_table_is_laid_out_after_it(monkeypatch):
    real = pkgutil.iter_modules

    def with_extra(path):
        yield from real(path)
        yield pkgutil.ModuleInfo(None, "accumulator", False)

    monkeypatch.setattr(pkgutil, "iter_modules", with_extra)
    assert components.names() == (*components.COMPONENTS, "accumulator")


def test_states_scales_and_rest_values_come_from_the_declarations():
    states = [s for d in layout.DECLARATIONS for s in d.states]
    assert tuple(s.name for s in states) == layout.STATE_NAMES
    assert np.array_equal(layout.STATE_SCALE, [s.scale for s in states])
    assert np.array_equal(layout.STATE_REST, [s.rest for s in states])
    # the effect's state is the effect's own, after the components'
    assert layout.STATE_NAMES[-1] == "priority_oscillation_phase"
    assert CATALOGUE["priority_instability"].states[0].name == "priority_oscillation_phase"


def test_every_output_is_declared_once():
    declared = [s.name for d in layout.DECLARATIONS for s in d.outputs]
    assert sorted(declared) == sorted(layout.OUTPUT_NAMES)
    assert layout.VECTOR_NAMES[:-1] == layout.OUTPUT_NAMES[: layout.N_VECTOR_OUTPUTS]


def test_schema_is_the_declared_parameters_each_once():
    keys = [p.key for d in layout.DECLARATIONS for p in d.params]
    assert keys == [e.key for e in params.SCHEMA]
    assert len(set(keys)) == len(keys)


def test_effect_keys_come_from_the_catalogue_only():
    expected = {}
    for eff in CATALOGUE.values():
        for p in eff.params:
            for ch in eff.channels or (None,):
                expected[p.key.format(channel=ch)] = p
    schema = {e.key: e for e in params.SCHEMA if e.key.startswith("effects.")}
    assert set(schema) == set(expected)
    for key, p in expected.items():
        e = schema[key]
        assert e.default == p.default and e.lo <= p.min <= p.max <= e.hi, key
    # a channel effect takes the unit of its channel
    assert schema["effects.sensor_offset_pressure_a"].unit == "bar"
    assert schema["effects.sensor_offset_flow_b"].unit == "L/min"
    assert schema["effects.sensor_offset_flow_b"].hi == 20.0


def test_an_effect_without_a_screening_rule_is_refused():
    with pytest.raises(TypeError, match="screening rule"):
        Effect("toy", "meaning", "signature", (EffectParam("x", "-", 0, 1, 0, "effects.x"),))


def test_every_effect_screens_a_signature_table():
    chans = ("spool_position", "pressure_a", "pressure_b", "flow_a", "flow_b")
    chans += ("wheel_angle_left", "wheel_angle_right")
    rng = np.random.default_rng(0)
    keys = (
        "lag_ms",
        "order_prominence",
        "spectral_peak_hz",
        "engine_order_hz",
        "peak_to_order_ratio",
        "band_prominence",
        "band_peak_spread_hz",
        "band_peak_hz",
        "band_peak_engine_speed_span",
        "gain_small",
        "gain_large",
        "direction_offset",
        "noise",
        "corr_pressure_diff",
        "corr_pressure",
        "corr_temperature",
        "corr_angle",
        "excess_ratio",
        "sensor_explained",
        "sensor_offset",
        "sensor_gain_error",
        "lag_like_explained",
        "lag_like_tau_ms",
        "trend_explained",
        "trend_drift",
        "hum_prominence",
        "hum_peak_hz",
    )
    # every number a signature can hold, finite (a hum prominence above 1: a peak at all)
    sig = {c: {k: float(abs(rng.normal())) + 1.5 for k in keys} for c in chans}
    for eff in CATALOGUE.values():
        for ch in eff.channels or (None,):
            score, evidence = eff.screen(sig, ch)
            assert np.isfinite(score) and score != 0.0 and evidence, eff.name
