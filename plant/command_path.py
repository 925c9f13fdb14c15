"""The command path between the solenoid drive and the spool set-point: the effects that act on
the command, not in the hydraulic circuit, each written once in both of its forms.

An effect of :data:`STAGES` has a parameter key (``effects.*``, 0 = off), a batch form over a
sampled command ``x(t)`` (the open-loop runner, :func:`plant.solve.batch.input_grid`) and a
stepwise form with its own state (the closed loop's :class:`plant.model.Plant`, one command a
step). They are applied in the order of the table, a transport delay first, then the play:

- ``effects.delay`` [s]: a pure transport delay, ``x_out(t) = x(t - T)``. Batch: linear
  interpolation on the sample grid, the first sample held before ``T``. Stepwise: a FIFO of the
  commands given, released once they are ``T`` old (the last released one held between).
- ``effects.hysteresis`` [m]: the play (backlash) operator of total width ``w``: the output
  follows the input only once it has moved more than ``w / 2`` away from it,
  ``b = x - w/2`` if ``x > b + w/2``, ``b = x + w/2`` if ``x < b - w/2``, else ``b`` holds
  (Krasnosel'skii and Pokrovskii, "Systems with Hysteresis", 1989, the play operator).

A new effect on the command path is its catalogue entry in :mod:`plant.effects` and its row
here (both forms side by side); the two plants take it from this table.
"""

from __future__ import annotations

import collections
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numba import njit

from plant.params import PlantParams, ix


@njit(cache=True)
def backlash(x: np.ndarray, width: float) -> np.ndarray:
    """Play (backlash) operator of total ``width`` on a sampled command (spool hysteresis)."""
    out = np.empty_like(x)
    if x.shape[0] == 0:
        return out
    half = 0.5 * width
    b = x[0]
    for i in range(x.shape[0]):
        if x[i] > b + half:
            b = x[i] - half
        elif x[i] < b - half:
            b = x[i] + half
        out[i] = b
    return out


def _delay_batch(t: np.ndarray, x: np.ndarray, delay: float) -> np.ndarray:
    return np.interp(t - delay, t, x, left=x[0])


def _backlash_batch(t: np.ndarray, x: np.ndarray, width: float) -> np.ndarray:
    return backlash(x, width)


class _Delay:
    """Stepwise transport delay: commands released once ``delay`` s old."""

    __slots__ = ("delay", "out", "queue")

    def __init__(self, delay: float) -> None:
        self.delay = delay
        self.queue: collections.deque = collections.deque()
        self.out = 0.0

    def __call__(self, t: float, x: float) -> float:
        q = self.queue
        q.append((t, x))
        x_out = self.out
        while q and q[0][0] <= t - self.delay + 1e-12:
            x_out = q.popleft()[1]
        self.out = x_out
        return x_out


class _Backlash:
    """Stepwise play operator of total width ``width``."""

    __slots__ = ("b", "half")

    def __init__(self, width: float) -> None:
        self.half = 0.5 * width
        self.b = 0.0

    def __call__(self, t: float, x: float) -> float:
        half = self.half
        if x > self.b + half:
            self.b = x - half
        elif x < self.b - half:
            self.b = x + half
        return self.b


@dataclass(frozen=True)
class Stage:
    """One command-path effect: its parameter and its two forms."""

    key: str
    batch: Callable[[np.ndarray, np.ndarray, float], np.ndarray]
    stepwise: Callable[[float], Callable[[float, float], float]]


STAGES: tuple[Stage, ...] = (
    Stage("effects.delay", _delay_batch, _Delay),
    Stage("effects.hysteresis", _backlash_batch, _Backlash),
)


def apply_batch(t: np.ndarray, x: np.ndarray, P: np.ndarray) -> np.ndarray:
    """The sampled command ``x`` on the grid ``t`` after every active stage (parameter array
    ``P``)."""
    for s in STAGES:
        value = P[ix(s.key)]
        if value > 0.0:
            x = s.batch(t, x, value)
    return x


class CommandPath:
    """The stepwise command path of one plant: ``path(t, x)`` -> the spool set-point [m];
    ``active`` is False when every stage is off (the set-point is then the command itself)."""

    __slots__ = ("active", "stages")

    def __init__(self, params: PlantParams) -> None:
        self.stages = tuple(s.stepwise(params[s.key]) for s in STAGES if params[s.key] > 0.0)
        self.active = bool(self.stages)

    def __call__(self, t: float, x: float) -> float:
        for stage in self.stages:
            x = stage(t, x)
        return x
