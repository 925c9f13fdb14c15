"""tools.hil.rt_floor: the machine's timing floor, the scheduling it grants, and load on purpose."""

import os
import time

import pytest

from tools.hil import rt_floor


def test_floor_loop_reports_lateness_and_interval_deviation_of_every_wakeup():
    f = rt_floor.floor_loop(0.3, period_s=2e-3, work_s=30e-6, scheduling="test")
    assert f.wakeups + f.skipped == 150
    lat = f.lateness_ms
    assert 0.0 <= lat["p50"] <= lat["p99"] <= lat["max"]
    assert f.interval_dev_pct_p99 >= 0.0 and f.interval_dev_pct_max >= f.interval_dev_pct_p99
    assert f.as_dict()["scheduling"] == "test"


def test_a_late_start_begins_at_the_next_deadline_without_counting_skips():
    f = rt_floor.floor_loop(0.1, period_s=1e-3, start_at=time.time() - 0.05)
    # the 50 deadlines before the start are neither woken for nor counted as skipped
    assert 40 <= f.wakeups + f.skipped <= 51


def test_scheduling_says_what_was_granted_and_zero_asks_for_nothing():
    assert rt_floor.scheduling_for(0)["policy"] == "SCHED_OTHER"
    pid = os.fork()
    if pid == 0:  # in a child, so the test process keeps its own policy
        got = rt_floor.scheduling_for(-1, mlock=False)["policy"]
        ok = got.startswith(("SCHED_FIFO 20", "SCHED_OTHER"))
        os._exit(0 if ok else 1)
    _, status = os.waitpid(pid, 0)
    assert os.waitstatus_to_exitcode(status) == 0


def test_cpu_load_runs_n_busy_processes_and_stops_them():
    with rt_floor.CpuLoad(2) as load:
        procs = list(load.procs)
        assert len(procs) == 2 and all(p.poll() is None for p in procs)
    assert all(p.poll() is not None for p in procs)
    with pytest.raises(ValueError):
        rt_floor.CpuLoad(-1)
