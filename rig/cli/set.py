"""``ecp210 set --control ADDR KEY=VALUE ...``: change live keys of a running loop, at one tick.

Each VALUE is JSON (``0.5``, ``-1e-3``, ``[-8, -10, -12, -20, -25]``). The group is applied at
one tick boundary or not at all; the reply says at which tick, or why it was rejected (exit 2).
Exit 1 when the run cannot be reached. The live keys and the wire format: docs/live.md.
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from ecp210.errors import ChangeRejected
from ecp210.rig.cli.controlargs import add_control_arguments, connect_to


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("set", help="change live keys of a running loop (ecp210 run --control)",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_control_arguments(p)
    p.add_argument("assignments", nargs="+", metavar="KEY=VALUE",
                   help="e.g. controller.beta=0.5 reference.x2d=0.01")
    p.set_defaults(func=main)


def parse_assignments(items: list[str]) -> dict[str, Any]:
    """``["controller.beta=0.5", ...]`` as ``{"controller.beta": 0.5}``; ChangeRejected naming
    the item that is not ``KEY=JSON``."""
    out: dict[str, Any] = {}
    for item in items:
        key, sep, text = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise ChangeRejected(f"{item!r}: must be KEY=VALUE, e.g. controller.beta=0.5")
        try:
            value = json.loads(text)
        except ValueError:
            raise ChangeRejected(f"{item!r}: the value must be JSON: a number (0.5, -1e-3) "
                                 "or a list ([-8, -10])") from None
        if key in out:
            raise ChangeRejected(f"{key!r}: given twice")
        out[key] = value
    return out


def main(args: argparse.Namespace) -> int:
    try:
        change = parse_assignments(args.assignments)
        with connect_to(args) as rig:
            reply = rig.set(change)
    except ChangeRejected as exc:
        print(f"ecp210: rejected: {exc}", file=sys.stderr)
        return 2
    values = ", ".join(f"{k} = {json.dumps(v)}" for k, v in reply["values"].items())
    if reply.get("applied"):
        print(f"accepted, applied at tick {reply['tick']} (t = {reply['t']:.3f} s): {values}")
    else:
        print(f"accepted: {values}; {reply.get('note', 'queued')}")
    return 0
