"""Every output is safe to write: nothing the user has is destroyed, every target is checked
before the work starts, writes are atomic with the umask's permissions, reports say when they
are incomplete, and every user error is one line with exit status 2."""

import errno
import json
import os
import signal
import stat
import subprocess
import sys
import time
import types
from pathlib import Path

import numpy as np
import pytest

from dbc.errors import DataError
from tests.helpers import synthetic_run
from tools.cli import main
from tools.data.datafiles import write_run

ROOT = Path(__file__).resolve().parents[2]


def _cli(capsys, *argv):
    """Run the CLI in process: (status, stdout, stderr)."""
    rc = main(list(argv))
    out, err = capsys.readouterr()
    return rc, out, err


def _one_line_error(rc, err, *words):
    assert rc == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("ehpv: error:"), err
    assert "Traceback" not in err
    for w in words:
        assert w in lines[0], lines[0]


def _user_file(path: Path, text: str = "the user's own data\n", mode: int = 0o640) -> Path:
    path.write_text(text)
    os.chmod(path, mode)
    return path


def _umask() -> int:
    old = os.umask(0o022)
    os.umask(old)
    return old


# ---------------------------------------------------------------- existing data is not destroyed


def test_log_refuses_an_existing_log_and_force_keeps_its_mode(tmp_path, capsys):
    out = _user_file(tmp_path / "bus.log")
    rc, _, err = _cli(capsys, "log", str(out), "-i", "virtual", "-c", "t", "-d", "0.05")
    _one_line_error(rc, err, "bus.log", "exists", "--force")
    assert out.read_text() == "the user's own data\n"
    rc, o, err = _cli(capsys, "log", str(out), "-i", "virtual", "-c", "t", "-d", "0.05", "--force")
    assert rc == 0, err
    assert "frames" in o
    assert stat.S_IMODE(out.stat().st_mode) == 0o640  # --force kept the file's permissions
    assert not [p for p in tmp_path.iterdir() if p.name != "bus.log"]  # no temporary left


def test_blf_log_is_not_truncated(tmp_path, capsys):
    run = synthetic_run(n=300)
    out = write_run(run, tmp_path / "rec.blf")
    before = out.read_bytes()
    rc, _, err = _cli(capsys, "log", str(out), "-i", "virtual", "-c", "t", "-d", "0.05")
    _one_line_error(rc, err, "exists")
    assert out.read_bytes() == before


def _no_hil_start(monkeypatch):
    """Make loading a HIL scenario (the first step of any run) fail the test."""
    import tools.commands.hil as hil_cmd
    from tools.hil import run as hil

    def started(*a, **k):
        raise AssertionError("the outputs were not checked before the run started")

    monkeypatch.setattr(hil, "load_hil_scenario", started)
    monkeypatch.setattr(hil_cmd, "load_hil_scenario", started)


def test_hil_run_refuses_existing_logs_before_starting(tmp_path, capsys, monkeypatch):
    _user_file(tmp_path / "plant.log")
    _no_hil_start(monkeypatch)  # refused before the preflight and any node process
    rc, _, err = _cli(capsys, "hil", "run", "--log-dir", str(tmp_path), "--interface", "virtual")
    _one_line_error(rc, err, "plant.log", "exists")
    assert (tmp_path / "plant.log").read_text() == "the user's own data\n"


@pytest.mark.parametrize(
    "role,option,name",
    [
        ("plant", "--log", "plant.log"),
        ("firmware", "--log", "fw.blf"),
        ("plant", "--trace", "trace.npz"),
        ("firmware", "--timeline", "tl.npz"),
        ("plant", "--stats", "stats.json"),
    ],
)
def test_hil_node_refuses_an_existing_output_before_starting(
    tmp_path, capsys, monkeypatch, role, option, name
):
    target = _user_file(tmp_path / name)
    _no_hil_start(monkeypatch)  # refused before the preflight and the run
    argv = ["hil", role, "--interface", "virtual", "--duration", "0.3", option, str(target)]
    rc, _, err = _cli(capsys, *argv)
    _one_line_error(rc, err, name, "exists", "--force")
    assert target.read_text() == "the user's own data\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == [name]


