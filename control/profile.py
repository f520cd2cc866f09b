"""Reference profiles as text: the segments of the cart-2 setpoint and their closed forms.

A profile is a sequence of segments, written ``KIND:ARGS@SECONDS`` and separated by commas
(the same text in ``[reference] profile`` and ``ecp210 run --reference``)::

    0.01@4, 0.02@4, 0.03@4              steps to 10, 20, 30 mm, 4 s each
    minjerk:0.02@1.5, hold@3            a minimum-jerk move to 20 mm in 1.5 s, held 3 s
    sine:0.002/0.5@8, chirp:0.002/0.2/2@10, csv:waypoints.csv

Kinds: ``step:X@T`` (or just ``X@T``: jump to X, dwell T), ``hold@T`` (keep the value),
``ramp:X@T`` (straight line to X in T), ``cubic:X@T`` and ``minjerk:X@T`` (point-to-point
moves: the cubic ``3r² − 2r³`` and the minimum-jerk quintic ``10r³ − 15r⁴ + 6r⁵`` of r = τ/T,
both at rest at each end), ``sine:A/F@T`` (``x0 + A sin 2πFτ``), ``chirp:A/F0/F1@T`` (the
frequency swept linearly from F0 to F1 Hz), ``csv:PATH`` (time/position waypoints, joined by a
shape-preserving cubic, PCHIP: no overshoot between waypoints, continuous velocity). Every
segment starts from the value the previous one ends at (the first one from ``start``); sines
oscillate around it. The sequence runs ``repeat`` times, then its last value is held.

:class:`Segment` evaluates one piece in closed form (a polynomial or a sine of the time in the
segment) with its bounds (span, peak speed and acceleration); control/reference.py places the
segments on the time axis.
"""

from __future__ import annotations

import bisect
import csv
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from ecp210.errors import ConfigError
from ecp210.textfile import read_text_file

MOVING = ("ramp", "cubic", "minjerk", "sine", "chirp", "csv")
"""Kinds whose metric is tracking (RMS and peak error); steps and holds settle instead."""

SHAPES = ("ramp", "cubic", "minjerk")
"""Point-to-point kinds: ``x0 + (target − x0) s(τ/T)`` for a shape s."""
KINDS = ("step", "hold", *SHAPES, "sine", "chirp", "csv")

F_MAX = 10_000.0
"""Highest sine/chirp frequency (Hz): half the highest ``[loop] rate`` (20 kHz); a faster one
cannot be sampled by any run (and 2πF·t leaves the range of ``math.sin``)."""

CSV_LIMIT = 16 << 20
"""Largest reference CSV (bytes): ~500 000 waypoint rows, 8 minutes of 1 kHz samples."""


