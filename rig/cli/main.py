"""The ``ecp210`` command line: one module per sub-command, imported on demand.

Each command module defines ``register(subparsers)`` that adds its parser and sets
``func(args) -> int``. Errors of the ecp210 family end the program with one line on stderr.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from ecp210 import __version__
from ecp210.errors import ConfigError, Ecp210Error

COMMANDS: dict[str, tuple[str, str]] = {
    "config": ("ecp210.rig.cli.config", "show the effective configuration"),
    "synth": ("ecp210.rig.cli.synth", "H∞ synthesis (41), observer (47) and sliding conditions"),
    "run": ("ecp210.rig.cli.run", "run the 1 kHz loop against a driver (default sim://)"),
    "replay": ("ecp210.rig.cli.replay", "send an MCAP log to Rerun"),
    "log": ("ecp210.rig.cli.log", "inspect an MCAP log"),
    "report": ("ecp210.rig.cli.report", "figures and metrics from MCAP logs"),
    "experiment": ("ecp210.rig.cli.experiment", "the paper's experiments and robustness sweep"),
    "emulate": ("ecp210.rig.cli.emulate", "serve the SIL plant behind the serial/CAN protocol"),
    "rig": ("ecp210.rig.cli.rig", "bring-up checks of a real rig"),
    "identify": ("ecp210.rig.cli.identify", "system identification: fit [model] from an "
                 "experiment"),
}


def build_parser(command: str | None) -> argparse.ArgumentParser:
    """The parser with every command listed and, when given, ``command`` fully registered."""
    parser = argparse.ArgumentParser(
        prog="ecp210",
        description="Sliding-mode + H∞ control stack for the ECP Model 210 rectilinear rig.",
    )
    parser.add_argument("--version", action="version",
                        version=f"ecp210 {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name, (module, help_) in COMMANDS.items():
        if name == command:
            importlib.import_module(module).register(sub)
        else:
            sub.add_parser(name, help=help_, add_help=False)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the console script; returns the process exit code."""
    args_list = list(sys.argv[1:] if argv is None else argv)
    command = next((a for a in args_list if not a.startswith("-")), None)
    parser = build_parser(command if command in COMMANDS else None)
    args = parser.parse_args(args_list)
    try:
        return int(args.func(args) or 0)
    except ConfigError as exc:
        print(f"ecp210: config error: {exc}", file=sys.stderr)
        return 2
    except Ecp210Error as exc:
        print(f"ecp210: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:  # e.g. `ecp210 synth | head`: the reader left, not an error of ours
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
