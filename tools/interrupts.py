"""Ctrl-C that arrives while a command is still loading is not lost.

Some libraries import optional dependencies inside a bare ``except:``. asammdf, which python-can
imports eagerly (``can.io.mf4``), does so around sympy: one to two seconds of every process that
loads python-can. A :class:`KeyboardInterrupt` raised there is swallowed and the command goes on
as if never interrupted: a ``hil run`` stopped a second after its nodes started ran its whole
duration before it said "stopped by SIGINT".

So the console entry (:func:`tools.cli.main`) installs :func:`install` first: SIGINT still
raises :class:`KeyboardInterrupt` as Python's own handler does, and is also recorded. Where a
command has finished loading, :func:`raise_pending` raises an interrupt that was swallowed; the
real-time runner, when it takes the signals over, stops at once for one that came before
(:meth:`tools.hil.realtime.RealtimeRunner.install_signal_handlers`).
"""

from __future__ import annotations

import signal

_pending: list[int] = []


def _record(signum: int, frame: object) -> None:
    _pending.append(signum)
    raise KeyboardInterrupt


def install() -> None:
    """Record every SIGINT from now on (and raise :class:`KeyboardInterrupt` as usual); only
    where SIGINT is handled by Python's default handler (not ignored, not the caller's own)."""
    try:
        if signal.getsignal(signal.SIGINT) is signal.default_int_handler:
            signal.signal(signal.SIGINT, _record)
    except ValueError:  # not the main thread: nothing to install
        return


def take_pending() -> int | None:
    """The first signal recorded and not yet taken (None if none); forgets all of them."""
    got = _pending[0] if _pending else None
    _pending.clear()
    return got


def raise_pending() -> None:
    """Raise :class:`KeyboardInterrupt` if a SIGINT was recorded and not taken: one a library
    swallowed while the command loaded."""
    if take_pending() is not None:
        raise KeyboardInterrupt
