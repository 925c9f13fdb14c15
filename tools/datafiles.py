"""Readers and writers of runs: CSV (a DAQ export), ASAM MDF4 (asammdf), CAN logs (python-can).

Every reader returns a :class:`Run` on the channel schema of :mod:`tools.channels` in SI units
on a uniform time base. Every broken input ends in one :class:`dbc.errors.DataError` naming the
file, the channel and what was expected: a wrong unit, a missing or misnamed channel, a
truncated record, a non-monotonic time base. A reader never modifies its input; a non-uniform
or multi-rate time base is resampled only with a :class:`DataWarning`. A writer never
overwrites an existing file unless ``force=True`` and writes through a temporary file, so an
interrupted write never leaves half a file under the final name.

A run file holds the channels and nothing else: no metadata about how the run was made.

CAN logs (``.asc``, ``.blf``, ``.log``, ``.trc`` and python-can's ``.csv``) are read with
``can.LogReader`` and decoded through the project's DBC codec (:mod:`dbc`): ``DAQ_Hydraulics``
(pressures, flows), ``DAQ_Status`` (oil temperature, DAQ engine speed), ``LVDT`` (spool
position), ``SolenoidDrive`` (spool command = drive * full stroke), ``WheelAngleLeft`` /
``WheelAngleRight`` and ``EEC1`` (engine speed). Frames are sorted to their bus by identifier
format: 29-bit frames on the tractor bus, 11-bit frames on the steering I/O bus.
"""

from __future__ import annotations

import csv
import difflib
import io
import os
import tempfile
import warnings
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dbc.errors import DataError
from tools import channels as ch

SAMPLE_RATE = 1000.0  # Hz, the reference DAQ's rate
SPOOL_STROKE = 4e-3  # m, full spool stroke: SolenoidDrive 1.0 = 4 mm set-point (paper)
_JITTER = 0.01  # relative deviation of a sample interval still taken as uniform
CAN_SUFFIXES = (".asc", ".blf", ".log", ".trc")
MDF_SUFFIXES = (".mf4", ".mdf")


class DataWarning(UserWarning):
    """A data file was read but changed on the way in (resampled, re-gridded)."""


@dataclass
class Run:
    """One record on the channel schema, SI units, uniform time base ``t`` [s]."""

    name: str
    t: np.ndarray
    data: dict[str, np.ndarray]
    source: str = ""
    notes: list[str] = field(default_factory=list)

    def __getitem__(self, channel: str) -> np.ndarray:
        if channel == "time":
            return self.t
        return self.data[channel]

    @property
    def dt(self) -> float:
        """Sample interval [s]."""
        return float(self.t[1] - self.t[0]) if len(self.t) > 1 else 0.0

    @property
    def duration(self) -> float:
        return float(self.t[-1] - self.t[0]) if len(self.t) else 0.0

    def copy(self) -> Run:
        return Run(
            self.name, self.t.copy(), {k: v.copy() for k, v in self.data.items()}, self.source
        )


# ----------------------------------------------------------------------------- checks


def _suggest(name: str) -> str:
    close = difflib.get_close_matches(name, ch.CHANNEL_NAMES, n=1, cutoff=0.6)
    return f" (did you mean {close[0]!r}?)" if close else ""


def _check_columns(names: Iterable[str], source: str) -> None:
    names = list(names)
    for n in names:
        if n not in ch.CHANNELS:
            raise DataError(
                f"{source}: channel {n!r} is not in the schema{_suggest(n)}; expected channels "
                f"{', '.join(ch.CHANNEL_NAMES)}"
            )
    seen = set()
    for n in names:
        if n in seen:
            raise DataError(f"{source}: channel {n!r} appears twice; expected each channel once")
        seen.add(n)
    missing = [n for n in ch.CHANNEL_NAMES if n not in seen and n not in ch.DERIVED_CHANNELS]
    if missing:
        exp = ch.file_unit(missing[0])
        raise DataError(
            f"{source}: channel {missing[0]!r} is missing; expected a column "
            f"'{missing[0]} [{exp}]'"
            + (f" (also missing: {', '.join(missing[1:])})" if missing[1:] else "")
        )


