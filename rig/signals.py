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


def _raise(signum: int, frame: object) -> None:
    raise Interrupted(signum)


def guard_startup() -> None:
    """From now on (main thread) every stop signal raises :class:`Interrupted` -- until the
    loop installs its own handlers (and puts these back when it ends)."""
    for sig in STOP_SIGNALS:
        signal.signal(sig, _raise)


def ignore_stops() -> None:
    """Ignore every stop signal from now on: the run is over, and a late one (the second of
    two) must not cut the summary short."""
    for sig in STOP_SIGNALS:
        signal.signal(sig, signal.SIG_IGN)
