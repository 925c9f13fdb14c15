"""Run commands where SocketCAN exists: directly on a host with vcan0/vcan1, else in a VM.

The host kernels this project runs on usually lack CAN (``CONFIG_CAN`` unset: ``AF_CAN`` sockets
fail with errno 97). A Debian kernel does have the ``vcan`` module, so the SocketCAN tests boot
it under virtme-ng (``vng``) with QEMU's TCG emulation (KVM hangs the guest on these machines),
over a read-only view of the host's file system. Inside: ``modprobe vcan``, vcan0 (tractor bus,
ISO 11783 / J1939, 250 kbit/s nominal) and vcan1 (steering I/O bus, 1 Mbit/s nominal), then the
command; its exit status comes back to the host through a small read-write directory.

``python3 -m tools.commands.vm test`` runs ``pytest -m vcan``: directly where vcan0 and vcan1
already exist, else in the VM. Without the VM packages it prints why and exits 0 ("skipped"), except
under ``CI=true``, where it fails: CI must run these tests. ``ehpv vm run -- CMD`` runs any
command in the VM. The guest is emulated and slow (about 15x on Python code, far more on file
access over 9p), so it is for functional checks, not for timing figures.
"""

from __future__ import annotations

import contextlib
import glob
import os
import re
import shlex
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path

from dbc.errors import ConfigError

REPO = Path(__file__).resolve().parents[2]
BUSES: tuple[str, ...] = ("vcan0", "vcan1")  # tractor, steering_io
DEFAULT_TIMEOUT = 1500.0  # s for one VM run (boot + command); CI allows 90 min in all
DEFAULT_MEMORY = "2G"
DEFAULT_CPUS = 2

# Modules the guest never needs but that python-can imports eagerly (asammdf drags in sympy and
# a thousand more modules: minutes of 9p file access under emulation). Blocked in the guest only.
GUEST_BLOCKED_MODULES: tuple[str, ...] = ("asammdf",)

_SITECUSTOMIZE = '''"""Guest-only import blocker of tools.hil.vcan_vm (faster imports over 9p)."""
import os as _os
import sys as _sys

_BLOCKED = frozenset(filter(None, _os.environ.get("EHPV_VM_BLOCK_MODULES", "").split(",")))


class _Blocker:
    def find_spec(self, name, path=None, target=None):
        if name.partition(".")[0] in _BLOCKED:
            raise ImportError(f"{name} is not loaded inside the ehpv test VM")
        return None


if _BLOCKED:
    _sys.meta_path.insert(0, _Blocker())
'''


@dataclass(frozen=True)
class VmTools:
    """What booting the VM needs: a kernel with vcan, the ``vng`` launcher and QEMU."""

    kernel: Path
    vng: Path
    qemu: Path


def _kernel_version(path: str) -> tuple[int, ...]:
    m = re.search(r"vmlinuz-(\d+)\.(\d+)(?:\.(\d+))?(?:-(\d+))?", path)
    return tuple(int(g or 0) for g in m.groups()) if m else (0,)


def find_kernel() -> Path | None:
    """The newest ``/boot/vmlinuz-<v>`` whose ``/lib/modules/<v>`` holds ``vcan.ko``."""
    for path in sorted(glob.glob("/boot/vmlinuz-*"), key=_kernel_version, reverse=True):
        version = Path(path).name.removeprefix("vmlinuz-")
        mods = Path("/lib/modules") / version / "kernel/drivers/net/can"
        if any(mods.glob("vcan.ko*")) and os.access(path, os.R_OK):
            return Path(path)
    return None


def find_vng() -> Path | None:
    """``vng`` on PATH, or beside this interpreter (a venv's or pyenv's bin)."""
    found = shutil.which("vng")
    if found:
        return Path(found)
    beside = Path(sys.executable).parent / "vng"
    return beside if beside.exists() else None


