"""Hidden-effect studies: catalogue effects switched on in field-like runs the diagnosis then reads.

A study draws an effect's magnitude from a seed the diagnosis never sees (:func:`draw`), writes
the three noisy runs of the paper's test matrix as ``ehpv simulate`` does, with the effect on
(:func:`write_runs`, :data:`CASES` at oil temperatures of 30, 40 and 50 degC: a
session warming up, so that a viscosity error shows where the oil is still viscous; runs 0 and
2 train, run 1 is held out), and checks a fitted model against the truth within the stated
tolerance per effect (:data:`TOLERANCE`, :func:`within_tolerance`). :func:`two_effect_draw` is
one draw of two effects hidden at once, diagnosed in passes from the nominal model.

The draw (catalogue units): every parameter uniformly over the upper 70 % of the span on either
side of "off", where the effect is visible above the sensor noise (the side chosen in
proportion to the span); the pump's tooth count over the catalogue's whole 7..20 (above the
1 kHz DAQ's Nyquist frequency at 2200 rpm from 14 teeth on); an interference's frequency in
10-2000 Hz where its alias is neither at 0 nor at 500 Hz; for sensor effects, the channel.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from concurrent.futures import Executor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from plant.effects import CATALOGUE
from plant.params import BY_KEY
from plant.sensors import apparent_frequency
from tools.cosim.field_runs import write_simulated_run
from tools.data.datafiles import read_runs
from tools.diagnosis.passes import diagnose_passes, extended_params
from tools.diagnosis.replay import PlantReplay

# (scenario, oil temperature degC): training runs 0 and 2, held-out run 1
CASES = [("paper:900:0.16:left", 30), ("paper:1400:0.21:right", 40), ("paper:2200:0.26:left", 50)]
DURATION = 4.0  # s per run
# tolerance on the fitted parameter, relative to the hidden value
TOLERANCE = {
    "delay": 0.10,
    "deadband": 0.10,
    "hysteresis": 0.15,
    "pump_ripple": 0.25,
    "priority_instability": 0.20,
    "leakage": 0.15,
    "oil_temperature": 0.15,
    "air": 0.20,
    "steering_load": 0.15,
    "sensor_offset": 0.10,
    "sensor_gain": 0.10,  # on gain - 1
    "sensor_lag": 0.15,
    "sensor_drift": 0.10,
    "sensor_hum": 0.10,
}


def draw(name: str, seed: int) -> dict:
    """Hidden parameters of effect ``name`` (catalogue units), from ``seed``."""
    rng = np.random.default_rng(seed)
    eff = CATALOGUE[name]
    v: dict = {}
    for p in eff.params:
        if p.name == "teeth":  # the whole range: above Nyquist at 2200 rpm from 14 teeth on
            v["teeth"] = int(rng.integers(7, 21))
            continue
        if name == "sensor_hum" and p.name == "frequency":  # where the DAQ can tell it
            while True:
                f = float(rng.uniform(10.0, 2000.0))
                if 10.0 < apparent_frequency(f, 1000.0) < 490.0:
                    break
            v["frequency"] = f
            continue
        up, dn = p.max - p.default, p.default - p.min
        side = 1.0 if dn <= 0 or (up > 0 and rng.random() < up / (up + dn)) else -1.0
        v[p.name] = float(p.default + side * rng.uniform(0.3, 1.0) * (up if side > 0 else dn))
    if eff.channels:
        v["channel"] = str(rng.choice(eff.channels))
    return v


def effect_text(name: str, values: Mapping) -> str:
    """``values`` of effect ``name`` as ``ehpv simulate --effect`` takes them."""
    return name + ":" + ",".join(f"{k}={x}" for k, x in values.items())


@dataclass(frozen=True)
class SimulateJob:
    """One run of a study: the arguments of ``ehpv simulate`` (:meth:`argv`: its command line),
    run by :func:`run_simulate` through the same engine as the command."""

    scenario: str
    out: str
    seed: int = 0
    controller: str = "tracker"
    duration: float | None = None
    oil_temp_c: float = 50.0
    effects: tuple[str, ...] = ()

    def argv(self) -> list[str]:
        """The equivalent ``ehpv simulate`` command line."""
        argv = ["simulate", "--scenario", self.scenario, "--controller", self.controller]
        argv += ["--seed", str(self.seed)]
        if self.duration is not None:
            argv += ["--duration", str(self.duration)]
        argv += ["--oil-temp", str(self.oil_temp_c), "--out", self.out]
        for e in self.effects:
            argv += ["--effect", e]
        return argv


def effect_jobs(
    folder: Path,
    effects: Mapping[str, Mapping],
    seed: int,
    controller: str = "tracker",
    cases: Sequence[tuple[str, float]] = CASES,
) -> list[SimulateJob]:
    """The ``cases`` runs with every effect of ``effects`` on, written to ``folder`` as
    ``run0.csv`` ... (seed ``seed * 10 + i``)."""
    return [
        SimulateJob(
            scenario,
            str(Path(folder) / f"run{i}.csv"),
            seed * 10 + i,
            controller,
            DURATION,
            float(oil_c),
            tuple(effect_text(e, v) for e, v in effects.items()),
        )
        for i, (scenario, oil_c) in enumerate(cases)
    ]


def simulate_jobs(
    folder: Path,
    effect: str | None,
    values: Mapping,
    seed: int,
    controller: str = "tracker",
    cases: Sequence[tuple[str, float]] = CASES,
) -> list[SimulateJob]:
    """:func:`effect_jobs` with one effect hidden (``effect`` None: none)."""
    return effect_jobs(folder, {effect: values} if effect else {}, seed, controller, cases)


def run_simulate(job: SimulateJob) -> str:
    """One run (in a worker process as well), as ``ehpv simulate`` writes it; the file."""
    path, _ = write_simulated_run(
        job.scenario,
        job.effects,
        out=job.out,
        seed=job.seed,
        duration=job.duration,
        oil_temp_c=job.oil_temp_c,
        controller=job.controller,
    )
    return str(path)


def write_effect_runs(
    folder: Path,
    effects: Mapping[str, Mapping],
    seed: int,
    controller: str = "tracker",
    executor: Executor | None = None,
    cases: Sequence[tuple[str, float]] = CASES,
) -> list[str]:
    """The runs of :func:`effect_jobs`, as ``ehpv simulate`` writes them, as CSV files; with
    ``executor`` side by side (each is its own process's deterministic run)."""
    jobs = effect_jobs(folder, effects, seed, controller, cases)
    return list((executor.map if executor is not None else map)(run_simulate, jobs))


def write_runs(
    folder: Path,
    effect: str | None,
    values: Mapping,
    seed: int,
    controller: str = "tracker",
    executor: Executor | None = None,
    cases: Sequence[tuple[str, float]] = CASES,
) -> list[str]:
    """:func:`write_effect_runs` with one effect hidden (``effect`` None: none)."""
    effects = {effect: values} if effect else {}
    return write_effect_runs(folder, effects, seed, controller, executor, cases)


def within_tolerance(hidden: Mapping[str, Mapping], final) -> bool:
    """Every hidden effect is in the model parameters ``final``, each parameter within
    :data:`TOLERANCE` (the tooth count exact, a limit cycle's frequency within 1 %)."""
    for name, values in hidden.items():
        eff = CATALOGUE[name]
        channel = values.get("channel")
        for p in eff.params:
            if p.name not in values:
                continue
            key = p.key.format(channel=channel)
            got = final[key] / BY_KEY[key].si
            want = values[p.name]
            if p.name == "teeth":
                ok = round(got) == want
            elif name == "sensor_gain":
                ok = abs(got - want) <= TOLERANCE[name] * abs(want - 1.0)
            elif name == "priority_instability" and p.name == "frequency":
                ok = abs(got - want) <= 0.01 * want
            else:
                ok = abs(got - want) <= TOLERANCE[name] * abs(want)
            if not ok:
                return False
    return True


def two_effect_draw(
    rng: np.random.Generator, folder: Path, executor: Executor | None
) -> tuple[dict, list[str], bool]:
    """One draw of two hidden effects (the pair, the magnitudes and the sensor channels from
    ``rng``), written as :func:`write_effect_runs` into ``folder`` and diagnosed in passes from
    the nominal model: (hidden effects, the passes' selections, both found)."""
    a, b = (str(x) for x in rng.choice(sorted(CATALOGUE), 2, replace=False))
    seed = int(rng.integers(1_000_000))
    hidden = {a: draw(a, seed), b: draw(b, seed + 1)}
    folder.mkdir(parents=True, exist_ok=True)
    paths = write_effect_runs(folder, hidden, seed, executor=executor)
    done = diagnose_passes(
        read_runs(paths), PlantReplay(), passes=6, executor=executor, progress=False
    )
    last = done[-1]
    final = extended_params(last.diagnosis, last.replay)
    chosen = [p.diagnosis.best.candidate.key if p.diagnosis.best else "none" for p in done]
    return hidden, chosen, within_tolerance(hidden, final)
