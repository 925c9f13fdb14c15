"""Sensors as the controller and the DAQ see them: spool LVDT, wheel-angle sensors, column SASA,
hose pressures and flows; hydraulic power by the paper's Eq. 1.

Each sensor has noise (Gaussian, explicit seed), resolution (quantisation) and a sample rate
(sample-and-hold). The sensor offset/gain effects act on one DAQ channel each
(:func:`apply_calibration`, deterministic, also applied by ``run_open_loop`` and ``Plant``); the
sensor lag, drift and interference effects (:mod:`plant.sensor_effects`) act in the DAQ's
channels here, on the sensed value with its noise. The DAQ samples each channel instantly at its
rate with no anti-alias filter (:func:`apparent_frequency`).
"""

from __future__ import annotations

import numpy as np

from plant.components.daq import DAQ_CHANNELS
from plant.params import PlantParams


def apparent_frequency(f: float, rate: float) -> float:
    """Frequency [Hz] at which an oscillation at ``f`` shows in a record sampled at ``rate``.

    The DAQ model samples point by point and declares no anti-alias filter, so the whole
    spectrum folds into [0, rate / 2]: ``|f - rate * round(f / rate)|`` (Shannon/Nyquist).
    """
    return float(abs(f - rate * round(f / rate)))


def hydraulic_power(p_a, q_a, p_b, q_b, efficiency: float = 0.9):
    """Paper Eq. 1 in SI: P [W] = p q / eta on the hose that feeds the cylinder.

    P[W] = p[bar] Q[L/min] / (600 eta) * 1000 is the same formula in engineering units.
    """
    qa = np.maximum(q_a, 0.0)
    qb = np.maximum(q_b, 0.0)
    return (p_a * qa + p_b * qb) / efficiency


def apply_calibration(params: PlantParams, values: dict) -> dict:
    """DAQ channels with the sensor offset/gain effects: measured = gain * true + offset.

    Returns the measured channels under their names, the physical ones as ``<name>_true`` and
    hydraulic_power recomputed from the measured channels (as the paper did from its DAQ).
    """
    out = {}
    for ch in DAQ_CHANNELS:
        true = values[ch]
        gain = params[f"effects.sensor_gain_{ch}"]
        off = params[f"effects.sensor_offset_{ch}"]
        out[f"{ch}_true"] = true
        out[ch] = gain * true + off if (gain != 1.0 or off != 0.0) else true
    if "hydraulic_power" in values:
        out["hydraulic_power_true"] = values["hydraulic_power"]
        out["hydraulic_power"] = hydraulic_power(
            out["pressure_a"], out["flow_a"], out["pressure_b"], out["flow_b"],
            params["power.efficiency"],
        )  # fmt: skip
    return out


def _quantise(x, resolution: float):
    if resolution <= 0.0:
        return x
    return np.round(np.asarray(x) / resolution) * resolution


class _Channel:
    """One sampled sensor: noise sigma, resolution, rate; holds its last sample between ticks."""

    def __init__(
        self, noise: float, resolution: float, rate: float, rng: np.random.Generator, dyn=None
    ):
        self.dyn = dyn  # plant.sensor_effects.ChannelDynamics of the channel, or None
        self.noise = noise
        self.resolution = resolution
        self.period = 1.0 / rate
        self.rng = rng
        self.t_next = -np.inf
        self.value = 0.0

    def read(self, true: float, t: float) -> float:
        if t + 1e-12 >= self.t_next:
            v = true + (self.rng.normal(0.0, self.noise) if self.noise > 0.0 else 0.0)
            if self.dyn is not None:
                v = self.dyn.value(v, t)
            self.value = float(_quantise(v, self.resolution))
            self.t_next = (self.t_next if np.isfinite(self.t_next) else t) + self.period
            if self.t_next <= t:
                self.t_next = t + self.period
        return self.value


class Sensors:
    """The plant's sensor set; ``read(outputs, t)`` gives what the ECU and the DAQ see.

    ``record_length`` [s]: the length of the record the DAQ writes (the sensor drift effect is
    the zero's change over it); the hum phases of channels with interference are drawn from
    ``seed`` after the channels are built.
    """

    def __init__(self, params: PlantParams, seed: int = 0, record_length: float | None = None):
        p = params
        self.params = params
        rng = np.random.default_rng(seed)
        self.lvdt = _Channel(
            p["sensors.lvdt_noise"], p["sensors.lvdt_resolution"], p["sensors.lvdt_rate"], rng
        )
        wa = (
            p["sensors.wheel_angle_noise"],
            p["sensors.wheel_angle_resolution"],
            p["sensors.wheel_angle_rate"],
        )
        self.wheel_left = _Channel(*wa, rng)
        self.wheel_right = _Channel(*wa, rng)
        self.sasa = _Channel(
            p["sensors.sasa_noise"], p["sensors.sasa_resolution"], p["sensors.sasa_rate"], rng
        )
        rate = p["sensors.daq_rate"]
        self.daq = {
            ch: _Channel(
                p["sensors.pressure_noise" if ch.startswith("p") else "sensors.flow_noise"],
                p[
                    "sensors.pressure_resolution"
                    if ch.startswith("p")
                    else "sensors.flow_resolution"
                ],
                rate,
                rng,
            )
            for ch in DAQ_CHANNELS
        }
        from plant import sensor_effects as se

        for ch, c in self.daq.items():
            if se.is_on(p, ch):
                phase = (
                    float(rng.uniform(0.0, 2.0 * np.pi))
                    if se.channel_settings(p, ch)["hum"]
                    else 0.0
                )
                c.dyn = se.ChannelDynamics(p, ch, c.period, record_length, phase)

    def read(self, outputs: dict, t: float) -> dict[str, float]:
        """Sensor readings at time ``t`` [s] from the plant's outputs (SI).

        DAQ channels in ``outputs`` are taken as already calibrated (offset/gain), as
        ``Plant.outputs()`` and ``run_open_loop`` report them.
        """
        m = {
            "spool_position": self.lvdt.read(outputs["spool_position"], t),
            "wheel_angle_left": self.wheel_left.read(outputs["wheel_angle_left"], t),
            "wheel_angle_right": self.wheel_right.read(outputs["wheel_angle_right"], t),
            "steering_wheel_angle": self.sasa.read(outputs.get("steering_wheel_angle", 0.0), t),
        }
        for ch in DAQ_CHANNELS:
            m[ch] = self.daq[ch].read(outputs[ch], t)
        m["hydraulic_power"] = float(
            hydraulic_power(
                m["pressure_a"], m["flow_a"], m["pressure_b"], m["flow_b"],
                self.params["power.efficiency"],
            )
        )  # fmt: skip
        return m


def measure_daq(
    params: PlantParams, run: dict[str, np.ndarray], seed: int = 0
) -> dict[str, np.ndarray]:
    """DAQ record of a run (arrays): noise and resolution on each hose channel at the run's grid."""
    rng = np.random.default_rng(seed)
    out = {"time": run["time"]}
    for ch in DAQ_CHANNELS:
        kind = "pressure" if ch.startswith("p") else "flow"
        x = run[ch] + rng.normal(0.0, params[f"sensors.{kind}_noise"], run[ch].shape)
        out[ch] = _quantise(x, params[f"sensors.{kind}_resolution"])
    out["hydraulic_power"] = hydraulic_power(
        out["pressure_a"], out["flow_a"], out["pressure_b"], out["flow_b"],
        params["power.efficiency"],
    )  # fmt: skip
    return out