def vm_tools() -> tuple[VmTools | None, str]:
    """The VM tools, or None and the reason (what is missing and how to install it)."""
    missing = []
    kernel = find_kernel()
    if kernel is None:
        missing.append(
            "a Debian kernel with vcan (/boot/vmlinuz-*; apt-get install linux-image-amd64)"
        )
    vng = find_vng()
    if vng is None:
        missing.append("virtme-ng's vng (pip install virtme-ng, or tools/setup.sh --vm)")
    qemu = shutil.which("qemu-system-x86_64")
    if qemu is None:
        missing.append("qemu-system-x86_64 (apt-get install qemu-system-x86)")
    if not (Path("/bin/busybox").exists() or shutil.which("busybox")):
        missing.append("busybox (apt-get install busybox-static)")
    if missing:
        return None, "missing " + "; ".join(missing)
    assert kernel and vng and qemu
    return VmTools(kernel=kernel, vng=vng, qemu=Path(qemu)), ""


def host_has_vcan(buses: tuple[str, ...] = BUSES) -> bool:
    """True if every bus in ``buses`` exists here as a SocketCAN interface and is up."""
    for bus in buses:
        base = Path("/sys/class/net") / bus
        if not base.exists():
            return False
        try:
            if (base / "type").read_text().strip() != "280":  # ARPHRD_CAN
                return False
            if (base / "operstate").read_text().strip() == "down":
                return False
        except OSError:
            return False
    return True


def vcan_skip_reason() -> str | None:
    """None where vcan0 and vcan1 are usable; else why the SocketCAN tests skip here."""
    if host_has_vcan():
        return None
    return (
        "needs SocketCAN vcan0 and vcan1 (this kernel has none); "
        "run them with `python3 -m tools.commands.vm test`"
    )


def in_vm() -> bool:
    """True inside the test VM booted by this module."""
    return os.environ.get("EHPV_IN_VM") == "1"


def _guest_script(cmd: list[str], outdir: Path, workdir: Path, env: dict[str, str]) -> str:
    """The shell script the guest runs: bring up vcan0/vcan1, run ``cmd``, save its status."""
    exports = "\n".join(f"export {k}={shlex.quote(v)}" for k, v in sorted(env.items()))
    bring_up = "\n".join(
        f"ip link add dev {b} type vcan && ip link set {b} txqueuelen 1000 && ip link set up {b}"
        f' || {{ echo "ehpv-vm: cannot bring up {b}"; echo 98 > "$out/status"; exit 98; }}'
        for b in BUSES
    )
    return f"""#!/bin/sh
out={shlex.quote(str(outdir))}
echo "ehpv-vm: guest up after $(cut -d' ' -f1 /proc/uptime) s"
modprobe vcan || {{ echo "ehpv-vm: modprobe vcan failed"; echo 97 > "$out/status"; exit 97; }}
{bring_up}
ip -br link show type vcan
{exports}
mkdir -p "$HOME"
cd {shlex.quote(str(workdir))} || exit 96
{shlex.join(cmd)}
rc=$?
echo "$rc" > "$out/status"
echo "ehpv-vm: command exited $rc after $(cut -d' ' -f1 /proc/uptime) s of guest uptime"
exit "$rc"
"""


def _guest_env(workdir: Path, extra: dict[str, str] | None) -> dict[str, str]:
    py_bin = str(Path(sys.executable).parent)
    path = os.pathsep.join(
        dict.fromkeys(
            [
                py_bin,
                *os.environ.get("PATH", "").split(os.pathsep),
                "/usr/sbin",
                "/sbin",
                "/usr/bin",
                "/bin",
            ]
        )
    )
    env = {
        "PATH": path,
        "HOME": "/tmp/ehpv-home",
        "PYTHONDONTWRITEBYTECODE": "1",
        "PYTHONUNBUFFERED": "1",
        "PYTEST_DISABLE_PLUGIN_AUTOLOAD": "1",
        "MPLBACKEND": "Agg",
        **NUMBA_VM_ENV,
        "EHPV_IN_VM": "1",
        "EHPV_VM_BLOCK_MODULES": ",".join(GUEST_BLOCKED_MODULES),
        "EHPV_HOST_PYTHON": sys.executable,
    }
    for key in ("CI", "EHPV_TIME_SCALE", "EHPV_VCAN_DURATION"):
        if key in os.environ:
            env[key] = os.environ[key]
    if extra:
        env.update(extra)
    return env


