"""Every input honest or refused: what was not measured is never scored as if it were.

Gaps, rejected CAN frames, channels that end early, truncated files and implausible values are
refused in one line naming the file, the channel, the time span and the count, or, with
--allow-gaps, cut out of every metric and fit and listed in the JSON. Counts are integers,
effects and runs are given once."""

import json
import re
import warnings

import numpy as np
import pytest

from dbc.errors import ConfigError, DataError
from tests.helpers import synthetic_run
from tools.cli import main
from tools.data import channels as ch
from tools.data.datafiles import read_record, read_run, write_run


@pytest.fixture(autouse=True)
def _quiet():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        yield


def candump_lines(path):
    """(time, line) of a candump -L log."""
    out = []
    for line in path.read_text().splitlines():
        out.append((float(line[1 : line.index(")")]), line))
    return out


def can_without(tmp_path, name, keep):
    """A copy of a 3 s candump log with only the lines ``keep(t, line)`` accepts."""
    full = tmp_path / "full.log"
    if not full.exists():
        write_run(synthetic_run(n=3000), full)
    lines = [ln for t, ln in candump_lines(full) if keep(t, ln)]
    p = tmp_path / name
    p.write_text("\n".join(lines) + "\n")
    return p


def corrupt_lvdt(t, line, t0=1.0, t1=2.0):
    """The line with its LVDT data byte 0 flipped (checksum fails) inside [t0, t1)."""
    if " 110#" not in line or not t0 <= t < t1:
        return line
    head, data = line.rsplit("#", 1)
    parts = data.split()
    b = bytearray(bytes.fromhex(parts[0]))
    b[0] ^= 0x55
    return head + "#" + " ".join([b.hex().upper(), *parts[1:]])


def mdf_with_short_channel(path, n=3200, short="pressure_a", keep=1000):
    """An MDF4 record where one channel covers only its first ``keep`` samples."""
    from asammdf import MDF, Signal

    run = synthetic_run(n=n)
    mdf = MDF(version="4.10")
    sigs = []
    for c in (c for c in ch.CHANNEL_NAMES[1:] if c in run.data):
        s = Signal(ch.from_si(c, run[c]), run.t, name=c, unit=ch.file_unit(c))
        if c == short:
            mdf.append([Signal(s.samples[:keep], run.t[:keep], name=c, unit=s.unit)])
        else:
            sigs.append(s)
    mdf.append(sigs)
    mdf.save(path, overwrite=True)
    return path


def _refused(p, *words):
    with pytest.raises(DataError) as e:
        read_record(p)
    msg = str(e.value)
    assert "\n" not in msg and str(p.name) in msg
    for w in words:
        assert w in msg, msg
    return msg


# ------------------------------------------------------------------ CAN logs


def test_can_second_without_frames_refused_or_left_out(tmp_path):
    p = can_without(tmp_path, "sec.log", lambda t, ln: not 1.0 <= t < 2.0)
    _refused(p, "no samples from", "to 2 s", "missing", "--allow-gaps")
    runs = read_record(p, allow_gaps=True)
    assert len(runs) == 2
    acc = runs[0].account
    assert not acc.to_json()["complete"]
    assert all(s.t0 < 1.0 and s.t1 >= 2.0 for s in acc.excluded if s.reason == "gap")
    for r in runs:  # no sample of any piece lies in the hole
        assert not np.any((r.t > 1.0) & (r.t < 2.0))


def test_can_message_missing_for_one_second(tmp_path):
    p = can_without(tmp_path, "miss.log", lambda t, ln: not (" 200#" in ln and 1.0 <= t < 2.0))
    msg = _refused(p, "pressure_a", "no samples from 0.999 to 2 s", "1000 missing")
    assert "span" in msg
    acc = read_record(p, allow_gaps=True)[0].account
    assert {s.channel for s in acc.excluded} == {"pressure_a", "pressure_b", "flow_a", "flow_b"}


def test_can_rejected_frames_are_counted_and_refused(tmp_path):
    full = tmp_path / "full.log"
    write_run(synthetic_run(n=3000), full)
    p = tmp_path / "crc.log"
    p.write_text("\n".join(corrupt_lvdt(t, ln) for t, ln in candump_lines(full)) + "\n")
    _refused(p, "spool_position", "rejected", "1000")
    runs = read_record(p, allow_gaps=True)
    acc = runs[0].account
    assert acc.rejected == {"LVDT": {"checksum": 1000}}
    assert acc.to_json()["rejected_frames"]["LVDT"]["checksum"] == 1000
    assert [s.reason for s in acc.excluded] == ["rejected"]


