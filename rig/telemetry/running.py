"""Running statistics of the live view: the trailing p99 of a timing and the overrun count.

Both run in the Rerun writer (its process, for a run), never in a tick. :class:`Trailing` is
the q-th percentile of the last ``n`` values of a signal, recomputed every ``every`` values (a
step line: 1 kHz ticks give the p99 of the last second, ten times a second). :class:`Count` is
the number of overruns so far as a line that reaches the playhead: a step at each overrun, and
between them the count at the data's latest time less :data:`~.marks.AFTER` (an overrun's event
reaches the writer after its tick's row, so a count written at the row could miss it).
"""

from __future__ import annotations

import math

import numpy as np


class Trailing:
    """The ``q``-th percentile of the last ``n`` finite values before each block of
    ``every`` values (NaN for the first block)."""

    def __init__(self, n: int = 1000, q: float = 99.0, every: int = 100) -> None:
        self.n, self.q, self.every = n, q, every
        self._tail = np.empty(0)
        self._i = 0
        self._value = math.nan

    def __call__(self, x: np.ndarray) -> np.ndarray:
        """The percentile at each of the next values ``x`` (one per row, in order)."""
        hist = np.concatenate((self._tail, x))
        start = len(self._tail)
        out = np.empty(len(x))
        j = 0
        while j < len(x):
            g = self._i + j
            if g % self.every == 0:
                w = hist[max(0, start + j - self.n):start + j]
                w = w[np.isfinite(w)]
                self._value = float(np.percentile(w, self.q)) if len(w) else math.nan
            k = min(len(x), j + self.every - g % self.every)
            out[j:k] = self._value
            j = k
        self._i += len(x)
        self._tail = hist[-self.n:]
        return out


class Count:
    """The count of events so far as (time, count) points that never go back in time: two at
    each event (the count before and after, a step), and ``at(t)`` between them."""

    def __init__(self, every: float = 0.5) -> None:
        self.n = 0
        self.every = every
        """Least time (s) between two points written by ``at``."""
        self.last = -math.inf
        """Time of the latest point."""

    def event(self, t: float) -> list[tuple[float, int]]:
        """One more event at ``t`` (at the latest point's time if that is later)."""
        t = max(float(t), self.last)
        self.n += 1
        self.last = t
        return [(t, self.n - 1), (t, self.n)]

    def at(self, t: float, force: bool = False) -> list[tuple[float, int]]:
        """The count at ``t``, if ``t`` is ``every`` s past the latest point (or ``force``)."""
        if not math.isfinite(t) or t < self.last or (t < self.last + self.every and not force):
            return []
        self.last = t
        return [(t, self.n)]
