"""Fuzz the readers and the output policy with a seeded mutator over valid files.

Readers: valid CSV, MDF4, .log, .asc and .blf records, each mutated (truncated, a block of
rows or frames dropped, rows duplicated or reordered, garbage bytes, huge and tiny values, a
time stamp thrown far, wrong encodings, flipped bytes) and read through ``ehpv inputs --json``
in process, half of them with ``--allow-gaps``. The invariant: exit 0 with a strict-JSON
account that is honest and complete (a refused span never appears in a used piece; for CSV an
independent scan of the file's time column finds no gap the account does not list; for candump
text the lines counted as no frame are within an independent scan's bounds), or exit 2 with one
line; never a traceback, never a changed input file.

Outputs: random targets (new, existing file, existing folder, missing folder, under a regular
file, with and without force) through :mod:`tools.data.outputs`; the invariant: written completely
with the umask's mode (or the replaced file's), or refused in one DataError with every existing
byte unchanged and no temporary file left.

``EHPV_FUZZ_FILES`` (default 2000) and ``EHPV_FUZZ_SEED`` (default 1) set the size and seed.
"""

import contextlib
import hashlib
import io
import json
import os
import re
import stat
import time
import warnings
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from dbc.errors import DataError
from tests.helpers import synthetic_run
from tools.cli import main
from tools.data.datafiles import write_run

N_FILES = int(os.environ.get("EHPV_FUZZ_FILES", "2000"))
SEED = int(os.environ.get("EHPV_FUZZ_SEED", "1"))
# share of the mutated files per base format (CAN logs cost the most to decode)
GAP_FACTOR = 1.5  # the oracle's own: an interval over 1.5 median ones has lost a sample
WEIGHTS = {".csv": 0.45, ".mf4": 0.2, ".log": 0.13, ".asc": 0.11, ".blf": 0.11}
TEXT = (".csv", ".log", ".asc")
ODD_NUMBERS = ["1e308", "-1e308", "1e-320", "nan", "inf", "-inf", "", "1e30", "-0", "0x1F", "1,5"]


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.fixture(scope="module")
def bases(tmp_path_factory):
    d = tmp_path_factory.mktemp("bases")
    out = {}
    for suffix in WEIGHTS:
        n = 1500 if suffix in (".csv", ".mf4") else 250
        out[suffix] = write_run(synthetic_run(n=n, seed=3), d / f"base{suffix}").read_bytes()
    return out


# ----------------------------------------------------------------------------- mutators


def _lines(b: bytes) -> list[bytes]:
    return b.split(b"\n")


def m_truncate(rng, b, suf):
    return b[: int(rng.integers(0, len(b)))]


