"""Figures in the style of Figs. 5–10 and a metrics table, from MCAP logs only.

Everything here reads what :func:`ecp210.rig.telemetry.reader.read_log` returns (tick arrays,
events, the configuration message), so a log of the real rig and one of SIL are reported the same
way. Several runs are overlaid in each figure, labelled from their configuration message
(:func:`run_label`) unless a label is given.

Figures (PNG, matplotlib's Agg canvas through :class:`matplotlib.figure.Figure`, no pyplot):

- ``positions.png`` (Figs. 5, 6, 9): q1 and q3 of (8), observed q̂2 and q̂4 of (44);
- ``control.png`` (Figs. 7, 8, 10): u, s of (14), phase portraits (q1, q̂2) and (q3, q̂4);
- ``error.png``: |x2 − x2d| on a log scale with the ±0.5 mm band (what the table measures);
- ``terms-<run>.png``: u and the terms of (15) (or the PI terms) of one run.

The metrics are :func:`ecp210.rig.lab.metrics.run_metrics` (settle time into ±0.5 mm, steady error
over the last second, overshoot, u rms, max |u|, chattering, time stuck, faults, missed ticks)
plus the overrun events of the log; a run with a ``[reference]`` profile adds one row per
segment (:func:`ecp210.rig.lab.metrics.segment_metrics`: settling per step, tracking RMS and
peak error per moving segment).
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ecp210.control.profile import MOVING as MOVING_KINDS
from ecp210.errors import ConfigError
from ecp210.rig.lab.metrics import (
    BAND,
    SETTLE_LIMIT,
    RunMetrics,
    SegmentMetrics,
    run_metrics,
    segment_metrics,
)
from ecp210.rig.safety import fault_reason
from ecp210.rig.telemetry.reader import Log, read_log

REQUIRED = ("t", "x1", "x2", "u")
"""Tick fields every report needs."""

COLUMNS = (
    ("run", "run"),
    ("status", "status"),
    ("settle", "settle (s)"),
    ("steady", "steady err (mm)"),
    ("overshoot", "overshoot (mm)"),
    ("u_rms", "u rms (N)"),
    ("u_max", "max abs u (N)"),
    ("chattering", "chattering (N/s)"),
    ("stuck", "stuck (s)"),
    ("faults", "faults"),
    ("overruns", "overruns"),
    ("missed", "missed"),
)
"""Key and header of each column of the metrics table."""

COMPARE_COLUMNS = (
    ("run", "controller"),
    ("status", "status"),
    ("settle", "settle (s)"),
    ("steady", "steady err (mm)"),
    ("overshoot", "overshoot (mm)"),
    ("u_max", "peak force (N)"),
    ("chattering", "chattering (N/s)"),
    ("energy", "energy (mJ)"),
)
"""Columns of the controller comparison (``ecp210 experiment compare``)."""


@dataclass
class Run:
    """One log with its label, metrics and what went wrong in it."""

    label: str
    log: Log
    metrics: RunMetrics
    x2d: float
    overruns: int
    status: str
    """``ok``, ``fault <reason> at <t> s``, plus ``truncated`` when the log was cut."""

    @property
    def ticks(self) -> dict[str, np.ndarray]:
        return self.log.ticks

    def row(self) -> dict[str, Any]:
        """The table row: SI values converted to the table's units (mm for positions)."""
        m = self.metrics
        return {"run": self.label, "status": self.status, "settle": m.settle_time,
                "steady": m.steady_error * 1e3, "overshoot": m.overshoot * 1e3,
                "u_rms": m.u_rms, "u_max": m.u_max, "chattering": m.chattering,
                "stuck": m.time_stuck, "faults": m.faults, "overruns": self.overruns,
                "missed": m.missed, "energy": m.energy * 1e3}


