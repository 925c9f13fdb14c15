"""A process-wide memory of plant replays, keyed by what determines them.

A diagnosis replays the same run with the same parameters many times over: the base model of
every sensor candidate, the sine and cosine responses behind every fitted oscillation phase, in
each job a worker process runs (a replay object arrives there without its own cache), and in
every diagnosis of records that share their inputs. A replay is a pure function of the
parameter vector, the run's inputs (time, spool command, engine speed, oil temperature, cut-off
valve command), the two start phases and, when a sensor effect acts on the DAQ's view, the
measured channels (an interference's phase is fitted to them); the key is a BLAKE2b digest of
exactly these. Least recently used entries go first once the arrays held exceed the budget.
"""

from __future__ import annotations

import hashlib
from collections import OrderedDict
from collections.abc import Callable, Iterable, Mapping

import numpy as np

BUDGET_BYTES = 128 * 2**20  # arrays held per process


def digest(arrays: Iterable[np.ndarray]) -> bytes:
    """BLAKE2b (16 bytes) of the arrays' shapes and float64 contents, in order."""
    h = hashlib.blake2b(digest_size=16)
    for a in arrays:
        x = np.ascontiguousarray(a, dtype=np.float64)
        h.update(np.asarray(x.shape, dtype=np.int64).tobytes())
        h.update(x.tobytes())
    return h.digest()


class ReplayCache:
    """Least-recently-used map from a replay's key to its channels, bounded in bytes."""

    def __init__(self, budget: int = BUDGET_BYTES):
        self.budget = budget
        self.held = 0
        self.hits = self.misses = 0
        self._items: OrderedDict[tuple, tuple[dict[str, np.ndarray], int]] = OrderedDict()

    def get(
        self, key: tuple, make: Callable[[], Mapping[str, np.ndarray]]
    ) -> dict[str, np.ndarray]:
        """The channels stored under ``key``, or ``make()``'s, stored. A new dict each time
        (the arrays are shared: callers replace channels, they never write into them)."""
        if key in self._items:
            self._items.move_to_end(key)
            self.hits += 1
            return dict(self._items[key][0])
        self.misses += 1
        res = dict(make())
        size = sum(int(np.asarray(v).nbytes) for v in res.values())
        if size <= self.budget:
            self._items[key] = (res, size)
            self.held += size
            while self.held > self.budget:
                _, (_, s) = self._items.popitem(last=False)
                self.held -= s
        return dict(res)

    def clear(self) -> None:
        self._items.clear()
        self.held = 0


REPLAYS = ReplayCache()
