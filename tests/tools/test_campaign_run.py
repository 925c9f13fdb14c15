"""ehpv campaign: tables identical however executed, resumable after SIGINT, replayable worst
runs, and the output policy (never overwrite a table without --force)."""

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.helpers import BASE
from tools.cli import main

ROOT = Path(__file__).resolve().parents[2]

SPEC = """
[campaign]
name = "short"
scenarios = ["base.toml"]
runs = {runs}
seed = 11

[[vary]]
target = "tractor.oil_temp_c"
dist = "uniform"
low = -20.0
high = 80.0

[[vary]]
target = "effect.leakage.coefficient"
dist = "normal"
mean = 1.0
std = 0.5
low = 0.0
high = 3.0

[[vary]]
target = "fault"
dist = "choice"
values = [{{ kind = "none" }}, {{ kind = "sensor_timeout", message = "LVDT" }}]

[[vary]]
target = "fault.at_s"
dist = "uniform"
low = 0.6
high = 1.0

[[requirement]]
name = "angle"
metric = "angle_error_deg"
max = 0.5

[[requirement]]
name = "safe"
metric = "time_to_safe_s"
max = 0.1

[[requirement]]
name = "no_trip"
metric = "false_trips"
max = 0
"""


def _spec(tmp_path: Path, runs: int) -> Path:
    (tmp_path / "base.toml").write_text(BASE)
    p = tmp_path / "camp.toml"
    p.write_text(SPEC.format(runs=runs))
    return p


def _env() -> dict:
    return {**os.environ, "PYTHONPATH": str(ROOT)}


