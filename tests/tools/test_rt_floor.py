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


@pytest.fixture
def no_idle_request():
    rt_floor.release_cpu_idle()
    yield
    rt_floor.release_cpu_idle()


def test_idle_poll_request_writes_a_zero_bound_and_holds_it_until_released(
    tmp_path, no_idle_request
):
    dev, drv = tmp_path / "cpu_dma_latency", tmp_path / "current_driver"
    dev.write_bytes(b"")
    drv.write_text("haltpoll\n")
    got = rt_floor.hold_cpu_idle_poll(str(dev), str(drv))
    assert got == "poll (PM QoS 0 us, cpuidle haltpoll)"
    assert dev.read_bytes() == b"\0\0\0\0"  # a signed 32-bit bound of 0 us
    fd = rt_floor._idle_fd
    assert fd is not None and not os.get_inheritable(fd)  # children do not hold it
    assert rt_floor.hold_cpu_idle_poll(str(dev), str(drv)) == got  # one request a process
    assert dev.read_bytes() == b"\0\0\0\0"
    rt_floor.release_cpu_idle()
    assert rt_floor._idle_fd is None
    with pytest.raises(OSError):
        os.fstat(fd)  # closed: the kernel has ended the request


def test_idle_poll_says_why_it_was_not_granted(tmp_path, no_idle_request):
    drv = tmp_path / "current_driver"
    drv.write_text("haltpoll\n")
    got = rt_floor.hold_cpu_idle_poll(str(tmp_path / "missing"), str(drv))
    assert got.startswith("halt (PM QoS refused: ") and "missing" in got
    drv.write_text("none\n")
    dev = tmp_path / "dev"
    dev.write_bytes(b"")
    assert rt_floor.hold_cpu_idle_poll(str(dev), str(drv)).startswith("halt (no cpuidle driver")
    assert dev.read_bytes() == b"" and rt_floor._idle_fd is None
    assert rt_floor.scheduling_for(0)["cpu_idle"].startswith("halt (not requested")


def _idle_entries() -> dict[str, int]:
    """Entries into each idle state over all CPUs (cpuidle's ``usage`` counters), by name."""
    out: dict[str, int] = {}
    base = "/sys/devices/system/cpu"
    for cpu in os.listdir(base):
        d = os.path.join(base, cpu, "cpuidle")
        if not (cpu.startswith("cpu") and cpu[3:].isdigit() and os.path.isdir(d)):
            continue
        for st in os.listdir(d):
            with open(os.path.join(d, st, "name")) as f:
                name = f.read().strip()
            with open(os.path.join(d, st, "usage")) as f:
                out[name] = out.get(name, 0) + int(f.read())
    return out


def test_idle_cpus_poll_instead_of_halting_while_the_request_is_held(no_idle_request):
    # the kernel's own counters: with the request no CPU enters an idle state but POLL
    granted = rt_floor.hold_cpu_idle_poll()
    if not granted.startswith("poll"):
        pytest.skip(f"this machine does not grant it: {granted}")
    time.sleep(0.05)  # a CPU that was halted when the request came enters POLL next
    a = _idle_entries()
    time.sleep(0.5)
    b = _idle_entries()
    rt_floor.release_cpu_idle()
    entered = {n: b[n] - a.get(n, 0) for n in b}
    assert entered.get("POLL", 0) > 100, entered
    assert sum(v for n, v in entered.items() if n != "POLL") <= 2, entered
    time.sleep(0.05)
    c = _idle_entries()
    time.sleep(0.5)
    d = _idle_entries()
    after = {n: d[n] - c.get(n, 0) for n in d}
    assert sum(v for n, v in after.items() if n != "POLL") > 0, after  # released: halts again


def test_the_environment_can_keep_idle_cpus_halting(monkeypatch, no_idle_request):
    from dbc.errors import ConfigError

    monkeypatch.setenv("EHPV_CPU_IDLE", "halt")
    pid = os.fork()
    if pid == 0:  # the policy is taken in a child, so the test process keeps its own
        got = rt_floor.scheduling_for(-1, mlock=False)["cpu_idle"]
        ok = got == "halt (not requested: EHPV_CPU_IDLE=halt)" and rt_floor._idle_fd is None
        os._exit(0 if ok else 1)
    _, status = os.waitpid(pid, 0)
    assert os.waitstatus_to_exitcode(status) == 0
    monkeypatch.setenv("EHPV_CPU_IDLE", "sometimes")
    with pytest.raises(ConfigError, match="EHPV_CPU_IDLE='sometimes': expected 'poll' or 'halt'"):
        rt_floor.scheduling_for(-1, mlock=False)
    assert os.sched_getscheduler(0) != os.SCHED_FIFO  # refused before the policy was asked for
