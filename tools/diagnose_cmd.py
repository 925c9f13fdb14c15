"""``ehpv diagnose RUN...``: name what the nominal model misses, fit it, measure the gain.

The procedure is :func:`tools.diagnosis.diagnose` over the plant replay
(:class:`tools.simulate.PlantReplay`). Candidate fits are independent jobs on a
``concurrent.futures`` executor: local processes by default (``--workers N``), a Dask
distributed cluster when ``--scheduler tcp://HOST:8786`` is given (its ``Client.get_executor``),
with a tqdm progress bar when stderr is a terminal.

JSON (``--json``)::

    {"baseline": {"nrmse", "mape_pct"}, "verdict": "effect" | "none",
     "findings": [{"effect", "parameters": {...}, "evidence": {...}, "delta_bic",
                   "heldout": {"before": {"nrmse", "mape_pct"}, "after": {...}}}],
     "model_file"}

``findings`` is the ranking of every fitted candidate, "none" included; the first is the
verdict. ``--out-model FILE`` writes the extended model: the plant parameter file with the
winning effect's ``[effects]`` entries set (loadable by ``plant.params.load_params``).
"""

from __future__ import annotations

import contextlib
import json
import os
from collections.abc import Iterator, Sequence
from pathlib import Path

import click
import numpy as np

from dbc.errors import ConfigError, DataError
from tools.datafiles import Run, read_runs
from tools.diagnosis import Diagnosis, diagnose
from tools.validate_cmd import identity_figure, report_dir, spectrum_figure, time_figure, write_json


@contextlib.contextmanager
def make_executor(scheduler: str | None = None, workers: int | None = None) -> Iterator:
    """The executor of the candidate fits: Dask if a scheduler address is given, else local
    processes (``workers`` = 0 runs everything in this process)."""
    if scheduler:
        try:
            from distributed import Client
        except ImportError as exc:
            raise ConfigError(
                f"--scheduler {scheduler}: needs dask.distributed (pip install 'ehpv[dask]')"
            ) from exc
        try:
            client = Client(scheduler, timeout="10s")
        except OSError as exc:
            raise ConfigError(
                f"--scheduler {scheduler}: no Dask scheduler answers ({exc}); "
                "expected tcp://HOST:8786"
            ) from exc
        try:
            yield client.get_executor(pure=False)
        finally:
            client.close()
        return
    n = (os.cpu_count() or 2) if workers is None else int(workers)
    if n < 0:
        raise ConfigError(f"--workers {n}: expected 0 (in process) or more")
    if n == 0:
        yield None
        return
    from concurrent.futures import ProcessPoolExecutor

    with ProcessPoolExecutor(max_workers=n) as ex:
        yield ex


def diagnose_runs(
    runs: Sequence[Run], executor=None, progress: bool | None = None, replay=None
) -> Diagnosis:
    """Diagnose runs already read (see :func:`tools.diagnosis.diagnose`)."""
    from tools.simulate import PlantReplay

    return diagnose(runs, replay or PlantReplay(), executor=executor, progress=progress)


def diagnose_files(
    paths: Sequence[str | os.PathLike], executor=None, progress: bool | None = None
) -> Diagnosis:
    """Read run files and diagnose them: all the diagnosis ever sees is the files' channels."""
    return diagnose_runs(read_runs(paths), executor, progress)


def write_model_file(path: str | os.PathLike, d: Diagnosis, replay, force: bool = False) -> Path:
    """The extended model's parameter file (TOML, the plant file's format and units)."""
    from plant.params import SCHEMA, load_params

    path = Path(path)
    if path.exists() and not force:
        raise DataError(f"{path}: exists; expected a new model file (use --force to overwrite)")
    if d.best is not None:
        p = replay.effect_params(d.best.candidate, d.best.values)
        what = f"{d.best.candidate.key} {replay.reported(d.best.candidate, d.best.values)}"
    else:
        p = replay.params
        what = "no effect (the nominal model)"
    src_fit = f"fitted by ehpv diagnose ({what}) on runs {', '.join(d.train)}"
    lines = [
        "# Extended plant model written by ehpv diagnose: the nominal parameters plus the",
        f"# selected effect: {what}.",
        f"# Training runs: {', '.join(d.train)}; held-out runs: {', '.join(d.held)}.",
    ]
    section = None
    for e in SCHEMA:
        sec, name = e.key.split(".", 1)
        v = p.values[e.key] / e.si
        changed = not np.isclose(v, replay.params.values[e.key] / e.si, rtol=1e-12, atol=0)
        chosen = (
            d.best is not None and sec == "effects" and name.startswith(d.best.candidate.effect)
        )
        changed = changed or chosen
        if sec == "effects" and not changed:
            continue
        if sec != section:
            lines.append(f"\n[{sec}]")
            section = sec
        src = src_fit if changed else p.sources.get(e.key, "nominal")
        src = src.replace("\\", "/").replace('"', "'")
        lines.append(f'{name} = {{ value = {v!r}, unit = "{e.unit}", source = "{src}" }}')
    text = "\n".join(lines) + "\n"
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    try:
        load_params(tmp)  # the file must load as a plant parameter file
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
    return path


