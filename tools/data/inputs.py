"""The one input policy of every run reader (CSV, MDF4, CAN logs): what was measured, what not.

A reader hands :func:`assemble` each channel's samples on the channel's own time stamps (as
the file has them), with the CAN frames it rejected and whether the file was cut short.
:func:`assemble` then, before any grid is allocated:

1. checks every time base: at least two finite, strictly increasing stamps, a record at most
   :data:`MAX_RECORD_S` long, a median sample rate from :data:`MIN_RATE_HZ` to
   :data:`MAX_RATE_HZ`, at most :data:`MAX_SAMPLES` samples on the grid;
2. finds what was not measured, per channel, as :class:`Span` s: gaps (an interval longer than
   :data:`GAP_FACTOR` times the channel's median interval), rejected CAN frames (checksum,
   counter, DLC, ...) inside such a hole, a channel that starts late or ends early against the
   others, physically implausible values (:data:`PLAUSIBLE`, file units), a truncated file;
3. refuses the record with one line naming the file, the channel, the time span and the count
   of the first such span (and how many more) - or, with ``allow_gaps``, cuts every span out of
   the record for every channel: the pieces between them are separate runs, so no metric and
   no fit ever sees an unmeasured sample and nothing is filled across a gap. Pieces shorter
   than :data:`MIN_PIECE_S` are left out too.

What was used, what was left out and why is the record's :class:`Account`, carried by each
:class:`tools.data.datafiles.Run` and written into every JSON result and report that used it.
Within a piece, a non-uniform time base is interpolated linearly between neighbouring samples
(never across a gap) and CAN signals are held from their last frame (never longer than
:data:`GAP_FACTOR` cycle times); the account says so.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from dbc.errors import DataError
from tools.data import channels as ch

MAX_RECORD_S = 3600.0  # longest record a reader accepts [s]
MIN_RATE_HZ = 1.0  # slowest channel (median interval at most 1 s)
MAX_RATE_HZ = 100_000.0  # fastest channel
MAX_SAMPLES = 10_000_000  # samples per channel on the grid (~1 GB for the whole schema)
GAP_FACTOR = 1.5  # an interval this many times the median one means at least a sample missed
MIN_PIECE_S = 0.5  # with allow_gaps, shorter pieces between excluded spans are left out

#: Physically plausible range of each channel (file units): a DAQ or CAN value outside it is a
#: broken sensor, a wrong scaling or garbage, never a measurement to score.
PLAUSIBLE: dict[str, tuple[float, float]] = {
    "engine_speed": (0.0, 5000.0),
    "oil_temp": (-50.0, 200.0),
    "spool_command": (-20.0, 20.0),
    "spool_position": (-20.0, 20.0),
    "pressure_a": (-10.0, 1000.0),
    "pressure_b": (-10.0, 1000.0),
    "flow_a": (-1000.0, 1000.0),
    "flow_b": (-1000.0, 1000.0),
    "wheel_angle_left": (-90.0, 90.0),
    "wheel_angle_right": (-90.0, 90.0),
    "hydraulic_power": (-1e6, 1e6),
}

_WHAT = {
    "gap": "has no samples",
    "rejected": "has only rejected frames",
    "starts_late": "starts late: no samples",
    "ends_early": "ends early: no samples",
    "implausible": "has implausible values",
    "truncated": "file is truncated: nothing",
    "short": "is left out (too short between excluded spans)",
}


@dataclass(frozen=True)
class Span:
    """A stretch of one channel (``"*"``: every channel) that was not measured or not usable.

    ``t0``/``t1`` are the file's time stamps [s] of the last good sample before and the first
    good one after (for implausible values: the first and last bad sample); ``count`` is the
    number of samples or frames missing, rejected or implausible."""

    channel: str
    t0: float
    t1: float
    count: int
    reason: str

    def describe(self, source: str, also: Sequence[str] = ()) -> str:
        """One line; ``also``: other channels with the same span."""
        what = _WHAT[self.reason]
        if self.reason == "truncated":
            lost = f" ({self.count} frames missing)" if self.count else ""
            return f"{source}: file is truncated or unreadable after t = {self.t0:.6g} s{lost}"
        if self.reason == "implausible":
            lo, hi = PLAUSIBLE[self.channel]
            what += f" (outside {lo:g} to {hi:g} {ch.file_unit(self.channel)})"
        who = f"channel {self.channel!r}"
        if also:
            who = "channels " + ", ".join(repr(c) for c in (self.channel, *also))
        return (
            f"{source}: {who} {what} from {self.t0:.6g} to {self.t1:.6g} s "
            f"({self.count} {'samples' if self.reason in ('implausible', 'short') else 'missing'})"
        )

    def to_json(self) -> dict:
        return {
            "channel": self.channel,
            "t0_s": self.t0,
            "t1_s": self.t1,
            "count": int(self.count),
            "reason": self.reason,
        }


@dataclass
class Account:
    """What a record measured and what was used of it."""

    file: str
    format: str
    span_s: tuple[float, float]
    samples: dict[str, int]
    excluded: list[Span] = field(default_factory=list)
    rejected: dict[str, dict[str, int]] = field(default_factory=dict)
    used_s: list[tuple[float, float]] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    allow_gaps: bool = False
    sha256: str = ""
    skipped_lines: int = 0  # text lines of a CAN log that are no frame (comments not counted)
    split: str | None = None  # diagnose: the side of the training / held-out split it is on

    def to_json(self) -> dict:
        return {
            "file": self.file,
            "format": self.format,
            "sha256": self.sha256,
            "span_s": list(self.span_s),
            "samples": dict(self.samples),
            "complete": not self.excluded,
            "allow_gaps": self.allow_gaps,
            "excluded": [s.to_json() for s in self.excluded],
            "rejected_frames": {m: dict(r) for m, r in self.rejected.items()},
            "skipped_lines": int(self.skipped_lines),
            "used_s": [list(u) for u in self.used_s],
            "notes": list(self.notes),
            "split": self.split,
        }

    def summary(self) -> str:
        """One line for a text report."""
        used = ", ".join(f"{a:.6g} to {b:.6g} s" for a, b in self.used_s)
        rej = "; ".join(
            f"{m} {r} x{n}" for m, rs in sorted(self.rejected.items()) for r, n in rs.items()
        )
        rej = f"; rejected frames: {rej}" if rej else ""
        if self.skipped_lines:
            rej += f"; {self.skipped_lines} line(s) no frame, skipped"
        if self.split:
            rej += f"; {self.split}"
        if not self.excluded:
            return f"{self.file}: complete, used {used}{rej}"
        spans = "; ".join(
            f"{s.channel} {s.reason} {s.t0:.6g} to {s.t1:.6g} s ({s.count})" for s in self.excluded
        )
        return f"{self.file}: used {used}; left out: {spans}{rej}"


def check_time(t: np.ndarray, source: str) -> None:
    """At least two finite, strictly increasing time stamps, within the stated limits."""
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
    length = float(t[-1] - t[0])
    if length > MAX_RECORD_S:
        raise DataError(
            f"{source}: channel 'time' spans {t[0]:.6g} to {t[-1]:.6g} s ({length:.6g} s); "
            f"expected a record of at most {MAX_RECORD_S:g} s"
        )
    rate = 1.0 / float(np.median(d))
    if not MIN_RATE_HZ <= rate <= MAX_RATE_HZ:
        raise DataError(
            f"{source}: channel 'time' has a median sample rate of {rate:.6g} Hz; expected "
            f"{MIN_RATE_HZ:g} to {MAX_RATE_HZ:g} Hz"
        )


def _runs_of(mask: np.ndarray) -> list[tuple[int, int]]:
    """(first, last) indices of each run of True in ``mask``."""
    if not mask.any():
        return []
    m = np.concatenate([[False], mask, [False]]).astype(np.int8)
    d = np.diff(m)
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1) - 1, strict=True))


def gap_spans(name: str, ts: np.ndarray, rejected_t: np.ndarray | None = None) -> list[Span]:
    """Holes in one time base: intervals over GAP_FACTOR median ones (rejected frames in it)."""
    out: list[Span] = []
    d = np.diff(ts)
    nominal = float(np.median(d))
    for i in np.flatnonzero(d > GAP_FACTOR * nominal):
        a, b = float(ts[i]), float(ts[i + 1])
        missing = max(1, round((b - a) / nominal) - 1)
        n_rej = 0
        if rejected_t is not None and len(rejected_t):
            n_rej = int(np.count_nonzero((rejected_t > a) & (rejected_t < b)))
        out.append(Span(name, a, b, n_rej or missing, "rejected" if n_rej else "gap"))
    return out


def implausible_spans(name: str, ts: np.ndarray, vs: np.ndarray) -> list[Span]:
    """Runs of samples outside the channel's :data:`PLAUSIBLE` range."""
    if name not in PLAUSIBLE:
        return []
    lo, hi = ch.to_si(name, np.array(PLAUSIBLE[name]))
    return [
        Span(name, float(ts[i]), float(ts[j]), int(j - i + 1), "implausible")
        for i, j in _runs_of((vs < lo) | (vs > hi))
    ]