# numba compiles the plant's kernels for the CPU it runs on; under emulation that takes minutes.
# Compiled once on the host for a generic x86-64 CPU into this cache, the guest loads them.
NUMBA_VM_CACHE = Path(tempfile.gettempdir()) / "ehpv-vm-numba"
NUMBA_VM_ENV = {"NUMBA_CPU_NAME": "generic", "NUMBA_CACHE_DIR": str(NUMBA_VM_CACHE)}
_WARM_SCRIPT = """
from tools.cosim.scenario import load_scenario
from tools.cosim.engine import build
parts = build(load_scenario("paper_1400_021_left"))
p = parts["plant_node"]
for k in range(20):
    p.step(k * 1e-3)
"""


def warm_numba_cache(timeout: float = 900.0) -> bool:
    """Compile the plant's numba kernels on the host into :data:`NUMBA_VM_CACHE`."""
    env = {**os.environ, **NUMBA_VM_ENV}
    t0 = time.monotonic()
    try:
        proc = subprocess.run(
            [sys.executable, "-c", _WARM_SCRIPT],
            cwd=REPO,
            env=env,
            capture_output=True,
            text=True,
            timeout=timeout,
            check=False,
        )
    except subprocess.TimeoutExpired:
        print("ehpv-vm: warming the numba cache timed out", flush=True)
        return False
    ok = proc.returncode == 0
    tail = "" if ok else ": " + " | ".join(proc.stderr.strip().splitlines()[-3:])
    print(
        f"ehpv-vm: numba cache for the guest {'ready' if ok else 'NOT ready'} in "
        f"{time.monotonic() - t0:.1f} s ({NUMBA_VM_CACHE}){tail}",
        flush=True,
    )
    return ok


@dataclass
class VmResult:
    """Outcome of one VM run: the command's status (None if the guest never ran it)."""

    status: int | None
    wall_s: float
    boot_ok: bool
    detail: str = ""


def _stop_vm(proc: subprocess.Popen) -> None:
    """End the VM's whole session (vng, qemu and what they started): TERM, then KILL after 10 s."""
    if proc.poll() is not None:
        return
    try:
        os.killpg(proc.pid, signal.SIGTERM)
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    except ProcessLookupError:  # it ended between the poll and the signal
        proc.wait()


@contextlib.contextmanager
def _signals_stop(proc: subprocess.Popen):
    """While the VM runs: a SIGTERM, SIGHUP or Ctrl-C of this process stops the VM first.

    The VM has a session of its own (so that a timeout can end all of it), which a signal to
    this process's group does not reach: without this, a stopped runner left qemu running.
    The runner then ends as the signal asked (SIGINT: KeyboardInterrupt; else exit 128 + N).
    """
    caught: list[int] = []

    def on_signal(signum: int, _frame) -> None:
        caught.append(signum)
        if len(caught) == 1:  # a second signal while the VM is being stopped is noted only
            raise KeyboardInterrupt

    names = (signal.SIGTERM, signal.SIGHUP, signal.SIGINT)
    if threading.current_thread() is not threading.main_thread():
        yield  # signal handlers can only be set from the main thread
        return
    old = {s: signal.signal(s, on_signal) for s in names}
    try:
        yield
    except KeyboardInterrupt:
        _stop_vm(proc)
        signum = caught[0] if caught else signal.SIGINT
        print(f"ehpv-vm: {signal.Signals(signum).name}: the VM was stopped", flush=True)
        if signum == signal.SIGINT:
            raise
        raise SystemExit(128 + signum) from None
    finally:
        for s, h in old.items():
            signal.signal(s, h)