def m_drop_block(rng, b, suf):
    ls = _lines(b)
    i = int(rng.integers(1, max(2, len(ls) - 1)))
    k = int(rng.integers(1, max(2, len(ls) // 3)))
    return b"\n".join(ls[:i] + ls[i + k :])


def m_duplicate(rng, b, suf):
    ls = _lines(b)
    i = int(rng.integers(0, len(ls)))
    return b"\n".join(ls[: i + 1] + [ls[i]] * int(rng.integers(1, 4)) + ls[i + 1 :])


def m_swap(rng, b, suf):
    ls = _lines(b)
    i, j = (int(x) for x in rng.integers(0, len(ls), 2))
    ls[i], ls[j] = ls[j], ls[i]
    return b"\n".join(ls)


def m_garbage(rng, b, suf):
    i = int(rng.integers(0, len(b) + 1))
    return b[:i] + rng.bytes(int(rng.integers(1, 64))) + b[i:]


def m_flip(rng, b, suf):
    a = bytearray(b)
    for i in rng.integers(0, len(a), int(rng.integers(1, 20))):
        a[int(i)] ^= int(rng.integers(1, 256))
    return bytes(a)


def m_odd_value(rng, b, suf):
    """A number replaced by a huge, tiny, non-finite or malformed one (CSV); a frame's data
    bytes or time stamp replaced (candump, ASC)."""
    ls = _lines(b)
    i = int(rng.integers(1, max(2, len(ls))))
    if i >= len(ls) or not ls[i]:
        return b
    if suf == ".csv":
        fields = ls[i].split(b",")
        j = int(rng.integers(0, len(fields)))
        fields[j] = ODD_NUMBERS[int(rng.integers(0, len(ODD_NUMBERS)))].encode()
        ls[i] = b",".join(fields)
    else:
        words = ls[i].split(b" ")
        j = int(rng.integers(0, len(words)))
        if rng.random() < 0.3:  # a time stamp thrown far
            words[j] = b"(%.6f)" % rng.uniform(-1e7, 1e7)
        else:  # an identifier or data field replaced
            words[j] = b"%X" % int(rng.integers(0, 2**31))
        ls[i] = b" ".join(words)
    return b"\n".join(ls)


def m_time_jump(rng, b, suf):
    ls = _lines(b)
    i = int(rng.integers(1, max(2, len(ls))))
    if suf != ".csv" or i >= len(ls) or not ls[i]:
        return m_odd_value(rng, b, suf)
    fields = ls[i].split(b",")
    fields[0] = rng.choice([b"1e6", b"-5", b"1e300", b"3599.5", b"0"])
    ls[i] = b",".join(fields)
    return b"\n".join(ls)


def m_encoding(rng, b, suf):
    text = b.decode("utf-8", errors="replace")
    k = int(rng.integers(0, 3))
    if k == 0:
        return text.encode("utf-16")
    if k == 1:
        return text.replace("[degC]", "[°C]").encode("latin-1", errors="replace")
    return b"\xef\xbb\xbf" + b.replace(b"\n", b"\r\n")


TEXT_MUTATORS = [
    m_truncate,
    m_drop_block,
    m_duplicate,
    m_swap,
    m_garbage,
    m_odd_value,
    m_time_jump,
    m_encoding,
    m_flip,
]
BINARY_MUTATORS = [m_truncate, m_garbage, m_flip]


def mutate(rng, b: bytes, suf: str) -> tuple[bytes, list[str]]:
    pool = TEXT_MUTATORS if suf in TEXT else BINARY_MUTATORS
    names = []
    for _ in range(int(rng.integers(1, 3))):
        m = pool[int(rng.integers(0, len(pool)))]
        b = m(rng, b, suf)
        names.append(m.__name__)
    return b, names


# ----------------------------------------------------------------------------- invariant


def _run_cli(argv):
    out, err = io.StringIO(), io.StringIO()
    with (
        contextlib.redirect_stdout(out),
        contextlib.redirect_stderr(err),
        warnings.catch_warnings(),
    ):
        warnings.simplefilter("ignore")
        rc = main(argv)
    return rc, out.getvalue(), err.getvalue()


def _csv_times(b: bytes) -> np.ndarray | None:
    """The time column as the file has it, read independently of the reader."""
    try:
        text = b.decode("utf-8-sig")
    except UnicodeDecodeError:
        return None
    rows = [r for r in text.splitlines() if r.strip() and not r.lstrip().startswith("#")]
    try:
        return np.array([float(r.split(",")[0]) for r in rows[1:]])
    except ValueError:
        return None


_FRAME = re.compile(r"^\(\d+\.\d+\) \S+ (?:[0-9A-F]{3}|[0-9A-F]{8})#(?:[0-9A-F]{2})*$")


def _candump_skips(path: Path) -> tuple[int, int]:
    """Bounds on the lines of a candump file that are no frame, found independently of the
    reader: a line with neither ``#`` nor ``[`` is none in any candump format (at least), a
    line as ``candump -L`` writes it is one (at most the others)."""
    lo = hi = 0
    with open(path, encoding="ascii", errors="replace") as f:
        for line in f:
            s = line.strip()
            if not s or s.startswith(("#", ";", "//")):
                continue
            lo += "#" not in s and "[" not in s
            hi += not _FRAME.match(s)
    return lo, hi


def _no_constant(x):
    raise AssertionError(f"{x} in the JSON")


def check_one(path: Path, allow_gaps: bool) -> str:
    """Read ``path`` through the CLI; assert the invariant; return the outcome's name."""
    before = _sha(path)
    argv = ["inputs", str(path), "--json"] + (["--allow-gaps"] if allow_gaps else [])
    rc, out, err = _run_cli(argv)
    assert _sha(path) == before, "the input file changed"
    if rc == 2:
        lines = err.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("ehpv: error:"), err
        assert out == ""
        return "refused"
    assert rc == 0, (rc, err)
    doc = json.loads(out, parse_constant=_no_constant)
    (acc,) = doc["inputs"]
    assert acc["sha256"] == before
    assert acc["used_s"] and doc["runs"]
    assert acc["complete"] == (not acc["excluded"])
    if not allow_gaps:
        assert acc["complete"], "an incomplete record was accepted without --allow-gaps"
    holes = [s for s in acc["excluded"] if s["reason"] in ("gap", "rejected", "implausible")]
    for r in doc["runs"]:
        assert any(a - 1e-9 <= r["t0_s"] and r["t1_s"] <= b + 1e-9 for a, b in acc["used_s"])
        for s in holes:  # a piece never spans a hole
            assert not (r["t0_s"] < s["t0_s"] and s["t1_s"] < r["t1_s"]), (r, s)
    if acc["format"] == "can.log":
        lo, hi = _candump_skips(path)
        assert lo <= acc["skipped_lines"] <= hi, (lo, acc["skipped_lines"], hi)
    if acc["format"] == "csv":
        t = _csv_times(path.read_bytes())
        if t is not None and len(t) > 2 and np.all(np.diff(t) > 0):
            d = np.diff(t)
            for i in np.flatnonzero(d > GAP_FACTOR * np.median(d)):
                listed = any(
                    s["t0_s"] <= t[i] + 1e-9 and t[i + 1] - 1e-9 <= s["t1_s"]
                    for s in acc["excluded"]
                )
                assert listed, f"gap {t[i]} to {t[i + 1]} s filled silently"
    return "used, complete" if acc["complete"] else "used, spans left out"


@pytest.mark.slow
def test_readers_fuzz(bases, tmp_path, capsys):
    rng = np.random.default_rng(SEED)
    suffixes = list(WEIGHTS)
    p = np.array(list(WEIGHTS.values()))
    outcomes: Counter = Counter()
    by_format: Counter = Counter()
    failures = []
    t0 = time.perf_counter()
    for k in range(N_FILES):
        suf = suffixes[int(rng.choice(len(suffixes), p=p / p.sum()))]
        data, how = mutate(rng, bases[suf], suf)
        path = tmp_path / f"f{k:05d}{suf}"
        path.write_bytes(data)
        try:
            outcome = check_one(path, allow_gaps=bool(k % 2))
        except Exception as exc:  # a traceback or a broken invariant: keep the file
            failures.append(f"{path.name} ({'+'.join(how)}): {type(exc).__name__}: {exc}")
            continue
        outcomes[outcome] += 1
        by_format[suf] += 1
        path.unlink()
    wall = time.perf_counter() - t0
    with capsys.disabled():
        print(
            f"\nreader fuzz: {N_FILES} mutated files (seed {SEED}) in {wall:.1f} s: "
            + ", ".join(f"{n} {o}" for o, n in sorted(outcomes.items()))
            + "; by format "
            + ", ".join(f"{s} {n}" for s, n in sorted(by_format.items()))
            + f"; {len(failures)} broke the invariant"
        )
    assert not failures, "\n".join(failures[:20])
    assert sum(outcomes.values()) == N_FILES >= 2000 or "EHPV_FUZZ_FILES" in os.environ
    assert outcomes["refused"] and outcomes["used, complete"] and outcomes["used, spans left out"]


def test_output_policy_fuzz(tmp_path, capsys):
    from tools.data import outputs

    rng = np.random.default_rng(SEED)
    umask = outputs.umask()
    counts: Counter = Counter()
    for k in range(400):
        root = tmp_path / f"c{k}"
        root.mkdir()
        kind = ["new", "file", "folder", "missing", "under_file", "nonempty_folder"][k % 6]
        force = bool(rng.integers(0, 2))
        target = root / "out.csv"
        mode = int(rng.choice([0o600, 0o640, 0o644, 0o664]))
        if kind == "file":
            target.write_bytes(b"users data")
            os.chmod(target, mode)
        elif kind in ("folder", "nonempty_folder"):
            target.mkdir()
            if kind == "nonempty_folder":
                (target / "x").write_text("x")
        elif kind == "missing":
            target = root / "nodir" / "out.csv"
        elif kind == "under_file":
            (root / "plain").write_text("p")
            target = root / "plain" / "out.csv"
        before = {p: p.read_bytes() for p in root.rglob("*") if p.is_file()}
        payload = rng.bytes(int(rng.integers(0, 5000)))
        try:
            outputs.write_bytes(target, payload, force=force)
            ok = True
        except DataError as exc:
            assert "\n" not in str(exc)
            ok = False
        if ok:
            assert kind == "new" or (kind == "file" and force), (kind, force)
            assert target.read_bytes() == payload
            want = mode if kind == "file" else 0o666 & ~umask
            assert stat.S_IMODE(target.stat().st_mode) == want
        else:
            assert not (kind == "new" or (kind == "file" and force)), (kind, force)
        for p, b in before.items():
            if not (ok and p == target):
                assert p.read_bytes() == b, p
        after = {p for p in root.rglob("*")}
        leftovers = [p for p in after if p.name.startswith(".out.")]
        assert not leftovers, leftovers
        counts["written" if ok else "refused"] += 1
    with capsys.disabled():
        print(
            f"\noutput fuzz: 400 targets: {counts['written']} written, {counts['refused']} refused"
        )
