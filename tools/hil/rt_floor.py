"""What this machine allows a 1 kHz loop: its scheduling, its timing floor, and load to test it.

Scheduling (:func:`best_scheduling`). A real-time node asks for the best policy the machine
grants, in this order: ``SCHED_FIFO`` at a fixed priority with ``mlockall`` (POSIX.1b; granted
to root or with ``CAP_SYS_NICE`` / ``RLIMIT_RTPRIO``), else ``SCHED_OTHER`` with a short EEVDF
slice request through ``sched_setattr(2)`` (``sched_runtime`` of a fair task, Linux 6.12 and
later: a 0.1 ms request gives its wake-ups an earlier virtual deadline than the default
3 ms slice of CPU-bound neighbours), else plain ``SCHED_OTHER``. The string it returns says
which was used, and goes into every report.

Idle CPUs (:func:`hold_cpu_idle_poll`). With a real-time policy a process also asks, through
PM QoS, that no CPU enter an idle state whose exit latency is above 0 us: the cpuidle governor
then keeps an idle CPU in its polling state instead of halting it, as ``cyclictest`` does by
default. On a virtual machine a halt is an exit to the host, and the step after it runs on a
CPU the host may have given away and from cold caches: here, after the 0.5 ms sleep of each
period, the plant's 1 ms Python work cost 1.2 to 2.3 times as much at p99 with halting CPUs as
with polling ones, and the wake-up lateness p99 twice as much (docs/realtime.md). The cost is
that both CPUs stay busy for the host while the run lasts; ``EHPV_CPU_IDLE=halt`` in the
environment asks for none. The report's ``cpu_idle`` says what was granted.

Floor (:func:`floor_loop`). No program wakes more punctually than the machine lets a bare loop
wake: a 1 kHz loop that sleeps (``select``, as the real-time runner waits) to each deadline
``start + k * period`` and does ``work_s`` (30 us) of arithmetic. Its figures, measured with the
same scheduling and load as the HIL and at the same time, are what the HIL's are judged by:

- ``lateness_ms`` p50/p99/max: wake-up minus deadline [wall ms];
- ``interval_dev_pct_p99``: p99 of ``|interval - period| / period`` in % between consecutive
  wake-ups (the best a periodic message could keep its period);
- ``skipped``: deadlines passed by a whole period before the loop woke.

``python3 -m tools.hil.rt_floor --duration 60 --start-at EPOCH --json`` runs the loop in its own
process; with ``--start-at -1`` it says ``ehpv-ready`` and reads the epoch from its standard
input, as the HIL's nodes do (the benchmark starts it before the nodes, so that it is loaded
when the run begins, and runs it at a phase of the period where neither node wakes).

Load (:class:`CpuLoad`). ``N`` CPU-bound processes at normal priority (a Python busy loop),
started for a measurement and stopped after it: the condition of a shared machine, made on
purpose.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import json
import math
import os
import platform
import select
import signal
import struct
import subprocess
import sys
import time
from dataclasses import asdict, dataclass
from typing import Any

import click
import numpy as np

from dbc.errors import ConfigError
from tools.data.outputs import write_text
from tools.hil.vcan_vm import in_vm

FIFO_PRIORITY = 20  # above every fair task, below threaded interrupt handlers (50)
EEVDF_SLICE_S = 0.1e-3  # shortest slice request Linux accepts
FLOOR_WORK_S = 30e-6
_SYS_SCHED_SETATTR = {"x86_64": 314, "aarch64": 274, "armv7l": 380, "riscv64": 274}


def _libc() -> ctypes.CDLL:
    return ctypes.CDLL(ctypes.util.find_library("c") or None, use_errno=True)


def _sched_setattr_slice(slice_s: float) -> str | None:
    """``sched_setattr`` of this thread: SCHED_OTHER with ``sched_runtime`` = the slice
    request [s]. None when granted, else why not."""
    nr = _SYS_SCHED_SETATTR.get(platform.machine())
    if nr is None:
        return f"no sched_setattr number for {platform.machine()}"
    # struct sched_attr, SCHED_ATTR_SIZE_VER0 (48 bytes): size, policy, flags, nice, priority,
    # runtime, deadline, period
    attr = struct.pack("=IIQiIQQQ", 48, 0, 0, 0, 0, int(slice_s * 1e9), 0, 0)
    buf = ctypes.create_string_buffer(attr, 48)
    libc = _libc()
    if libc.syscall(nr, 0, buf, 0) != 0:
        return os.strerror(ctypes.get_errno())
    return None


def lock_memory() -> str:
    """``mlockall(MCL_CURRENT | MCL_FUTURE)``: no page of this process is reclaimed or faulted
    in lazily during the loop (POSIX.1b real-time practice); what was granted, never raises."""
    try:
        libc = _libc()
        if libc.mlockall(1 | 2) != 0:  # MCL_CURRENT | MCL_FUTURE (Linux values)
            return f"not locked ({os.strerror(ctypes.get_errno())})"
        return "locked"
    except (OSError, AttributeError) as exc:
        return f"not locked ({exc})"


def best_scheduling(priority: int = FIFO_PRIORITY, *, mlock: bool = True) -> dict[str, Any]:
    """Ask for the best scheduling this machine grants (module docstring); what was used.

    ``{"policy": "SCHED_FIFO 20" | "SCHED_OTHER slice 0.1 ms" | "SCHED_OTHER", "memory":
    "locked" | "not locked (...)" | None, "refused": [reasons]}``; never raises.
    """
    refused = []
    if priority > 0:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
            return {
                "policy": f"SCHED_FIFO {priority}",
                "memory": lock_memory() if mlock else None,
                "refused": refused,
            }
        except (PermissionError, OSError, AttributeError) as exc:
            refused.append(f"SCHED_FIFO: {exc}")
    why = _sched_setattr_slice(EEVDF_SLICE_S)
    if why is None:
        policy = f"SCHED_OTHER slice {EEVDF_SLICE_S * 1e3:g} ms"
    else:
        refused.append(f"EEVDF slice: {why}")
        policy = "SCHED_OTHER"
    return {"policy": policy, "memory": lock_memory() if mlock else None, "refused": refused}


PM_QOS_DEVICE = "/dev/cpu_dma_latency"
#: ``EHPV_CPU_IDLE=halt`` keeps the real-time processes from asking idle CPUs to poll (a laptop on
#: battery, a host whose other guests need the CPU time): read by every process of a run, which
#: inherit it from the command. ``poll`` (or unset) asks where the machine grants it.
CPU_IDLE_ENV = "EHPV_CPU_IDLE"
CPUIDLE_DRIVER = "/sys/devices/system/cpu/cpuidle/current_driver"
_idle_fd: int | None = None  # the open PM QoS request of this process, if any


def hold_cpu_idle_poll(device: str = PM_QOS_DEVICE, driver: str = CPUIDLE_DRIVER) -> str:
    """Ask that no CPU enter an idle state with an exit latency above 0 us, for as long as this
    process lives or until :func:`release_cpu_idle`; what was granted, never raises.

    The PM QoS CPU latency request of user space (Linux Documentation/power/pm_qos_interface.rst):
    a signed 32-bit bound in us written to ``/dev/cpu_dma_latency``, in force while the file
    stays open, released by the kernel when it is closed (at exit too). With a bound of 0 the
    cpuidle governor selects only states of no exit latency: the polling state. Returns
    ``"poll (PM QoS 0 us, cpuidle <driver>)"``, or ``"halt (...)"`` with the reason: the
    device refused (it needs root), or no cpuidle driver that would honour it."""
    global _idle_fd
    try:
        with open(driver) as f:
            drv = f.read().strip()
    except OSError:
        drv = "none"
    if drv in ("", "none"):
        return "halt (no cpuidle driver: a PM QoS request would change nothing)"
    if _idle_fd is None:
        fd = -1
        try:
            fd = os.open(device, os.O_WRONLY)
            os.write(fd, struct.pack("=i", 0))
        except OSError as exc:
            if fd >= 0:
                os.close(fd)
            return f"halt (PM QoS refused: {exc.strerror or exc} on {device})"
        _idle_fd = fd
    return f"poll (PM QoS 0 us, cpuidle {drv})"


def release_cpu_idle() -> None:
    """End this process's request of :func:`hold_cpu_idle_poll` (closing the device ends it)."""
    global _idle_fd
    if _idle_fd is not None:
        with contextlib.suppress(OSError):
            os.close(_idle_fd)
        _idle_fd = None