def run_in_vm(
    cmd: list[str],
    *,
    workdir: Path | None = None,
    env: dict[str, str] | None = None,
    timeout: float = DEFAULT_TIMEOUT,
    memory: str = DEFAULT_MEMORY,
    cpus: int = DEFAULT_CPUS,
    outdir: Path | None = None,
) -> VmResult:
    """Boot the kernel under virtme-ng (TCG), bring up vcan0/vcan1, run ``cmd`` as root.

    The guest's console goes to this process's stdout. ``outdir`` (created if needed) is the one
    directory the guest may write on the host; the command finds it as ``$EHPV_VM_OUT``.
    """
    tools, why = vm_tools()
    if tools is None:
        raise ConfigError(f"cannot boot the vcan VM: {why}")
    workdir = (workdir or Path.cwd()).resolve()
    with tempfile.TemporaryDirectory(prefix="ehpv-vm-") as tmp:
        tmpdir = Path(tmp)
        out = Path(outdir).resolve() if outdir else tmpdir / "out"
        out.mkdir(parents=True, exist_ok=True)
        site = tmpdir / "site"
        site.mkdir()
        (site / "sitecustomize.py").write_text(_SITECUSTOMIZE)
        genv = _guest_env(workdir, env)
        genv["EHPV_VM_OUT"] = str(out)
        pp = [str(site), *filter(None, os.environ.get("PYTHONPATH", "").split(os.pathsep))]
        genv["PYTHONPATH"] = os.pathsep.join(pp)
        script = tmpdir / "guest.sh"
        script.write_text(_guest_script(cmd, out, workdir, genv))
        script.chmod(0o755)
        status_file = out / "status"
        status_file.unlink(missing_ok=True)
        argv = [
            str(tools.vng),
            "--run",
            str(tools.kernel),
            "--user",
            "root",
            "--disable-kvm",
            "--cpus",
            str(cpus),
            "--memory",
            memory,
            "--rwdir",
            str(out),
            "--cwd",
            str(workdir),
            "--exec",
            str(script),
        ]
        print(f"ehpv-vm: booting {tools.kernel.name} (TCG, {cpus} CPUs, {memory})", flush=True)
        t0 = time.monotonic()
        proc = subprocess.Popen(argv, stdin=subprocess.DEVNULL, start_new_session=True)
        try:
            with _signals_stop(proc):
                rc = proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            _stop_vm(proc)
            return VmResult(
                None,
                time.monotonic() - t0,
                status_file.exists(),
                f"timed out after {timeout:.0f} s",
            )
        wall = time.monotonic() - t0
        if status_file.exists():
            try:
                status = int(status_file.read_text().strip() or "1")
            except ValueError:
                status = 1
            return VmResult(status, wall, True)
        return VmResult(
            None, wall, False, f"the guest did not run the command (vng exit status {rc})"
        )


def pytest_vcan_argv(extra: list[str] | None = None) -> list[str]:
    """The pytest call for the SocketCAN tests (marker ``vcan``) of this repository."""
    # Only the vcan test modules: collecting the whole suite imports everything, which costs
    # minutes under emulation.
    files = sorted(str(p) for p in (REPO / "tests").rglob("test_vcan_*.py"))
    return [
        sys.executable,
        "-m",
        "pytest",
        "-m",
        "vcan",
        "-v",
        "--tb=short",
        "-p",
        "no:cacheprovider",
        "--durations=0",
        *(files or [str(REPO / "tests")]),
        *(extra or []),
    ]


def run_vcan_tests(extra: list[str] | None = None, timeout: float = DEFAULT_TIMEOUT) -> int:
    """Run the vcan-marked tests where SocketCAN exists; the exit status of the test run.

    0 with "skipped" when neither vcan nor the VM packages are here, unless ``CI=true``.
    """
    argv = pytest_vcan_argv(extra)
    if host_has_vcan():
        print("ehpv-vm: vcan0 and vcan1 exist here: running the vcan tests directly", flush=True)
        return subprocess.call(argv, cwd=REPO)
    tools, why = vm_tools()
    ci = os.environ.get("CI", "").lower() in ("1", "true", "yes")
    if tools is None:
        if ci:
            print(
                f"ehpv-vm: FAILED: CI must run the vcan tests but cannot boot the VM: {why}",
                flush=True,
            )
            return 1
        print(f"ehpv-vm: skipped: no vcan on this kernel and no VM: {why}", flush=True)
        return 0
    warm_numba_cache()
    res = run_in_vm(argv, workdir=REPO, timeout=timeout)
    print(f"ehpv-vm: VM run took {res.wall_s:.1f} s wall", flush=True)
    if res.status is None:
        print(f"ehpv-vm: FAILED: {res.detail}", flush=True)
        return 1
    return res.status
