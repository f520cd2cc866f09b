"""``ecp210 report RUN.mcap [RUN.mcap ...] [--out DIR] [--format png|pdf|svg] [--size WxH]``:
figures in the style of Figs. 5–10 and a metrics table, from the MCAP logs alone (SIL or the
real rig).

Several logs are overlaid in each figure and listed in one table, labelled by the controller
(and the ``--config`` file it ran with) found in each log (or ``--label``). Errors are taken
against the setpoint of each tick; a run whose setpoint changed (a profile, a live ``set``) is
measured per segment, and its segment edges and live changes are marked on every time axis.
The table is printed and saved as ``DIR/metrics.md`` (and ``metrics.json``).
"""

from __future__ import annotations

import argparse
import math

from ecp210.errors import ConfigError
from ecp210.rig.cli.output import say
from ecp210.rig.lab.figures import DPI, FORMATS


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("report", help="figures and metrics from MCAP logs",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("logs", nargs="+", metavar="RUN.mcap", help="MCAP logs of ecp210 runs")
    p.add_argument("--out", default="report", metavar="DIR",
                   help="directory for the figures and metrics.md (default: report)")
    p.add_argument("--label", action="append", default=[], metavar="TEXT",
                   help="name of a log in the figures and the table (once per log, in order)")
    p.add_argument("--title", default="", help="heading of metrics.md")
    p.add_argument("--format", default="png", choices=FORMATS,
                   help="figure file format (default png)")
    p.add_argument("--size", metavar="WxH", default=None,
                   help="figure size in inches, e.g. 8x5 (default: each figure's own)")
    p.add_argument("--dpi", type=int, default=DPI,
                   help=f"figure resolution (default {DPI}; png, and the images inside pdf/svg)")
    p.add_argument("--no-terms", dest="terms", action="store_false",
                   help="skip the per-run figures of the terms of u")
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    from ecp210.rig.lab.report import load_runs, write_report

    size = parse_size(args.size) if args.size else None
    runs = load_runs(args.logs, args.label)
    table, files = write_report(runs, args.out, dpi=args.dpi, terms=args.terms,
                                title=args.title, fmt=args.format, size=size)
    say(args, table)
    say(args, f"wrote {len(files)} files to {args.out}/")
    return 0


def parse_size(text: str) -> tuple[float, float]:
    """``WxH`` (inches) as (width, height); a ConfigError (one line) otherwise."""
    try:
        w, h = (float(v) for v in text.lower().split("x"))
    except ValueError:
        w = h = math.nan
    if not (0 < w < 100 and 0 < h < 100):
        raise ConfigError(f"--size {text!r}: expected WxH in inches, e.g. 8x5 (each between 0 "
                          "and 100)")
    return w, h