@dataclass(frozen=True)
class Segment:
    """One piece of a profile over ``[0, duration]`` of its own time τ, starting at ``x0``.

    ``kind`` is one of the profile kinds; ``target`` the value it moves to (steps, moves),
    ``amp``/``f0``/``f1`` the sine's, ``knots``/``coef`` the waypoints' cubic pieces (time
    from the segment start, and ``(c3, c2, c1, c0)`` per piece).
    """

    kind: str
    duration: float
    x0: float
    target: float = 0.0
    amp: float = 0.0
    f0: float = 0.0
    f1: float = 0.0
    knots: tuple[float, ...] = ()
    coef: tuple[tuple[float, float, float, float], ...] = ()

    @property
    def constant(self) -> bool:
        return self.kind in ("step", "hold")

    def eval(self, tau: float) -> tuple[float, float, float]:
        """Position, velocity and acceleration at τ seconds into the segment (τ clipped to
        ``[0, duration]``)."""
        k = self.kind
        T = self.duration
        tau = 0.0 if tau < 0.0 else (T if tau > T else tau)
        if k == "step" or k == "hold":
            return self.target, 0.0, 0.0
        if k in SHAPES:
            r = tau / T
            d = self.target - self.x0
            if k == "ramp":
                s, s1, s2 = r, 1.0, 0.0
            elif k == "cubic":
                s, s1, s2 = r * r * (3.0 - 2.0 * r), 6.0 * r * (1.0 - r), 6.0 - 12.0 * r
            else:
                s = r * r * r * (10.0 + r * (-15.0 + 6.0 * r))
                s1 = 30.0 * r * r * (1.0 - r) * (1.0 - r)
                s2 = 60.0 * r * (1.0 + r * (-3.0 + 2.0 * r))
            return self.x0 + d * s, d * s1 / T, d * s2 / (T * T)
        if k == "csv":
            knots = self.knots
            i = min(max(bisect.bisect_right(knots, tau) - 1, 0), len(self.coef) - 1)
            c3, c2, c1, c0 = self.coef[i]
            u = tau - knots[i]
            return (((c3 * u + c2) * u + c1) * u + c0, (3.0 * c3 * u + 2.0 * c2) * u + c1,
                    6.0 * c3 * u + 2.0 * c2)
        w0 = 2.0 * math.pi * self.f0
        dw = 2.0 * math.pi * (self.f1 - self.f0) / T
        phase = tau * (w0 + 0.5 * dw * tau)
        w = w0 + dw * tau
        s, c = math.sin(phase), math.cos(phase)
        return self.x0 + self.amp * s, self.amp * w * c, self.amp * (dw * c - w * w * s)

    @property
    def end(self) -> float:
        """The value at τ = duration (where the next segment starts)."""
        return self.eval(self.duration)[0] if math.isfinite(self.duration) else self.target

    def span(self) -> tuple[float, float]:
        """Lowest and highest value over the segment (a sine's whole swing ``x0 ± A``)."""
        if self.constant:
            return self.target, self.target
        if self.kind in SHAPES:
            return min(self.x0, self.target), max(self.x0, self.target)
        if self.kind == "csv":  # PCHIP is monotone between waypoints
            ends = [c[3] for c in self.coef] + [self.end]
            return min(ends), max(ends)
        return self.x0 - abs(self.amp), self.x0 + abs(self.amp)

    def peaks(self) -> tuple[float, float]:
        """Largest |velocity| and |acceleration| over the segment (m/s, m/s²): exact for the
        moves, sines and waypoint cubics; for a chirp the bound ``A ω_max`` and
        ``A (ω_max² + |ω̇|)``. A step's jump and a ramp's corners are not counted (a step is
        the controller's transient; use cubic or minjerk for a move with bounded
        acceleration)."""
        k, T = self.kind, self.duration
        d = abs(self.target - self.x0)
        if self.constant:
            return 0.0, 0.0
        if k == "ramp":
            return d / T, 0.0
        if k == "cubic":
            return 1.5 * d / T, 6.0 * d / (T * T)
        if k == "minjerk":
            return 1.875 * d / T, 10.0 / math.sqrt(3.0) * d / (T * T)
        if k == "csv":
            vmax = amax = 0.0
            for (c3, c2, c1, _), t0, t1 in zip(self.coef, self.knots, self.knots[1:],
                                              strict=False):
                h = t1 - t0
                cand = [0.0, h]
                if c3 != 0.0 and 0.0 < -c2 / (3.0 * c3) < h:
                    cand.append(-c2 / (3.0 * c3))
                vmax = max(vmax, *(abs((3.0 * c3 * u + 2.0 * c2) * u + c1) for u in cand))
                amax = max(amax, abs(2.0 * c2), abs(6.0 * c3 * h + 2.0 * c2))
            return vmax, amax
        a = abs(self.amp)
        wmax = 2.0 * math.pi * max(self.f0, self.f1)
        if k == "sine":
            return a * wmax, a * wmax * wmax
        return a * wmax, a * (wmax * wmax + 2.0 * math.pi * abs(self.f1 - self.f0) / T)


def _number(text: str, what: str, item: str) -> float:
    try:
        v = float(text)
    except ValueError:
        v = math.nan
    if not math.isfinite(v):
        raise ConfigError(f"reference segment {item!r}: {what} {text!r} is not a finite number")
    return v


def parse_item(item: str) -> tuple[str, tuple[float, ...], float, str]:
    """One ``KIND:ARGS@SECONDS`` item as ``(kind, numbers, seconds, path)`` (syntax only)."""
    kind, sep, rest = item.partition(":")
    if not sep:  # 'X@T' is a step, 'hold@T' a hold
        kind, rest = ("hold", item[4:]) if item.startswith("hold") else ("step", item)
    kind = kind.strip()
    if kind not in KINDS:
        raise ConfigError(f"reference segment {item!r}: unknown kind {kind!r}; allowed: "
                          f"{', '.join(KINDS)} (KIND:ARGS@SECONDS)")
    if kind == "csv":
        path = rest.strip()
        if not path:
            raise ConfigError(f"reference segment {item!r}: csv needs a file, csv:PATH")
        return kind, (), math.nan, path
    args, at, secs = rest.rpartition("@")
    if not at:
        raise ConfigError(f"reference segment {item!r}: no duration; write {kind}:ARGS@SECONDS")
    seconds = _number(secs, "duration", item)
    if seconds <= 0.0:
        raise ConfigError(f"reference segment {item!r}: duration {secs!r} must be > 0 s")
    want = {"step": 1, "hold": 0, "ramp": 1, "cubic": 1, "minjerk": 1, "sine": 2, "chirp": 3}
    parts = args.split("/") if args.strip() else []
    if len(parts) != want[kind]:
        form = {0: "hold@T", 1: f"{kind}:X@T", 2: "sine:A/F@T", 3: "chirp:A/F0/F1@T"}
        raise ConfigError(f"reference segment {item!r}: expected {form[want[kind]]} (m, Hz, s)")
    nums = tuple(_number(p.strip(), "value", item) for p in parts)
    if kind in ("sine", "chirp") and not all(0.0 < f <= F_MAX for f in nums[1:]):
        raise ConfigError(f"reference segment {item!r}: frequencies must be in (0, {F_MAX:g}] "
                          "Hz")
    return kind, nums, seconds, ""


