"""The one table of firmware tasks, found in the modules of :mod:`firmware_sim.tasks`.

Each module of the package (besides ``base`` and this one) holds one task and names its
:class:`~firmware_sim.tasks.base.Task` subclass ``TASK``; :data:`TASKS` maps every task name to
that class, in module order. The node runs them (ordered by their configured priority) and
:mod:`firmware_sim.config` collects their configuration sections from here, so a new task is
its module and its ``[tasks.<name>]`` entry in ``firmware.toml`` (plus its own section there).
A module without ``TASK``, or two tasks of one name, is an error at import.
"""

from __future__ import annotations

import importlib
import pkgutil

import firmware_sim.tasks as _package
from firmware_sim.tasks.base import Task

_NOT_TASKS = ("base", "registry")


def _discover() -> dict[str, type[Task]]:
    out: dict[str, type[Task]] = {}
    for info in sorted(pkgutil.iter_modules(_package.__path__), key=lambda m: m.name):
        if info.name in _NOT_TASKS:
            continue
        mod = importlib.import_module(f"{_package.__name__}.{info.name}")
        cls = getattr(mod, "TASK", None)
        if not (isinstance(cls, type) and issubclass(cls, Task)) or not cls.name:
            raise ImportError(f"firmware_sim.tasks.{info.name}: no TASK (a named Task subclass)")
        if cls.name in out:
            raise ImportError(f"firmware_sim.tasks.{info.name}: task {cls.name!r} twice")
        out[cls.name] = cls
    return out


TASKS: dict[str, type[Task]] = _discover()