def _check_time(t: np.ndarray, source: str) -> None:
    if len(t) < 2:
        raise DataError(f"{source}: channel 'time' has {len(t)} sample(s); expected at least 2")
    if not np.all(np.isfinite(t)):
        i = int(np.flatnonzero(~np.isfinite(t))[0])
        raise DataError(f"{source}: channel 'time' is not finite at sample {i}; expected numbers")
    d = np.diff(t)
    if np.any(d <= 0):
        i = int(np.flatnonzero(d <= 0)[0]) + 1
        raise DataError(
            f"{source}: channel 'time' is not monotonic at sample {i} "
            f"(t = {t[i]:.6g} s after {t[i - 1]:.6g} s); expected strictly increasing time"
        )


def finish_run(
    name: str, t: np.ndarray, data: dict[str, np.ndarray], source: str, rate: float | None = None
) -> Run:
    """Check a record, derive missing Eq. 1 power, resample to a uniform grid (with a warning).

    ``rate`` forces a resampling rate [Hz]; by default a uniform record is kept as it is and a
    non-uniform one goes onto a grid at its median rate.
    """
    t = np.asarray(t, dtype=float)
    _check_time(t, source)
    for n, v in data.items():
        if len(v) != len(t):
            raise DataError(
                f"{source}: channel {n!r} has {len(v)} samples but 'time' has {len(t)}; "
                "expected equal lengths (truncated record?)"
            )
        if not np.all(np.isfinite(v)):
            i = int(np.flatnonzero(~np.isfinite(v))[0])
            raise DataError(
                f"{source}: channel {n!r} is empty or not finite at sample {i} "
                f"(t = {t[i]:.6g} s); expected a number in {ch.file_unit(n)}"
            )
    if "hydraulic_power" not in data:
        data["hydraulic_power"] = ch.hydraulic_power(
            data["pressure_a"], data["pressure_b"], data["flow_a"], data["flow_b"]
        )
    d = np.diff(t)
    med = float(np.median(d))
    target = 1.0 / rate if rate else med
    uniform = np.max(np.abs(d - med)) <= _JITTER * med
    notes: list[str] = []
    if (rate and abs(med - target) > _JITTER * target) or not uniform:
        n = int(np.floor((t[-1] - t[0]) / target + 1e-9)) + 1
        grid = t[0] + target * np.arange(n)
        msg = (
            f"{source}: time base is not uniform at {1.0 / target:.6g} Hz "
            f"(median interval {med * 1e3:.4g} ms, worst {np.max(d) * 1e3:.4g} ms); "
            f"resampled linearly onto {n} samples at {1.0 / target:.6g} Hz"
        )
        warnings.warn(msg, DataWarning, stacklevel=3)
        notes.append(msg)
        data = {k: np.interp(grid, t, v) for k, v in data.items()}
        t = grid
    return Run(name, t, {k: np.asarray(v, float) for k, v in data.items()}, source, notes)


# ----------------------------------------------------------------------------- CSV


def _split_header(field_: str) -> tuple[str, str | None]:
    f = field_.strip().strip('"')
    for o, c in (("[", "]"), ("(", ")")):
        if f.endswith(c) and o in f:
            i = f.rindex(o)
            return f[:i].strip(), f[i + 1 : -1].strip()
    if "/" in f and f.split("/", 1)[0] in ch.CHANNELS:
        a, b = f.split("/", 1)
        return a.strip(), b.strip()
    return f, None


def _is_can_csv(first: str) -> bool:
    return first.replace(" ", "").lower().startswith("timestamp,arbitration_id")


