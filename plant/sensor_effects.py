"""Sensor-level effects of one DAQ channel that have dynamics: lag, drift and interference.

Each acts on one hose channel (``plant.sensors.DAQ_CHANNELS``) after the sensor's static
calibration (offset/gain, :func:`plant.sensors.apply_calibration`) and never in the physics:

- first-order lag (the sensor's bandwidth): ``tau dy/dt = x - y``, discretised exactly at the
  DAQ period h (zero-order hold): ``y[k] = y[k-1] + a (x[k] - y[k-1])``, ``a = 1 - exp(-h/tau)``,
  starting settled (``y[0] = x[0]``);
- zero drift over a record: ``+ drift (t - t0) / (t_end - t0)`` (the DAQ tares its channels at
  the record's start; the zero then walks steadily, e.g. while the electronics warm up);
- fixed-frequency interference (mains hum, PWM pickup): ``+ A sin(2 pi f (t - t0) + phi)`` with
  a phase unknown per record. The DAQ samples it point by point with no anti-alias filter
  (:func:`plant.sensors.apparent_frequency`), so a frequency above the Nyquist frequency shows
  at its alias.

:func:`apply_channel` is the whole-record form (the replay); :class:`ChannelDynamics` the
sample-by-sample form of the same equations (the DAQ model of field-like runs).
"""

from __future__ import annotations

import math

import numpy as np
from scipy import signal as sps

from plant.params import PlantParams


def lag_coefficient(h: float, tau: float) -> float:
    """``a = 1 - exp(-h / tau)`` of the exact first-order lag at step ``h`` (1 for tau = 0)."""
    return 1.0 if tau <= 0.0 else 1.0 - math.exp(-h / tau)


def first_order_lag(x: np.ndarray, h: float, tau: float) -> np.ndarray:
    """``x`` through the lag ``tau`` [s] at step ``h`` [s], settled at ``x[0]``."""
    x = np.asarray(x, float)
    a = lag_coefficient(h, tau)
    if a >= 1.0 or x.size == 0:
        return x
    y, _ = sps.lfilter([a], [1.0, a - 1.0], x, zi=[(1.0 - a) * x[0]])
    return y


def inverse_lag(y: np.ndarray, h: float, tau: float) -> np.ndarray:
    """The input of :func:`first_order_lag` from its output: ``(y[k] - (1-a) y[k-1]) / a``
    (used to whiten a residual whose noise passed through the lag)."""
    y = np.asarray(y, float)
    a = lag_coefficient(h, tau)
    if a >= 1.0 or y.size < 2:
        return y
    out = y.copy()
    out[1:] = (y[1:] - (1.0 - a) * y[:-1]) / a
    return out


def channel_settings(params: PlantParams, channel: str) -> dict[str, float]:
    """The channel's lag [s], drift, hum amplitude (SI) and hum frequency [Hz]."""
    return {
        "tau": params[f"effects.sensor_lag_{channel}"],
        "drift": params[f"effects.sensor_drift_{channel}"],
        "hum": params[f"effects.sensor_hum_{channel}"],
        "frequency": params[f"effects.sensor_hum_frequency_{channel}"],
    }


def is_on(params: PlantParams, channel: str) -> bool:
    s = channel_settings(params, channel)
    return s["tau"] > 0.0 or s["drift"] != 0.0 or s["hum"] > 0.0


def apply_channel(
    params: PlantParams,
    channel: str,
    x: np.ndarray,
    t: np.ndarray,
    hum_phase: float | None = 0.0,
) -> np.ndarray:
    """One channel's record ``x`` on grid ``t`` with its lag, drift and hum (SI); the hum is
    left out when ``hum_phase`` is None."""
    s = channel_settings(params, channel)
    y = np.asarray(x, float)
    if y.size < 2:
        return y
    if s["tau"] > 0.0:
        y = first_order_lag(y, float(t[1] - t[0]), s["tau"])
    if s["drift"] != 0.0:
        y = y + s["drift"] * (t - t[0]) / (t[-1] - t[0])
    if s["hum"] > 0.0 and hum_phase is not None:
        y = y + s["hum"] * np.sin(2.0 * math.pi * s["frequency"] * (t - t[0]) + hum_phase)
    return y


class ChannelDynamics:
    """The same effects sample by sample (the DAQ model): ``value(x, t)`` for x at time t.

    ``record_length`` [s] scales the drift (it is the change over the whole record).
    """

    def __init__(
        self,
        params: PlantParams,
        channel: str,
        period: float,
        record_length: float | None,
        hum_phase: float = 0.0,
    ):
        s = channel_settings(params, channel)
        self.a = lag_coefficient(period, s["tau"])
        if s["drift"] != 0.0 and not record_length:
            from dbc.errors import ConfigError

            raise ConfigError(
                f"effect sensor_drift on {channel}: needs the record length; expected a run of "
                "known duration"
            )
        self.drift_rate = s["drift"] / record_length if s["drift"] else 0.0
        self.hum, self.omega, self.phase = s["hum"], 2.0 * math.pi * s["frequency"], hum_phase
        self.t0: float | None = None
        self.y = 0.0

    def value(self, x: float, t: float) -> float:
        if self.t0 is None:
            self.t0, self.y = t, x
        else:
            self.y += self.a * (x - self.y)
        v = self.y + self.drift_rate * (t - self.t0)
        if self.hum > 0.0:
            v += self.hum * math.sin(self.omega * (t - self.t0) + self.phase)
        return v