def scheduling_for(rt_priority: int, mlock: bool | None = None) -> dict[str, Any]:
    """The scheduling a real-time process asks for by its ``--rt-priority``: -1 (default) the
    best the machine grants (:func:`best_scheduling`), > 0 SCHED_FIFO at that priority (same
    fall-back), 0 plain SCHED_OTHER. ``mlock`` None: lock memory whenever a real-time policy
    is asked for. With a real-time policy the CPUs' idle polling too
    (:func:`hold_cpu_idle_poll`), unless ``EHPV_CPU_IDLE=halt`` or in the emulated VM (a
    polling guest CPU is a busy host thread); ``cpu_idle`` says what was granted."""
    if rt_priority == 0:
        return {
            "policy": "SCHED_OTHER",
            "memory": lock_memory() if mlock else None,
            "refused": [],
            "cpu_idle": "halt (not requested: --rt-priority 0)",
        }
    env = os.environ.get(CPU_IDLE_ENV, "poll").strip().lower()
    if env not in ("poll", "halt"):  # before anything is asked for
        raise ConfigError(f"{CPU_IDLE_ENV}={env!r}: expected 'poll' or 'halt'")
    prio = FIFO_PRIORITY if rt_priority < 0 else rt_priority
    sched = best_scheduling(prio, mlock=True if mlock is None else mlock)
    if in_vm():
        sched["cpu_idle"] = "halt (not requested in the emulated VM)"
    elif env == "halt":
        sched["cpu_idle"] = f"halt (not requested: {CPU_IDLE_ENV}=halt)"
    else:
        sched["cpu_idle"] = hold_cpu_idle_poll()
    return sched


