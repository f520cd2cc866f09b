"""``ecp210 log info RUN.mcap``: what a log holds -- ticks, gaps, faults, overruns, config;
``ecp210 log export RUN.mcap --format csv|parquet|mat [--out F] [--force]``: the ticks as a file
for spreadsheets, data frames or MATLAB (:mod:`ecp210.rig.telemetry.export`)."""

from __future__ import annotations

import argparse
import json
import os
import re
import sys
import warnings
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

from ecp210.errors import ConfigError

_DROPPED = re.compile(r"(\d+) dropped")


def register(sub: argparse._SubParsersAction) -> None:
    from ecp210.rig.telemetry.export import FORMATS

    p = sub.add_parser("log", help="inspect an MCAP log")
    lsub = p.add_subparsers(dest="action", metavar="ACTION", required=True)
    info = lsub.add_parser("info", help="duration, ticks, seq gaps, faults, overruns, config")
    info.add_argument("log", metavar="RUN.mcap", help="an ecp210 MCAP log (truncated is fine)")
    info.set_defaults(func=_info)
    exp = lsub.add_parser("export", help="the ticks as CSV (header and units), Parquet or "
                          "MATLAB .mat (one variable per signal, the config)")
    exp.add_argument("log", metavar="RUN.mcap", help="an ecp210 MCAP log (truncated is fine)")
    exp.add_argument("--format", required=True, choices=FORMATS,
                     help="file format (parquet needs pyarrow: pip install 'ecp210[frames]')")
    exp.add_argument("--out", metavar="FILE", help="output file; default: RUN with the "
                     "format's suffix")
    exp.add_argument("--force", action="store_true", help="replace an existing output file")
    exp.set_defaults(func=_export)


def _read(path: str) -> Any:
    """The log, its reader's warnings (truncated, damaged) printed as one line each."""
    from ecp210.rig.telemetry.reader import read_log

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        log = read_log(path)
    for w in caught:
        print(f"ecp210: warning: {w.message}", file=sys.stderr)
    return log


def _info(args: argparse.Namespace) -> int:
    print("\n".join(info_lines(_read(args.log))))
    return 0


def _export(args: argparse.Namespace) -> int:
    from ecp210.rig.telemetry.export import export

    out = Path(args.out) if args.out else Path(args.log).with_suffix(f".{args.format}")
    if out.exists() and os.path.samefile(out, args.log):
        raise ConfigError(f"--out {str(out)!r}: is the log itself; give another file")
    if out.is_dir():
        raise ConfigError(f"--out {str(out)!r}: is a folder; give the path of a file")
    if out.exists() and not args.force:
        raise ConfigError(f"--out {str(out)!r}: exists; pass --force to replace it")
    if not out.parent.is_dir():
        raise ConfigError(f"--out {str(out)!r}: folder {str(out.parent)!r} does not exist")
    log = _read(args.log)
    export(log, args.format, out)
    print(f"exported {len(log)} ticks x {len(log.fields)} signals of {args.log} to {out}")
    return 0


