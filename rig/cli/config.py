"""``ecp210 config show [FILE]``: print the effective configuration as TOML."""

from __future__ import annotations

import argparse

from ecp210.rig.config import dump_config, load_config, shipped


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("config", help="show the effective configuration")
    csub = p.add_subparsers(dest="action", metavar="ACTION", required=True)
    show = csub.add_parser("show", help="print every key with its effective value and unit")
    show.add_argument("file", nargs="?", default=None,
                      help=f"TOML file or shipped name ({', '.join(shipped())}); "
                      "default: the paper's")
    show.set_defaults(func=_show)


def _show(args: argparse.Namespace) -> int:
    print(dump_config(load_config(args.file), units=True), end="")
    return 0
