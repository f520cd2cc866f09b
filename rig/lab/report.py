"""Figures in the style of Figs. 5–10 and a metrics table, from MCAP logs only.

Everything here reads what :func:`ecp210.rig.telemetry.reader.read_log` returns (tick arrays,
events, the configuration message), so a log of the real rig and one of SIL are reported the same
way. Several runs are overlaid in each figure, labelled from their configuration message
(:func:`run_label`) unless a label is given.

Figures (:mod:`ecp210.rig.lab.figures`; PNG, PDF or SVG): ``positions`` (Figs. 5, 6, 9: x1, x2
against their setpoints, q1, q3, q̂2, q̂4), ``control`` (Figs. 7, 8, 10), ``error`` and
``terms-<run>`` (u and each term of (15), one panel each, whole run and a zoomed window).

The metrics are :func:`ecp210.rig.lab.metrics.run_metrics` (settle time into ±0.5 mm, steady error
over the last second, overshoot, u rms, max |u|, chattering, time stuck, faults, missed ticks)
plus the overrun events of the log, every error taken against the setpoint of its own tick (the
log's ``x2d`` column). The setpoint's segments (:meth:`Run.segments`) are the ``[reference]``
profile's, as the configuration message places them, cut by each live setpoint change (a
``set`` event of the log: a ``set`` segment from its tick on). A run with more than one
segment is measured per segment (:func:`ecp210.rig.lab.metrics.segment_metrics`: settling per
step, hold or change, tracking RMS and peak error per moving segment); its whole-run row says
``per segment`` for settling and overshoot instead of scoring the last setpoint.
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
    SETTLE_LIMIT,
    RunMetrics,
    SegmentMetrics,
    run_metrics,
    segment_metrics,
)
from ecp210.rig.remote.change import SETPOINT
from ecp210.rig.safety import fault_reason
from ecp210.rig.telemetry.reader import Log, read_log

REQUIRED = ("t", "x1", "x2", "u")
"""Tick fields every report needs."""
PER_SEGMENT = "per segment"
"""The whole-run settling and overshoot of a run with several setpoint segments."""
SATURATION_TOL = 1e-6
"""A written force further than this from what the law's terms ask is limited (N)."""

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
    """The last setpoint (m)."""
    overruns: int
    status: str
    """``ok``, ``fault <reason> at <t> s``, plus ``truncated`` when the log was cut."""

    @property
    def ticks(self) -> dict[str, np.ndarray]:
        return self.log.ticks

    def setpoint(self) -> np.ndarray:
        """x2d of every tick (m): the log's column, or the one setpoint of a log without it."""
        t = self.ticks
        return t["x2d"] if "x2d" in t else np.full(len(t["t"]), self.x2d)

    def q(self, name: str) -> np.ndarray:
        """A q of (8) from the controller's fields, or from x1/x2 and the setpoints for q1,
        q3 (NaN where the log has neither)."""
        t = self.ticks
        if name in t:
            return t[name]
        if name == "q3":
            return t["x2"] - self.setpoint()
        if name == "q1" and "x1d" in t:
            return t["x1"] - t["x1d"]
        return np.full(len(t["t"]), np.nan)

    def sets(self) -> list[dict[str, Any]]:
        """The live changes applied during the run (``set`` events: ``t`` s, ``set`` the new
        values, ``was`` the old ones)."""
        return [{"t": e.t, **json.loads(e.text)} for e in self.log.events if e.kind == "set"]

    def segments(self) -> list[dict[str, Any]]:
        """The setpoint's segments (``kind``, ``t0``, ``t1`` s, ``target`` m): the
        ``[reference]`` profile's (else the one step to the first x2d), the last value held
        to the end of the run, each cut by a live setpoint change, which starts a ``set``
        segment."""
        table = self.log.meta.get("reference")
        segs: list[dict[str, Any]] = (
            [dict(s) for s in table] if isinstance(table, list) and table else
            [{"kind": "step", "t0": 0.0, "t1": math.inf,
              "target": float(self.setpoint()[0])}])
        if segs[-1]["kind"] in MOVING_KINDS:
            segs.append({"kind": "hold", "t0": segs[-1]["t1"], "t1": math.inf,
                         "target": segs[-1]["target"]})
        segs[-1]["t1"] = math.inf
        for change in self.sets():
            if SETPOINT not in change["set"]:
                continue
            t = float(change["t"])
            segs = [s for s in segs if s["t0"] < t] or segs[:1]
            segs[-1]["t1"] = t
            segs.append({"kind": "set", "t0": t, "t1": math.inf,
                         "target": float(change["set"][SETPOINT])})
        return segs

    def pulses(self) -> list[tuple[str, float, float]]:
        """The ``[plant.w1]`` / ``[plant.w2]`` pulses of the run's plant (a SIL push):
        ``(name, start, end)`` in s."""
        plant = self.log.config.get("plant", {})
        return [(w, float(plant[w]["t0"]), float(plant[w]["t0"]) + float(plant[w]["duration"]))
                for w in ("w1", "w2") if plant.get(w, {}).get("kind") == "pulse"]

    @property
    def per_segment(self) -> bool:
        """Whether the setpoint changed during the run (a profile, live changes)."""
        return len(self.segments()) > 1

    @property
    def terms(self) -> list[str]:
        """The logged terms of u: the controller's ``u_*`` fields (those of (15), or PI's)."""
        return [f for f in self.log.fields if f.startswith("u_") and f != "u_cmd"]

    def saturated(self) -> np.ndarray:
        """Ticks whose written force is limited: not the sum of the law's logged terms (its
        own output limit) or not its command (clipped by the safety supervisor); the
        warm-up's 0 N excluded."""
        t = self.ticks
        u = t["u"]
        asked = sum((t[f] for f in self.terms), np.zeros(len(u))) if self.terms else u
        sat = np.abs(asked - u) > SATURATION_TOL
        if "u_cmd" in t:
            sat |= np.abs(t["u_cmd"] - u) > SATURATION_TOL
        if "warmup" in t:
            sat &= t["warmup"] == 0
        return sat

    def row(self) -> dict[str, Any]:
        """The table row: SI values converted to the table's units (mm for positions); a run
        with several setpoint segments says :data:`PER_SEGMENT` for settle and overshoot."""
        m = self.metrics
        whole = not self.per_segment
        return {"run": self.label, "status": self.status,
                "settle": m.settle_time if whole else PER_SEGMENT,
                "steady": m.steady_error * 1e3,
                "overshoot": m.overshoot * 1e3 if whole else PER_SEGMENT,
                "u_rms": m.u_rms, "u_max": m.u_max, "chattering": m.chattering,
                "stuck": m.time_stuck, "faults": m.faults, "overruns": self.overruns,
                "missed": m.missed, "energy": m.energy * 1e3}


