"""The process-wide replay memory: a recurring replay is computed once, keyed by what
determines it (parameters, inputs, phases), and equals the replay computed afresh."""

from __future__ import annotations

import numpy as np

from tests.helpers import synthetic_run
from tools.diagnosis.engine import NONE
from tools.diagnosis.replay import PlantReplay
from tools.diagnosis.replay_cache import REPLAYS, ReplayCache, digest


def test_lru_budget_and_a_fresh_dict_each_time():
    cache = ReplayCache(budget=3 * 800)  # three entries of 100 float64
    calls = []

    def make(k):
        def f():
            calls.append(k)
            return {"x": np.full(100, float(k))}

        return f

    for k in range(4):
        cache.get((k,), make(k))
    assert cache.held == 3 * 800 and calls == [0, 1, 2, 3]
    a = cache.get((3,), make(3))
    a["x"] = np.zeros(1)  # a caller replacing a channel does not change the entry
    assert cache.get((3,), make(3))["x"][0] == 3.0 and calls == [0, 1, 2, 3]
    cache.get((0,), make(0))  # the oldest went first: made again
    assert calls == [0, 1, 2, 3, 0]
    assert digest([np.arange(3.0)]) != digest([np.arange(3.0).reshape(3, 1)])


def test_base_replay_is_shared_by_records_with_the_same_inputs_only():
    REPLAYS.clear()
    run = synthetic_run(n=600)
    fresh = PlantReplay().simulate(run, NONE, {})
    hits = REPLAYS.hits
    other = run.copy()
    other.data["pressure_a"] = other.data["pressure_a"] + 1e5  # a measured channel only
    again = PlantReplay().simulate(other, NONE, {})  # a new replay object, the same inputs
    assert REPLAYS.hits == hits + 1
    for c in fresh:
        assert np.array_equal(fresh[c], again[c]), c
    changed = run.copy()
    changed.data["spool_command"] = 1.1 * changed.data["spool_command"]
    moved = PlantReplay().simulate(changed, NONE, {})
    assert REPLAYS.hits == hits + 1  # an input changed: replayed
    assert not np.array_equal(moved["flow_a"], fresh["flow_a"])
