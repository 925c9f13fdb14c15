"""The campaign report: pass rates with confidence intervals, worst runs, failure drivers.

- Pass rate of each requirement over the runs it applies to, with the Wilson score interval
  (95 %, ``scipy.stats.binomtest(...).proportion_ci(method="wilson")``): unlike the normal
  approximation it stays inside [0, 1] and is sound at 0 or n passes.
- Worst runs: the failing runs furthest beyond each limit, each written as a scenario TOML file
  that ``ehpv run`` replays exactly (the sampled values and seeds written in; floats
  round-trip).
- Sensitivity: for each requirement, each varied quantity's share of the rank variance of the
  pass/fail outcome (of the figure itself when every run passes or every run fails), so
  numeric and categorical quantities rank on one scale: Spearman's rho^2 for a numeric
  quantity, the Kruskal-Wallis epsilon^2 = H / (n - 1) for a categorical one. For a
  numeric quantity with passes and failures, a logistic fit P(fail | x) = 1 / (1 + exp(-(a +
  b x))) gives the value where failure becomes more likely than not (x50 = -a / b), the
  "degrades past its target at" figure.
- Figures (matplotlib): pass rates with their intervals; per requirement, the figure against
  its two strongest numeric drivers with the limit, and the runs in the plane of those two.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from tools.campaign.scenario_file import scenario_toml
from tools.campaign.spec import Campaign, Requirement, Vary, sample

CONFIDENCE = 0.95


def pass_rates(camp: Campaign, rows: list[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """Per requirement: pass / fail / n/a counts, pass rate and its Wilson interval."""
    from scipy.stats import binomtest

    out = {}
    for r in camp.requirements:
        v = [row[f"{r.name}.verdict"] for row in rows]
        k, n = v.count("pass"), v.count("pass") + v.count("fail")
        doc: dict[str, Any] = {
            "metric": r.metric,
            "bound": f"{r.bound} {r.limit:g}",
            "pass": k,
            "fail": n - k,
            "n/a": v.count("n/a"),
            "pass_rate": k / n if n else None,
            "ci95": None,
        }
        if n:
            ci = binomtest(k, n).proportion_ci(CONFIDENCE, method="wilson")
            doc["ci95"] = [float(ci.low), float(ci.high)]
        out[r.name] = doc
    return out


def _numeric(v: Vary) -> bool:
    return v.kind not in ("fault",) and (
        v.dist != "choice" or all(isinstance(x, int | float) for x in v.values)
    )


def _drivers(camp: Campaign) -> list[tuple[str, bool]]:
    """(column, numeric) of every quantity that varies, the base scenario included."""
    out = [(v.column, _numeric(v)) for v in camp.varies]
    return [("scenario", False), *out] if len(camp.bases) > 1 else out


def _x50(x: np.ndarray, fail: np.ndarray) -> float | None:
    """Where the logistic fit of P(fail | x) crosses 0.5 (None if it never does in range)."""
    from scipy.optimize import minimize

    if fail.all() or not fail.any():
        return None
    mu, sd = float(np.mean(x)), float(np.std(x)) or 1.0
    z = (x - mu) / sd

    def nll(p: np.ndarray) -> float:
        eta = p[0] + p[1] * z
        # log(1 + e^eta) - y eta, plus a weak ridge that keeps a separable case finite
        return float(np.sum(np.logaddexp(0.0, eta) - fail * eta) + 1e-3 * p[1] ** 2)

    res = minimize(nll, np.zeros(2), method="BFGS")
    a, b = res.x
    if abs(b) < 1e-9:
        return None
    x50 = mu - sd * a / b
    return float(x50) if float(np.min(x)) <= x50 <= float(np.max(x)) else None


def sensitivity(camp: Campaign, rows: list[dict[str, Any]], req: Requirement) -> list[dict]:
    """Varied quantities ranked by their share of the rank variance of ``req``'s failures."""
    from scipy.stats import kruskal, spearmanr

    use = [row for row in rows if row[f"{req.name}.verdict"] != "n/a"]
    if len(use) < 3:
        return []
    fail = np.array([row[f"{req.name}.verdict"] == "fail" for row in use])
    against = "failure" if 0 < fail.sum() < fail.size else "figure"
    if against == "failure":
        y = fail.astype(float)
    else:
        y = np.array([row[f"{req.name}.value"] for row in use], dtype=float)
        y = np.where(np.isnan(y), np.inf, y)  # a run that errored is the worst figure
    out = []
    for col, numeric in _drivers(camp):
        entry: dict[str, Any] = {"quantity": col, "against": against}
        if numeric:
            x = np.array([row[col] for row in use], dtype=float)
            if np.ptp(x) == 0.0 or np.ptp(y) == 0.0:
                continue
            rho, p = spearmanr(x, y)
            entry.update(measure="spearman_rho", rho=float(rho), share=float(rho) ** 2,
                         p_value=float(p), fail_above=None, x50=_x50(x, fail))  # fmt: skip
            if entry["x50"] is not None:
                lo = fail[x > entry["x50"]].mean() if np.any(x > entry["x50"]) else 0.0
                hi = fail[x <= entry["x50"]].mean() if np.any(x <= entry["x50"]) else 0.0
                entry["fail_above"] = bool(lo > hi)
        else:
            groups: dict[str, list[float]] = {}
            for row, yi in zip(use, y, strict=True):
                groups.setdefault(str(row[col]), []).append(yi)
            if len(groups) < 2 or np.ptp(y) == 0.0:
                continue
            h, p = kruskal(*groups.values())
            entry.update(
                measure="kruskal_epsilon2",
                share=float(h) / (len(use) - 1),
                p_value=float(p),
                fail_rate={
                    g: float(np.mean([row[f"{req.name}.verdict"] == "fail" for row in use
                                      if str(row[col]) == g]))
                    for g in sorted(groups)
                },
            )  # fmt: skip
        if math.isfinite(entry["share"]):
            out.append(entry)
    return sorted(out, key=lambda e: -e["share"])