def run_label(config: dict[str, Any], meta: dict[str, Any]) -> str:
    """A short name of a run from its configuration message: ``meta["label"]`` when the run
    set one, else the controller that ran (a user's controller by its name), the P of (42) for
    the H∞ laws, and the plant differences that define the paper's experiments (spring,
    perturbation w1)."""
    if meta.get("label"):
        return str(meta["label"])
    kind = str(meta.get("controller") or config.get("controller", {}).get("type", "?"))
    parts = [kind]
    P = config.get("hinf", {}).get("P")
    if kind in ("smc-hinf", "hinf") and P is not None:
        parts.append(f"P={P}" if isinstance(P, str) else "P=explicit")
    plant, model = config.get("plant", {}), config.get("model", {})
    if plant.get("k") is not None and plant.get("k") != model.get("k"):
        parts.append(f"k={plant['k']:g}/{model.get('k', float('nan')):g}")
    w1 = plant.get("w1", {})
    if w1.get("kind", "none") != "none" and w1.get("amplitude", 0.0):
        parts.append(f"w1={w1['amplitude']:g}")
    return " ".join(parts)


SEGMENT_COLUMNS = (
    ("run", "run"),
    ("segment", "segment"),
    ("t0", "from (s)"),
    ("target", "target (mm)"),
    ("settle", "settle (s)"),
    ("steady", "steady err (mm)"),
    ("overshoot", "overshoot (mm)"),
    ("rms", "tracking rms (mm)"),
    ("peak", "tracking peak (mm)"),
)
"""Columns of the per-segment table of a run with a ``[reference]`` profile."""


def run_segments(run: Run) -> list[SegmentMetrics]:
    """The per-segment metrics of a run whose log names its reference segments (the
    ``reference`` entry of the configuration message); [] for the constant step."""
    table = run.log.meta.get("reference")
    return segment_metrics(run.ticks, table) if isinstance(table, list) else []


def segment_rows(runs: Sequence[Run]) -> list[dict[str, Any]]:
    """One row per reference segment of each run (mm for positions); a step that did not
    settle within SETTLE_LIMIT is marked ``(> 2 s)``."""
    rows = []
    for r in runs:
        for m in run_segments(r):
            settle: Any = m.settle_time
            if m.kind not in MOVING_KINDS and not m.settled and math.isfinite(settle):
                settle = f"{settle:.3f} (> {SETTLE_LIMIT:g} s)"
            rows.append({"run": r.label, "segment": f"{m.index} {m.kind}", "t0": m.t0,
                         "target": m.target * 1e3, "settle": settle,
                         "steady": m.steady_error * 1e3, "overshoot": m.overshoot * 1e3,
                         "rms": m.rms_error * 1e3, "peak": m.peak_error * 1e3})
    return rows


def _x2d(log: Log) -> float:
    if "x2d" in log.ticks and len(log.ticks["x2d"]):
        return float(log.ticks["x2d"][-1])
    x2d = log.config.get("controller", {}).get("x2d")
    if x2d is None:
        raise ConfigError(f"log {str(log.path)!r}: no x2d (neither a tick field nor "
                          "[controller] x2d in its config message)")
    return float(x2d)


def load_run(path: str | Path, label: str | None = None) -> Run:
    """Read one log and compute its metrics; a log without ticks raises ConfigError."""
    log = read_log(path)
    missing = [f for f in REQUIRED if f not in log.ticks]
    if missing:
        raise ConfigError(f"log {str(path)!r}: tick fields {missing} missing; a report needs "
                          f"{', '.join(REQUIRED)}")
    if len(log) == 0:
        raise ConfigError(f"log {str(path)!r}: no ticks")
    x2d = _x2d(log)
    m = run_metrics(log.ticks, x2d)
    overruns = sum(1 for e in log.events if e.kind == "overrun")
    status = "ok"
    fault = log.ticks.get("fault")
    if fault is not None and np.any(fault):
        i = int(np.flatnonzero(fault)[0])
        status = f"fault {fault_reason(fault[i])} at {log.ticks['t'][i]:.3f} s"
    if log.truncated:
        status += " (truncated)"
    return Run(label or run_label(log.config, log.meta), log, m, x2d, overruns, status)


def load_runs(paths: Sequence[str | Path], labels: Sequence[str] = ()) -> list[Run]:
    """:func:`load_run` of each path; ``labels`` (if given) name them in order."""
    if labels and len(labels) != len(paths):
        raise ConfigError(f"{len(labels)} labels for {len(paths)} logs: give one per log")
    return [load_run(p, labels[i] if labels else None) for i, p in enumerate(paths)]


