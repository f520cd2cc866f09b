"""The report's figures (matplotlib's Agg canvas through :class:`matplotlib.figure.Figure`, no
pyplot), from :class:`~ecp210.rig.lab.report.Run` objects; the format follows the file's suffix
(:data:`FORMATS`), the size is given in inches or each figure's default (:data:`SIZES`).

- ``positions`` (Figs. 5, 6, 9): x1, x2 against their setpoints x1d, x2d; q1 and q3 of (8);
  observed q̂2 and q̂4 of (44);
- ``control`` (Figs. 7, 8, 10): u, s of (14), phase portraits (q1, q̂2) and (q3, q̂4);
- ``error``: |x2 − x2d| on a log scale with the ±0.5 mm band (what the table measures);
- ``terms-<run>``: u and each term of (15) (or the PI terms) of one run, one panel each, over
  the whole run and over a :data:`ZOOM` s window where the sample-by-sample switching shows.

Every panel holding more than one curve, or curves of named runs, has a legend.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ecp210.rig.lab.metrics import BAND

if TYPE_CHECKING:
    from ecp210.rig.lab.report import Run

FORMATS = ("png", "pdf", "svg")
"""File formats of the figures (matplotlib's writers)."""
SIZES: dict[str, tuple[float, float]] = {
    "positions": (10.0, 9.0), "control": (10.0, 6.5), "error": (10.0, 4.0)}
"""Default size (inches) of each figure; ``terms`` grows with its number of terms."""
ZOOM = 0.1
"""Length (s) of the zoomed window of the terms figure."""

Size = tuple[float, float] | None


def _figure(rows: int, cols: int, size: tuple[float, float], **kw: Any) -> Any:
    from matplotlib.figure import Figure

    fig = Figure(figsize=size, layout="constrained")
    return fig, fig.subplots(rows, cols, squeeze=False, **kw)


def _legend(a: Any) -> None:
    """A legend when the panel has named curves (matplotlib skips empty and ``_`` labels)."""
    if a.get_legend_handles_labels()[0]:
        a.legend(fontsize=7, loc="best")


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


def plot_positions(runs: Sequence[Run], path: Path, dpi: int = 90, size: Size = None) -> Path:
    """Figs. 5/6/9: x1, x2 with their setpoints; q1, q3 (measured); q̂2, q̂4 (observed)."""
    fig, ax = _figure(3, 2, size or SIZES["positions"], sharex=True)
    for a, name in ((ax[0, 0], "x1"), (ax[0, 1], "x2")):
        for r in runs:
            a.plot(r.ticks["t"], 1e3 * r.ticks[name], lw=0.8, label=r.label)
        _setpoints(a, runs, f"{name}d")
    panels = ((ax[1, 0], "q1", "q1 (mm)"), (ax[1, 1], "q3", "q3 (mm)"),
              (ax[2, 0], "qhat2", "observed q̂2 (mm/s)"), (ax[2, 1], "qhat4",
                                                          "observed q̂4 (mm/s)"))
    for a, name, _ in panels:
        for r in runs:
            a.plot(r.ticks["t"], 1e3 * r.q(name), lw=0.8, label=r.label)
    ax[1, 1].axhspan(-BAND * 1e3, BAND * 1e3, color="0.85", zorder=0, label="±0.5 mm band")
    ylabels = ("x1 (mm)", "x2 (mm)", *(y for _, _, y in panels))
    for a, yl in zip(ax.flat, ylabels, strict=True):
        a.set_ylabel(yl)
        a.grid(alpha=0.3)
        _legend(a)
    for a in ax[-1]:
        a.set_xlabel("t (s)")
    ax[0, 0].set_title("cart 1", fontsize=9)
    ax[0, 1].set_title("cart 2", fontsize=9)
    fig.suptitle("Positions and setpoints, position errors (8), observed velocities (44)")
    fig.savefig(path, dpi=dpi)
    return path


def plot_control(runs: Sequence[Run], path: Path, dpi: int = 90, size: Size = None) -> Path:
    """Figs. 7/8/10: u, s (14) and the phase portraits of both carts, runs overlaid."""
    fig, ax = _figure(2, 2, size or SIZES["control"])
    for r in runs:
        t = r.ticks
        ax[0, 0].plot(t["t"], t["u"], lw=0.5, label=r.label)
        ax[0, 1].plot(t["t"], t["s"] if "s" in t else np.zeros(len(t["t"])), lw=0.7,
                      label=r.label)
        ax[1, 0].plot(1e3 * r.q("q1"), 1e3 * r.q("q2"), lw=0.6, label=r.label)
        ax[1, 1].plot(1e3 * r.q("q3"), 1e3 * r.q("q4"), lw=0.6, label=r.label)
    labels = (("t (s)", "u (N)"), ("t (s)", "s (14)"), ("q1 (mm)", "q̂2 (mm/s)"),
              ("q3 (mm)", "q̂4 (mm/s)"))
    for a, (xl, yl) in zip(ax.flat, labels, strict=True):
        a.set_xlabel(xl)
        a.set_ylabel(yl)
        a.grid(alpha=0.3)
        _legend(a)
    ax[1, 0].set_title("cart 1", fontsize=9)
    ax[1, 1].set_title("cart 2", fontsize=9)
    fig.suptitle("Control signal, sliding variable and phase portraits")
    fig.savefig(path, dpi=dpi)
    return path


def plot_error(runs: Sequence[Run], path: Path, dpi: int = 90, size: Size = None) -> Path:
    """|x2 − x2d| (mm, log scale) with the ±0.5 mm settling band, runs overlaid."""
    fig, ax = _figure(1, 1, size or SIZES["error"])
    a = ax[0, 0]
    for r in runs:
        e = np.abs(r.ticks["x2"] - r.x2d) * 1e3
        a.semilogy(r.ticks["t"], np.maximum(e, 1e-3), lw=0.8, label=r.label)
    a.axhline(BAND * 1e3, color="k", ls="--", lw=0.8, label="±0.5 mm band")
    a.set_xlabel("t (s)")
    a.set_ylabel("|x2 − x2d| (mm)")
    a.grid(alpha=0.3, which="both")
    _legend(a)
    fig.savefig(path, dpi=dpi)
    return path


def term_fields(run: Run) -> list[str]:
    """The logged terms of u: the controller's ``u_*`` fields (those of (15), or PI's)."""
    return [f for f in run.log.fields if f.startswith("u_") and f not in ("u_cmd",)]


def zoom_window(run: Run, length: float = ZOOM) -> tuple[float, float]:
    """``length`` s from the settle time (the switching around the setpoint), or the last
    ``length`` s of a run that never settled; inside the run."""
    t = run.ticks["t"]
    settle = run.metrics.settle_time
    start = t[0] + settle if math.isfinite(settle) else t[-1] - length
    start = min(max(start, t[0]), max(t[0], t[-1] - length))
    return start, start + length


def plot_terms(run: Run, path: Path, dpi: int = 90, size: Size = None) -> Path:
    """u and each of its logged terms for one run: one row each, the whole run on the left
    (the zoomed window shaded), :func:`zoom_window` on the right as held samples."""
    t = run.ticks
    names = [*term_fields(run), "u"]
    fig, ax = _figure(len(names), 2, size or (12.0, 1.0 + 1.25 * len(names)), sharex="col")
    lo, hi = zoom_window(run)
    near = (t["t"] >= lo) & (t["t"] <= hi)
    for row, name in zip(ax, names, strict=True):
        full, zoom = row
        colour = "k" if name == "u" else None
        full.plot(t["t"], t[name], lw=0.5, color=colour)
        full.axvspan(lo, hi, color="tab:orange", alpha=0.25, lw=0)
        zoom.plot(t["t"][near], t[name][near], lw=0.8, color=colour, drawstyle="steps-post")
        full.set_ylabel(f"{name} (N)" if name != "u" else "u written (N)", fontsize=8)
        for a in row:
            a.grid(alpha=0.3)
            a.tick_params(labelsize=7)
    ax[0, 0].set_title("whole run (shaded: the zoomed window)", fontsize=9)
    ax[0, 1].set_title(f"t = {lo:.2f} .. {hi:.2f} s, sample by sample", fontsize=9)
    ax[-1, 0].set_xlabel("t (s)")
    ax[-1, 1].set_xlabel("t (s)")
    fig.suptitle(f"u and its terms: {run.label}")
    fig.savefig(path, dpi=dpi)
    return path