def write_diagnosis_report(out: Path, runs: Sequence[Run], d: Diagnosis, replay) -> list[Path]:
    """diagnose.json, signatures.json, the residual spectrum and the held-out comparison."""
    files = [
        write_json(out / "diagnose.json", d.to_json()),
        write_json(out / "signatures.json", {"train": d.train, "held": d.held, **d.signatures}),
    ]
    from tools.diagnosis import NONE

    by_name = {r.name: r for r in runs}
    held = [by_name[n] for n in d.held if n in by_name]
    train = [by_name[n] for n in d.train if n in by_name]
    if train:
        r = train[0]
        c = max(("pressure_a", "flow_a"), key=lambda k: d.signatures[k]["order_prominence"])
        files.append(
            spectrum_figure(r, replay.simulate(r, NONE, {}), replay.teeth, out / "spectrum.png", c)
        )
    for r in held:
        sims = {"nominal": replay.simulate(r, NONE, {})}
        if d.best is not None:
            sims[f"extended ({d.best.candidate.key})"] = replay.simulate(
                r, d.best.candidate, d.best.values
            )
        safe = "".join(x if x.isalnum() or x in "-_." else "_" for x in r.name)
        files.append(time_figure(r, sims, out / f"heldout_{safe}.png"))
    if held and d.best is not None:
        ext = [replay.simulate(r, d.best.candidate, d.best.values) for r in held]
        files.append(identity_figure(held, ext, out / "heldout_identity_extended.png"))
    return files


def _summary(d: Diagnosis) -> str:
    lines = [
        f"training runs: {', '.join(d.train)}",
        f"held-out runs: {', '.join(d.held)}",
        f"baseline: NRMSE {d.baseline['nrmse']:.4f}, MAPE {d.baseline['mape_pct']:.2f} %",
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
    lines.append(f"verdict: {d.verdict}")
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
    if d.model_file:
        lines.append(f"extended model: {d.model_file}")
    return "\n".join(lines)


@click.command("diagnose")
@click.argument("runs", nargs=-1, required=True, type=click.Path(dir_okay=False))
@click.option("--json", "as_json", is_flag=True, help="Print the result as JSON.")
@click.option("--report", type=click.Path(file_okay=False), help="Write figures and JSON here.")
@click.option("--out-model", "out_model", type=click.Path(dir_okay=False), help="Extended model.")
@click.option("--scheduler", help="Dask scheduler address, e.g. tcp://HOST:8786.")
@click.option("--workers", type=int, default=None, help="Local worker processes (0: none).")
@click.option("--force", is_flag=True, help="Overwrite the model file / a non-empty report.")
def diagnose_cmd(runs, as_json, report, out_model, scheduler, workers, force) -> None:
    """Find the effect the nominal model misses in RUN files, fit it, report the gain."""
    from tools.simulate import PlantReplay

    if out_model and Path(out_model).exists() and not force:
        raise DataError(f"{out_model}: exists; expected a new model file (use --force)")
    out = report_dir(report, force) if report else None
    data = read_runs(runs)
    replay = PlantReplay()
    with make_executor(scheduler, workers) as ex:
        d = diagnose(data, replay, executor=ex)
    if out_model:
        d.model_file = str(write_model_file(out_model, d, replay, force))
    if out is not None:
        write_diagnosis_report(out, data, d, replay)
    if as_json:
        click.echo(json.dumps(d.to_json(), indent=2, default=float))
    else:
        click.echo(_summary(d))