def _fmt(v: Any, digits: int) -> str:
    if isinstance(v, str):
        return v
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if v is None or not math.isfinite(v):
        return "—"
    return f"{v:.{digits}f}"


_DIGITS = {"settle": 3, "steady": 3, "overshoot": 3, "u_rms": 3, "u_max": 3,
           "chattering": 1, "stuck": 2}


def markdown_table(rows: Sequence[dict[str, Any]], columns: Sequence[tuple[str, str]] = COLUMNS
                   ) -> str:
    """A markdown table of the rows (``—`` marks a run that never settled / no value); text
    columns are left-aligned, numbers right-aligned."""
    head = "| " + " | ".join(h for _, h in columns) + " |"
    text = {k for k, _ in columns if any(isinstance(r.get(k), str) for r in rows)}
    sep = "|" + "|".join("---" if k in text else "---:" for k, _ in columns) + "|"
    body = ["| " + " | ".join(_fmt(r.get(k), _DIGITS.get(k, 3)) for k, _ in columns) + " |"
            for r in rows]
    return "\n".join([head, sep, *body])


def slug(label: str) -> str:
    """A file-name-safe form of a label."""
    return re.sub(r"[^A-Za-z0-9.=+-]+", "_", label).strip("_") or "run"


def _q(run: Run, name: str) -> np.ndarray:
    """A q of (8) from the controller's fields, or from x1/x2 and the setpoints for q1, q3."""
    t = run.ticks
    if name in t:
        return t[name]
    if name == "q3":
        return t["x2"] - run.x2d
    if name == "q1" and "x1d" in t:
        return t["x1"] - t["x1d"]
    return np.full(len(t["t"]), np.nan)


def _figure(rows: int, cols: int, width: float = 10.0, height: float = 6.5) -> Any:
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height), layout="constrained")
    return fig, fig.subplots(rows, cols, squeeze=False)


def _legend(ax: Any, runs: Sequence[Run]) -> None:
    if len(runs) > 1 or runs[0].label:
        ax.legend(fontsize=7, loc="best")


def plot_positions(runs: Sequence[Run], path: Path, dpi: int = 90) -> Path:
    """Figs. 5/6/9: q1, q3 (measured), q̂2, q̂4 (observed) against time, runs overlaid."""
    fig, ax = _figure(2, 2)
    panels = (("q1", 1e3, "q1 (mm)"), ("q3", 1e3, "q3 (mm)"),
              ("qhat2", 1e3, "observed q̂2 (mm/s)"), ("qhat4", 1e3, "observed q̂4 (mm/s)"))
    for a, (name, scale, ylabel) in zip(ax.flat, panels, strict=True):
        for r in runs:
            a.plot(r.ticks["t"], scale * _q(r, name), lw=0.8, label=r.label)
        a.set_xlabel("t (s)")
        a.set_ylabel(ylabel)
        a.grid(alpha=0.3)
    ax[0, 1].axhspan(-BAND * 1e3, BAND * 1e3, color="0.85", zorder=0)
    _legend(ax[0, 0], runs)
    fig.suptitle("Position errors (8) and observed velocities (44)")
    fig.savefig(path, dpi=dpi)
    return path