@pytest.mark.parametrize("option", ["--trace", "--timeline"])
def test_hil_node_archive_needs_the_npz_suffix(tmp_path, capsys, option):
    rc, _, err = _cli(capsys, "hil", "plant", "--interface", "virtual", option, str(tmp_path / "t"))
    _one_line_error(rc, err, "suffix", ".npz")


def test_hil_node_writes_every_output_by_the_policy(tmp_path, capsys):
    outs = {"--log": "p.blf", "--trace": "t.npz", "--timeline": "tl.npz", "--stats": "s.json"}
    argv = ["hil", "plant", "--interface", "virtual", "--duration", "0.3", "--skip-preflight"]
    for opt, name in outs.items():
        argv += [opt, str(tmp_path / name)]
    rc, _, err = _cli(capsys, *argv)
    assert rc == 0, err
    names = sorted(p.name for p in tmp_path.iterdir())
    assert names == sorted([*outs.values(), "p.blf.channels.json"])  # no temporary left
    for name in outs.values():
        assert stat.S_IMODE((tmp_path / name).stat().st_mode) == 0o666 & ~_umask()
    assert set(np.load(tmp_path / "t.npz")) >= {"t", "spool_position"}
    assert "timeline" in np.load(tmp_path / "tl.npz")
    os.chmod(tmp_path / "t.npz", 0o640)
    rc, _, err = _cli(capsys, *argv, "--force")
    assert rc == 0, err
    assert stat.S_IMODE((tmp_path / "t.npz").stat().st_mode) == 0o640  # --force kept the mode
    assert sorted(p.name for p in tmp_path.iterdir()) == names


def test_hil_run_refuses_an_existing_timeline_before_starting(tmp_path, capsys, monkeypatch):
    _user_file(tmp_path / "firmware.npz")
    _no_hil_start(monkeypatch)
    rc, _, err = _cli(
        capsys, "hil", "run", "--timeline-dir", str(tmp_path), "--interface", "virtual"
    )
    _one_line_error(rc, err, "firmware.npz", "exists", "--force")
    assert (tmp_path / "firmware.npz").read_text() == "the user's own data\n"


def test_hil_force_overwrites_outputs_but_does_not_override_the_preflight(tmp_path, capsys):
    """--force is about outputs, as in every other command; --ignore-preflight about the
    machine."""
    argv = ["hil", "run", "--duration", "0.3", "--time-scale", "9", "--rt-priority", "0"]
    rc, _, err = _cli(capsys, *argv, "--force")
    _one_line_error(rc, err, "cannot hold time scale 9", "--ignore-preflight")
    rc, out, _ = _cli(capsys, "hil", "plant", "--help")
    assert rc == 0 and "--ignore-preflight" in out


def test_replay_out_refuses_an_existing_file_before_replaying(tmp_path, capsys):
    log = write_run(synthetic_run(n=200), tmp_path / "in.log")
    out = _user_file(tmp_path / "out.log")
    rc, _, err = _cli(
        capsys,
        "replay",
        str(log),
        "--node",
        "tests.tools.test_outputs_policy:_never",
        "--out",
        str(out),
    )
    _one_line_error(rc, err, "out.log", "exists")
    assert out.read_text() == "the user's own data\n"


def _never():  # a --node factory the replay must not reach
    raise AssertionError("the output was not checked before the replay")


@pytest.mark.parametrize(
    "argv",
    [
        ("run", "ab_line"),
        ("priority",),
        ("step",),
        ("demo",),
    ],
)
def test_every_plot_refuses_an_existing_file_before_the_work(tmp_path, capsys, argv):
    fig = _user_file(tmp_path / "fig.png")
    t0 = time.monotonic()
    rc, _, err = _cli(capsys, *argv, "--plot", str(fig))
    _one_line_error(rc, err, "fig.png", "exists")
    assert time.monotonic() - t0 < 10.0  # refused before the simulation
    assert fig.read_text() == "the user's own data\n"


