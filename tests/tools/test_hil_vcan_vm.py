"""The vcan VM runner: what it runs in the guest, and skip/fail without the VM packages."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tools.hil import vcan_vm


def test_guest_script_brings_up_both_buses_and_saves_the_status(tmp_path):
    script = vcan_vm._guest_script(
        ["python3", "-c", "print('hi there')"], tmp_path, Path("/repo"), {"EHPV_IN_VM": "1"}
    )
    assert "modprobe vcan" in script
    for bus in ("vcan0", "vcan1"):
        assert f"ip link add dev {bus} type vcan" in script
        assert f"ip link set up {bus}" in script
    assert "python3 -c 'print('\"'\"'hi there'\"'\"')'" in script
    assert 'echo "$rc" > "$out/status"' in script
    assert "export EHPV_IN_VM=1" in script


def test_guest_env_uses_the_host_interpreter_and_blocks_slow_imports(tmp_path):
    env = vcan_vm._guest_env(tmp_path, None)
    assert env["PATH"].split(":")[0] == str(Path(vcan_vm.sys.executable).parent)
    assert "asammdf" in env["EHPV_VM_BLOCK_MODULES"]
    assert env["PYTEST_DISABLE_PLUGIN_AUTOLOAD"] == "1"


def test_without_vm_packages_skips_on_a_developer_box(monkeypatch, capsys):
    monkeypatch.setattr(vcan_vm, "host_has_vcan", lambda buses=vcan_vm.BUSES: False)
    monkeypatch.setattr(vcan_vm, "vm_tools", lambda: (None, "missing vng"))
    monkeypatch.delenv("CI", raising=False)
    assert vcan_vm.run_vcan_tests() == 0
    assert "skipped" in capsys.readouterr().out


def test_without_vm_packages_fails_in_ci(monkeypatch, capsys):
    monkeypatch.setattr(vcan_vm, "host_has_vcan", lambda buses=vcan_vm.BUSES: False)
    monkeypatch.setattr(vcan_vm, "vm_tools", lambda: (None, "missing vng"))
    monkeypatch.setenv("CI", "true")
    assert vcan_vm.run_vcan_tests() == 1
    assert "FAILED" in capsys.readouterr().out


def test_pytest_call_selects_the_vcan_marker_and_modules():
    argv = vcan_vm.pytest_vcan_argv()
    assert argv[:3] == [vcan_vm.sys.executable, "-m", "pytest"]
    assert "vcan" in argv[argv.index("-m", 3) + 1]
    assert any(a.endswith("test_vcan_smoke.py") for a in argv)


def test_kernel_versions_sort_numerically():
    assert vcan_vm._kernel_version("/boot/vmlinuz-6.10.0-1-amd64") > vcan_vm._kernel_version(
        "/boot/vmlinuz-6.9.0-58-amd64"
    )


_RUNNER = """
import sys
from pathlib import Path
from tools.hil import vcan_vm
fake = Path(sys.argv[1])
vcan_vm.vm_tools = lambda: (vcan_vm.VmTools(kernel=fake, vng=fake, qemu=fake), "")
vcan_vm.run_in_vm(["true"], timeout=600)
"""


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT])
def test_a_signal_to_the_runner_stops_the_vm_it_started(tmp_path, signum):
    """The VM has a session of its own; a TERM or Ctrl-C of the runner must still end it."""
    pidfile = tmp_path / "child.pid"
    fake = tmp_path / "vng"  # stands for vng: starts a child of its own and waits
    fake.write_text(f"#!/bin/sh\nsleep 600 &\necho $! > {pidfile}\nwait\n")
    fake.chmod(0o755)
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[2])}
    proc = subprocess.Popen(
        [sys.executable, "-c", _RUNNER, str(fake)], env=env, stdout=subprocess.PIPE, text=True
    )
    try:
        deadline = time.monotonic() + 60
        while not (pidfile.exists() and pidfile.read_text().strip()):
            assert proc.poll() is None, proc.stdout.read()
            assert time.monotonic() < deadline, "the fake VM did not start"
            time.sleep(0.05)
        child = int(pidfile.read_text())
        proc.send_signal(signum)
        rc = proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    out = proc.stdout.read()
    assert f"{signal.Signals(signum).name}: the VM was stopped" in out
    # an uncaught KeyboardInterrupt ends Python by SIGINT itself (status -2), SIGTERM by 128 + 15
    assert rc == (-signum if signum == signal.SIGINT else 128 + signum), out
    for _ in range(100):  # the VM's child is gone (reaped by init once its group was signalled)
        try:
            os.kill(child, 0)
        except ProcessLookupError:
            break
        time.sleep(0.05)
    else:
        os.kill(child, signal.SIGKILL)
        raise AssertionError(f"the VM's process {child} outlived the runner")