@pytest.mark.parametrize("suffix", [".asc", ".blf"])
def test_can_log_cut_in_half_is_refused(tmp_path, suffix):
    full = write_run(synthetic_run(n=3000), tmp_path / f"full{suffix}")
    b = full.read_bytes()
    p = tmp_path / f"half{suffix}"
    p.write_bytes(b[: len(b) // 2])
    _refused(p, "truncated")
    acc = read_record(p, allow_gaps=True)[0].account
    assert acc.excluded[-1].reason == "truncated"


def test_log_cut_mid_line_is_refused(tmp_path):
    full = write_run(synthetic_run(n=3000), tmp_path / "full.log")
    b = full.read_bytes()
    cut = b.index(b"\n", len(b) // 2) + 9
    p = tmp_path / "half.log"
    p.write_bytes(b[:cut])
    _refused(p, "unreadable")


def _candump_with_header(tmp_path, name, garbage_at=None):
    """The 3 s candump log with comment lines on top and, at line index ``garbage_at``, a
    line that is no frame put in place of the frame there (or added, when None)."""
    full = tmp_path / "full.log"
    if not full.exists():
        write_run(synthetic_run(n=3000), full)
    lines = full.read_text().splitlines()
    if garbage_at is None:
        lines.insert(len(lines) // 2, "interface can0 went down, resumed")
    else:
        lines[garbage_at] = "interface can0 went down, resumed"
    head = ["# candump -l can0 can1, 2026-12-17", "; DAQ rig 3", "// ehpv test", ""]
    p = tmp_path / name
    p.write_text("\n".join(head + lines) + "\n")
    return p


@pytest.mark.parametrize("name", ["rig.log", "rig.txt"])
def test_candump_with_comments_is_read_and_skipped_lines_counted(tmp_path, capsys, name):
    p = _candump_with_header(tmp_path, name)
    (run,) = read_record(p)
    acc = run.account
    assert acc.skipped_lines == 1  # the inserted line; comments and blank lines are no loss
    assert acc.to_json()["complete"] and acc.to_json()["skipped_lines"] == 1
    assert any("1 line(s) that are no candump frame" in n and "line " in n for n in acc.notes)
    assert acc.format == ("can.log" if name.endswith(".log") else "can.candump")
    ref = read_run(tmp_path / "full.log")  # the same frames without the header
    assert np.array_equal(run.t, ref.t) and np.array_equal(run["pressure_a"], ref["pressure_a"])
    rc = main(["validate", str(p), "--json"])
    out, err = capsys.readouterr()
    assert rc == 0, err
    (doc_acc,) = json.loads(out)["inputs"]
    assert doc_acc["skipped_lines"] == 1 and doc_acc["format"] == acc.format


def test_a_skipped_line_that_held_a_frame_is_a_counted_gap(tmp_path):
    full = tmp_path / "full.log"
    write_run(synthetic_run(n=3000), full)
    k = next(i for i, ln in enumerate(full.read_text().splitlines()) if " 110#" in ln and i > 2000)
    p = _candump_with_header(tmp_path, "lost.log", garbage_at=k)
    _refused(p, "spool_position", "missing", "--allow-gaps")
    runs = read_record(p, allow_gaps=True)
    acc = runs[0].account
    assert acc.skipped_lines == 1
    assert [(s.channel, s.reason, s.count) for s in acc.excluded if s.reason == "gap"] == [
        ("spool_position", "gap", 1)
    ]


# ------------------------------------------------------------------ MDF4, CSV


def test_mdf_channel_ending_early_is_not_held_to_the_end(tmp_path):
    p = mdf_with_short_channel(tmp_path / "early.mf4")
    _refused(p, "pressure_a", "ends early", "0.999 to 3.199 s")
    run = read_run(p, allow_gaps=True)
    assert run.t[-1] <= 0.999 + 1e-9  # only what pressure_a measured is scored
    assert run.account.excluded[0].reason == "ends_early"


def test_csv_gap_is_not_filled(tmp_path, capsys):
    run = synthetic_run(n=3000)
    run.t = run.t.copy()
    run.t[1500:] += 1.0
    p = write_run(run, tmp_path / "gap.csv")
    _refused(p, "'time'", "no samples from 1.499 to 2.5 s", "1000 missing")
    pieces = read_record(p, allow_gaps=True)
    assert [len(r.t) for r in pieces] == [1500, 1500]  # the samples as measured, none made up
    # the span is listed in the JSON of the command that used the run
    rc = main(["validate", str(p), "--allow-gaps", "--json"])
    out = capsys.readouterr().out
    assert rc == 0
    doc = json.loads(out)
    (acc,) = doc["inputs"]
    assert acc["complete"] is False
    assert acc["excluded"][0] == {
        "channel": "time",
        "t0_s": pytest.approx(1.499),
        "t1_s": pytest.approx(2.5),
        "count": 1000,
        "reason": "gap",
    }
    assert len(doc["runs"]) == 2
    rep = tmp_path / "rep"  # and in the report
    assert main(["validate", str(p), "--allow-gaps", "--report", str(rep)]) == 0
    out = capsys.readouterr().out
    assert "input: " in out and "time gap 1.499 to 2.5 s (1000)" in out
    (rep_acc,) = json.loads((rep / "validate.json").read_text())["inputs"]
    assert rep_acc["excluded"] == acc["excluded"]


def test_huge_value_refused_and_json_strict(tmp_path, capsys):
    run = synthetic_run(n=1500)
    run.data["pressure_a"] = run.data["pressure_a"].copy()
    run.data["pressure_a"][700] = 1e305
    p = write_run(run, tmp_path / "huge.csv")
    rc = main(["validate", str(p), "--json"])
    out, err = capsys.readouterr()
    assert rc == 2 and "implausible" in err and "pressure_a" in err
    assert out == ""
    rc = main(["diagnose", str(p), "--json", "--workers", "0"])
    err = capsys.readouterr().err
    assert rc == 2 and "implausible" in err and "delay" not in err


def test_validate_json_has_no_nan(tmp_path, capsys):
    run = synthetic_run(n=1500)
    for c in ("flow_b", "pressure_b"):
        run.data[c] = np.zeros_like(run.data[c])  # constant: R^2 and t-test undefined
    p = write_run(run, tmp_path / "flat.csv")
    assert main(["validate", str(p), "--json"]) == 0
    out = capsys.readouterr().out

    def no_constant(x):
        raise AssertionError(f"{x} in the JSON")

    json.loads(out, parse_constant=no_constant)


@pytest.mark.parametrize("t_last", [1e6, 1e300])
def test_bad_time_stamp_refused_before_any_grid(tmp_path, t_last):
    import tracemalloc

    run = synthetic_run(n=1000)
    run.t = run.t.copy()
    run.t[-1] = t_last
    p = write_run(run, tmp_path / "late.csv")
    tracemalloc.start()
    try:
        _refused(p, "'time'", "at most 3600 s")
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 50e6  # no grid of 1e9 samples was allocated


# ------------------------------------------------------------------ counts, effects, runs


def test_counts_are_integers(tmp_path):
    from plant.effects import apply_effects
    from plant.params import DEFAULT_PATH, load_params

    with pytest.raises(ConfigError, match="whole number"):
        apply_effects(load_params(), {"pump_ripple": {"amplitude": 0.2, "teeth": 16.49}})
    text = DEFAULT_PATH.read_text()
    for key, bad in (("teeth", "11.5"), ("max_newton", "6.5")):
        lines = [
            re.sub(r"value = [0-9.]+", f"value = {bad}", ln) if ln.startswith(f"{key} =") else ln
            for ln in text.splitlines()
        ]
        f = tmp_path / f"{key}.toml"
        f.write_text("\n".join(lines) + "\n")
        with pytest.raises(ConfigError, match=f"{key}.*whole number"):
            load_params(f)
    assert load_params(overrides={"pump.teeth": 12.0})["pump.teeth"] == 12.0


def _simulate(capsys, out, *effects):
    argv = ["simulate", "--scenario", "paper:1400:0.21:left", "--duration", "1"]
    argv += ["--noise", "none", "--out", str(out)]
    for e in effects:
        argv += ["--effect", e]
    rc = main(argv)
    return rc, capsys.readouterr().err


@pytest.mark.parametrize(
    "effects",
    [
        ("delay:time=0.01", "delay:time=0.02"),
        ("delay:time=0.01,time=0.02",),
        ("sensor_offset:channel=pressure_a,offset=1", "sensor_offset:channel=pressure_a,offset=2"),
    ],
)
def test_an_effect_or_parameter_given_twice_is_refused(tmp_path, capsys, effects):
    rc, err = _simulate(capsys, tmp_path / "x.csv", *effects)
    assert rc == 2 and "twice" in err and len(err.strip().splitlines()) == 1, err
    assert not (tmp_path / "x.csv").exists()


def test_sensor_effects_on_two_channels_both_act(tmp_path, capsys):
    two = ("sensor_offset:channel=pressure_a,offset=2", "sensor_offset:channel=flow_a,offset=1")
    assert _simulate(capsys, tmp_path / "two.csv", *two)[0] == 0
    assert _simulate(capsys, tmp_path / "nom.csv")[0] == 0
    a, b = read_run(tmp_path / "two.csv"), read_run(tmp_path / "nom.csv")
    assert np.mean(a["pressure_a"] - b["pressure_a"]) == pytest.approx(2e5, rel=1e-6)
    assert np.mean(a["flow_a"] - b["flow_a"]) == pytest.approx(1 / 6e4, rel=1e-6)
    assert np.mean(a["pressure_b"] - b["pressure_b"]) == pytest.approx(0.0, abs=1e-6)


def test_a_run_given_twice_is_refused(tmp_path, capsys):
    a = write_run(synthetic_run(n=800), tmp_path / "good1.csv")
    b = tmp_path / "copy.csv"
    b.write_bytes(a.read_bytes())
    for argv in ([str(a), str(a)], [str(a), str(b)]):
        rc = main(["diagnose", *argv, "--workers", "0"])
        err = capsys.readouterr().err
        assert rc == 2 and "same record" in err, err


def _gapped_csv(path, n=3000, seed=1):
    """A CSV record with a 1 s gap in its middle: two pieces with --allow-gaps."""
    run = synthetic_run(n=n, seed=seed)
    run.t = run.t.copy()
    run.t[n // 2 :] += 1.0
    return write_run(run, path)


def test_pieces_of_one_file_stay_on_one_side_of_the_split(tmp_path):
    from tools.data.datafiles import read_runs
    from tools.diagnosis.engine import split_runs

    a = _gapped_csv(tmp_path / "a.csv")
    b = write_run(synthetic_run(n=1500, seed=2), tmp_path / "b.csv")
    c = _gapped_csv(tmp_path / "c.csv", seed=3)
    runs = read_runs([a, b, c], allow_gaps=True)
    assert len(runs) == 5
    train, held = split_runs(runs)
    assert {r.source for r in train} == {str(a), str(c)} and {r.source for r in held} == {str(b)}
    assert len(train) == 4  # both pieces of a and of c
    one = read_runs([a], allow_gaps=True)  # a single file: split in time, training first
    train, held = split_runs(one)
    assert len(train) == 1 and len(held) == 1 and train[0].t[-1] < held[0].t[0]


def test_the_split_is_in_the_input_account(tmp_path):
    from types import SimpleNamespace

    from tools.data.datafiles import accounts, read_runs
    from tools.diagnosis.engine import split_runs
    from tools.diagnosis.passes import mark_split

    a = _gapped_csv(tmp_path / "a.csv")
    b = write_run(synthetic_run(n=1500, seed=2), tmp_path / "b.csv")
    runs = read_runs([a, b], allow_gaps=True)
    train, held = split_runs(runs)
    mark_split(runs, SimpleNamespace(train=[r.name for r in train], held=[r.name for r in held]))
    assert [(x["file"], x["split"]) for x in accounts(runs)] == [
        (str(a), "training"),
        (str(b), "held-out"),
    ]
    assert runs[0].account.summary().endswith("; training")
    one = read_runs([a], allow_gaps=True)
    train, held = split_runs(one)
    mark_split(one, SimpleNamespace(train=[r.name for r in train], held=[r.name for r in held]))
    (acc,) = accounts(one)
    assert re.fullmatch(
        r"split in time: training 0 to 1\.499 s, held-out 2\.5 to 3\.999 s", acc["split"]
    ), acc["split"]


@pytest.mark.slow
def test_diagnose_json_says_which_file_was_held_out(tmp_path, capsys):
    a = _gapped_csv(tmp_path / "a.csv")
    b = write_run(synthetic_run(n=1500, seed=2), tmp_path / "b.csv")
    rc = main(["diagnose", str(a), str(b), "--allow-gaps", "--workers", "0", "--json"])
    out, err = capsys.readouterr()
    assert rc == 0, err
    doc = json.loads(out)
    assert [(x["file"], x["split"]) for x in doc["inputs"]] == [
        (str(a), "training"),
        (str(b), "held-out"),
    ]
    assert doc["overall"]["runs"] == ["b"]  # the held-out runs: no piece of a among them
