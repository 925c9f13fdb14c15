"""Fixed-priority scheduler: response-time analysis, exact schedule, refusal with the numbers."""

import pytest

from dbc.errors import ConfigError
from firmware_sim.config import load_firmware_config
from firmware_sim.mcu import Mcu
from firmware_sim.scheduler import (
    StaticSchedule,
    TaskTiming,
    check_schedulable,
    response_times,
    simulate,
    utilisation,
)

# Textbook set (C, T) = (1, 4), (2, 6), (3, 12), in kilocycles. By hand:
# R1 = 1; R2 = 2 + ceil(3/4)*1 = 3; R3: 6 -> 7 -> 9 -> 10 -> 10.
SET = [
    TaskTiming("a", 4000, 0, 1, 1000),
    TaskTiming("b", 6000, 0, 2, 2000),
    TaskTiming("c", 12000, 0, 3, 3000),
]


def test_rta_matches_hand_computation():
    assert response_times(SET) == {"a": 1000, "b": 3000, "c": 10000}
    assert utilisation(SET) == pytest.approx(1 / 4 + 1 / 3 + 1 / 4)


def test_simulated_worst_response_equals_rta_at_the_critical_instant():
    sched = StaticSchedule(SET, 1e6)
    assert [sched.response_of(i) for i in range(3)] == [1000, 3000, 10000]


def test_schedule_preempts_and_is_exact():
    jobs = simulate(SET, 12000)
    first_c = next(j for j in jobs if j[0] == 2 and j[1] == 0)
    # c starts at 3000 (after a and b), is preempted by a at 4000 and b at 6000, a at 8000
    assert first_c[3] == 3000 and first_c[4] == 10000


def test_offsets_shorten_the_response():
    shifted = [SET[0], TaskTiming("b", 6000, 1000, 2, 2000), SET[2]]
    sched = StaticSchedule(shifted, 1e6)
    first_b = next(j for j in simulate(shifted, 12000) if j[0] == 1 and j[1] == 0)
    assert first_b[4] - first_b[2] == 2000  # released after a finished: no interference
    assert sched.response_of(1) == 3000  # its job at 7000 is preempted by a at 8000
    assert sched.response_of(2) <= 10000  # never worse than the RTA bound


def test_events_replay_the_hyperperiod_forever():
    sched = StaticSchedule(SET, 1e6)
    ev = sched.events()
    seen = [next(ev) for _ in range(200)]
    times = [e[0] for e in seen]
    assert times == sorted(times)
    starts_a = [e for e in seen if e[2] == 0 and e[1] == 1]
    assert [e[3] for e in starts_a[:6]] == list(range(6))
    assert starts_a[5][0] == pytest.approx(5 * 4e-3)


def test_utilisation_above_one_refused_with_the_numbers():
    bad = [TaskTiming("x", 4000, 0, 1, 3000), TaskTiming("y", 6000, 0, 2, 3000)]
    with pytest.raises(ConfigError, match=r"utilisation 1\.250 > 1") as exc:
        check_schedulable(bad, 1e6)
    assert "x: C=3000.0 us T=4000.0 us" in str(exc.value)


def test_deadline_miss_refused_even_with_utilisation_one():
    bad = [TaskTiming("x", 4000, 0, 1, 2000), TaskTiming("y", 6000, 0, 2, 3000)]
    with pytest.raises(ConfigError, match="deadline missed by y"):
        check_schedulable(bad, 1e6)


def test_default_firmware_task_set_is_schedulable_and_reported():
    cfg = load_firmware_config()
    mcu = Mcu(cfg, {})
    rep = mcu.task_report(1.0)
    assert 0.05 < mcu.utilisation < 0.5
    for name, row in rep.items():
        assert row["worst_response_s"] <= row["rta_response_s"] + 1e-12, name
        assert row["rta_response_s"] <= row["period_s"], name
    # the LVDT loop runs right after the tick ISR: response = both costs
    assert rep["lvdt_loop"]["worst_response_s"] == pytest.approx((120 + 6000) / 80e6)


def test_overloaded_firmware_config_is_refused():
    with pytest.raises(ConfigError, match="not schedulable"):
        Mcu(load_firmware_config(overrides={"tasks": {"lvdt_loop": {"cycles": 79000}}}), {})