def parse_profile(text: str) -> list[tuple[str, tuple[float, ...], float, str]]:
    """The items of a profile text (syntax only; ``""`` is no profile)."""
    items = [p.strip() for p in text.split(",")]
    if text.strip() and not all(items):
        raise ConfigError(f"reference profile {text!r}: an empty segment between commas")
    return [parse_item(p) for p in items if p]


def read_waypoints(path: str | Path) -> tuple[list[float], list[float]]:
    """The waypoints of a CSV file.

    Parameters
    ----------
    path : str or Path
        Rows ``time, x2d`` (s, m), an optional header row first, blank lines skipped; times
        start at 0 and strictly increase, at least two rows.

    Returns
    -------
    (list of float, list of float)
        The times and the positions.

    Raises
    ------
    ConfigError
        One line naming the file and the row: unreadable, not two finite numbers, a first
        time other than 0, a time that does not increase, fewer than two rows.
    """
    text = read_text_file(path, f"reference csv {str(path)!r}", CSV_LIMIT)
    ts: list[float] = []
    xs: list[float] = []
    for n, row in enumerate(csv.reader(text.splitlines()), start=1):
        if not row or all(not c.strip() for c in row):
            continue
        where = f"reference csv {str(path)!r} row {n}"
        if len(row) != 2:
            raise ConfigError(f"{where}: {row!r}: needs two columns, time (s) and x2d (m)")
        try:
            t, x = float(row[0]), float(row[1])
        except ValueError:
            if n == 1 and not ts:
                continue  # header
            raise ConfigError(f"{where}: {row!r}: not two numbers") from None
        if not (math.isfinite(t) and math.isfinite(x)):
            raise ConfigError(f"{where}: {row!r}: not finite")
        if not ts and t != 0.0:
            raise ConfigError(f"{where}: the first time is {t:g} s; waypoints start at 0 s")
        if ts and t <= ts[-1]:
            raise ConfigError(f"{where}: time {t:g} s does not increase (previous {ts[-1]:g} s)")
        ts.append(t)
        xs.append(x)
    if len(ts) < 2:
        raise ConfigError(f"reference csv {str(path)!r}: needs at least two waypoint rows "
                          "(time s, x2d m)")
    return ts, xs


def _pchip(ts: Sequence[float], xs: Sequence[float]) -> tuple[tuple[float, float, float,
                                                                      float], ...]:
    from scipy.interpolate import PchipInterpolator

    c = PchipInterpolator(ts, xs).c
    return tuple((float(c[0, i]), float(c[1, i]), float(c[2, i]), float(c[3, i]))
                 for i in range(c.shape[1]))


def segments_from_profile(text: str, *, start: float = 0.0, repeat: int = 1
                          ) -> list[Segment]:
    """The segments of a profile text.

    Parameters
    ----------
    text : str
        ``KIND:ARGS@SECONDS`` items separated by commas (module docstring).
    start : float
        Value the first segment starts from (m).
    repeat : int
        Times the sequence runs; each segment starts from where the previous one ends,
        across repeats too.

    Returns
    -------
    list of Segment
        In time order (CSV files read and joined by PCHIP here).

    Raises
    ------
    ConfigError
        Malformed text or CSV (one line naming the segment or the file and row).
    """
    items = parse_profile(text)
    csvs = {path: read_waypoints(path) for kind, _, _, path in items if kind == "csv"}
    out: list[Segment] = []
    x = float(start)
    for _ in range(repeat):
        for kind, nums, secs, path in items:
            if kind == "csv":
                ts, xs = csvs[path]
                seg = Segment("csv", ts[-1], xs[0], target=xs[-1], knots=tuple(ts),
                              coef=_pchip(ts, xs))
            elif kind == "hold":
                seg = Segment("hold", secs, x, target=x)
            elif kind in ("step", *SHAPES):
                seg = Segment(kind, secs, x, target=nums[0])
            else:
                f1 = nums[1] if kind == "sine" else nums[2]
                seg = Segment(kind, secs, x, amp=nums[0], f0=nums[1], f1=f1)
            out.append(seg)
            x = seg.end
    return out
