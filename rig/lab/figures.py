"""The report's figures (matplotlib's Agg canvas through :class:`matplotlib.figure.Figure`, no
pyplot), from :class:`~ecp210.rig.lab.report.Run` objects; each ``*_figure`` function returns
the :class:`~matplotlib.figure.Figure` (its lines hold the plotted data) and :func:`save`
writes it, the format following the file's suffix (:data:`FORMATS`), at :data:`DPI` unless
told; the size is given in inches or each figure's default (:data:`SIZES`).

- ``positions`` (Figs. 5, 6, 9): x1, x2 against their setpoints x1d, x2d; q1 and q3 of (8);
  observed q̂2 and q̂4 of (44);
- ``control`` (Figs. 7, 8, 10): u, s of (14), phase portraits (q1, q̂2) and (q3, q̂4);
- ``error``: |x2 − x2d(t)| against the setpoint of each tick, on a log scale with the
  ±0.5 mm band (what the table measures);
- ``terms-<run>``: u and each term of (15) (or the PI terms) of one run, one panel each, over
  the whole run and over a :data:`ZOOM` s window where the sample-by-sample switching shows.

A panel is drawn only for a signal some run has (the s panel only for a law with a sliding
variable, the observer's panels only where the log has them). Every time axis marks the
setpoint's segment edges (dotted grey), the live ``set`` changes (dash-dot red) of the runs and
their plants' perturbation pulses (a push, shaded green); every u panel marks the ticks whose
force was limited (:meth:`Run.saturated`, red dots). Every panel holding more than one curve,
or curves of named runs, has a legend.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ecp210.rig.lab.metrics import BAND

if TYPE_CHECKING:
    from matplotlib.figure import Figure

    from ecp210.rig.lab.report import Run

FORMATS = ("png", "pdf", "svg")
"""File formats of the figures (matplotlib's writers)."""
DPI = 150
"""Default resolution of the figures (png, and the images inside pdf/svg)."""
SIZES: dict[str, tuple[float, float]] = {
    "positions": (10.0, 9.0), "control": (10.0, 6.5), "error": (10.0, 4.0)}
"""Default size (inches) of each figure; ``terms`` grows with its number of terms."""
ZOOM = 0.1
"""Length (s) of the zoomed window of the terms figure."""
FLOOR = 1e-3
"""Smallest |x2 − x2d| the log-scale error figure shows (mm; exact zeros are drawn there)."""
EDGE = {"color": "0.45", "ls": ":", "lw": 1.0, "gid": "segment-edge"}
LIVE = {"color": "tab:red", "ls": "-.", "lw": 1.0, "gid": "live-set"}
"""How a segment edge and a live change are drawn (``gid`` names them in the figure)."""

Size = tuple[float, float] | None
Marks = tuple[list[float], list[float], list[tuple[str, float, float]]]


def _figure(size: tuple[float, float]) -> Figure:
    from matplotlib.figure import Figure

    return Figure(figsize=size, layout="constrained")


def save(fig: Figure, path: Path, dpi: int = DPI) -> Path:
    """Write ``fig`` to ``path`` (format from the suffix)."""
    fig.savefig(path, dpi=dpi)
    return path


def _legend(a: Any) -> None:
    """A legend when the panel has named curves (matplotlib skips empty and ``_`` labels)."""
    if a.get_legend_handles_labels()[0]:
        a.legend(fontsize=7, loc="best")


def _has(runs: Sequence[Run], name: str) -> bool:
    """Whether some run logged the signal ``name`` (a q of (8) or s): finite, not all 0."""
    for r in runs:
        v = r.q(name) if name.startswith("q") else r.ticks.get(name)
        if v is not None and np.any(np.isfinite(v) & (v != 0.0)):
            return True
    return False


def mark_times(runs: Sequence[Run]) -> Marks:
    """``(edges, sets, pulses)``: the start times of the runs' setpoint segments after the
    first (live changes aside), the times of their live changes (s) and their plants'
    perturbation pulses (:meth:`Run.pulses`), each once, sorted."""
    edges = {float(s["t0"]) for r in runs for s in r.segments()[1:] if s["kind"] != "set"}
    sets = {float(c["t"]) for r in runs for c in r.sets()}
    return sorted(edges), sorted(sets), sorted({p for r in runs for p in r.pulses()})


def _marks(a: Any, marks: Marks, lo: float = -math.inf, hi: float = math.inf,
           named: bool = False) -> None:
    """The segment edges and live changes inside ``[lo, hi]`` as vertical lines on ``a``
    (``named``: in its legend; one panel of a figure names them)."""
    for times, style, label in ((marks[0], EDGE, "segment edge"), (marks[1], LIVE, "live set")):
        for n, t in enumerate(t for t in times if lo <= t <= hi):
            a.axvline(t, label=label if named and n == 0 else f"_{label}", zorder=1, **style)
    for name, t0, t1 in marks[2]:
        if t0 <= hi and t1 >= lo:
            a.axvspan(max(t0, lo), min(t1, hi), color="tab:green", alpha=0.3, lw=0, zorder=0,
                      gid="pulse", label=f"{name} pulse" if named else f"_{name} pulse")


def _saturation(a: Any, runs: Sequence[Run], near: np.ndarray | None = None) -> None:
    """Red dots on the u of the ticks whose force was limited (``near``: of those ticks)."""
    named = False
    for r in runs:
        sat = r.saturated() if near is None else r.saturated() & near
        if sat.any():
            a.plot(r.ticks["t"][sat], r.ticks["u"][sat], ls="none", marker=".", ms=2.5,
                   color="red", zorder=3, gid="saturated",
                   label="_saturated" if named else "saturated")
            named = True


def _setpoints(a: Any, runs: Sequence[Run], name: str) -> None:
    """The setpoint column ``name`` of the runs (mm), dashed, once per distinct trajectory."""
    seen: list[np.ndarray] = []
    for r in runs:
        if name not in r.ticks:
            continue
        sp = 1e3 * r.ticks[name]
        if any(len(s) == len(sp) and np.allclose(s, sp) for s in seen):
            continue
        seen.append(sp)
        a.plot(r.ticks["t"], sp, "k--", lw=0.9,
               label=f"{name} setpoint" if len(seen) == 1 else f"_{name} {len(seen)}")


POSITION_PANELS = ((("x1", "x1 (mm)"), ("x2", "x2 (mm)")),
                   (("q1", "q1 (mm)"), ("q3", "q3 (mm)")),
                   (("qhat2", "observed q̂2 (mm/s)"), ("qhat4", "observed q̂4 (mm/s)")))
"""Rows of the positions figure (a row without data in any run is left out)."""


def positions_figure(runs: Sequence[Run], size: Size = None) -> Figure:
    """Figs. 5/6/9: x1, x2 with their setpoints; q1, q3 (measured); q̂2, q̂4 (observed)."""
    rows = [row for n, row in enumerate(POSITION_PANELS)
            if n == 0 or any(_has(runs, name) for name, _ in row)]
    fig = _figure(size or SIZES["positions"])
    ax = fig.subplots(len(rows), 2, squeeze=False, sharex=True)
    marks = mark_times(runs)
    for row, axes in zip(rows, ax, strict=True):
        for (name, ylabel), a in zip(row, axes, strict=True):
            for r in runs:
                y = r.ticks[name] if name in ("x1", "x2") else r.q(name)
                a.plot(r.ticks["t"], 1e3 * y, lw=0.8, label=r.label)
            if name in ("x1", "x2"):
                _setpoints(a, runs, f"{name}d")
            if name == "q3":
                a.axhspan(-BAND * 1e3, BAND * 1e3, color="0.85", zorder=0,
                          label="±0.5 mm band")
            _marks(a, marks, named=a is ax[0, 0])
            a.set_ylabel(ylabel)
            a.grid(alpha=0.3)
            _legend(a)
    for a in ax[-1]:
        a.set_xlabel("t (s)")
    ax[0, 0].set_title("cart 1", fontsize=9)
    ax[0, 1].set_title("cart 2", fontsize=9)
    fig.suptitle("Positions and setpoints, position errors (8)"
                 + (", observed velocities (44)" if len(rows) == 3 else ""))
    return fig


def control_figure(runs: Sequence[Run], size: Size = None) -> Figure:
    """Figs. 7/8/10: u (limited ticks marked), s (14) for a law that has it, and the phase
    portraits of both carts where the log has the observed velocities; runs overlaid."""
    sliding = _has(runs, "s")
    phase = _has(runs, "q2") or _has(runs, "q4")
    layout: list[Any] = [["u", "s"] if sliding else ["u", "u"]]
    if phase:
        layout.append(["p1", "p2"])
    fig = _figure(size or SIZES["control"])
    ax = fig.subplot_mosaic(layout)
    marks = mark_times(runs)
    for n, r in enumerate(runs):
        t = r.ticks
        ax["u"].plot(t["t"], t["u"], lw=0.5, label=r.label)
        if _has([r], "s"):  # only the laws with a sliding variable, in their own colours
            ax["s"].plot(t["t"], t["s"], lw=0.7, label=r.label, color=f"C{n % 10}")
        if phase:
            ax["p1"].plot(1e3 * r.q("q1"), 1e3 * r.q("q2"), lw=0.6, label=r.label)
            ax["p2"].plot(1e3 * r.q("q3"), 1e3 * r.q("q4"), lw=0.6, label=r.label)
    _saturation(ax["u"], runs)
    labels = {"u": ("t (s)", "u (N)"), "s": ("t (s)", "s (14)"), "p1": ("q1 (mm)", "q̂2 (mm/s)"),
              "p2": ("q3 (mm)", "q̂4 (mm/s)")}
    for key, a in ax.items():
        if key in ("u", "s"):
            _marks(a, marks, named=key == "u")
        a.set_xlabel(labels[key][0])
        a.set_ylabel(labels[key][1])
        a.grid(alpha=0.3)
        _legend(a)
    if phase:
        ax["p1"].set_title("cart 1", fontsize=9)
        ax["p2"].set_title("cart 2", fontsize=9)
    fig.suptitle("Control signal" + (", sliding variable" if sliding else "")
                 + (" and phase portraits" if phase else ""))
    return fig


def error_figure(runs: Sequence[Run], size: Size = None) -> Figure:
    """|x2 − x2d(t)| (mm, log scale, at least :data:`FLOOR`) against each tick's own
    setpoint, with the ±0.5 mm settling band, runs overlaid."""
    fig = _figure(size or SIZES["error"])
    a = fig.subplots()
    for r in runs:
        e = np.abs(r.ticks["x2"] - r.setpoint()) * 1e3
        a.semilogy(r.ticks["t"], np.maximum(e, FLOOR), lw=0.8, label=r.label)
    a.axhline(BAND * 1e3, color="k", ls="--", lw=0.8, label="±0.5 mm band")
    _marks(a, mark_times(runs), named=True)
    a.set_xlabel("t (s)")
    a.set_ylabel("|x2 − x2d(t)| (mm)")
    a.grid(alpha=0.3, which="both")
    _legend(a)
    return fig


def zoom_window(run: Run, length: float = ZOOM) -> tuple[float, float]:
    """``length`` s from the settle time (the switching around the setpoint), or the last
    ``length`` s of a run that never settled; inside the run."""
    t = run.ticks["t"]
    settle = run.metrics.settle_time
    start = t[0] + settle if math.isfinite(settle) else t[-1] - length
    start = min(max(start, t[0]), max(t[0], t[-1] - length))
    return start, start + length


def terms_figure(run: Run, size: Size = None) -> Figure:
    """u and each of its logged terms for one run: one row each, the whole run on the left
    (the zoomed window shaded), :func:`zoom_window` on the right as held samples."""
    t = run.ticks
    names = [*run.terms, "u"]
    fig = _figure(size or (12.0, 1.0 + 1.25 * len(names)))
    ax = fig.subplots(len(names), 2, squeeze=False, sharex="col")
    lo, hi = zoom_window(run)
    near = (t["t"] >= lo) & (t["t"] <= hi)
    marks = mark_times([run])
    for row, name in zip(ax, names, strict=True):
        full, zoom = row
        colour = "k" if name == "u" else None
        full.plot(t["t"], t[name], lw=0.5, color=colour)
        full.axvspan(lo, hi, color="tab:orange", alpha=0.25, lw=0)
        zoom.plot(t["t"][near], t[name][near], lw=0.8, color=colour, drawstyle="steps-post")
        _marks(full, marks, named=name == "u")
        _marks(zoom, marks, lo, hi)
        if name == "u":
            _saturation(full, [run])
            _saturation(zoom, [run], near)
            _legend(full)
        full.set_ylabel(f"{name} (N)" if name != "u" else "u written (N)", fontsize=8)
        for a in row:
            a.grid(alpha=0.3)
            a.tick_params(labelsize=7)
    ax[0, 0].set_title("whole run (shaded: the zoomed window)", fontsize=9)
    ax[0, 1].set_title(f"t = {lo:.2f} .. {hi:.2f} s, sample by sample", fontsize=9)
    ax[-1, 0].set_xlabel("t (s)")
    ax[-1, 1].set_xlabel("t (s)")
    fig.suptitle(f"u and its terms: {run.label}")
    return fig
