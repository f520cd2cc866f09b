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
from ecp210.rig.cli.controlargs import add_control_arguments, connect_to


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("get", help="read keys of a running loop (ecp210 run --control)",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_control_arguments(p)
    p.add_argument("keys", nargs="*", metavar="KEY", help="e.g. controller.beta reference.x2d")
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    try:
        with connect_to(args) as rig:
            values = rig.get(*args.keys)
    except ChangeRejected as exc:
        print(f"ecp210: rejected: {exc}", file=sys.stderr)
        return 2
    for k, v in values.items():
        print(f"{k} = {json.dumps(v)}")
    return 0