# The options by which a real-time command asks for its scheduling (hil plant|firmware|run,
# bench hil, this module's floor loop): written once, read by scheduling_for.
rt_priority_option = click.option(
    "--rt-priority",
    type=int,
    default=-1,
    show_default=True,
    help=f"scheduling of the real-time processes: -1 the best this machine grants (SCHED_FIFO "
    f"{FIFO_PRIORITY}, else a short EEVDF slice; idle CPUs poll where PM QoS is granted), "
    "N > 0 SCHED_FIFO at priority N (same fall-backs), 0 plain SCHED_OTHER and halting CPUs",
)
mlock_option = click.option(
    "--mlock/--no-mlock",
    default=None,
    help="lock each node process's memory (mlockall) before the run [on unless --rt-priority 0]",
)


def normal_scheduling() -> None:
    """Back to plain SCHED_OTHER and halting idle CPUs (after a measurement made at the nodes'
    policy)."""
    with contextlib.suppress(OSError, AttributeError):
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    release_cpu_idle()


# ---------------------------------------------------------------------------- floor
@dataclass
class Floor:
    """Timing floor of this machine (see the module docstring for each figure)."""

    period_s: float
    work_s: float
    wakeups: int
    skipped: int
    lateness_ms: dict[str, float]
    interval_dev_pct_p99: float
    interval_dev_pct_max: float
    scheduling: str
    duration_s: float
    cpu_idle: str = ""  # what idle CPUs did: hold_cpu_idle_poll's answer

    def as_dict(self) -> dict[str, Any]:
        """Plain JSON-ready dict."""
        return asdict(self)


def quantiles_ms(x: np.ndarray) -> dict[str, float | None]:
    """p50, p99 and max of ``x`` [s] in ms (None for no samples)."""
    if x.size == 0:
        return {"p50": None, "p99": None, "max": None}
    p50, p99 = np.percentile(x, [50, 99])
    return {
        "p50": round(float(p50) * 1e3, 4),
        "p99": round(float(p99) * 1e3, 4),
        "max": round(float(x.max()) * 1e3, 4),
    }


def floor_loop(
    duration_s: float,
    *,
    period_s: float = 1e-3,
    work_s: float = FLOOR_WORK_S,
    start_at: float | None = None,
    phase_s: float = 0.0,
    scheduling: str = "",
    cpu_idle: str = "",
) -> Floor:
    """Run the bare loop for ``duration_s`` wall seconds from ``start_at`` (``time.time()``
    epoch; now if None) plus ``phase_s``; its figures."""
    clock = time.monotonic
    t0 = clock() + ((start_at - time.time()) if start_at is not None else 0.0) + phase_s
    n = max(1, int(duration_s / period_s))
    wake = np.full(n, np.nan)
    # started after the epoch (the process took its time to start): from the next deadline on
    late_start = clock() - t0
    k = min(n, math.ceil(late_start / period_s)) if late_start > 0.5 * period_s else 0
    skipped = 0
    while k < n:
        deadline = t0 + k * period_s
        while True:
            remaining = deadline - clock()
            if remaining <= 0:
                break
            select.select([], [], [], remaining)
        now = clock()
        late = now - deadline
        if late >= period_s:  # as the runner: missed deadlines are skipped, not made up
            missed = min(int(late / period_s), n - k)
            skipped += missed
            k += missed
            continue
        wake[k] = now
        end = now + work_s
        while clock() < end:
            pass
        k += 1
    ok = np.isfinite(wake)
    idx = np.nonzero(ok)[0]
    lat = wake[ok] - (t0 + idx * period_s)
    w = wake[ok]
    iv = np.diff(w)
    dev = np.abs(iv - period_s) / period_s * 100.0 if iv.size else np.zeros(0)
    return Floor(
        period_s=period_s,
        work_s=work_s,
        wakeups=int(ok.sum()),
        skipped=int(skipped),
        lateness_ms=quantiles_ms(lat),
        interval_dev_pct_p99=round(float(np.percentile(dev, 99)), 3) if dev.size else math.nan,
        interval_dev_pct_max=round(float(dev.max()), 3) if dev.size else math.nan,
        scheduling=scheduling,
        duration_s=duration_s,
        cpu_idle=cpu_idle,
    )