def _finite(name: str, ts: np.ndarray, vs: np.ndarray, source: str) -> None:
    if len(vs) != len(ts):
        raise DataError(
            f"{source}: channel {name!r} has {len(vs)} samples but 'time' has {len(ts)}; "
            "expected equal lengths (truncated record?)"
        )
    if not np.all(np.isfinite(vs)):
        i = int(np.flatnonzero(~np.isfinite(vs))[0])
        raise DataError(
            f"{source}: channel {name!r} is empty or not finite at sample {i} "
            f"(t = {ts[i]:.6g} s); expected a number in {ch.file_unit(name)}"
        )


@dataclass
class Piece:
    """One stretch of a record to use: its grid and every channel on it (SI)."""

    t: np.ndarray
    data: dict[str, np.ndarray]


def assemble(
    source: str,
    fmt: str,
    series: Mapping[str, tuple[np.ndarray, np.ndarray]],
    *,
    allow_gaps: bool = False,
    rate: float | None = None,
    hold: bool = False,
    rejected_t: Mapping[str, np.ndarray] | None = None,
    rejected: Mapping[str, Mapping[str, int]] | None = None,
    truncated: Span | None = None,
    notes: Sequence[str] = (),
    skipped_lines: int = 0,
) -> tuple[list[Piece], Account]:
    """Check channels (``series``: name -> (time stamps, SI values)), account for what is not
    measured, refuse or cut it out; the pieces to use on a uniform grid (see module docstring).

    ``rate`` [Hz]: the grid's rate (default: the record's own; a uniform shared time base is
    kept as it is). ``hold``: zero-order hold onto the grid (CAN signals), else linear.
    """
    for name, (ts, vs) in series.items():
        check_time(ts, source if len(series) == 1 or fmt == "csv" else f"{source} ({name})")
        _finite(name, ts, vs, source)
    spans: list[Span] = []
    shared = _shared_time(series)
    if shared is not None and not rejected_t:  # one time base: its gaps are every channel's
        spans += gap_spans("time", shared)
    for name, (ts, vs) in series.items():
        if shared is None or rejected_t:
            spans += gap_spans(name, ts, (rejected_t or {}).get(name))
        spans += implausible_spans(name, ts, vs)
    first = min(float(ts[0]) for ts, _ in series.values())
    last = max(float(ts[-1]) for ts, _ in series.values())
    for name, (ts, _) in series.items():
        nominal = float(np.median(np.diff(ts)))
        if ts[0] - first > GAP_FACTOR * nominal:
            n = round((ts[0] - first) / nominal)
            spans.append(Span(name, first, float(ts[0]), n, "starts_late"))
        if last - ts[-1] > GAP_FACTOR * nominal:
            n = round((last - ts[-1]) / nominal)
            spans.append(Span(name, float(ts[-1]), last, n, "ends_early"))
    if truncated is not None:
        spans.append(truncated)
    account = Account(
        source,
        fmt,
        (first, last),
        {n: len(ts) for n, (ts, _) in series.items()},
        sorted(spans, key=lambda s: (s.t0, s.channel)),
        {m: dict(r) for m, r in (rejected or {}).items() if r},
        notes=list(notes),
        allow_gaps=allow_gaps,
        skipped_lines=int(skipped_lines),
    )
    if account.excluded and not allow_gaps:
        s = account.excluded[0]
        also = [
            x.channel
            for x in account.excluded[1:]
            if (x.t0, x.t1, x.reason) == (s.t0, s.t1, s.reason) and x.channel != s.channel
        ]
        more = len(account.excluded) - 1 - len(also)
        raise DataError(
            s.describe(source, also)
            + (f"; and {more} more span(s)" if more else "")
            + "; expected a complete record (--allow-gaps leaves such spans out)"
        )
    pieces = _pieces(source, series, account, rate, hold)
    if not pieces and not account.excluded:
        start = max(float(ts[0]) for ts, _ in series.values())
        end = min(float(ts[-1]) for ts, _ in series.values())
        raise DataError(
            f"{source}: the channels overlap for {max(end - start, 0.0):.4g} s only; expected "
            "a record in which every channel has samples"
        )
    if not pieces:
        raise DataError(
            f"{source}: nothing left to use after leaving out {len(account.excluded)} span(s) "
            f"({account.excluded[0].describe(source)}); expected at least {MIN_PIECE_S:g} s "
            "of complete record"
        )
    return pieces, account


