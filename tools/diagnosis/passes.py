"""``ehpv diagnose RUN...``: name what the nominal model misses, fit it, measure the gain.

The procedure is :func:`tools.diagnosis.engine.diagnose` over the plant replay
(:class:`tools.diagnosis.replay.PlantReplay`). Candidate fits are independent jobs on a
``concurrent.futures`` executor: local processes by default (``--workers N``), a Dask
distributed cluster when ``--scheduler tcp://HOST:8786`` is given (its ``Client.get_executor``),
with a tqdm progress bar when stderr is a terminal.

JSON (``--json``)::

    {"baseline": {"nrmse", "mape_pct"}, "verdict": "effect" | "unexplained" | "none",
     "effect": the effect of an "effect" verdict or null,
     "partial": {"effect", "parameters", "share"} of a selected effect that explains less
                than the bulk (the verdict is then "unexplained") or null,
     "explained": {"share", "bulk", "channels"},
     "unexplained": [{"channels", "scope", "size", "looks_like"}],
     "residual": {channel: {"rms", "noise", "ratio", "ljung_box", "peak", "shape_share",
                            "spans", "significant", ...}},
     "findings": [{"effect", "parameters", "evidence", "delta_bic",
                   "heldout": {"before": {"nrmse", "mape_pct"}, "after": {...}}}],
     "model_file", "inputs": [the account of each run file, see tools.data.inputs]}

``findings`` is the ranking of every fitted candidate, "none" included; the first is the
selected model. ``residual`` is the account of what that model leaves, channel by channel
(:mod:`tools.diagnosis.residual_account`), and ``explained`` the share of the base model's held-out
excess residual (over the sensor noise) that the selected model removes. The verdict is
"effect" when a selected effect removes at least the bulk of it (``bulk``, one half); any
significant residual it leaves is then the rest, listed in ``unexplained`` beside it. It is
"unexplained" when a significant residual remains that no selected effect explains for the most
part (a selected effect that explains less is ``partial``), and "none" when the base model
leaves noise.

``--out-model FILE`` writes the extended model: the plant parameter file with the
winning effect's ``[effects]`` entries set (loadable by ``plant.params.load_params``).
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dbc.errors import ConfigError
from plant.params import SCHEMA, PlantParams, load_params
from tools.dask_cluster import dask_client
from tools.data import outputs
from tools.data.datafiles import Run, read_runs
from tools.diagnosis import metrics
from tools.diagnosis.engine import FIT_CHANNELS, NONE, Diagnosis, diagnose, headline
from tools.diagnosis.replay import PlantReplay
from tools.diagnosis.validation import identity_figure, spectrum_figure, time_figure, write_json


@contextlib.contextmanager
def make_executor(scheduler: str | None = None, workers: int | None = None) -> Iterator:
    """The executor of the candidate fits: Dask if a scheduler address is given, else local
    processes (``workers`` = 0 runs everything in this process)."""
    if scheduler:
        with dask_client(scheduler) as client:
            yield client.get_executor(pure=False)
        return
    n = (os.cpu_count() or 2) if workers is None else int(workers)
    if n < 0:
        raise ConfigError(f"--workers {n}: expected 0 (in process) or more")
    if n == 0:
        yield None
        return

    with ProcessPoolExecutor(max_workers=n) as ex:
        yield ex


def diagnose_runs(
    runs: Sequence[Run], executor=None, progress: bool | None = None, replay=None
) -> Diagnosis:
    """Diagnose runs already read (see :func:`tools.diagnosis.engine.diagnose`)."""
    return diagnose(runs, replay or PlantReplay(), executor=executor, progress=progress)


def diagnose_files(
    paths: Sequence[str | os.PathLike], executor=None, progress: bool | None = None
) -> Diagnosis:
    """Read run files and diagnose them: all the diagnosis ever sees is the files' channels."""
    return diagnose_runs(read_runs(paths), executor, progress)


def mark_split(runs: Sequence[Run], d: Diagnosis) -> None:
    """Write into each file's account the side of the split its runs are on: ``training``,
    ``held-out``, or, for one file split in time (:func:`tools.diagnosis.engine.split_runs`), which
    of its spans are which."""
    side = {**{n: "training" for n in d.train}, **{n: "held-out" for n in d.held}}
    by_file: dict[int, list[Run]] = {}
    for r in runs:
        if r.account is not None:
            by_file.setdefault(id(r.account), []).append(r)
    for pieces in by_file.values():
        sides = {side[r.name] for r in pieces if r.name in side}
        if not sides:  # one run cut in two: "name[train]", "name[held]"
            split = "split in time: training the first 2/3 of its samples, held-out the rest"
        elif len(sides) == 1:
            split = sides.pop()
        else:  # the one file's pieces: training before held-out in time
            split = "split in time: " + ", ".join(
                f"{side[r.name]} {r.t[0]:.6g} to {r.t[-1]:.6g} s" for r in pieces
            )
        pieces[0].account.split = split


def selected(d: Diagnosis, replay) -> str:
    if d.best is None:
        return "no effect"
    return f"{d.best.candidate.key} {replay.reported(d.best.candidate, d.best.values)}"


def _fit_source(d: Diagnosis, replay) -> str:
    return f"fitted by ehpv diagnose ({selected(d, replay)}) on runs {', '.join(d.train)}"


def extended_params(d: Diagnosis, replay):
    """The base model of ``replay`` with the diagnosis's selected effect (if any) set; the
    source text of every entry the selection changes names the fit."""
    if d.best is None:
        return replay.params
    p = replay.effect_params(d.best.candidate, d.best.values)
    src = _fit_source(d, replay)
    sources = dict(p.sources)
    sources.update({key: src for key in _fitted_keys(d, replay, p)})
    return PlantParams(p.values, sources, p.path)


