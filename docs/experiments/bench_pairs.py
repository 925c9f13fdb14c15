"""Two versions of the code, each through ``ehpv bench hil``, in alternating runs.

On these shared machines the step work of a run moves by a factor of two from one minute to
the next (docs/realtime.md), so a change is judged only against the code before it in runs
made in turn. This checks out ``--before`` (a commit, default ``HEAD~1``) into a temporary git
worktree, then runs ``python3 -m tools bench hil --no-compare --seeds 0 --json`` with that tree
and with this one in turn, ``--pairs`` times, and prints each run's step work of both nodes
(p50 and p99 as a fraction of the period, the ``compute`` stage's p50/p99 in us) and the
floor's wake-up lateness p99, the run's maximum power and skipped steps, one line a run, then
the median of each side.

    python docs/experiments/bench_pairs.py [--before REV] [--pairs 3] [--duration 30] [--load 0]

The numba cache of the other tree is its own (``__pycache__`` beside its sources), so its first
run compiles the kernels before the run starts, not inside it.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]


def bench(root: Path, duration: float, load: int) -> dict:
    """One ``bench hil`` run of the tree at ``root``; its JSON report."""
    env = dict(os.environ, PYTHONPATH=str(root))
    argv = [sys.executable, "-m", "tools", "bench", "hil", "--duration", str(duration)]
    argv += ["--load", str(load), "--no-compare", "--seeds", "0", "--json"]
    out = subprocess.run(argv, cwd=tempfile.gettempdir(), env=env, capture_output=True, text=True)
    if out.returncode != 0:
        raise SystemExit(f"bench hil in {root} failed ({out.returncode}): {out.stderr[-800:]}")
    return json.loads(out.stdout)


def figures(doc: dict) -> dict[str, float]:
    """Step work p50/p99 [% of the period] and compute p50/p99 [us] of both nodes, the floor."""
    out = {}
    for node in ("plant", "firmware"):
        s = doc["step_work"][node]
        period_ms = doc["nodes"][node]["period_s"] * 1e3
        out[f"{node}_p50"] = s["wall_ms"]["p50"] / period_ms * 100.0
        out[f"{node}_p99"] = s["wall_frac_p99"] * 100.0
        c = s["by_stage"]["compute"]
        out[f"{node}_compute_p50"] = c["p50"] * 1e3
        out[f"{node}_compute_p99"] = c["p99"] * 1e3
    out["floor_p99_ms"] = doc["floor"]["lateness_ms"]["p99"]
    out["max_power_w"] = doc["result"]["max_power_w"]  # the run's result (virtual time's apart)
    out["skipped"] = doc["skipped"]
    return out


def line(tag: str, f: dict[str, float]) -> str:
    nodes = "  ".join(
        f"{n} {f[n + '_p50']:.1f}/{f[n + '_p99']:.1f} % (compute {f[n + '_compute_p50']:.0f}/"
        f"{f[n + '_compute_p99']:.0f} us)"
        for n in ("plant", "firmware")
    )
    return (
        f"{tag}  {nodes}  floor p99 {f['floor_p99_ms']:.3f} ms  max power "
        f"{f['max_power_w']:.1f} W  skipped {f['skipped']:.0f}"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--before", default="HEAD~1", help="the commit to compare with")
    ap.add_argument("--pairs", type=int, default=3)
    ap.add_argument("--duration", type=float, default=30.0)
    ap.add_argument("--load", type=int, default=0)
    a = ap.parse_args()
    rev = subprocess.run(
        ["git", "rev-parse", "--short", a.before], cwd=REPO, capture_output=True, text=True
    )
    if rev.returncode != 0:
        raise SystemExit(f"--before {a.before!r}: not a commit of {REPO}")
    with tempfile.TemporaryDirectory(prefix="ehpv-before-") as tmp:
        tree = Path(tmp) / "tree"
        subprocess.run(
            ["git", "worktree", "add", "--detach", "-q", str(tree), a.before], cwd=REPO, check=True
        )
        try:
            sides: dict[str, list[dict]] = {"before": [], "after": []}
            for i in range(a.pairs):
                for side, root in (("before", tree), ("after", REPO)):
                    f = figures(bench(root, a.duration, a.load))
                    sides[side].append(f)
                    print(line(f"{i + 1} {side:6s}", f), flush=True)
            for side, runs in sides.items():
                med = {k: statistics.median(r[k] for r in runs) for k in runs[0]}
                print(line(f"median {side:6s}", med))
        finally:
            subprocess.run(["git", "worktree", "remove", "--force", str(tree)], cwd=REPO)


if __name__ == "__main__":
    main()
