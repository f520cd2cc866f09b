"""The worst-case objective of ``ecp210 tune`` over a grid of scenarios (lower is better):

    f = max_i T_i + 10 · (failed / n) + min(10, max(0, max_i e_i / e_max − 1))
        + 10 · max(0, max_i |u|_max,i / u_max − 1)
        + 10 · max(0, max_i chattering_i / chattering − 1)

with ``T_i`` the settling time of scenario i into the band ±0.5 mm of x2d (for good,
:data:`~ecp210.rig.lab.metrics.BAND`), and ``T_i = duration`` for a scenario that failed (no
settling, steady error beyond ``e_max``, or a safety fault); ``e_i`` its steady error (mean
|x2 − x2d| over the last second): the third term grades how far a stalled cart 2 is from the
bound. ``e_max`` is the band by default; a smaller one asks for a margin inside the band. A
candidate the configuration rejects (a range, the sliding condition (18), P not positive
definite, ...) scores :data:`INVALID` and is never run.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ecp210.errors import ConfigError
from ecp210.rig.lab.metrics import BAND
from ecp210.rig.lab.sweep import METRICS

INVALID = 1000.0
"""Objective of a candidate the configuration rejects."""
PENALTY = 10.0
"""Weight of each penalty term of the objective."""


@dataclass(frozen=True)
class Objective:
    """The worst-case objective (see the module docstring)."""

    max_error: float = BAND
    """Bound ``e_max`` on the steady error of every scenario (m)."""
    u_max: float = 5.0
    """Bound on the peak force of every scenario (N)."""
    chattering: float = 500.0
    """Bound on the chattering (total variation of u per second) of every scenario (N/s)."""

    def __post_init__(self) -> None:
        for name in ("max_error", "u_max", "chattering"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ConfigError(f"tune objective {name} = {v!r}: must be > 0")

    def evaluate(self, values: np.ndarray, duration: float, of: int = 0) -> dict[str, float]:
        """``f`` and its terms from the metrics (rows: scenarios, columns :data:`METRICS`).

        With ``of`` (> the rows), the rows are some of a grid of ``of`` scenarios and the failed
        share counts over all ``of``: every term only grows as scenarios are added, so this is
        a lower bound on the grid's ``f`` (what racing drops a candidate on)."""
        col = {m: values[:, i] for i, m in enumerate(METRICS)}
        st, err = col["settle_time"], col["steady_error"]
        with np.errstate(invalid="ignore"):
            ok = np.isfinite(st) & (err <= self.max_error) & (col["faults"] == 0)
        t = np.where(ok, st, duration)
        umax = float(np.nanmax(col["u_max"]))
        chat = float(np.nanmax(col["chattering"]))
        failed = int(np.count_nonzero(~ok))
        worst_err = float(np.max(np.where(np.isfinite(err), err, np.inf)))
        f = (float(np.max(t)) + PENALTY * failed / max(of, len(t))
             + min(PENALTY, max(0.0, worst_err / self.max_error - 1.0))
             + PENALTY * max(0.0, umax / self.u_max - 1.0)
             + PENALTY * max(0.0, chat / self.chattering - 1.0))
        return {"f": f, "worst_settle": float(np.max(t)), "failed": failed,
                "worst_error": worst_err,
                "scenarios": len(t), "u_max": umax, "chattering": chat}

    def doc(self) -> str:
        return (f"max settle (failed = duration) + {PENALTY:g}·failed/n + excess of the worst "
                f"steady error over {self.max_error * 1e3:g} mm (in those, at most "
                f"{PENALTY:g}) + "
                f"{PENALTY:g}·excess of "
                f"peak |u| over {self.u_max:g} N + {PENALTY:g}·excess of chattering over "
                f"{self.chattering:g} N/s (band ±{BAND * 1e3:g} mm)")