class FloorProcess:
    """The floor loop in its own process, loaded now, started at an epoch given later."""

    def __init__(self, duration_s: float, phase_s: float, rt_priority: int, out: str) -> None:
        self.out = out
        self.duration_s = duration_s
        argv = [
            sys.executable,
            "-m",
            "tools.hil.rt_floor",
            *("--duration", repr(duration_s), "--start-at", "-1"),
            *("--phase", repr(phase_s), "--rt-priority", str(rt_priority), "--out", out),
        ]
        self.proc = subprocess.Popen(argv, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        self.ready = self.proc.stdout.readline().strip() == "ehpv-ready"

    def start(self, epoch: float) -> None:
        """Run the loop from ``epoch`` (``time.time()`` s) for its duration."""
        with contextlib.suppress(BrokenPipeError, OSError):
            self.proc.stdin.write(f"{epoch!r}\n")
            self.proc.stdin.flush()

    def result(self) -> dict[str, Any] | None:
        """The floor's figures (waits for the loop to end), or None if it failed."""
        try:
            self.proc.communicate(timeout=self.duration_s + 60.0)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.communicate()
        try:
            with open(self.out, encoding="utf-8") as f:
                return json.load(f)
        except (OSError, ValueError):
            return None


# ---------------------------------------------------------------------------- load
class CpuLoad:
    """``n`` CPU-bound processes at normal priority while the ``with`` block runs."""

    def __init__(self, n: int) -> None:
        if n < 0:
            raise ValueError(f"load {n}: expected >= 0 processes")
        self.n = n
        self.procs: list[subprocess.Popen] = []

    def __enter__(self) -> CpuLoad:
        code = "x = 0\nwhile True:\n    x = (x * 1103515245 + 12345) & 0xFFFF\n"
        for _ in range(self.n):
            self.procs.append(
                subprocess.Popen(
                    [sys.executable, "-c", code],
                    stdin=subprocess.DEVNULL,
                    stdout=subprocess.DEVNULL,
                    stderr=subprocess.DEVNULL,
                )
            )
        return self

    def __exit__(self, *exc: object) -> None:
        for p in self.procs:
            with contextlib.suppress(ProcessLookupError):
                p.send_signal(signal.SIGTERM)
        for p in self.procs:
            try:
                p.wait(timeout=5)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        self.procs = []


# ---------------------------------------------------------------------------- CLI
@click.command("floor")
@click.option("--duration", type=float, default=10.0, show_default=True, help="wall s")
@click.option("--start-at", type=float, default=None, help="start epoch (time.time() s)")
@click.option("--phase", type=float, default=0.0, help="s after each period's start")
@click.option("--period", type=float, default=1e-3, show_default=True, help="s")
@rt_priority_option
@click.option("--out", type=click.Path(dir_okay=False), default=None, help="write JSON here")
@click.option("--json", "as_json", is_flag=True)
def floor_cmd(duration, start_at, phase, period, rt_priority, out, as_json) -> None:
    """Measure this machine's 1 kHz timing floor (a bare sleep loop doing 30 us of work)."""
    if not duration > 0 or not period > 0:
        raise click.BadParameter("--duration and --period: expected > 0 s")
    sched = scheduling_for(rt_priority, mlock=False)
    if start_at is not None and start_at < 0:
        click.echo("ehpv-ready")
        sys.stdout.flush()
        start_at = float(sys.stdin.readline())
    f = floor_loop(
        duration,
        period_s=period,
        start_at=start_at,
        phase_s=phase,
        scheduling=sched["policy"],
        cpu_idle=sched["cpu_idle"],
    )
    text = json.dumps(f.as_dict(), indent=1)
    if out:  # the benchmark's own file in its temporary folder (unique temporary, renamed)
        write_text(out, text, force=True)
    if as_json or not out:
        click.echo(text)


if __name__ == "__main__":
    floor_cmd()
