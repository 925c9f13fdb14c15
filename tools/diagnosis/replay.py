"""Replay of measured runs through the nominal (or an extended) plant, for the diagnosis.

:class:`PlantReplay` drives the batch plant (:mod:`plant.solve.batch`) with a run's measured spool
command, engine speed and oil temperature, optionally with one catalogue effect, and returns
the channels as the DAQ would record them without noise (wheel angles held at their sensor
rate). Oscillating effects (pump ripple, the priority valve's limit cycle) get their frequency
from the residual spectrum and their phase per run by least squares on two replays
(:func:`fixed_frequency`). The candidates it offers are the catalogue's
(:func:`catalogue_candidates`, from ``plant.effects.CATALOGUE``).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import replace
from functools import partial

import numpy as np
from scipy import signal as sps

from plant import sensor_effects as se
from plant.effects import CATALOGUE, apply_effects
from plant.params import BY_KEY, load_params
from plant.sensors import apparent_frequency, apply_calibration, hydraulic_power
from tools.cosim.field_runs import DAQ, replay_outputs
from tools.data import channels as ch
from tools.data.datafiles import Run
from tools.diagnosis import signatures as sg
from tools.diagnosis.engine import JOINT, NONE, Candidate, Param
from tools.diagnosis.replay_cache import REPLAYS, digest
from tools.diagnosis.signatures import noise_floor


def catalogue_candidates() -> list[Candidate]:
    """Every catalogue effect as a diagnosis candidate (sensor effects once per channel)."""
    out = []
    for name, eff in CATALOGUE.items():
        params = tuple(Param(p.name, p.unit, p.min, p.max, p.default) for p in eff.params)
        if name == "pump_ripple":  # the tooth count comes from the spectral peak, not a fit
            params = tuple(p for p in params if p.name != "teeth")
        if name in ("priority_instability", "sensor_hum"):  # so do fixed frequencies
            params = tuple(p for p in params if p.name != "frequency")
        if eff.channels:
            for c in eff.channels:
                unit = "bar" if c.startswith("pressure") else "L/min"
                ps = tuple(
                    Param(p.name, p.unit.replace("bar|L/min", unit), p.lo, p.hi, p.neutral)
                    for p in params
                )
                out.append(Candidate(name, ps, eff.signature, (("channel", c),)))
        else:
            out.append(Candidate(name, params, eff.signature))
    return out


OSCILLATING = ("pump_ripple", "priority_instability")  # effects with a phase unknown per record
HUM_MIN = 5.0  # Hz: lowest interference frequency looked for (slower is a drift's business)


class PlantReplay:
    """The plant as the diagnosis sees it (:class:`tools.diagnosis.engine.Replay`).

    The base model is the nominal parameter file unless ``params`` (e.g. an extended model
    written by ``ehpv diagnose --out-model``) is given; the diagnosis then looks for what that
    model still misses. Sensor-effect candidates act on the DAQ channels only, so they reuse the
    cached base replay of each run. The pump-ripple candidate takes its tooth count from the
    residual spectrum (:meth:`prepare`) and a ripple phase per run (the pump's shaft angle at
    the start of a record is unknown): a nuisance parameter found by least squares of the
    residual on the responses to a sine and a cosine ripple. The priority-valve limit cycle is
    treated the same way: its frequency from the summed fine periodograms of the training
    residuals (one frequency for every engine speed), its phase per run from two replays.

    An oscillating effect that the base model already has keeps its tooth count (a whole
    number); its phase in each record is fitted the same way (:meth:`base_phases`). Any effect
    of the base model is a candidate that starts, and is "off", at the base model's value; the
    candidate that refits a limit cycle or an interference already in the model (alone, or in
    the joint refit) also refits its frequency to the data (:meth:`prepare`,
    :func:`tools.diagnosis.signatures.matched_frequency`), with the phases at that frequency.
    """

    def __init__(self, params=None):

        self.params = params if params is not None else load_params()
        self.teeth = round(self.params["pump.teeth"])
        self.ripple_teeth = self.teeth
        self.ripple_phase: dict[str, float] = {}
        self.oscillation_frequency = self.params["effects.priority_instability_frequency"]
        self.oscillation_phase: dict[str, float] = {}
        self.hum_frequency: dict[str, float] = {c: 50.0 for c in DAQ}
        self.base_oscillating = tuple(e for e in OSCILLATING if self.params[f"effects.{e}"] > 0)
        self._base_phase: dict = {}
        # frequencies [Hz] of the base model's limit cycle ("priority_instability") and
        # interferences ("sensor_hum[channel]") refitted by prepare(), and the limit cycle's
        # phase in each record at its refitted frequency
        self.refit: dict[str, float] = {}
        self._refit_phase: dict = {}
        self._cache: dict = {}
        self._map: Callable | None = None  # an executor's map for the replays of prepare()

    def __getstate__(self):
        d = dict(self.__dict__)
        d["_cache"] = {}
        d["_map"] = None  # an executor stays in the process that made it
        return d

    def candidates(self) -> list[Candidate]:
        """Every catalogue candidate; an effect the base model already has is a refit of its
        level, so its "off" point (``Param.neutral``) is the base model's value. With two or
        more plant effects in the base model, the joint refit of all their levels is one more
        candidate (its parameters named ``effect.parameter``)."""
        out = []
        joint: list[Param] = []
        for c in catalogue_candidates():
            channel = dict(c.fixed).get("channel")
            ps = []
            in_base = False
            for q in c.params:
                key = CATALOGUE[c.effect].param(q.name).key.format(channel=channel)
                v = self.params[key] / BY_KEY[key].si
                if not math.isclose(v, q.neutral, rel_tol=1e-12, abs_tol=1e-12):
                    q = replace(q, neutral=min(max(v, q.lo), q.hi))
                    in_base = True
                ps.append(q)
            out.append(replace(c, params=tuple(ps)))
            if in_base and channel is None:  # sensor effects act after the replay: left out
                joint += [replace(q, name=f"{c.effect}.{q.name}") for q in ps]
        if len({q.name.split(".", 1)[0] for q in joint}) >= 2:
            sig = "the residuals of every effect already in the model, refitted together"
            out.append(Candidate(JOINT, tuple(joint), sig))
        return out

    def extra_dof(self, cand: Candidate, n_runs: int) -> int:
        """Parameters a candidate takes from the data besides its fitted ones (BIC's k)."""
        if cand.effect == JOINT:  # a refit: tooth count and the ripple's phases the base's
            return int("priority_instability" in self.refit)  # a refitted frequency
        if cand.effect in self.base_oscillating or self._hum_in_base(cand):
            return int(cand.key in self.refit)
        if cand.effect in OSCILLATING:
            return 1 + n_runs  # tooth count or frequency, and a phase per run
        if cand.effect == "sensor_hum":
            return 1 + n_runs  # its frequency, and a phase per run
        return 0

    def _hum_in_base(self, cand: Candidate) -> bool:
        ch = dict(cand.fixed).get("channel")
        return bool(self.params[f"effects.sensor_hum_{ch}"] > 0) if ch else False

    def reported(self, cand: Candidate, values: Mapping[str, float]) -> dict[str, float | int]:
        """The parameters as the catalogue names them (ripple: with its tooth count; a joint
        refit: ``effect.parameter`` for each member)."""
        if cand.effect == JOINT:
            return {
                f"{e}.{k}": v
                for e, vals in self._members(values).items()
                for k, v in self.reported(Candidate(e, ()), vals).items()
            }
        out = {k: float(v) for k, v in values.items() if not k.startswith("_")}
        base = cand.effect in self.base_oscillating
        if cand.effect == "pump_ripple":
            z = self.params["effects.pump_ripple_teeth"] if base else self.ripple_teeth
            out["teeth"] = round(z)  # a count (round of a float is an int)
        if cand.effect == "priority_instability":
            f = self.refit.get(cand.key, self.params["effects.priority_instability_frequency"])
            out["frequency"] = float(f if base else self.oscillation_frequency)
        if cand.effect == "sensor_hum":
            ch = dict(cand.fixed)["channel"]
            f = self.refit.get(cand.key, self.params[f"effects.sensor_hum_frequency_{ch}"])
            out["frequency"] = float(f if self._hum_in_base(cand) else self.hum_frequency[ch])
        return out

    @staticmethod
    def _members(values: Mapping[str, float]) -> dict[str, dict[str, float]]:
        """A joint refit's values ``{"effect.parameter": v}`` grouped by effect."""
        out: dict[str, dict[str, float]] = {}
        for k, v in values.items():
            e, name = k.split(".", 1)
            out.setdefault(e, {})[name] = float(v)
        return out

    def effect_params(self, cand: Candidate, values: Mapping[str, float]):

        if cand is NONE or cand.effect == "none":
            return self.params
        if cand.effect == JOINT:
            reported = self._members(self.reported(cand, values))
            return apply_effects(self.params, reported)
        v: dict[str, float | str] = dict(cand.fixed)
        v.update(self.reported(cand, values))
        return apply_effects(self.params, {cand.effect: v})

    def sensor_lags(self, cand: Candidate, values: Mapping[str, float]) -> dict[str, float]:
        """Time constants [s] of the sensor lags the model with ``cand`` declares, by channel."""
        p = self.effect_params(cand, values)
        return {c: p[f"effects.sensor_lag_{c}"] for c in DAQ if p[f"effects.sensor_lag_{c}"] > 0}

    @staticmethod
    def _key(run: Run) -> tuple:
        return (run.name, len(run.t), float(run.t[0]))

    def _nominal(self, run: Run) -> dict[str, np.ndarray]:
        key = self._key(run)
        if key not in self._cache:
            self._cache[key] = self._replay(self.params, run, memo=True)
        return self._cache[key]

    def _replay(
        self,
        p,
        run: Run,
        shaft: float | None = None,
        osc: float | None = None,
        memo: bool = False,
    ) -> dict[str, np.ndarray]:
        """Replay ``run`` with parameters ``p``; the pump's shaft angle and the limit cycle's
        phase at t[0] default to those fitted for the base model's oscillating effects.
        ``memo``: a replay that recurs (a base model, an oscillation's reference responses)
        is kept in the process's :data:`tools.diagnosis.replay_cache.REPLAYS`; a fit's trial values
        are not."""
        if shaft is None or osc is None:
            b_shaft, b_osc = self.base_phases(run)
            shaft = b_shaft if shaft is None else shaft
            osc = b_osc if osc is None else osc
        dynamics = self._sensor_dynamics(p)

        def run_it() -> dict[str, np.ndarray]:
            res = replay_outputs(
                p, run.t, run["spool_command"], run["engine_speed"], run["oil_temp"], shaft,
                osc, run.data.get("cutoff_open"),
            )  # fmt: skip
            return self._daq_view(p, run, res) if dynamics else res

        if not memo:
            return run_it()

        return REPLAYS.get(self._memo_key(p, run, shaft, osc), run_it)

    def _memo_key(self, p, run: Run, shaft: float, osc: float) -> tuple:
        """What a replay depends on (:mod:`tools.diagnosis.replay_cache`): parameters, inputs,
        phases, and the measured channels when a sensor effect's interference is fitted to them."""
        names = tuple(c for c in ch.INPUT_CHANNELS if c in run.data)
        inputs = [run.t, *(run.data[c] for c in names)]
        dynamics = self._sensor_dynamics(p)
        if dynamics:
            inputs += [run.data[c] for c in DAQ]
        return (digest([p.array()]), digest(inputs), names, dynamics, float(shaft), float(osc))

    @staticmethod
    def _sensor_dynamics(p) -> bool:

        return any(se.is_on(p, c) for c in DAQ)

    def _daq_view(self, p, run: Run, res: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        """The DAQ channels of a plant replay ``res`` as parameters ``p`` sense them: static
        calibration, then lag, drift and interference (:mod:`plant.sensor_effects`), hydraulic
        power from the sensed channels. An interference's phase in the record is the least
        squares phase of the residual at its frequency (a nuisance parameter per run)."""
        out = dict(res)
        true = {c: res[f"{c}_true"] for c in DAQ}
        true["hydraulic_power"] = res["hydraulic_power_true"]
        out.update(apply_calibration(p, true))
        if not self._sensor_dynamics(p):
            return out
        for c in DAQ:
            if not se.is_on(p, c):
                continue
            y = se.apply_channel(p, c, out[c], run.t, hum_phase=None)
            st = se.channel_settings(p, c)
            if st["hum"] > 0.0:
                w = 2.0 * math.pi * st["frequency"] * (run.t - run.t[0])
                A = np.column_stack([np.sin(w), np.cos(w)])
                coef, *_ = np.linalg.lstsq(A, run[c] - y, rcond=None)
                y = se.apply_channel(p, c, out[c], run.t, math.atan2(coef[1], coef[0]))
            out[c] = y
        out["hydraulic_power"] = hydraulic_power(
            out["pressure_a"], out["flow_a"], out["pressure_b"], out["flow_b"],
            p["power.efficiency"],
        )  # fmt: skip
        return out

    def warm(self, runs: Sequence[Run], run_map: Callable = map) -> None:
        """The base model's phases (:meth:`base_phases`) and replay of each of ``runs``, one
        run per call of ``run_map`` (an executor's ``map`` spreads them over its workers; the
        results are the same as made here), into this object's caches; what the diagnosis
        replays from the base model is then taken from them."""
        self._map = run_map if run_map is not map else None  # prepare()'s replays too
        todo = [r for r in runs if self._key(r) not in self._cache]
        for run, (phases, sim) in zip(todo, run_map(self._warmed, todo), strict=True):
            self._base_phase[self._key(run)] = phases
            key = self._memo_key(self.params, run, *phases)
            self._cache[self._key(run)] = REPLAYS.get(key, lambda sim=sim: sim)

    def _warmed(self, run: Run) -> tuple[tuple[float, float], dict[str, np.ndarray]]:
        return self.base_phases(run), self._nominal(run)

    def base_phases(self, run: Run) -> tuple[float, float]:
        """Pump shaft angle and limit-cycle phase at t[0] [rad] for the base model's own
        oscillating effects in ``run`` (0 for an effect the base model does not have).

        Each is the least-squares phase of the record's residual against the base model with
        both oscillations off, on the responses to a sine and a cosine oscillation of the base
        model's level (:func:`_phase_fit`).
        """
        key = self._key(run)
        if key in self._base_phase:
            return self._base_phase[key]
        shaft = osc = 0.0
        if self.base_oscillating:
            p = self.params
            off = p.replace({"effects.pump_ripple": 0.0, "effects.priority_instability": 0.0})
            sim = self._replay(off, run, 0.0, 0.0, memo=True)
            if "pump_ripple" in self.base_oscillating:
                pr = p.replace({"effects.priority_instability": 0.0})
                z = p["effects.pump_ripple_teeth"]
                shaft = self._fitted_phase(run, sim, pr, "pump_ripple", osc=0.0) / z
            if "priority_instability" in self.base_oscillating:
                po = p.replace({"effects.pump_ripple": 0.0})
                osc = self._fitted_phase(run, sim, po, "priority_instability", shaft=0.0)
        self._base_phase[key] = (shaft, osc)
        return shaft, osc

    def simulate(
        self, run: Run, cand: Candidate, values: Mapping[str, float]
    ) -> dict[str, np.ndarray]:
        if cand is NONE or cand.effect == "none":
            return self._nominal(run)
        p = self.effect_params(cand, values)
        if cand.fixed:  # a sensor effect: the DAQ's view of the cached plant replay
            return self._daq_view(p, run, self._nominal(run))
        if cand.effect in self.base_oscillating or cand.effect == JOINT:  # the base's phases
            if "priority_instability" in self.refit and "priority_instability" in cand.effects:
                return self._replay(p, run, osc=self._refit_phase[self._key(run)])
            return self._replay(p, run)
        if cand.effect == "priority_instability":
            return self._replay(p, run, osc=self._oscillation_phase(run))
        if cand.effect == "pump_ripple":  # shaft angle offset: the ripple is sin(z * angle)
            return self._replay(p, run, shaft=self._phase(run) / self.ripple_teeth)
        return self._replay(p, run)

    def prepare(self, train: list[Run], held: list[Run], sims: list[dict]) -> None:
        """Tooth count of the ripple candidate from the training residual spectra."""
        tp = CATALOGUE["pump_ripple"].param("teeth")
        score = np.zeros(int(tp.max) + 1)  # summed over runs and channels: one tooth count
        for run, sim in zip(train, sims[: len(train)], strict=True):
            f0 = float(np.mean(run["engine_speed"])) / (2 * math.pi)
            fs = 1.0 / run.dt
            for c in ("flow_a", "flow_b", "pressure_a", "pressure_b"):
                r = run[c] - sim[c]
                f, pxx = sps.welch(r - r.mean(), fs=fs, nperseg=min(2048, len(r)))
                med = np.median(pxx[1:])
                for z in range(int(tp.min), int(tp.max) + 1):
                    # where the DAQ shows the tooth frequency (folded above Nyquist); at the
                    # spectrum's ends a peak cannot be told from the slow error or the edge
                    fa = apparent_frequency(z * f0, fs)
                    if 0.02 * fs < fa < 0.49 * fs:
                        k = int(np.argmin(np.abs(f - fa)))
                        score[z] += float(np.max(pxx[max(k - 1, 0) : k + 2]) / med)
        self.ripple_teeth = int(np.argmax(score)) if np.any(score > 0) else self.teeth
        self.ripple_phase = {}
        self.oscillation_frequency = self._oscillation_frequency(train, sims[: len(train)])
        self.oscillation_phase = {}
        self.hum_frequency = {
            c: fixed_frequency(train, sims[: len(train)], (c,), HUM_MIN, None) for c in DAQ
        }
        self._refit_frequencies(train, held, sims[: len(train)])

    def _refit_frequencies(self, train: list[Run], held: list[Run], sims: list[dict]) -> None:
        """Frequencies of the base model's limit cycle and interferences refitted to the
        training runs (:func:`tools.diagnosis.signatures.matched_frequency` on the residual of the
        base model without that oscillation and the response it adds), and the limit cycle's phase
        in every run at its refitted frequency (:meth:`_fitted_phase`, from the base model
        without it, the ripple at the base model's phase). A frequency estimated in an earlier
        pass carried the errors the model did not have yet; this is its refit."""
        self.refit, self._refit_phase = {}, {}
        if "priority_instability" in self.base_oscillating:
            fp = CATALOGUE["priority_instability"].param("frequency")
            f0 = self.params["effects.priority_instability_frequency"]
            off_p = self.params.replace({"effects.priority_instability": 0.0})
            runs = [*train, *held]
            mapper = self._map if self._map is not None else map
            off = {
                self._key(run): sim
                for run, sim in zip(runs, mapper(partial(self._off, off_p), runs), strict=True)
            }
            recs = []
            for run, base in zip(train, sims, strict=True):
                o = off[self._key(run)]
                recs.append((run.t, _oscillation_rows(run, base, o, DAQ_PHYSICAL)))
            f = sg.matched_frequency(recs, f0, fp.min, fp.max)
            self.refit["priority_instability"] = f
            p = self.params.replace({"effects.priority_instability_frequency": f})
            sims = [off[self._key(run)] for run in runs]
            for run, ph in zip(runs, mapper(partial(self._refit_one, p), runs, sims), strict=True):
                self._refit_phase[self._key(run)] = ph
        for c in DAQ:
            if se.channel_settings(self.params, c)["hum"] <= 0.0:
                continue
            f0 = se.channel_settings(self.params, c)["frequency"]
            off_p = self.params.replace({f"effects.sensor_hum_{c}": 0.0})
            recs = []
            for run, base in zip(train, sims, strict=True):
                o = self._daq_view(off_p, run, self._nominal(run))
                recs.append((run.t, _oscillation_rows(run, base, o, (c,))))
            # refitted where the DAQ shows it, then unfolded the way f0 folds
            fs = 1.0 / train[0].dt
            k = round(f0 / fs)
            side = 1.0 if f0 >= k * fs else -1.0
            shown = sg.matched_frequency(recs, abs(f0 - k * fs), HUM_MIN, 0.49 * fs)
            self.refit[f"sensor_hum[{c}]"] = k * fs + side * shown

    def _off(self, p, run: Run) -> dict[str, np.ndarray]:
        """The replay of ``run`` with ``p`` (the base without its limit cycle), the ripple at
        the base model's phase."""
        return self._replay(p, run, self.base_phases(run)[0], 0.0, memo=True)

    def _refit_one(self, p, run: Run, off: Mapping[str, np.ndarray]) -> float:
        """The limit cycle's phase in ``run`` at the refitted frequency of ``p``."""
        shaft = self.base_phases(run)[0]
        return self._fitted_phase(run, off, p, "priority_instability", shaft=shaft)

    def _oscillation_frequency(self, train: list[Run], sims: list[dict]) -> float:
        """Frequency of the limit cycle in the training residuals [Hz]: :func:`fixed_frequency`
        over the flows and pressures together, inside the catalogue's range. One frequency for
        all runs: a limit cycle of the valve does not follow the engine speed."""
        fp = CATALOGUE["priority_instability"].param("frequency")
        return fixed_frequency(train, sims, DAQ_PHYSICAL, fp.min, fp.max, fp.default)

    def _fitted_phase(self, run: Run, sim, p, effect: str, **other: float) -> float:
        """Phase [rad] at t[0] of ``effect`` in ``run`` (the ripple's as z times the shaft
        angle): least squares of the residual against ``sim`` on the responses of parameters
        ``p`` to a sine and a cosine oscillation (two replays, :func:`_phase_fit`); ``other``
        holds the other oscillation's phase (default: the base model's)."""
        if effect == "pump_ripple":
            z = p["effects.pump_ripple_teeth"]
            d0 = self._replay(p, run, shaft=0.0, memo=True, **other)
            d90 = self._replay(p, run, shaft=0.5 * math.pi / z, memo=True, **other)  # cosine
            fr = z * float(np.mean(run["engine_speed"])) / (2 * math.pi)
        else:
            d0 = self._replay(p, run, osc=0.0, memo=True, **other)
            d90 = self._replay(p, run, osc=0.5 * math.pi, memo=True, **other)
            fr = p["effects.priority_instability_frequency"]
        return _phase_fit(run, sim, d0, d90, fr)

    def _oscillation_phase(self, run: Run) -> float:
        """Phase of the limit-cycle candidate at the start of a run, at the frequency found
        in the training residuals (:meth:`_fitted_phase`)."""
        if run.name not in self.oscillation_phase:
            eff = {"amplitude": 0.1, "frequency": self.oscillation_frequency}
            p_ref = apply_effects(self.params, {"priority_instability": eff})
            self.oscillation_phase[run.name] = self._fitted_phase(
                run, self._nominal(run), p_ref, "priority_instability"
            )
        return self.oscillation_phase[run.name]

    def _phase(self, run: Run) -> float:
        """Ripple phase of the ripple candidate in a run, with the tooth count found in the
        training residual spectra (:meth:`_fitted_phase`; the ripple also shifts pressure
        levels slowly, a part the band-pass leaves out)."""
        if run.name not in self.ripple_phase:
            eff = {"amplitude": 0.1, "teeth": float(self.ripple_teeth)}
            p_ref = apply_effects(self.params, {"pump_ripple": eff})
            self.ripple_phase[run.name] = self._fitted_phase(
                run, self._nominal(run), p_ref, "pump_ripple"
            )
        return self.ripple_phase[run.name]


DAQ_PHYSICAL = ("flow_a", "flow_b", "pressure_a", "pressure_b")  # summing order of the spectra


def _oscillation_rows(run: Run, base, off, channels) -> list[tuple]:
    """(residual without the oscillation, the oscillation's response, 1 / noise variance) of
    each channel: the rows of :func:`tools.diagnosis.signatures.matched_frequency`."""
    rows = []
    for c in channels:
        r = run[c] - off[c]
        sigma = sg.noise_floor(run[c] - base[c], run.dt)
        rows.append((r, np.asarray(base[c]) - off[c], 1.0 / max(sigma, 1e-30) ** 2))
    return rows


def fixed_frequency(
    train: list[Run],
    sims: list[dict],
    channels: tuple[str, ...],
    fmin: float,
    fmax: float | None,
    default: float = 50.0,
) -> float:
    """Frequency [Hz] of a fixed-frequency oscillation in the training residuals of
    ``channels``, as the DAQ shows it (at most its Nyquist frequency).

    The residuals, high-passed at ``fmin`` / 2 above the slow model error and scaled by their
    sensor noise, are Fourier-transformed with a Hann window and zero padding to 1 mHz bins; the
    periodograms add up over runs and channels (each run has its own phase) and the peak inside
    [``fmin``, ``fmax``] (default: up to just below Nyquist), refined by a parabola through three
    bins, is the frequency.
    """
    total = None
    freqs = None
    hi = fmax
    for run, sim in zip(train, sims, strict=True):
        fs = 1.0 / run.dt
        hi = 0.49 * fs if fmax is None else fmax
        nfft = 1 << math.ceil(math.log2(fs / 1e-3))
        sos = sps.butter(2, 0.5 * fmin / (0.5 * fs), btype="highpass", output="sos")
        win = np.hanning(len(run.t))
        f = np.fft.rfftfreq(nfft, run.dt)
        sel = (f >= fmin) & (f <= hi)
        for c in channels:
            r = run[c] - sim[c]
            x = sps.sosfiltfilt(sos, r - r.mean()) / max(noise_floor(r, run.dt), 1e-30)
            pw = np.abs(np.fft.rfft(x * win, nfft)[sel]) ** 2
            if total is None or freqs is None or len(pw) != len(total):
                total, freqs = pw, f[sel]
            else:
                total = total + pw
    if total is None or freqs is None or hi is None or not np.any(total > 0):
        return float(default)
    i = int(np.argmax(total))
    fr = float(freqs[i])
    if 0 < i < len(total) - 1:
        a, b, d = np.log(total[i - 1 : i + 2] + 1e-300)
        den = a - 2 * b + d
        if den != 0:
            fr += 0.5 * (a - d) / den * float(freqs[1] - freqs[0])
    return float(min(max(fr, fmin), hi))


def _phase_fit(run: Run, sim, d0, d90, fr: float) -> float:
    """Phase [rad] of an oscillation at ``fr`` Hz in ``run`` from the responses ``d0`` (sine)
    and ``d90`` (cosine) against the nominal ``sim``: least squares over the flows and pressures,
    band-passed to +-15 % around the frequency at which the DAQ shows ``fr`` (its alias above
    the Nyquist frequency) and weighted by each channel's sensor noise."""
    nyq = 0.5 / run.dt
    fr = apparent_frequency(fr, 2.0 * nyq)  # where the DAQ shows it (folded above Nyquist)
    band = [0.85 * fr / nyq, min(1.15 * fr / nyq, 0.98)]
    if band[0] >= band[1]:
        return 0.0
    sos = sps.butter(2, band, btype="bandpass", output="sos")
    rows_a, rows_b, rhs = [], [], []
    for c in ("flow_a", "flow_b", "pressure_a", "pressure_b"):
        w = 1.0 / max(noise_floor(run[c] - sim[c], run.dt), 1e-30)
        rows_a.append(sps.sosfiltfilt(sos, d0[c] - sim[c]) * w)
        rows_b.append(sps.sosfiltfilt(sos, d90[c] - sim[c]) * w)
        rhs.append(sps.sosfiltfilt(sos, run[c] - sim[c]) * w)
    A = np.column_stack([np.concatenate(rows_a), np.concatenate(rows_b)])
    coef, *_ = np.linalg.lstsq(A, np.concatenate(rhs), rcond=None)
    return float(math.atan2(coef[1], coef[0]))