def test_out_model_leaves_the_users_tmp_file_alone(tmp_path):
    from tools.diagnosis.passes import write_model_file
    from tools.diagnosis.replay import PlantReplay

    mine = _user_file(tmp_path / "m.toml.tmp", "my notes\n")
    d = types.SimpleNamespace(best=None, train=["a"], held=["b"])
    path = write_model_file(tmp_path / "m.toml", d, PlantReplay())
    assert path.is_file()
    assert mine.read_text() == "my notes\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.toml", "m.toml.tmp"]


def test_outputs_have_the_umasks_permissions_and_force_keeps_the_mode(tmp_path):
    run = synthetic_run(n=100)
    want = 0o666 & ~_umask()
    for suffix in (".csv", ".mf4", ".log"):
        p = write_run(run, tmp_path / f"new{suffix}")
        assert stat.S_IMODE(p.stat().st_mode) == want, suffix
        old = _user_file(tmp_path / f"old{suffix}", mode=0o640)
        write_run(run, old, force=True)
        assert stat.S_IMODE(old.stat().st_mode) == 0o640, suffix


# ---------------------------------------------------------------- checked first, one line


def test_out_model_in_a_missing_folder_is_refused_before_the_diagnosis(tmp_path, capsys):
    import tools.commands.diagnose as dc

    run = write_run(synthetic_run(n=600), tmp_path / "a.csv")
    called = []
    orig = dc.diagnose_passes
    dc.diagnose_passes = lambda *a, **k: called.append(1) or orig(*a, **k)
    try:
        rc, _, err = _cli(capsys, "diagnose", str(run), "--out-model", str(tmp_path / "no/m.toml"))
    finally:
        dc.diagnose_passes = orig
    _one_line_error(rc, err, "m.toml", "does not exist")
    assert not called


def _cli_as_nobody(*argv: str) -> tuple[int, str]:
    """Run the CLI in a forked child that has given up root for ``nobody`` (65534): a
    read-only directory is read-only to it. The modules the command needs are loaded by the
    caller first (the interpreter's own tree may not be readable to ``nobody``).
    (status, stderr)."""
    import contextlib
    import io

    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:  # the child: never returns into pytest
        code = 3  # the child failed before the command's status (its traceback in stderr)
        buf = io.StringIO()
        try:
            os.close(r)
            os.setgroups([])
            os.setgid(65534)
            os.setuid(65534)
            with contextlib.redirect_stderr(buf), contextlib.redirect_stdout(io.StringIO()):
                rc = main(list(argv))
            code = rc if isinstance(rc, int) else 3
        except BaseException:  # reported to the parent, never raised in the fork
            import traceback

            buf.write(traceback.format_exc())
        finally:
            os.write(w, buf.getvalue().encode())
            os._exit(code)
    os.close(w)
    with os.fdopen(r, "rb") as f:
        err = f.read().decode()
    _, status = os.waitpid(pid, 0)
    return os.waitstatus_to_exitcode(status), err


@pytest.mark.parametrize("where", ["sys", "file", "ro"])
def test_unwritable_report_is_one_line_before_reading(tmp_path, capsys, where, request):
    if where == "ro" and os.geteuid() == 0:
        # root may write into a read-only directory: the check runs as nobody, in a place
        # nobody can reach (tmp_path is root's own)
        import shutil
        import tempfile

        tmp_path = Path(tempfile.mkdtemp(prefix="ehpv-ro-"))
        request.addfinalizer(lambda: shutil.rmtree(tmp_path, ignore_errors=True))
        os.chmod(tmp_path, 0o755)
    run = write_run(synthetic_run(n=300), tmp_path / "a.csv")
    os.chmod(run, 0o644)
    plain = _user_file(tmp_path / "plain.txt")
    ro = tmp_path / "ro"
    ro.mkdir()
    os.chmod(ro, 0o555)
    target = {"sys": "/sys/ehpv-report", "file": str(plain / "rep"), "ro": str(ro / "rep")}[where]
    if where == "ro" and os.geteuid() == 0:
        ok, _, err = _cli(capsys, "validate", str(run), "--report", str(tmp_path / "w.json"))
        assert ok == 0, err  # as root, where it may write: and the command's modules loaded
        rc, err = _cli_as_nobody("validate", str(run), "--report", target)
        assert not (ro / "rep").exists()
    else:
        assert where != "ro" or not os.access(ro, os.W_OK)  # a user's read-only directory
        rc, _, err = _cli(capsys, "validate", str(run), "--report", target)
    _one_line_error(rc, err, "rep")


