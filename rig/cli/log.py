"""``ecp210 log info RUN.mcap``: what a log holds -- ticks, gaps, faults, overruns, config;
``ecp210 log export RUN.mcap --format csv|parquet|mat [--out F] [--force] [--excel]``: the ticks
as a file for spreadsheets, data frames or MATLAB (:mod:`ecp210.rig.telemetry.export`);
``ecp210 log repair RUN.mcap --out F [--force]``: a truncated or damaged log's recoverable ticks
and events as a complete, indexed MCAP (:mod:`ecp210.rig.telemetry.repair`)."""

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
from ecp210.rig.cli.output import print_json, say

_DROPPED = re.compile(r"(\d+) dropped")


def register(sub: argparse._SubParsersAction) -> None:
    from ecp210.rig.telemetry.export import FORMATS

    p = sub.add_parser("log", help="inspect an MCAP log")
    lsub = p.add_subparsers(dest="action", metavar="ACTION", required=True)
    info = lsub.add_parser("info", help="duration, ticks, seq gaps, faults, overruns, config")
    info.add_argument("log", metavar="RUN.mcap", help="an ecp210 MCAP log (truncated is fine)")
    info.add_argument("--json", action="store_true",
                      help="one JSON object instead of the text (SI units, timing in µs, the "
                           "whole config; null where the log has no answer)")
    info.set_defaults(func=_info)
    exp = lsub.add_parser("export", help="the ticks as CSV (header and units), Parquet or "
                          "MATLAB .mat (one variable per signal, the config)")
    exp.add_argument("log", metavar="RUN.mcap", help="an ecp210 MCAP log (truncated is fine)")
    exp.add_argument("--format", required=True, choices=FORMATS,
                     help="file format (parquet needs pyarrow: pip install 'ecp210[frames]')")
    exp.add_argument("--out", metavar="FILE", help="output file; default: RUN with the "
                     "format's suffix")
    exp.add_argument("--force", action="store_true", help="replace an existing output file")
    exp.add_argument("--excel", action="store_true", help="CSV for a spreadsheet: one header "
                     "row with the units (late_us [µs]) and a UTF-8 byte order mark")
    exp.set_defaults(func=_export)
    rep = lsub.add_parser("repair", help="a truncated or damaged log's recoverable ticks and "
                          "events as a complete, indexed MCAP (for Rerun, Foxglove, mcap)")
    rep.add_argument("log", metavar="RUN.mcap", help="an ecp210 MCAP log (truncated is fine)")
    rep.add_argument("--out", metavar="FILE", required=True, help="the repaired MCAP")
    rep.add_argument("--force", action="store_true", help="replace an existing output file")
    rep.set_defaults(func=_repair)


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
    log = _read(args.log)
    if args.json:
        print_json(info_data(log))
    else:
        print("\n".join(info_lines(log)))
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
    if args.excel and args.format != "csv":
        raise ConfigError(f"--excel: a CSV option; not for --format {args.format}")
    log = _read(args.log)
    export(log, args.format, out, excel=args.excel)
    say(args, f"exported {len(log)} ticks x {len(log.fields)} signals of {args.log} to {out}")
    return 0


def _repair(args: argparse.Namespace) -> int:
    from ecp210.rig.telemetry.repair import repair

    out = Path(args.out)
    if out.exists() and Path(args.log).exists() and os.path.samefile(out, args.log):
        raise ConfigError(f"--out {str(out)!r}: is the log itself; give another file")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        log = repair(args.log, out, overwrite=args.force)
    for w in caught:
        print(f"ecp210: warning: {w.message}", file=sys.stderr)
    say(args, f"repaired {args.log}: {len(log)} ticks and {len(log.events)} events written to "
        f"{out} (open it with Rerun: rerun mcap convert {out} --application-id ecp210 -o "
        f"{out.with_suffix('.rrd')})")
    return 0