def _pieces(source, series, account: Account, rate, hold) -> list[Piece]:
    start = max(float(ts[0]) for ts, _ in series.values())
    end = min(float(ts[-1]) for ts, _ in series.values())
    # every span cuts every channel: (a, b, closed) - a gap's end samples are good ones
    cuts = sorted(
        (s.t0, s.t1, s.reason == "implausible")
        for s in account.excluded
        if s.reason not in ("truncated", "starts_late", "ends_early")
    )
    bounds: list[tuple[float, float]] = []
    lo = start
    eps = 1e-9
    for a, b, closed in cuts:
        if b < lo or a > end:
            continue
        hi = a - eps if closed else a
        if hi > lo:
            bounds.append((lo, hi))
        lo = max(lo, b + eps if closed else b)
    if end > lo:
        bounds.append((lo, end))
    shared = _shared_time(series)
    cutting = bool(account.excluded)
    pieces: list[Piece] = []
    for a, b in bounds:
        p, note = _piece(series, shared, a, b, rate, hold, source)
        if p is None or (cutting and p.t[-1] - p.t[0] < MIN_PIECE_S - eps):
            account.excluded.append(Span("*", a, b, 0 if p is None else len(p.t), "short"))
            continue
        if note and note not in account.notes:
            account.notes.append(note)
        pieces.append(p)
        account.used_s.append((float(p.t[0]), float(p.t[-1])))
    account.excluded.sort(key=lambda s: (s.t0, s.channel))
    return pieces