@pytest.mark.parametrize(
    "target,words",
    [
        ("nodir/fig.png", ("does not exist",)),
        ("fig.xyz", ("unknown suffix", ".xyz")),
        ("plain.txt/fig.png", ("is a file",)),
    ],
)
def test_plot_targets_are_checked(tmp_path, capsys, target, words):
    _user_file(tmp_path / "plain.txt")
    rc, _, err = _cli(capsys, "step", "--plot", str(tmp_path / target))
    _one_line_error(rc, err, *words)


def test_simulate_out_under_sys_or_a_file_is_one_line(tmp_path, capsys):
    plain = _user_file(tmp_path / "plain.csv")
    for target in ("/sys/run.csv", str(plain / "run.csv")):
        rc, _, err = _cli(capsys, "simulate", "--scenario", "paper:1400:0.21:left", "--out", target)
        _one_line_error(rc, err, "run.csv")


class _FullDisk:
    """A file object whose write fails as on a full disk."""

    def __init__(self, *a, **k):
        pass

    def write(self, data):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    def flush(self):
        pass

    def fileno(self):
        return 0

    def close(self):
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False


def test_full_disk_is_one_error_and_leaves_nothing(tmp_path, monkeypatch):
    import builtins

    real_open = builtins.open

    def fake_open(file, mode="r", *a, **k):
        if "w" in mode and str(tmp_path) in str(file):
            return _FullDisk()
        return real_open(file, mode, *a, **k)

    monkeypatch.setattr(builtins, "open", fake_open)
    monkeypatch.setattr(os, "fdopen", lambda fd, *a, **k: (os.close(fd), _FullDisk())[1])
    with pytest.raises(DataError, match="No space left on device"):
        write_run(synthetic_run(n=100), tmp_path / "r.csv")
    assert list(tmp_path.iterdir()) == []


def test_user_errors_are_one_line(tmp_path, capsys):
    log = write_run(synthetic_run(n=200), tmp_path / "in.log")
    for speed in ("0", "-1", "nan"):
        rc, _, err = _cli(capsys, "replay", str(log), "--decode", "steering_io", "--speed", speed)
        _one_line_error(rc, err, "--speed")
    rc, _, err = _cli(
        capsys, "simulate", "--scenario", "paper:1400:0.21:left", "--seed", "-1", "--out", "x.csv"
    )
    _one_line_error(rc, err, "--seed")
    garbage = tmp_path / "garbage.blf"
    garbage.write_bytes(os.urandom(3000))
    renamed = tmp_path / "renamed.blf"
    renamed.write_bytes(write_run(synthetic_run(n=200), tmp_path / "x.csv").read_bytes())
    for f in (garbage, renamed):
        rc, _, err = _cli(capsys, "validate", str(f))
        _one_line_error(rc, err, f.name)