def info_lines(log: Any) -> list[str]:
    """The report of ``ecp210 log info`` for a :class:`~ecp210.rig.telemetry.reader.Log`."""
    meta, cfg, ticks, n = log.meta, log.config, log.ticks, len(log)
    lines = [f"file:        {log.path} ({log.path.stat().st_size / 1e6:.1f} MB"
             f"{', TRUNCATED' if log.truncated else ', complete'})",
             f"written by:  ecp210 {meta.get('version', '?')}, driver "
             f"{meta.get('driver_url', '?')}, controller {meta.get('controller', '?')}, "
             f"clock {meta.get('clock', '?')}"]
    if log.damaged:
        ranges = ", ".join(f"t {d.t_start:.3f}..{d.t_end:.3f} s ({d.why})" for d in log.damaged)
        lines.append(f"DAMAGED:     {len(log.damaged)} chunks left out: {ranges}")
    rate = float(cfg.get("loop", {}).get("rate", 0.0)) or _rate_from(ticks)
    period_us = 1e6 / rate if rate else float("nan")
    if n:
        seq, t = ticks["seq"], ticks["t"]
        step = np.diff(seq)
        gaps = step != 1
        missing = int(np.sum(step[step > 1] - 1))
        lines += [f"ticks:       {n}, seq {seq[0]}..{seq[-1]}, t {t[0]:.3f}..{t[-1]:.3f} s "
                  f"(duration {log.duration:.3f} s at {rate:g} Hz)",
                  f"seq gaps:    {int(gaps.sum())} ({missing} ticks missing: skipped by the "
                  "loop or dropped"
                  f"{f', {int(np.sum(step <= 0))} out of order' if np.any(step <= 0) else ''})"]
    else:
        lines.append("ticks:       0")
    kinds = Counter(ev.kind for ev in log.events)
    if n and "fault" in ticks:
        faulted = np.flatnonzero(ticks["fault"] != 0)
        first = f", first at t = {ticks['t'][faulted[0]]:.3f} s" if len(faulted) else ""
        lines.append(f"faults:      {len(faulted)} ticks with fault set{first}, "
                     f"{kinds.get('fault', 0)} fault events")
        lines += [f"             {ev.t:.3f} s  {ev.text}" for ev in log.events
                  if ev.kind == "fault"][:5]
    if n and "late_us" in ticks:
        late = ticks["late_us"]
        over = int(np.sum(late > period_us))
        lines.append(f"overruns:    {over} ticks later than one period ({period_us:.0f} µs), "
                     f"{kinds.get('overrun', 0)} overrun events; late_us p99 "
                     f"{_pct(late, 99)}, max {_pct(late, 100)}")
    for name in ("compute_us", "read_us", "write_us"):
        if n and name in ticks:
            col = ticks[name]
            lines.append(f"{name + ':':<12} p50 {_pct(col, 50)}, p99 {_pct(col, 99)}, "
                         f"max {_pct(col, 100)}")
    lines.append(f"dropped:     {_dropped(log.events)} tick records (telemetry buffer full)")
    lines.append("events:      " + (", ".join(f"{k} {v}" for k, v in sorted(kinds.items()))
                                    or "none"))
    lines += _live_lines(log.events)
    lines += _config_lines(cfg)
    return lines


def _live_lines(events: list[Any]) -> list[str]:
    """One line per live change (``set`` events, docs/live.md): tick, key old -> new."""
    out = []
    for e in events:
        if e.kind != "set":
            continue
        try:
            ev = json.loads(e.text)
            keys = ", ".join(f"{k} {json.dumps(ev['was'].get(k))} -> {json.dumps(v)}"
                             for k, v in ev["set"].items())
            text = f"tick {ev['tick']} (t = {ev['t']:.3f} s): {keys}"
        except (ValueError, KeyError, TypeError, AttributeError):
            text = e.text
        out.append(("live set:    " if not out else "             ") + text)
    return out


def _rate_from(ticks: dict[str, np.ndarray]) -> float:
    t = ticks.get("t")
    if t is None or len(t) < 2:
        return 0.0
    dt = float(np.median(np.diff(t)))
    return 1.0 / dt if dt > 0 else 0.0


def _pct(col: np.ndarray, q: float) -> str:
    col = col[np.isfinite(col)]
    return f"{np.percentile(col, q):.1f} µs" if len(col) else "n/a"


def _dropped(events: list[Any]) -> int:
    """Dropped records: the total of the last telemetry report (summary or drop event)."""
    totals = [int(m.group(1)) for ev in events if ev.kind in ("telemetry", "dropped")
              for m in [_DROPPED.search(ev.text) if ev.kind == "telemetry"
                        else re.search(r"(\d+) in total", ev.text)] if m]
    return max(totals, default=0)


def _config_lines(cfg: dict[str, Any]) -> list[str]:
    if not cfg:
        return ["config:      (none in the log)"]
    c, h, o = cfg.get("controller", {}), cfg.get("hinf", {}), cfg.get("observer", {})
    p, m, lp = cfg.get("plant", {}), cfg.get("model", {}), cfg.get("loop", {})
    return [
        f"config:      controller {c.get('type')}, x2d = {c.get('x2d')} m, beta = "
        f"{c.get('beta')}, lam = {c.get('lam')}, alpha = {c.get('alpha')}, p = {c.get('p')}, "
        f"s0 = {c.get('s0')}",
        f"             hinf P = {h.get('P')}, g2 = {h.get('g2')}, gamma = {h.get('gamma')}; "
        f"observer start = {o.get('start')}",
        f"             plant k = {p.get('k')} N/m, model k = {m.get('k')} N/m; loop "
        f"{lp.get('rate')} Hz, {lp.get('duration')} s, clock {lp.get('clock')}",
    ]