def run_label(config: dict[str, Any], meta: dict[str, Any]) -> str:
    """A short name of a run from its configuration message: ``meta["label"]`` when the run
    set one, else the controller that ran (a user's controller by its name) and, when the run
    was started with ``--config FILE`` of another name, that file's stem: ``lqr``,
    ``smc-hinf (robust)``."""
    if meta.get("label"):
        return str(meta["label"])
    kind = str(meta.get("controller") or config.get("controller", {}).get("type", "?"))
    stem = _config_stem(meta.get("argv"))
    return f"{kind} ({stem})" if stem and stem != kind else kind


def _config_stem(argv: Any) -> str:
    """The stem of the ``--config`` file of a command line (``""`` if none)."""
    if not isinstance(argv, list):
        return ""
    args = [str(a) for a in argv]
    for i, a in enumerate(args):
        if a == "--config" and i + 1 < len(args):
            return Path(args[i + 1]).stem
        if a.startswith("--config="):
            return Path(a.split("=", 1)[1]).stem
    return ""


def unique_labels(labels: Sequence[str], paths: Sequence[str | Path]) -> list[str]:
    """``labels`` with each one that is not unique followed by its log's file stem."""
    return [f"{lab} [{Path(p).stem}]" if labels.count(lab) > 1 else lab
            for lab, p in zip(labels, paths, strict=True)]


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
    """The per-segment metrics of a run whose setpoint changed (:meth:`Run.segments`); []
    for the constant step."""
    return segment_metrics(run.ticks, run.segments()) if run.per_segment else []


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
    m = run_metrics(log.ticks, log.ticks.get("x2d", x2d))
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
    runs = [load_run(p, labels[i] if labels else None) for i, p in enumerate(paths)]
    for r, lab in zip(runs, unique_labels([r.label for r in runs], paths), strict=True):
        r.label = lab
    return runs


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
    """A file-name-safe form of a label: letters, digits, ``.`` and ``-``, the rest ``_``
    (``smc-hinf P=paper`` -> ``smc-hinf_P_paper``)."""
    return re.sub(r"[^A-Za-z0-9.-]+", "_", label).strip("_") or "run"


def write_report(runs: Sequence[Run], out: str | Path, *, dpi: int | None = None,
                 terms: bool = True, title: str = "", fmt: str = "png",
                 size: tuple[float, float] | None = None) -> tuple[str, list[Path]]:
    """All figures (:mod:`ecp210.rig.lab.figures`, as ``fmt``, ``size`` inches or their
    defaults, ``dpi`` or :data:`~ecp210.rig.lab.figures.DPI`) and ``metrics.md`` /
    ``metrics.json`` into ``out``; returns the markdown table and the files written."""
    from ecp210.rig.lab.figures import (
        DPI,
        FORMATS,
        control_figure,
        error_figure,
        positions_figure,
        save,
        terms_figure,
    )

    if not runs:
        raise ConfigError("report: no runs")
    if fmt not in FORMATS:
        raise ConfigError(f"report format {fmt!r}: allowed {', '.join(FORMATS)}")
    if size is not None and not (len(size) == 2 and all(0 < v < 100 for v in size)):
        raise ConfigError(f"report size {size!r}: expected (width, height) in inches, each "
                          "in (0, 100)")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    dpi = dpi or DPI
    files = [save(positions_figure(runs, size), out / f"positions.{fmt}", dpi),
             save(control_figure(runs, size), out / f"control.{fmt}", dpi),
             save(error_figure(runs, size), out / f"error.{fmt}", dpi)]
    if terms:
        files += [save(terms_figure(r, size), out / f"terms-{slug(r.label)}.{fmt}", dpi)
                  for r in runs]
    rows = [r.row() for r in runs]
    table = markdown_table(rows)
    seg_rows = segment_rows(runs)
    if seg_rows:
        table += ("\n\nPer setpoint segment (the profile's, each live change `set`: settle "
                  "into ±0.5 mm, steps, holds and changes; tracking error x2 − x2d, moving "
                  "segments):\n\n"
                  + markdown_table(seg_rows, SEGMENT_COLUMNS))
    md = out / "metrics.md"
    md.write_text((f"# {title}\n\n" if title else "") + table + "\n", encoding="utf-8")
    js = out / "metrics.json"
    js.write_text(json.dumps([{**row, "log": str(r.log.path),
                               "segments": [m.to_dict() for m in run_segments(r)]}
                              for row, r in zip(rows, runs, strict=True)],
                             indent=1, default=float) + "\n", encoding="utf-8")
    return table, [*files, md, js]