def test_a_fifo_as_input_is_refused_not_waited_on(tmp_path):
    fifo = tmp_path / "run.csv"
    os.mkfifo(fifo)
    proc = subprocess.run(
        [sys.executable, "-m", "tools", "validate", str(fifo)],
        cwd=ROOT,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2, proc.stderr
    assert "not a regular file" in proc.stderr and len(proc.stderr.strip().splitlines()) == 1


# ---------------------------------------------------------------- complete or marked incomplete


def test_report_interrupted_is_marked_incomplete(tmp_path, capsys, monkeypatch):
    import tools.commands.validate as vc
    from tools.diagnosis.validation import write_json

    run = write_run(synthetic_run(n=600), tmp_path / "a.csv")

    def interrupted(out, *a, **k):
        write_json(out / "validate.json", {"partial": True})
        raise KeyboardInterrupt

    monkeypatch.setattr(vc, "write_validation_report", interrupted)
    rep = tmp_path / "rep"
    rc = main(["validate", str(run), "--report", str(rep)])
    assert rc == 130
    assert (rep / "INCOMPLETE").is_file()
    assert "KeyboardInterrupt" in (rep / "INCOMPLETE").read_text()
    monkeypatch.undo()
    rep2 = tmp_path / "rep2"
    assert main(["validate", str(run), "--report", str(rep2), "--json"]) == 0
    assert not (rep2 / "INCOMPLETE").exists() and (rep2 / "validate.json").is_file()
    json.loads((rep2 / "validate.json").read_text())


def test_hil_run_sigint_is_reported_as_sigint(tmp_path):
    """SIGINT while the nodes start or run: the run says it was stopped by SIGINT (exit 130)."""
    proc = subprocess.Popen(
        [
            *(sys.executable, "-m", "tools", "hil", "run", "--interface", "virtual"),
            # about the signal, not whether the machine holds 1 ms now: a refusing preflight
            # would end the run before there is anything to stop
            *("--duration", "60", "--ignore-preflight"),
        ],
        cwd=ROOT,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        # as from a terminal: Ctrl-C acts (a background job of a script inherits it ignored)
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    end = time.monotonic() + 120.0
    while time.monotonic() < end:  # both node processes started: the signal goes on to them
        kids = subprocess.run(["pgrep", "-P", str(proc.pid)], capture_output=True, text=True)
        if len(kids.stdout.split()) >= 2:
            break
        time.sleep(0.2)
    time.sleep(1.0)
    proc.send_signal(signal.SIGINT)
    t_sig = time.monotonic()
    _, err = proc.communicate(timeout=120)
    stopped_after = time.monotonic() - t_sig
    assert "SIGINT" in err, err
    assert "status -15" not in err and "SIGTERM" not in err
    assert proc.returncode == 130, err
    # it stopped, not ran out its 60 s: a Ctrl-C while a node was still importing python-can
    # (asammdf swallows it around its sympy import) once let the run go on to the end
    assert stopped_after < 30.0, (stopped_after, err)


def test_strict_json_maps_nan_to_null():
    from tools.data.outputs import dumps

    text = dumps({"r2": float("nan"), "x": [np.float64("inf"), 1.5, np.int64(3)]})
    assert json.loads(text) == {"r2": None, "x": [None, 1.5, 3]}


def _strict(text: str):
    """The document of ``text``, refusing NaN and Infinity (RFC 8259 has neither)."""

    def no_constant(x):
        raise AssertionError(f"{x} in the JSON")

    return json.loads(text, parse_constant=no_constant)


ODD = {"nan": float("nan"), "inf": np.float64("inf"), "f32": np.float32(0.5), "i64": np.int64(7)}
ODD_STRICT = {"nan": None, "inf": None, "f32": 0.5, "i64": 7}


class _OddNode:
    """A --node whose report holds undefined and numpy numbers."""

    name = "odd"
    buses = ("tractor", "steering_io")
    period = None

    def receive(self, msg, t):
        pass

    def step(self, t):
        return []

    def report(self):
        return {"state": ODD}


def test_replay_node_json_is_strict(tmp_path, capsys):
    log = write_run(synthetic_run(n=200), tmp_path / "in.log")
    rc, out, err = _cli(
        capsys, "replay", str(log), "--node", "tests.tools.test_outputs_policy:_OddNode"
    )
    assert rc == 0, err
    assert _strict(out)["state"] == ODD_STRICT


def test_monitor_json_is_strict(tmp_path, capsys, monkeypatch):
    import tools.commands.monitor as monitor

    class Odd:
        def summary(self, end=None):
            return {"messages": ODD}

    log = write_run(synthetic_run(n=200), tmp_path / "in.log")
    monkeypatch.setattr(monitor, "monitor_log", lambda *a: (Odd(), 0.2))
    rc, out, err = _cli(capsys, "monitor", "--log", str(log), "--json")
    assert rc == 0, err
    assert _strict(out)["messages"] == ODD_STRICT
    monkeypatch.setattr(monitor, "monitor_buses", lambda *a, **k: Odd())
    rc, out, err = _cli(capsys, "monitor", "--interface", "virtual", "--duration", "0.1", "--json")
    assert rc == 0, err
    assert _strict(out)["messages"] == ODD_STRICT


def test_hil_json_is_strict(tmp_path, capsys, monkeypatch):
    import tools.commands.hil as hil

    monkeypatch.setattr(hil, "run_hil", lambda *a, **k: {"lateness_ms": ODD})
    rc, out, err = _cli(capsys, "hil", "run", "--interface", "virtual", "--json")
    assert rc == 0, err
    assert _strict(out)["lateness_ms"] == ODD_STRICT
    monkeypatch.setattr(hil, "run_node_process", lambda *a, **k: {"lateness_ms": ODD})
    stats = tmp_path / "fw.json"
    rc, out, err = _cli(
        capsys, "hil", "firmware", "--interface", "virtual", "--json", "--stats", str(stats)
    )
    assert rc == 0, err
    assert _strict(out)["lateness_ms"] == ODD_STRICT
    assert _strict(stats.read_text())["lateness_ms"] == ODD_STRICT


# ---------------------------------------------------------------- the channel sidecar


def test_channel_sidecar_is_replaced_atomically(tmp_path, monkeypatch):
    from tools.data import log_formats, outputs
    from tools.data.can_log import read_log

    log = write_run(synthetic_run(n=200), tmp_path / "a.log")
    frames = [m for m in read_log(log)]
    for m in frames:
        m.channel = "steering_io" if not m.is_extended_id else "tractor"
    blf = tmp_path / "rec.blf"
    side = log_formats.sidecar_path(blf)
    side.write_text('{"format": "ehpv channel map", "channels": {"0": "old"}}\n')
    os.link(side, tmp_path / "linked.json")  # a rename leaves the linked copy as it was
    from tools.data.can_log import write_log

    write_log(blf, frames)
    assert json.loads(side.read_text())["channels"] == {"0": "tractor", "1": "steering_io"}
    assert "old" in (tmp_path / "linked.json").read_text()
    assert stat.S_IMODE(side.stat().st_mode) == 0o666 & ~_umask()

    def cut(fd):  # Ctrl-C while the map is written
        raise KeyboardInterrupt

    before = side.read_bytes()
    monkeypatch.setattr(outputs.os, "fsync", cut)
    with pytest.raises(KeyboardInterrupt):
        log_formats.write_sidecar(blf, {"tractor": 0})
    assert side.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "a.log",
        "linked.json",
        "rec.blf",
        "rec.blf.channels.json",
    ]


def test_floor_out_leaves_the_users_tmp_file_alone(tmp_path):
    """The benchmark's floor process writes by the policy too: no fixed ``.tmp`` name."""
    from click.testing import CliRunner

    from tools.hil.rt_floor import floor_cmd

    out = tmp_path / "f.json"
    mine = _user_file(tmp_path / "f.json.tmp")
    argv = ["--duration", "0.05", "--rt-priority", "0", "--out", str(out)]
    res = CliRunner().invoke(floor_cmd, argv)
    assert res.exit_code == 0, res.output
    assert json.loads(out.read_text())["wakeups"] > 0
    assert mine.read_text() == "the user's own data\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["f.json", "f.json.tmp"]
