"""``ecp210 get --control ADDR [KEY ...]``: the values a running loop runs with now.

Without keys, every live-settable key (docs/live.md); any ``section.key`` of the configuration
can be read. One ``KEY = VALUE`` line each (VALUE as JSON). Exit 1 when the run cannot be
reached, 2 for an unknown key.
"""

from __future__ import annotations

import argparse
import json
import sys

from ecp210.errors import ChangeRejected


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("get", help="read keys of a running loop (ecp210 run --control)",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--control", required=True, metavar="ADDR",
                   help="the run's control socket: a Unix socket path or tcp://127.0.0.1:PORT")
    p.add_argument("keys", nargs="*", metavar="KEY", help="e.g. controller.beta reference.x2d")
    p.add_argument("--timeout", type=float, default=5.0, metavar="S",
                   help="seconds to wait for the reply (default 5)")
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    from ecp210.rig.remote.client import connect

    try:
        with connect(args.control, timeout=args.timeout) as rig:
            values = rig.get(*args.keys)
    except ChangeRejected as exc:
        print(f"ecp210: rejected: {exc}", file=sys.stderr)
        return 2
    for k, v in values.items():
        print(f"{k} = {json.dumps(v)}")
    return 0