def _shared_time(series) -> np.ndarray | None:
    ts0 = next(iter(series.values()))[0]
    if all(len(ts) == len(ts0) and np.array_equal(ts, ts0) for ts, _ in series.values()):
        return ts0
    return None


def _piece(series, shared, a, b, rate, hold, source) -> tuple[Piece | None, str]:
    """The samples from ``a`` to ``b`` [s]: as they are if uniform, else on a grid (and a
    note saying how it was made)."""
    kind = "held (zero-order, last frame)" if hold else "interpolated linearly"
    if shared is not None:
        i = np.searchsorted(shared, a - 1e-12, side="left")
        j = np.searchsorted(shared, b + 1e-12, side="right")
        t = shared[i:j]
        if len(t) < 2:
            return None, ""
        d = np.diff(t)
        med = float(np.median(d))
        uniform = np.max(np.abs(d - med)) <= 0.01 * med  # 1 % jitter is still uniform
        if uniform and (not rate or abs(1.0 / rate - med) <= 0.01 * med):
            return Piece(t.copy(), {n: vs[i:j].copy() for n, (_, vs) in series.items()}), ""
        rate = rate or 1.0 / med
    if not rate:
        rate = max(1.0 / float(np.median(np.diff(ts))) for ts, _ in series.values())
    n = int(np.floor((b - a) * rate + 1e-6)) + 1
    if n > MAX_SAMPLES:
        raise DataError(
            f"{source}: {b - a:.6g} s at {rate:.6g} Hz is {n} samples; expected at most "
            f"{MAX_SAMPLES} per channel"
        )
    if n < 2:
        return None, ""
    grid = a + np.arange(n) / rate
    data = {}
    for name, (ts, vs) in series.items():
        if hold:
            idx = np.searchsorted(ts, grid + 1e-9, side="right") - 1
            data[name] = vs[np.clip(idx, 0, len(vs) - 1)]
        else:
            data[name] = np.interp(grid, ts, vs)
    note = (
        f"{source}: time base is not uniform at {rate:.6g} Hz: resampled ({kind}) onto a "
        f"uniform {rate:.6g} Hz grid between neighbouring samples (never across an excluded span)"
    )
    return Piece(grid, data), "" if hold else note