def _ehpv_json(*args: str) -> dict:
    """``ehpv ARGS --json`` in a process of its own; its JSON (the command must succeed)."""
    res = subprocess.run(
        [sys.executable, "-m", "tools", *args, "--json"],
        env=_env(),
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert res.returncode == 0, res.stderr
    return json.loads(res.stdout)


def _rows(path: Path) -> list[dict]:
    with path.open() as f:
        return list(csv.DictReader(f))


def test_campaign_in_process_report_and_exact_replay(tmp_path, capsys):
    spec = _spec(tmp_path, 4)
    out, rep = tmp_path / "t.csv", tmp_path / "rep"
    args = [str(spec), "--workers", "0", "--out", str(out), "--report", str(rep), "--json"]
    assert main(["campaign", *args]) == 0
    doc = json.loads(capsys.readouterr().out)
    rows = _rows(out)
    assert [int(r["run"]) for r in rows] == [0, 1, 2, 3]
    faulted = [r for r in rows if r["fault"] != "none"]
    clean = [r for r in rows if r["fault"] == "none"]
    assert faulted and clean  # seed 11 draws both
    # a fault is made safe quickly; runs without one have no time to the safe state
    assert all(r["safe.verdict"] == "pass" and float(r["safe.value"]) < 0.1 for r in faulted)
    assert all(r["safe.verdict"] == "n/a" for r in clean)
    # the LVDT timeout stops the ramp: its angle error fails; clean runs reach the target
    assert all(r["angle.verdict"] == "fail" for r in faulted)
    assert all(r["angle.verdict"] == "pass" for r in clean)
    req = doc["requirements"]["angle"]
    assert (req["pass"], req["fail"]) == (len(clean), len(faulted))
    assert 0.0 <= req["ci95"][0] <= req["pass_rate"] <= req["ci95"][1] <= 1.0
    ex = doc["execution"]
    assert ex["sim_s_per_run"] > 0 and ex["overhead_pct"] >= 0
    summary = json.loads((rep / "summary.json").read_text())
    assert (rep / "pass_rates.png").stat().st_size > 0
    # the fault decides the angle error: every faulted run fails, no clean one does
    fault = next(e for e in summary["sensitivity"]["angle"] if e["quantity"] == "fault")
    assert fault["measure"] == "kruskal_epsilon2" and fault["share"] > 0.5
    assert fault["fail_rate"] == {"none": 0.0, "sensor_timeout(message=LVDT)": 1.0}
    worst = summary["worst"]["angle"]
    assert len(worst) == len(faulted)
    # the worst run's scenario file replays the run exactly (same trace hash)
    w = worst[0]
    row = next(r for r in rows if int(r["run"]) == w["run"])
    res = subprocess.run(
        [sys.executable, "-m", "tools", "run", w["scenario"], "--json"],
        cwd=tmp_path,
        env=_env(),
        capture_output=True,
        text=True,
    )
    assert res.returncode == 0, res.stderr
    assert json.loads(res.stdout)["trace_sha256"] == row["trace_sha256"]


def test_existing_table_needs_resume_or_force(tmp_path, capsys):
    spec = _spec(tmp_path, 2)
    out = tmp_path / "t.csv"
    base = ["campaign", str(spec), "--workers", "0", "--out", str(out)]
    assert main(base) == 0
    first = out.read_bytes()
    assert main(base) == 2
    assert "exists" in capsys.readouterr().err
    assert out.read_bytes() == first
    # a cut-off last row is dropped and its run redone on resume
    out.write_bytes(first[:-20])
    assert main([*base, "--resume"]) == 0
    assert out.read_bytes() == first
    # another campaign may not continue the table
    spec.write_text(spec.read_text().replace("seed = 11", "seed = 12"))
    assert main([*base, "--resume"]) == 2
    assert "another campaign" in capsys.readouterr().err
    assert main([*base, "--force"]) == 0
    assert out.read_bytes() != first


@pytest.mark.slow
def test_sigint_half_way_then_resume_gives_the_uninterrupted_table(tmp_path):
    runs = 12
    spec = _spec(tmp_path, runs)
    whole, cut = tmp_path / "whole.csv", tmp_path / "cut.csv"
    assert main(["campaign", str(spec), "--workers", "0", "--out", str(whole)]) == 0
    cmd = [sys.executable, "-m", "tools", "campaign", str(spec), "--workers", "1", "--out"]
    p = subprocess.Popen(
        [*cmd, str(cut)],
        env=_env(),
        stderr=subprocess.PIPE,
        text=True,
        # a shell's background job ignores SIGINT and its children inherit that: undo it
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    deadline = time.monotonic() + 1800
    while time.monotonic() < deadline and p.poll() is None:
        if cut.exists() and len(cut.read_text().splitlines()) > 1 + runs // 2:
            break
        time.sleep(0.05)
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=900)
    assert p.returncode == 130, err
    assert "--resume" in err
    done = len(_rows(cut))
    assert runs // 2 <= done < runs
    res = subprocess.run(
        [*cmd, str(cut), "--resume", "--json"], env=_env(), capture_output=True, text=True
    )
    assert res.returncode == 0, res.stderr
    doc = json.loads(res.stdout)
    assert doc["resumed"] == done and doc["done_now"] == runs - done
    assert doc["execution"]["executor"] == "dask-local"
    assert cut.read_bytes() == whole.read_bytes()


def _dask_cli(*args: str, log: Path) -> subprocess.Popen:
    """A process of distributed's own command line (``dask scheduler`` / ``dask worker``)."""
    f = log.open("w")
    return subprocess.Popen(
        [sys.executable, "-c", "from dask.cli import run_cli; run_cli()", *args],
        env=_env(),
        stdout=f,
        stderr=subprocess.STDOUT,
        start_new_session=True,
    )


def _scheduler_address(sched_file: Path, proc: subprocess.Popen, log: Path) -> str:
    """The address the scheduler writes into its ``--scheduler-file``, once it is whole: the
    file exists before its JSON is written (seen in a CI run: read empty, JSONDecodeError)."""
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        assert proc.poll() is None, log.read_text()
        try:
            return json.loads(sched_file.read_text())["address"]
        except (FileNotFoundError, json.JSONDecodeError, KeyError):
            time.sleep(0.1)
    raise AssertionError(f"no scheduler address in {sched_file} after 120 s: {log.read_text()}")


@pytest.mark.slow
def test_campaign_on_an_external_dask_cluster_gives_the_in_process_table(tmp_path):
    # a cluster started by distributed's own CLI, as on a real one: a scheduler and a worker
    # process that know nothing of ehpv but its import path
    pytest.importorskip("distributed")
    spec = _spec(tmp_path, 3)
    sched_file = tmp_path / "scheduler.json"
    procs = [
        _dask_cli(
            *("scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard"),
            *("--scheduler-file", str(sched_file)),
            log=tmp_path / "scheduler.txt",
        )
    ]
    try:
        address = _scheduler_address(sched_file, procs[0], tmp_path / "scheduler.txt")
        procs.append(
            _dask_cli(
                *("worker", address, "--nworkers", "1", "--nthreads", "1", "--no-dashboard"),
                log=tmp_path / "worker.txt",
            )
        )
        local, remote = tmp_path / "local.csv", tmp_path / "remote.csv"
        assert main(["campaign", str(spec), "--workers", "0", "--out", str(local)]) == 0
        doc = _ehpv_json("campaign", str(spec), "--scheduler", address, "--out", str(remote))
        assert doc["execution"]["executor"] == address, doc["execution"]
        # a cluster of the user's keeps its settings (the profiler on), and the report says so
        assert doc["execution"]["workers_profiling"] == 1, doc["execution"]
        assert remote.read_bytes() == local.read_bytes()
    finally:
        for p in procs:
            os.killpg(p.pid, signal.SIGTERM)
        for p in procs:
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait()


def test_unreachable_scheduler_is_one_line(tmp_path, capsys):
    spec = _spec(tmp_path, 1)
    code = main(["campaign", str(spec), "--scheduler", "tcp://127.0.0.1:9", "--out",
                 str(tmp_path / "t.csv")])  # fmt: skip
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert "--scheduler tcp://127.0.0.1:9: no Dask scheduler answers" in err
    assert len(err.splitlines()) == 1
    assert not (tmp_path / "t.csv").exists()


@pytest.mark.slow
def test_bench_campaign_pairs_one_and_two_workers_on_identical_tables(tmp_path):
    # the scaling bench: each configuration its own campaign process, the local workers without
    # Dask's profiler, one table for all
    pytest.importorskip("distributed")
    spec = _spec(tmp_path, 4)
    doc = _ehpv_json("bench", "campaign", str(spec), "--runs", "4", "--pairs", "1")
    pair = doc["pairs"][0]
    assert doc["tables_identical"], doc["table_sha256"]
    assert pair["w1"]["workers"] == 1 and pair["w2"]["workers"] == 2
    assert pair["w1"]["workers_profiling"] == 0 == pair["w2"]["workers_profiling"]
    assert pair["ratio"] == pytest.approx(
        pair["w2"]["throughput_runs_per_s"] / pair["w1"]["throughput_runs_per_s"], rel=1e-2
    )


def test_bench_campaign_refuses_a_one_worker_comparison(tmp_path, capsys):
    spec = _spec(tmp_path, 4)
    assert main(["bench", "campaign", str(spec), "--workers", "1"]) == 2
    assert "expected workers >= 2" in capsys.readouterr().err
