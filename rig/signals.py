"""The signals that stop a run, and how ``ecp210 run`` answers them before its loop starts.

A run stops on SIGINT, SIGTERM, SIGHUP (the SSH session that started it closed) and SIGQUIT
alike (:data:`STOP_SIGNALS`): 0 N, the ``stop`` event, the log closed, exit 128 + N
(:class:`~ecp210.rig.loop.Executive`). Before the loop takes them over -- imports, controller
design, driver open: seconds -- :func:`guard_startup` turns each into :class:`Interrupted`,
which unwinds the start-up (a driver already open gets 0 N and is closed, :func:`~ecp210.rig.
session.build`) and ends the program with one line and exit 128 + N. This module imports only
the standard library, so that the guard is in place before the heavy imports start.
"""

from __future__ import annotations

import signal
import sys
from collections.abc import Callable
from typing import Any

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP, signal.SIGQUIT)
"""Each stops a run like Ctrl-C does."""


class Interrupted(BaseException):
    """A stop signal arrived before the loop started (a BaseException: no ``except
    Exception`` of the start-up swallows it)."""

    def __init__(self, signum: int) -> None:
        self.signum = signum
        self.name = signal.Signals(signum).name
        super().__init__(f"stopped by {self.name} during start-up, before the loop started; "
                         "nothing moved")

    @property
    def exit_code(self) -> int:
        return 128 + self.signum


_pending: list[int] = []
"""Stop signals whose :class:`Interrupted` was raised during the start-up (see
:func:`pending`)."""
_over = False
"""The loop has taken the stop signals over (:func:`take_over`): the start-up is over."""


def _raise(signum: int, frame: object) -> None:
    if _over:  # put back by the loop after its run, before ignore_stops: a late signal
        return  # (the second of two) must not turn a finished run into a start-up stop
    _pending.append(signum)
    raise Interrupted(signum)


def _unraisable(hook: Callable[[Any], object]) -> Callable[[Any], object]:
    """``sys.unraisablehook`` that keeps quiet about an :class:`Interrupted` a finalizer or a
    C callback swallowed (the signal stays in :func:`pending`) and reports anything else as
    ``hook`` does."""

    def report(unraisable: Any) -> object:
        if isinstance(unraisable.exc_value, Interrupted):
            return None
        return hook(unraisable)

    return report


def guard_startup() -> None:
    """From now on (main thread) every stop signal raises :class:`Interrupted` -- until the
    loop installs its own handlers (and puts these back when it ends). A signal that lands in
    a finalizer or a C callback (numba's compiler calls back into Python) cannot unwind the
    start-up: Python prints "Exception ignored" and goes on. That print is kept quiet, and the
    signal waits in :func:`pending` for the loop, which stops on it at once."""
    sys.unraisablehook = _unraisable(sys.unraisablehook)
    for sig in STOP_SIGNALS:
        signal.signal(sig, _raise)


def pending() -> int:
    """The first stop signal of the start-up whose :class:`Interrupted` was swallowed before it
    could unwind anything, else 0 (one that did unwind ended the start-up)."""
    return _pending[0] if _pending else 0


def take_over() -> int:
    """The loop takes the stop signals over: the start-up is over, and the guard ignores a
    signal from now on (the loop puts it back when its run ends). Returns the signal a
    finalizer or a C callback swallowed during the start-up, which the loop stops on at once
    (0: none)."""
    global _over
    _over = True
    signum = pending()
    _pending.clear()
    return signum


def ignore_stops() -> None:
    """Ignore every stop signal from now on: the run is over, and a late one (the second of
    two) must not cut the summary short."""
    for sig in STOP_SIGNALS:
        signal.signal(sig, signal.SIG_IGN)