def plot_control(runs: Sequence[Run], path: Path, dpi: int = 90) -> Path:
    """Figs. 7/8/10: u, s (14) and the phase portraits of both carts, runs overlaid."""
    fig, ax = _figure(2, 2)
    for r in runs:
        t = r.ticks
        ax[0, 0].plot(t["t"], t["u"], lw=0.5, label=r.label)
        ax[0, 1].plot(t["t"], t["s"] if "s" in t else np.zeros(len(t["t"])), lw=0.7,
                      label=r.label)
        ax[1, 0].plot(1e3 * _q(r, "q1"), 1e3 * _q(r, "q2"), lw=0.6, label=r.label)
        ax[1, 1].plot(1e3 * _q(r, "q3"), 1e3 * _q(r, "q4"), lw=0.6, label=r.label)
    labels = (("t (s)", "u (N)"), ("t (s)", "s (14)"), ("q1 (mm)", "q̂2 (mm/s)"),
              ("q3 (mm)", "q̂4 (mm/s)"))
    for a, (xl, yl) in zip(ax.flat, labels, strict=True):
        a.set_xlabel(xl)
        a.set_ylabel(yl)
        a.grid(alpha=0.3)
    ax[1, 0].set_title("cart 1", fontsize=9)
    ax[1, 1].set_title("cart 2", fontsize=9)
    _legend(ax[0, 0], runs)
    fig.suptitle("Control signal, sliding variable and phase portraits")
    fig.savefig(path, dpi=dpi)
    return path


def plot_error(runs: Sequence[Run], path: Path, dpi: int = 90) -> Path:
    """|x2 − x2d| (mm, log scale) with the ±0.5 mm settling band, runs overlaid."""
    fig, ax = _figure(1, 1, 10.0, 4.0)
    a = ax[0, 0]
    for r in runs:
        e = np.abs(r.ticks["x2"] - r.x2d) * 1e3
        a.semilogy(r.ticks["t"], np.maximum(e, 1e-3), lw=0.8, label=r.label)
    a.axhline(BAND * 1e3, color="k", ls="--", lw=0.8, label="±0.5 mm band")
    a.set_xlabel("t (s)")
    a.set_ylabel("|x2 − x2d| (mm)")
    a.grid(alpha=0.3, which="both")
    a.legend(fontsize=7, loc="best")
    fig.savefig(path, dpi=dpi)
    return path


def term_fields(run: Run) -> list[str]:
    """The logged terms of u: the controller's ``u_*`` fields (those of (15), or PI's)."""
    return [f for f in run.log.fields if f.startswith("u_") and f not in ("u_cmd",)]


def plot_terms(run: Run, path: Path, dpi: int = 90) -> Path:
    """u and each of its logged terms for one run."""
    fig, ax = _figure(1, 1, 10.0, 4.5)
    a = ax[0, 0]
    t = run.ticks
    for f in term_fields(run):
        a.plot(t["t"], t[f], lw=0.6, label=f)
    a.plot(t["t"], t["u"], "k", lw=0.5, label="u (written)")
    a.set_xlabel("t (s)")
    a.set_ylabel("force (N)")
    a.set_title(f"u and its terms: {run.label}", fontsize=9)
    a.grid(alpha=0.3)
    a.legend(fontsize=7, loc="best", ncol=2)
    fig.savefig(path, dpi=dpi)
    return path


def write_report(runs: Sequence[Run], out: str | Path, *, dpi: int = 90,
                 terms: bool = True, title: str = "") -> tuple[str, list[Path]]:
    """All figures and ``metrics.md`` / ``metrics.json`` into ``out``; returns the markdown
    table and the files written."""
    if not runs:
        raise ConfigError("report: no runs")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    files = [plot_positions(runs, out / "positions.png", dpi),
             plot_control(runs, out / "control.png", dpi),
             plot_error(runs, out / "error.png", dpi)]
    if terms:
        files += [plot_terms(r, out / f"terms-{slug(r.label)}.png", dpi) for r in runs]
    rows = [r.row() for r in runs]
    table = markdown_table(rows)
    seg_rows = segment_rows(runs)
    if seg_rows:
        table += ("\n\nPer reference segment (settle into ±0.5 mm, steps and holds; tracking "
                  "error x2 − x2d, moving segments):\n\n"
                  + markdown_table(seg_rows, SEGMENT_COLUMNS))
    md = out / "metrics.md"
    md.write_text((f"# {title}\n\n" if title else "") + table + "\n", encoding="utf-8")
    js = out / "metrics.json"
    js.write_text(json.dumps([{**row, "log": str(r.log.path),
                               "segments": [m.to_dict() for m in run_segments(r)]}
                              for row, r in zip(rows, runs, strict=True)],
                             indent=1, default=float) + "\n", encoding="utf-8")
    return table, [*files, md, js]