def read_csv(path: str | os.PathLike, rate: float | None = None) -> Run:
    """Read a DAQ export: one header row ``name [unit]`` (or a name row and a unit row), then
    one row per sample; ``#`` lines are comments. Delimiter ``,``, ``;`` or tab."""
    path = Path(path)
    src = str(path)
    try:
        text = path.read_text(encoding="utf-8-sig")
    except OSError as exc:
        raise DataError(
            f"{src}: cannot read ({exc.strerror}); expected a readable CSV file"
        ) from exc
    except UnicodeDecodeError as exc:
        raise DataError(f"{src}: not a text file; expected a CSV DAQ export") from exc
    lines = [
        (i + 1, ln)
        for i, ln in enumerate(text.splitlines())
        if ln.strip() and not ln.lstrip().startswith("#")
    ]
    if not lines:
        raise DataError(f"{src}: empty; expected a header 'time [s],...' and samples")
    header = lines[0][1]
    delim = max((",", ";", "\t"), key=header.count)
    fields = next(csv.reader([header], delimiter=delim))
    names, units = zip(*(_split_header(f) for f in fields), strict=True)
    names, units = list(names), list(units)
    body = lines[1:]
    if any(u is None for u in units):
        if body and not _looks_numeric(body[0][1], delim):
            units = [u.strip().strip('"') for u in next(csv.reader([body[0][1]], delimiter=delim))]
            body = body[1:]
            if len(units) != len(names):
                raise DataError(
                    f"{src}: unit row has {len(units)} fields for {len(names)} channels"
                )
        else:
            n = names[[u is None for u in units].index(True)]
            raise DataError(
                f"{src}: channel {n!r} has no unit; expected "
                f"'{n} [{ch.file_unit(n) if n in ch.CHANNELS else '?'}]'"
            )
    _check_columns(names, src)
    for n, u in zip(names, units, strict=True):
        ch.check_unit(n, u, src)
    ncol = len(names)
    for lineno, ln in body:
        k = ln.count(delim) + 1
        if k != ncol:
            raise DataError(
                f"{src}: line {lineno} has {k} fields; expected {ncol} "
                f"({'truncated record' if k < ncol else 'extra fields'})"
            )
    if not body:
        raise DataError(f"{src}: no samples after the header; expected one row per sample")
    try:
        arr = np.loadtxt(io.StringIO("\n".join(ln for _, ln in body)), delimiter=delim, ndmin=2)
    except ValueError as exc:
        bad = _first_bad_field(body, delim, names)
        raise DataError(f"{src}: {bad or exc}") from exc
    cols = {n: ch.to_si(n, arr[:, i]) for i, n in enumerate(names)}
    t = cols.pop("time")
    return finish_run(path.stem, t, cols, src, rate)


def _looks_numeric(line: str, delim: str) -> bool:
    try:
        float(line.split(delim)[0])
        return True
    except ValueError:
        return False


def _first_bad_field(body, delim, names) -> str | None:
    for lineno, ln in body:
        for j, f in enumerate(ln.split(delim)):
            try:
                float(f)
            except ValueError:
                return (
                    f"line {lineno}, channel {names[j]!r}: {f.strip()!r} is not a number; "
                    f"expected a number in {ch.file_unit(names[j])}"
                )
    return None


def write_csv(run: Run, path: str | os.PathLike, force: bool = False) -> Path:
    """Write ``run`` as a DAQ export: header ``name [unit]``, engineering units, a row a sample."""
    path = Path(path)
    cols = [ch.from_si("time", run.t)] + [ch.from_si(n, run.data[n]) for n in ch.CHANNEL_NAMES[1:]]
    header = ",".join(f"{n} [{ch.file_unit(n)}]" for n in ch.CHANNEL_NAMES)
    buf = io.StringIO()
    fmt = ["%.6f"] + ["%.9g"] * (len(cols) - 1)
    np.savetxt(buf, np.column_stack(cols), delimiter=",", fmt=fmt, header=header, comments="")
    return _atomic_write(path, buf.getvalue().encode(), force)


# ----------------------------------------------------------------------------- MDF4


def read_mdf(path: str | os.PathLike, rate: float | None = None) -> Run:
    """Read an ASAM MDF4 file written by a DAQ or by :func:`write_mdf` (asammdf)."""
    from asammdf import MDF

    path = Path(path)
    src = str(path)
    if not path.is_file():
        raise DataError(f"{src}: no such file; expected an MDF4 file")
    try:
        mdf = MDF(str(path))
    except Exception as exc:  # asammdf raises many kinds on a broken file
        raise DataError(f"{src}: not a readable MDF4 file ({exc}); expected ASAM MDF 4.x") from exc
    try:
        names = [n for n in mdf.channels_db if not n.startswith("$") and n not in ("t", "time")]
        names = [n for n in names if not _is_master(mdf, n)]
        if any(n.startswith("CAN_DataFrame") for n in names):
            raise DataError(f"{src}: holds raw CAN frames; read it as a CAN log, expected channels")
        _check_columns(["time", *names], src)
        sigs = {}
        for n in names:
            s = mdf.get(n)
            ch.check_unit(n, s.unit or "", src)
            sigs[n] = (np.asarray(s.timestamps, float), ch.to_si(n, np.asarray(s.samples, float)))
    finally:
        mdf.close()
    t = next(iter(sigs.values()))[0]
    same = all(len(ts) == len(t) and np.array_equal(ts, t) for ts, _ in sigs.values())
    if not same:
        lens = {n: len(ts) for n, (ts, _) in sigs.items()}
        ref = max(lens, key=lambda n: lens[n])
        t = sigs[ref][0]
        _check_time(t, src)
        msg = (
            f"{src}: channels have different time bases; resampled onto {ref!r}'s {len(t)} samples"
        )
        warnings.warn(msg, DataWarning, stacklevel=2)
        data = {}
        for n, (ts, v) in sigs.items():
            _check_time(ts, f"{src} channel {n!r}")
            data[n] = np.interp(t, ts, v)
    else:
        data = {n: v for n, (_, v) in sigs.items()}
    return finish_run(path.stem, t, data, src, rate)