def worst_runs(rows: list[dict[str, Any]], req: Requirement, n: int) -> list[dict[str, Any]]:
    """Up to ``n`` failing runs of ``req``, furthest beyond its limit first."""
    use = [row for row in rows if row[f"{req.name}.verdict"] == "fail"]

    def margin(row: dict[str, Any]) -> float:
        v = row[f"{req.name}.value"]
        return math.inf if math.isnan(v) else req.margin(v)

    return sorted(use, key=lambda r: (-margin(r), r["run"]))[:n]


def write_worst(camp: Campaign, row: dict[str, Any], req: Requirement, path: Path) -> Path:
    """Run ``row['run']`` of ``camp`` as a scenario file (its sampled values and seeds)."""
    doc, _ = sample(camp, row["run"])
    doc["scenario"]["name"] = f"{camp.name}_run{row['run']}"
    doc["scenario"]["description"] = (
        f"campaign {camp.name} run {row['run']}: {req.name} = {row[f'{req.name}.value']!r} "
        f"({row[f'{req.name}.verdict']}, {req.bound} {req.limit:g})"
    )
    sampled = ", ".join(f"{v.column} = {row[v.column]}" for v in camp.varies)
    head = (
        f"Replays run {row['run']} of campaign {camp.name!r} ({camp.source}) exactly:\n"
        f"ehpv run {path.name} gives trace_sha256 {row['trace_sha256']}\n"
        f"sampled: {sampled}"
    )
    path.write_text(scenario_toml(doc, head), encoding="utf-8")
    return path


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def rates_figure(rates: dict[str, dict[str, Any]], path: Path) -> Path:
    """Pass rate of each requirement with its 95 % Wilson interval."""
    plt = _plt()
    names = [k for k, v in rates.items() if v["pass_rate"] is not None]
    fig, ax = plt.subplots(figsize=(max(4.0, 1.3 * len(names) + 2), 3.5))
    p = np.array([rates[k]["pass_rate"] for k in names]) * 100
    lo = p - np.array([rates[k]["ci95"][0] for k in names]) * 100
    hi = np.array([rates[k]["ci95"][1] for k in names]) * 100 - p
    ax.bar(names, p, color="tab:green", alpha=0.7)
    ax.errorbar(names, p, yerr=[lo, hi], fmt="none", ecolor="k", capsize=4)
    for i, k in enumerate(names):
        ax.text(i, 2, f"{rates[k]['pass']}/{rates[k]['pass'] + rates[k]['fail']}", ha="center")
    ax.set_ylim(0, 105)
    ax.set_ylabel("pass rate [%] (95 % Wilson)")
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def driver_figure(
    camp: Campaign, rows: list[dict[str, Any]], req: Requirement, ranking: list[dict], path: Path
) -> Path | None:
    """``req``'s figure against its (up to) two strongest numeric drivers, limit drawn, and
    pass/fail in the plane of the two."""
    top = [e for e in ranking if e["measure"] == "spearman_rho"][:2]
    use = [row for row in rows if row[f"{req.name}.verdict"] != "n/a"]
    if not top or not use:
        return None
    plt = _plt()
    n_ax = len(top) + (len(top) == 2)
    fig, axes = plt.subplots(1, n_ax, figsize=(5.0 * n_ax, 3.8), squeeze=False)
    y = np.array([row[f"{req.name}.value"] for row in use], dtype=float)
    fail = np.array([row[f"{req.name}.verdict"] == "fail" for row in use])
    finite = y[np.isfinite(y)]
    cap = float(np.max(finite)) * 1.2 if finite.size and np.max(finite) > 0 else 1.0
    yp = np.where(np.isfinite(y), y, cap)  # never converged / errored: drawn at the top
    log = bool(finite.size and np.min(finite) > 0 and np.max(finite) / np.min(finite) > 100)
    for ax, e in zip(axes[0][: len(top)], top, strict=True):
        x = np.array([row[e["quantity"]] for row in use], dtype=float)
        ax.scatter(x[~fail], yp[~fail], s=10, c="tab:green", label="pass")
        ax.scatter(x[fail], yp[fail], s=10, c="tab:red", label="fail")
        ax.axhline(req.limit, color="k", ls="--", lw=1, label=f"{req.bound} {req.limit:g}")
        if e.get("x50") is not None:
            ax.axvline(e["x50"], color="tab:orange", lw=1, label=f"P(fail)=0.5 at {e['x50']:.3g}")
        ax.set_xlabel(e["quantity"])
        ax.set_ylabel(req.metric)
        ax.set_title(f"rho = {e['rho']:+.2f} against {e['against']}", fontsize=9)
        if log:
            ax.set_yscale("log")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    if len(top) == 2:  # where in the plane of the two drivers the runs fail
        ax = axes[0][2]
        x0, x1 = (np.array([row[e["quantity"]] for row in use], dtype=float) for e in top)
        ax.scatter(x0[~fail], x1[~fail], s=10, c="tab:green", label="pass")
        ax.scatter(x0[fail], x1[fail], s=10, c="tab:red", label="fail")
        ax.set_xlabel(top[0]["quantity"])
        ax.set_ylabel(top[1]["quantity"])
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.suptitle(f"{camp.name}: {req.name}")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def write_report(
    camp: Campaign, rows: list[dict[str, Any]], out: Path, n_worst: int = 3
) -> dict[str, Any]:
    """Write the report files into ``out`` (an empty directory); return the summary."""
    rates = pass_rates(camp, rows)
    summary: dict[str, Any] = {
        "campaign": camp.name,
        "runs": len(rows),
        "requirements": rates,
        "worst": {},
        "sensitivity": {},
        "figures": [str(rates_figure(rates, out / "pass_rates.png"))],
    }
    for req in camp.requirements:
        ranking = sensitivity(camp, rows, req)
        summary["sensitivity"][req.name] = ranking
        files = []
        for k, row in enumerate(worst_runs(rows, req, n_worst), 1):
            p = write_worst(camp, row, req, out / f"worst_{req.name}_{k}_run{row['run']}.toml")
            files.append({"run": row["run"], "value": row[f"{req.name}.value"],
                          "verdict": row[f"{req.name}.verdict"], "scenario": str(p)})  # fmt: skip
        summary["worst"][req.name] = files
        fig = driver_figure(camp, rows, req, ranking, out / f"drivers_{req.name}.png")
        if fig is not None:
            summary["figures"].append(str(fig))
    return summary
