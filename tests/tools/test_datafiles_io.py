"""Readers and writers: round trips, and one clear DataError for each kind of broken file."""

import os
import warnings

import numpy as np
import pytest

from dbc.errors import DataError
from tests.helpers import synthetic_run
from tools.data import channels as ch
from tools.data.datafiles import DataWarning, read_run, write_run


@pytest.mark.parametrize("suffix", [".csv", ".mf4"])
def test_round_trip(tmp_path, suffix):
    run = synthetic_run()
    run.data["cutoff_open"] = (run.t > 0.02).astype(float)  # the optional input, when present
    path = write_run(run, tmp_path / f"r{suffix}")
    back = read_run(path)
    assert back.t == pytest.approx(run.t, abs=1e-9)
    for n in ch.CHANNEL_NAMES[1:]:
        np.testing.assert_allclose(
            back[n], run[n], rtol=1e-7, atol=1e-12 * max(1, np.max(np.abs(run[n])))
        )


@pytest.mark.parametrize("suffix", [".csv", ".mf4"])
def test_never_overwrites_without_force(tmp_path, suffix):
    run = synthetic_run()
    path = tmp_path / f"r{suffix}"
    write_run(run, path)
    before = path.read_bytes()
    with pytest.raises(DataError, match=r"exists.*--force"):
        write_run(synthetic_run(seed=5), path)
    assert path.read_bytes() == before
    write_run(synthetic_run(seed=5), path, force=True)
    assert path.read_bytes() != before
    assert sorted(os.listdir(tmp_path)) == [path.name]  # no temporary left behind


def test_file_holds_channels_only(tmp_path):
    path = write_run(synthetic_run(), tmp_path / "r.csv")
    head = path.read_text().splitlines()[0]
    kept = [n for n in ch.CHANNEL_NAMES if n not in ch.OPTIONAL_CHANNELS]  # none the run lacks
    assert head == ",".join(f"{n} [{ch.file_unit(n)}]" for n in kept)
    assert "cutoff_open" not in read_run(path).data  # read back without it: open throughout


def _csv(tmp_path, text, name="bad.csv"):
    p = tmp_path / name
    p.write_text(text)
    return p


def _good_csv(tmp_path):
    return write_run(synthetic_run(n=50), tmp_path / "good.csv")


def test_wrong_unit(tmp_path):
    p = _good_csv(tmp_path)
    p2 = _csv(tmp_path, p.read_text().replace("pressure_a [bar]", "pressure_a [psi]"))
    with pytest.raises(DataError, match=r"bad\.csv.*'pressure_a'.*'psi'.*expected 'bar'"):
        read_run(p2)


def test_misnamed_and_missing_channel(tmp_path):
    p = _good_csv(tmp_path)
    p2 = _csv(tmp_path, p.read_text().replace("flow_b [L/min]", "flowB [L/min]"))
    with pytest.raises(DataError, match=r"bad\.csv.*'flowB'.*not in the schema"):
        read_run(p2)
    lines = p.read_text().splitlines()
    cut = [",".join(f.split(",")[:-2]) for f in lines]  # drop wheel_angle_right, hydraulic_power
    p3 = _csv(tmp_path, "\n".join(cut), "miss.csv")
    with pytest.raises(DataError, match=r"miss\.csv.*'wheel_angle_right' is missing.*\[deg\]"):
        read_run(p3)


def test_truncated_and_non_monotonic(tmp_path):
    p = _good_csv(tmp_path)
    text = p.read_text()
    before = text
    trunc = _csv(tmp_path, text[: len(text) - 40], "trunc.csv")
    with pytest.raises(DataError, match=r"trunc\.csv.*line \d+.*expected 12.*truncated"):
        read_run(trunc)
    lines = text.splitlines()
    lines[10], lines[11] = lines[11], lines[10]
    nm = _csv(tmp_path, "\n".join(lines), "nm.csv")
    with pytest.raises(DataError, match=r"nm\.csv.*'time' is not monotonic.*sample 10"):
        read_run(nm)
    assert p.read_text() == before  # inputs untouched


def test_resampling_warns(tmp_path):
    run = synthetic_run(n=200)
    run.t = run.t.copy()
    run.t[100:] += 0.5e-3  # one long interval
    p = write_run(run, tmp_path / "jit.csv")
    with pytest.warns(DataWarning, match="resampled"):
        back = read_run(p)
    assert np.allclose(np.diff(back.t), 1e-3)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        read_run(write_run(synthetic_run(n=200), tmp_path / "ok.csv"))


def test_two_row_header_and_semicolons(tmp_path):
    p = _good_csv(tmp_path)
    lines = p.read_text().splitlines()
    names = [f.split(" [")[0] for f in lines[0].split(",")]
    units = [f.split(" [")[1][:-1] for f in lines[0].split(",")]
    text = "\n".join(
        [";".join(names), ";".join(units)] + [ln.replace(",", ";") for ln in lines[1:]]
    )
    back = read_run(_csv(tmp_path, "# Q.brixx export\n" + text, "daq.csv"))
    assert back["pressure_a"] == pytest.approx(read_run(p)["pressure_a"])


def test_missing_file_and_suffix(tmp_path):
    with pytest.raises(DataError, match="no such file"):
        read_run(tmp_path / "nope.csv")
    q = tmp_path / "x.xyz"
    q.write_text("1")
    with pytest.raises(DataError, match="unknown suffix"):
        read_run(q)


def test_mdf_wrong_unit(tmp_path):
    from asammdf import MDF, Signal

    run = synthetic_run(n=100)
    mdf = MDF(version="4.10")
    sigs = [
        Signal(
            ch.from_si(n, run[n]),
            run.t,
            name=n,
            unit=("psi" if n == "pressure_b" else ch.file_unit(n)),
        )
        for n in ch.CHANNEL_NAMES[1:]
        if n in run.data
    ]
    mdf.append(sigs)
    mdf.save(tmp_path / "u.mf4", overwrite=True)
    with pytest.raises(DataError, match=r"u\.mf4.*'pressure_b'.*'psi'.*'bar'"):
        read_run(tmp_path / "u.mf4")


@pytest.mark.parametrize("suffix", [".log", ".asc", ".blf"])
def test_can_log_round_trip_through_dbc(tmp_path, suffix):
    run = synthetic_run(n=600)
    path = write_run(run, tmp_path / f"r{suffix}")
    with pytest.warns(DataWarning, match="held onto a uniform 1000 Hz grid"):
        back = read_run(path)
    assert back.dt == pytest.approx(1e-3)
    n = min(len(back.t), len(run.t)) - 120  # the common record ends at the last DAQ_Status
    for chan, tol in [("pressure_a", 0.01e5), ("flow_a", 0.011 / 6e4), ("spool_command", 5e-7)]:
        np.testing.assert_allclose(back[chan][:n], run[chan][:n], atol=tol)
    assert np.max(np.abs(back["wheel_angle_left"][:n] - run["wheel_angle_left"][:n])) < 0.01


def test_can_log_missing_message(tmp_path):
    import can

    path = tmp_path / "only.log"
    from dbc import Codec, load_database

    codec = Codec(load_database("steering_io"))
    with can.Logger(str(path)) as lg:
        for k in range(50):
            sig = {"PressureA": 1e6, "PressureB": 0, "FlowA": 0, "FlowB": 0}
            lg.on_message_received(codec.encode("DAQ_Hydraulics", sig, t=k * 1e-3))
    with pytest.raises(DataError, match=r"only\.log.*'spool_position' is missing.*LVDT"):
        read_run(path)