def _is_master(mdf, name: str) -> bool:
    try:
        gi, ci = mdf.channels_db[name][0]
        return mdf.groups[gi].channels[ci].channel_type in (2, 3)  # master / virtual master
    except Exception:
        return False


def write_mdf(run: Run, path: str | os.PathLike, force: bool = False) -> Path:
    """Write ``run`` as ASAM MDF 4.10: one channel group, time as master, engineering units."""
    from asammdf import MDF, Signal

    path = Path(path)
    _refuse_existing(path, force)
    mdf = MDF(version="4.10")
    t = ch.from_si("time", run.t)
    sigs = [
        Signal(
            samples=ch.from_si(n, run.data[n]),
            timestamps=t,
            name=n,
            unit=ch.file_unit(n),
            comment=ch.CHANNELS[n].description,
        )
        for n in ch.CHANNEL_NAMES[1:]
    ]
    mdf.append(sigs, comment="ehpv run")
    fd, tmp = tempfile.mkstemp(suffix=path.suffix or ".mf4", dir=path.parent or ".")
    os.close(fd)
    try:
        out = mdf.save(tmp, overwrite=True)
        mdf.close()
        os.replace(out, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return path


# ----------------------------------------------------------------------------- CAN logs

# DBC message/signal -> channel; first listed source wins when several are in the log
_CAN_SOURCES: dict[str, list[tuple[str, str, float]]] = {
    "pressure_a": [("DAQ_Hydraulics", "PressureA", 1.0)],
    "pressure_b": [("DAQ_Hydraulics", "PressureB", 1.0)],
    "flow_a": [("DAQ_Hydraulics", "FlowA", 1.0)],
    "flow_b": [("DAQ_Hydraulics", "FlowB", 1.0)],
    "spool_position": [("LVDT", "SpoolPosition", 1.0), ("EHPV_SpoolStatus", "SpoolPosition", 1.0)],
    "spool_command": [
        ("SolenoidDrive", "Drive", SPOOL_STROKE),
        ("EHPV_SpoolSetpoint", "SpoolSetpoint", 1.0),
    ],
    "wheel_angle_left": [("WheelAngleLeft", "WheelAngle", 1.0)],
    "wheel_angle_right": [("WheelAngleRight", "WheelAngle", 1.0)],
    "engine_speed": [("EEC1", "EngineSpeed", 1.0), ("DAQ_Status", "EngineSpeedDaq", 1.0)],
    "oil_temp": [("DAQ_Status", "OilTemperature", 1.0)],
}
# messages written per bus, with their node and period [s]
_CAN_WRITE = [
    ("steering_io", "DAQ_Hydraulics", 1e-3),
    ("steering_io", "LVDT", 1e-3),
    ("steering_io", "SolenoidDrive", 1e-3),
    ("steering_io", "DAQ_Status", 0.1),
    ("tractor", "WheelAngleLeft", 0.01),
    ("tractor", "WheelAngleRight", 0.01),
    ("tractor", "EEC1", 0.01),
]


def _codecs() -> dict[str, object]:
    try:
        from dbc import Codec, load_database
    except ImportError as exc:  # the codec is part of the project; a broken install is a user error
        raise DataError(f"CAN logs need the dbc codec ({exc}); expected an installed ehpv") from exc
    out = {}
    for bus in ("tractor", "steering_io"):
        out[bus] = Codec(load_database(bus))  # a neutral observer: decodes every message
    return out


def _is_can_file(path: Path) -> bool:
    suf = "".join(path.suffixes[-2:]) if path.suffix == ".gz" else path.suffix
    suf = suf.replace(".gz", "").lower()
    if suf in CAN_SUFFIXES:
        return True
    if suf == ".csv":
        try:
            with open(path, encoding="utf-8", errors="replace") as f:
                return _is_can_csv(f.readline())
        except OSError:
            return False
    return False


def read_can_log(path: str | os.PathLike, rate: float = SAMPLE_RATE) -> Run:
    """Read a python-can log, decode it through the DBC, hold each signal onto a ``rate`` grid.

    CAN signals arrive at their own cycle times (1 ms to 100 ms), so the record is always
    resampled (zero-order hold of the last valid value) and a :class:`DataWarning` says so.
    """
    import can

    path = Path(path)
    src = str(path)
    if not path.is_file():
        raise DataError(f"{src}: no such file; expected a CAN log")
    codecs = _codecs()
    series: dict[tuple[str, str], tuple[list[float], list[float]]] = {}
    try:
        reader = can.LogReader(str(path))
    except ValueError as exc:
        raise DataError(f"{src}: {exc}; expected a CAN log (.asc .blf .log .trc .csv)") from exc
    n_frames = 0
    t_prev = -np.inf
    try:
        for msg in reader:
            n_frames += 1
            if msg.is_error_frame or msg.is_remote_frame:
                continue
            bus = "tractor" if msg.is_extended_id else "steering_io"
            t = float(msg.timestamp)
            if t < t_prev - 1e-6:
                raise DataError(
                    f"{src}: frame {n_frames} (id 0x{msg.arbitration_id:X}) at t = {t:.6f} s comes "
                    f"after t = {t_prev:.6f} s; expected a log in time order"
                )
            t_prev = max(t_prev, t)
            dec = codecs[bus].decode(msg, t)
            if dec is None:
                continue
            for sig, val in dec.signals.items():
                if val is None:
                    continue
                ts, vs = series.setdefault((dec.name, sig), ([], []))
                ts.append(t)
                vs.append(float(val))
    except DataError:
        raise
    except Exception as exc:  # python-can readers raise ValueError/struct.error on broken lines
        raise DataError(
            f"{src}: unreadable after frame {n_frames} ({exc}); expected a complete CAN log"
        ) from exc
    finally:
        stop = getattr(reader, "stop", None)
        if stop:
            stop()
    chosen: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    for chan, sources in _CAN_SOURCES.items():
        for mname, sname, scale in sources:
            if (mname, sname) in series and len(series[(mname, sname)][0]) > 0:
                ts, vs = series[(mname, sname)]
                chosen[chan] = (np.asarray(ts), np.asarray(vs) * scale)
                break
        else:
            alts = " or ".join(f"{m}.{s}" for m, s, _ in sources)
            raise DataError(
                f"{src}: channel {chan!r} is missing; expected valid frames of {alts} in the log "
                f"({n_frames} frames read)"
            )
    t0 = max(ts[0] for ts, _ in chosen.values())
    t1 = min(ts[-1] for ts, _ in chosen.values())
    if t1 - t0 < 2.0 / rate:
        raise DataError(
            f"{src}: the channels overlap for {max(t1 - t0, 0):.4g} s only; expected a record"
        )
    n = int(np.floor((t1 - t0) * rate + 1e-6)) + 1
    grid = t0 + np.arange(n) / rate
    data = {}
    for chan, (ts, vs) in chosen.items():
        idx = np.searchsorted(ts, grid + 1e-9, side="right") - 1
        data[chan] = vs[np.clip(idx, 0, len(vs) - 1)]
    msg = (
        f"{src}: CAN signals held onto a uniform {rate:.6g} Hz grid from {t0:.6g} s to {t1:.6g} s "
        "(zero-order hold of each signal's last frame)"
    )
    warnings.warn(msg, DataWarning, stacklevel=2)
    run = finish_run(path.name.split(".")[0], grid - t0, data, src)
    run.notes.append(msg)
    return run


def write_can_log(run: Run, path: str | os.PathLike, force: bool = False) -> Path:
    """Encode ``run`` through the DBC at each message's cycle time and write a python-can log."""
    import can

    from dbc import Codec, load_database

    path = Path(path)
    _refuse_existing(path, force)
    codecs: dict[str, Codec] = {}
    t = run.t
    frames: list[can.Message] = []
    for bus, mname, period in _CAN_WRITE:
        if bus not in codecs:
            codecs[bus] = Codec(load_database(bus))  # each message from its DBC transmitter
        codec = codecs[bus]
        step = max(1, round(period / run.dt))
        for i in range(0, len(t), step):
            frames.append(codec.encode(mname, _signals_for(mname, run, i), t=float(t[i])))
    frames.sort(key=lambda m: m.timestamp)
    fd, tmp = tempfile.mkstemp(suffix="".join(path.suffixes) or ".log", dir=path.parent or ".")
    os.close(fd)
    try:
        with can.Logger(tmp) as logger:
            for m in frames:
                logger.on_message_received(m)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return path


def _signals_for(mname: str, run: Run, i: int) -> dict[str, float]:
    d = run.data
    if mname == "DAQ_Hydraulics":
        return {
            "PressureA": d["pressure_a"][i],
            "PressureB": d["pressure_b"][i],
            "FlowA": d["flow_a"][i],
            "FlowB": d["flow_b"][i],
        }
    if mname == "LVDT":
        return {"SpoolPosition": d["spool_position"][i]}
    if mname == "SolenoidDrive":
        return {"Drive": float(np.clip(d["spool_command"][i] / SPOOL_STROKE, -1.0, 1.0))}
    if mname == "DAQ_Status":
        return {"OilTemperature": d["oil_temp"][i], "EngineSpeedDaq": d["engine_speed"][i]}
    if mname == "WheelAngleLeft":
        return {"WheelAngle": d["wheel_angle_left"][i]}
    if mname == "WheelAngleRight":
        return {"WheelAngle": d["wheel_angle_right"][i]}
    if mname == "EEC1":
        return {"EngineSpeed": d["engine_speed"][i]}
    raise KeyError(mname)


# ----------------------------------------------------------------------------- dispatch


def _refuse_existing(path: Path, force: bool) -> None:
    if path.exists() and not force:
        raise DataError(f"{path}: exists; expected a new output file (use --force to overwrite)")
    if not path.parent.exists():
        raise DataError(
            f"{path}: directory {path.parent} does not exist; expected an existing directory"
        )


def _atomic_write(path: Path, payload: bytes, force: bool) -> Path:
    _refuse_existing(path, force)
    fd, tmp = tempfile.mkstemp(suffix=path.suffix, dir=path.parent or ".")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(payload)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return path


def read_run(path: str | os.PathLike, rate: float | None = None) -> Run:
    """Read a run from CSV, MDF4 or a CAN log, chosen by the file's suffix (and content)."""
    path = Path(path)
    if not path.exists():
        raise DataError(
            f"{path}: no such file; expected a run file (.csv, .mf4, .asc, .blf, .log, .trc)"
        )
    suf = path.suffix.lower()
    if _is_can_file(path):
        return read_can_log(path, rate or SAMPLE_RATE)
    if suf == ".csv":
        return read_csv(path, rate)
    if suf in MDF_SUFFIXES:
        return read_mdf(path, rate)
    raise DataError(
        f"{path}: unknown suffix {suf!r}; expected .csv, .mf4, .asc, .blf, .log or .trc"
    )


def write_run(run: Run, path: str | os.PathLike, force: bool = False) -> Path:
    """Write a run as CSV, MDF4 or a CAN log, chosen by the suffix; refuses to overwrite."""
    path = Path(path)
    suf = path.suffix.lower()
    if suf == ".csv":
        return write_csv(run, path, force)
    if suf in MDF_SUFFIXES:
        return write_mdf(run, path, force)
    if suf in CAN_SUFFIXES:
        return write_can_log(run, path, force)
    raise DataError(
        f"{path}: unknown suffix {suf!r}; expected .csv, .mf4, .asc, .blf, .log or .trc"
    )


def read_runs(paths: Iterable[str | os.PathLike]) -> list[Run]:
    """Read several runs; names are made unique by appending an index where they clash."""
    runs = [read_run(p) for p in paths]
    seen: dict[str, int] = {}
    for r in runs:
        k = seen.get(r.name, 0)
        seen[r.name] = k + 1
        if k:
            r.name = f"{r.name}#{k}"
    return runs