def info_data(log: Any) -> dict[str, Any]:
    """What ``ecp210 log info`` reports about a :class:`~ecp210.rig.telemetry.reader.Log`, as
    data (``--json``): SI units, times in s, timing in µs, None where the log has no answer."""
    meta, cfg, ticks, n = log.meta, log.config, log.ticks, len(log)
    rate = float(cfg.get("loop", {}).get("rate", 0.0)) or _rate_from(ticks)
    period_us = 1e6 / rate if rate else float("nan")
    kinds = Counter(ev.kind for ev in log.events)
    out: dict[str, Any] = {
        "file": str(log.path), "size_bytes": log.path.stat().st_size,
        "truncated": bool(log.truncated), "version": meta.get("version"),
        "driver_url": meta.get("driver_url"), "controller": meta.get("controller"),
        "clock": meta.get("clock"),
        "damaged": [{"t_start": d.t_start, "t_end": d.t_end, "why": d.why}
                    for d in log.damaged],
        "rate": rate or None, "ticks": n, "seq": None, "t": None, "duration": log.duration,
        "seq_gaps": 0, "ticks_missing": 0, "out_of_order": 0,
        "faults": None, "overruns": None, "timing_us": {},
        "dropped": _dropped(log.events), "events": dict(sorted(kinds.items())),
        "config": cfg or None}
    if n:
        seq, t = ticks["seq"], ticks["t"]
        step = np.diff(seq)
        out |= {"seq": [int(seq[0]), int(seq[-1])], "t": [float(t[0]), float(t[-1])],
                "seq_gaps": int(np.sum(step != 1)),
                "ticks_missing": int(np.sum(step[step > 1] - 1)),
                "out_of_order": int(np.sum(step <= 0))}
    if n and "fault" in ticks:
        faulted = np.flatnonzero(ticks["fault"] != 0)
        out["faults"] = {
            "ticks": len(faulted), "events": kinds.get("fault", 0),
            "first_t": float(ticks["t"][faulted[0]]) if len(faulted) else None,
            "texts": [{"t": ev.t, "text": ev.text} for ev in log.events if ev.kind == "fault"]}
    if n and "late_us" in ticks:
        late = ticks["late_us"]
        out["overruns"] = {"ticks": int(np.sum(late > period_us)), "period_us": period_us,
                           "events": kinds.get("overrun", 0),
                           "late_us_p99": _pct(late, 99), "late_us_max": _pct(late, 100)}
    for name in ("compute_us", "read_us", "write_us"):
        if n and name in ticks:
            col = ticks[name]
            out["timing_us"][name] = {"p50": _pct(col, 50), "p99": _pct(col, 99),
                                      "max": _pct(col, 100)}
    return out


def info_lines(log: Any) -> list[str]:
    """The report of ``ecp210 log info`` for a :class:`~ecp210.rig.telemetry.reader.Log`
    (:func:`info_data` as text)."""
    d = info_data(log)
    lines = [f"file:        {d['file']} ({d['size_bytes'] / 1e6:.1f} MB"
             f"{', TRUNCATED' if d['truncated'] else ', DAMAGED' if d['damaged'] else ''}"
             f"{'' if d['truncated'] or d['damaged'] else ', complete'})",
             f"written by:  ecp210 {d['version'] or '?'}, driver {d['driver_url'] or '?'}, "
             f"controller {d['controller'] or '?'}, clock {d['clock'] or '?'}"]
    if d["damaged"]:
        ranges = ", ".join(f"t {x['t_start']:.3f}..{x['t_end']:.3f} s ({x['why']})"
                           for x in d["damaged"])
        lines.append(f"DAMAGED:     {len(d['damaged'])} chunks left out: {ranges}")
    if d["ticks"]:
        (s0, s1), (t0, t1) = d["seq"], d["t"]
        disorder = f", {d['out_of_order']} out of order" if d["out_of_order"] else ""
        lines += [f"ticks:       {d['ticks']}, seq {s0}..{s1}, t {t0:.3f}..{t1:.3f} s "
                  f"(duration {d['duration']:.3f} s at {d['rate'] or 0:g} Hz)",
                  f"seq gaps:    {d['seq_gaps']} ({d['ticks_missing']} ticks missing: skipped "
                  f"by the loop or dropped{disorder})"]
    else:
        lines.append("ticks:       0")
    if (f := d["faults"]) is not None:
        first = f", first at t = {f['first_t']:.3f} s" if f["first_t"] is not None else ""
        lines.append(f"faults:      {f['ticks']} ticks with fault set{first}, "
                     f"{f['events']} fault events")
        lines += [f"             {x['t']:.3f} s  {x['text']}" for x in f["texts"][:5]]
    if (o := d["overruns"]) is not None:
        lines.append(f"overruns:    {o['ticks']} ticks later than one period "
                     f"({o['period_us']:.0f} µs), {o['events']} overrun events; late_us p99 "
                     f"{_us(o['late_us_p99'])}, max {_us(o['late_us_max'])}")
    for name, p in d["timing_us"].items():
        lines.append(f"{name + ':':<12} p50 {_us(p['p50'])}, p99 {_us(p['p99'])}, "
                     f"max {_us(p['max'])}")
    lines.append(f"dropped:     {d['dropped']} tick records (telemetry buffer full)")
    lines.append("events:      " + (", ".join(f"{k} {v}" for k, v in d["events"].items())
                                    or "none"))
    lines += _live_lines(log.events)
    lines += _config_lines(log.config)
    return lines


def _us(value: float | None) -> str:
    return "n/a" if value is None else f"{value:.1f} µs"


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


def _pct(col: np.ndarray, q: float) -> float | None:
    col = col[np.isfinite(col)]
    return float(np.percentile(col, q)) if len(col) else None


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
