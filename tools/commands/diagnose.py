"""``ehpv diagnose RUN...``: find the effect the model misses, write the extended model and
report."""

from __future__ import annotations

import click

from dbc.errors import ConfigError
from plant.params import load_params
from tools.data import outputs
from tools.data.datafiles import accounts, read_runs
from tools.diagnosis.engine import Diagnosis
from tools.diagnosis.passes import (
    diagnose_passes,
    make_executor,
    mark_split,
    overall_gain,
    selected,
    write_diagnosis_report,
    write_model_file,
)
from tools.diagnosis.replay import PlantReplay
from tools.diagnosis.validation import write_json


def _summary(d: Diagnosis) -> str:
    lines = [
        f"training runs: {', '.join(d.train)}",
        f"held-out runs: {', '.join(d.held)}",
        f"baseline: NRMSE {d.baseline['nrmse']:.4f}, MAPE {d.baseline['mape_pct']:.2f} %",
        f"base model: {d.base_model or 'nominal'}",
        "signatures (training residuals):",
    ]
    for c, s in d.signatures.items():
        lines.append(
            f"  {c:<18} rms/noise {s['excess_ratio']:7.1f}  lag {s['lag_ms']:7.1f} ms  "
            f"peak {s['spectral_peak_hz']:6.1f} Hz = {s['peak_to_order_ratio']:.2f} x order "
            f"(prominence {s['order_prominence']:.0f})  gain small/large "
            f"{s['gain_small']:.2f}/{s['gain_large']:.2f}  r(p) {s['corr_pressure']:+.2f} "
            f"r(T) {s['corr_temperature']:+.2f} r(angle) {s['corr_angle']:+.2f}"
        )
    share = d.residual.get("explained", {}).get("share")
    why = ""
    if d.best is not None and share is not None:
        why = f" ({d.best.candidate.key} explains {100 * share:.1f} % of the held-out excess)"
    lines.append(f"verdict: {d.verdict}{why}")
    for u in d.residual.get("unexplained", []):
        lines.append(f"  {'rest' if d.verdict == 'effect' else 'unexplained'}: {u['looks_like']}")
    for f in d.findings:
        par = ", ".join(
            f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}"
            for k, v in f["parameters"].items()
        )
        h = f["heldout"]
        lines.append(
            f"  {f['effect']:<16} {par:<40} dBIC {f['delta_bic']:12.1f}  held-out NRMSE "
            f"{h['before']['nrmse']:.4f} -> {h['after']['nrmse']:.4f}, MAPE "
            f"{h['before']['mape_pct']:.2f} -> {h['after']['mape_pct']:.2f} %"
        )
    return "\n".join(lines)


@click.command("diagnose")
@click.argument("runs", nargs=-1, required=True, type=click.Path(dir_okay=False))
@click.option("--json", "as_json", is_flag=True, help="Print the result as JSON.")
@click.option("--report", type=click.Path(file_okay=False), help="Write figures and JSON here.")
@click.option("--out-model", "out_model", type=click.Path(dir_okay=False), help="Extended model.")
@click.option(
    "--model",
    "base_model",
    type=click.Path(dir_okay=False),
    help="Base plant parameter file (default: the nominal model), e.g. an earlier --out-model.",
)
@click.option(
    "--passes",
    type=int,
    default=1,
    show_default=True,
    help="Diagnose again from each extended model until the verdict is none, at most N times.",
)
@click.option("--scheduler", help="Dask scheduler address, e.g. tcp://HOST:8786.")
@click.option("--workers", type=int, default=None, help="Local worker processes (0: none).")
@click.option("--force", is_flag=True, help="Overwrite the model file / a non-empty report.")
@click.option(
    "--allow-gaps",
    is_flag=True,
    help="Leave unmeasured spans (gaps, rejected frames, channels ending early) out of every "
    "fit and metric instead of refusing the run; they are listed in the JSON and the report.",
)
def diagnose_cmd(
    runs, as_json, report, out_model, base_model, passes, scheduler, workers, force, allow_gaps
) -> None:
    """Find the effect the model (nominal, or --model) misses in RUN files, fit it, report the
    gain; with --passes N, go on from the extended model.

    JSON: the first pass's result (``baseline``, ``verdict``, ``findings``), ``passes`` (one
    entry per pass: its base model, verdict, selected effect and held-out gain), ``overall``
    (held-out error of the starting model against the final one) and ``model_file`` (the
    final model)."""
    if passes < 1:  # before anything is read or written (diagnose_passes checks it too)
        raise ConfigError(f"--passes {passes}: expected 1 or more")
    if out_model:  # every output is checked before the diagnosis runs
        outputs.check_file(out_model, force, "model file")
    if report:
        outputs.check_folder(report, force)
    replay = PlantReplay(load_params(base_model) if base_model else None)
    data = read_runs(runs, allow_gaps=allow_gaps)
    with make_executor(scheduler, workers) as ex:
        done = diagnose_passes(data, replay, passes, ex, base_name=base_model or "nominal")
    first, last = done[0].diagnosis, done[-1]
    if out_model:
        history = [selected(p.diagnosis, p.replay) for p in done[:-1]]
        first.model_file = str(
            write_model_file(out_model, last.diagnosis, last.replay, force, history)
        )
    mark_split(data, first)
    result = {
        **first.to_json(),
        "passes": [p.to_json() for p in done],
        "overall": overall_gain(data, done),
        "inputs": accounts(data),
    }
    if report:
        with outputs.report_folder(report, force) as out:
            for k, p in enumerate(done):
                sub = out if len(done) == 1 else out / f"pass{k + 1}"
                sub.mkdir(parents=True, exist_ok=True)
                write_diagnosis_report(sub, data, p.diagnosis, p.replay)
            write_json(out / "inputs.json", result["inputs"])
    if as_json:
        click.echo(outputs.dumps(result, indent=2))
    else:
        for k, p in enumerate(done):
            if len(done) > 1:
                click.echo(f"== pass {k + 1}: base model {p.diagnosis.base_model}")
            click.echo(_summary(p.diagnosis))
        o = result["overall"]
        pw = o["hydraulic_power_mape_pct"]
        per_run = zip(pw["before"], pw["after"], strict=True)
        click.echo(
            f"held-out, every channel, {first.base_model} -> final model: NRMSE "
            f"{o['before']['nrmse']:.4f} -> {o['after']['nrmse']:.4f}, MAPE "
            f"{o['before']['mape_pct']:.2f} -> {o['after']['mape_pct']:.2f} %; hydraulic power "
            "MAPE per run " + ", ".join(f"{a:.2f} -> {b:.2f}" for a, b in per_run) + " %"
        )
        if first.model_file:
            click.echo(f"extended model: {first.model_file}")
        for line in dict.fromkeys(r.account.summary() for r in data if r.account is not None):
            click.echo(f"input: {line}")