def _fitted_keys(d: Diagnosis, replay, p) -> set[str]:
    """Parameter keys the selection sets: those it changes and all of the selected effect's."""
    if d.best is None:
        return set()
    effs = tuple(f"effects.{e}" for e in d.best.candidate.effects)
    base = replay.params.values
    return {k for k, v in p.values.items() if v != base[k] or k.startswith(effs)}


@dataclass
class Pass:
    """One pass of an iterated diagnosis: the model it started from (``replay``) and what it
    found (``diagnosis``, whose ``base_model`` names that model)."""

    replay: object
    diagnosis: Diagnosis

    def to_json(self) -> dict:
        d = self.diagnosis
        top = d.findings[0] if d.best is not None else {}
        return {
            "base_model": d.base_model,
            "verdict": d.verdict,
            "explained_share": d.residual.get("explained", {}).get("share"),
            "unexplained": [u["looks_like"] for u in d.residual.get("unexplained", [])],
            "effect": top.get("effect", "none"),
            "parameters": top.get("parameters", {}),
            "delta_bic": top.get("delta_bic", 0.0),
            "heldout": top.get("heldout"),
        }


def diagnose_passes(
    runs: Sequence[Run],
    replay,
    passes: int = 1,
    executor=None,
    progress: bool | None = None,
    base_name: str = "nominal",
) -> list[Pass]:
    """Iterated diagnosis: diagnose, extend the model by the selected effect, diagnose what the
    extended model still misses, ... until the verdict is "none" or ``passes`` are done.

    Every pass uses the same training / held-out split (:func:`tools.diagnosis.engine.split_runs`),
    so the held-out runs stay unseen by every fit. An effect already in the model is refitted
    (from its current value) like any other candidate, so the passes also correct the levels
    of earlier effects that a later one had biased; once the model has two or more effects,
    their joint refit is a candidate too (one at a time alone would be a block coordinate
    descent). Each step is accepted only on the training BIC and the held-out gain.
    """
    if passes < 1:
        raise ConfigError(f"--passes {passes}: expected 1 or more")
    out: list[Pass] = []
    for k in range(passes):
        d = diagnose(runs, replay, executor=executor, progress=progress)
        d.base_model = base_name if k == 0 else f"pass {k}"
        out.append(Pass(replay, d))
        if d.best is None:
            break
        replay = PlantReplay(extended_params(d, replay))
    return out


def overall_gain(runs: Sequence[Run], passes: Sequence[Pass]) -> dict:
    """Held-out error of the first pass's base model against the final model, over every fitted
    channel, and the held-out hydraulic-power MAPE per run (the reference study's metric)."""
    first, last = passes[0], passes[-1]
    by_name = {r.name: r for r in runs}
    held = [by_name[n] for n in first.diagnosis.held]
    before = [first.replay.simulate(r, NONE, {}) for r in held]
    d = last.diagnosis
    if d.best is not None:
        after = [last.replay.simulate(r, d.best.candidate, d.best.values) for r in held]
    else:
        after = [last.replay.simulate(r, NONE, {}) for r in held]

    def power(sims):
        return [
            metrics.mape(r["hydraulic_power"], s["hydraulic_power"])
            for r, s in zip(held, sims, strict=True)
        ]

    return {
        "runs": [r.name for r in held],
        "channels": list(FIT_CHANNELS),
        "before": headline(held, before, FIT_CHANNELS),
        "after": headline(held, after, FIT_CHANNELS),
        "hydraulic_power_mape_pct": {"before": power(before), "after": power(after)},
    }


def write_model_file(
    path: str | os.PathLike,
    d: Diagnosis,
    replay,
    force: bool = False,
    history: Sequence[str] = (),
) -> Path:
    """The extended model's parameter file (TOML, the plant file's format and units).

    ``history``: what earlier passes selected (their effects are in ``replay``'s base model).
    """
    path = outputs.check_file(path, force, "model file")
    p = extended_params(d, replay)
    what = selected(d, replay)
    base = replay.params
    lines = [
        "# Extended plant model written by ehpv diagnose: the base model",
        f"# ({base.path}) plus the selected effect(s):",
        *[f"#   pass {k + 1}: {h}" for k, h in enumerate(history)],
        f"#   pass {len(history) + 1}: {what}",
        f"# Training runs: {', '.join(d.train)}; held-out runs: {', '.join(d.held)}.",
    ]
    section = None
    fitted = _fitted_keys(d, replay, p)
    for e in SCHEMA:
        sec, name = e.key.split(".", 1)
        v = p.values[e.key] / e.si
        # an effect entry is written when it is selected now or already on in the base model
        if (
            sec == "effects"
            and e.key not in fitted
            and np.isclose(v, e.default, rtol=1e-12, atol=1e-12)
        ):
            continue
        if sec != section:
            lines.append(f"\n[{sec}]")
            section = sec
        src = p.sources.get(e.key, "nominal")
        src = src.replace("\\", "/").replace('"', "'")
        lines.append(f'{name} = {{ value = {v!r}, unit = "{e.unit}", source = "{src}" }}')
    text = "\n".join(lines) + "\n"
    with outputs.atomic_path(path, force, "model file") as tmp:
        tmp.write_text(text)
        load_params(tmp)  # the file must load as a plant parameter file
    return path


def write_diagnosis_report(out: Path, runs: Sequence[Run], d: Diagnosis, replay) -> list[Path]:
    """diagnose.json, signatures.json, the residual spectrum and the held-out comparison."""
    files = [
        write_json(out / "diagnose.json", d.to_json()),
        write_json(out / "signatures.json", {"train": d.train, "held": d.held, **d.signatures}),
    ]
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
