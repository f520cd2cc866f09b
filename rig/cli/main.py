# PYTHON_ARGCOMPLETE_OK
"""The ``ecp210`` command line: one module per sub-command, imported on demand.

Each command module defines ``register(subparsers)`` that adds its parser and sets
``func(args) -> int``. Errors of the ecp210 family end the program with one line on stderr
(``--verbose``: with the traceback). ``-q``/``-v``, plain-text help and shell completion
(argcomplete, ``ecp210[completion]``) are added to every command by :mod:`.output`.
"""

from __future__ import annotations

import argparse
import atexit
import contextlib
import importlib
import logging
import os
import shlex
import sys
import threading
import traceback
from collections.abc import Sequence

from ecp210.rig import signals

COMMANDS: dict[str, tuple[str, str]] = {
    "config": ("ecp210.rig.cli.config", "show the configuration, its JSON Schema and reference"),
    "synth": ("ecp210.rig.cli.synth", "H∞ synthesis (41), observer (47) and sliding conditions"),
    "run": ("ecp210.rig.cli.run", "run the 1 kHz loop against a driver (default sim://)"),
    "set": ("ecp210.rig.cli.set", "change live keys of a running loop (run --control)"),
    "get": ("ecp210.rig.cli.get", "read keys of a running loop (run --control)"),
    "replay": ("ecp210.rig.cli.replay", "send an MCAP log to Rerun"),
    "log": ("ecp210.rig.cli.log", "inspect an MCAP log"),
    "report": ("ecp210.rig.cli.report", "figures and metrics from MCAP logs"),
    "experiment": ("ecp210.rig.cli.experiment", "the paper's experiments and robustness sweep"),
    "tune": ("ecp210.rig.cli.tune", "search controller settings for a worst case over a grid"),
    "emulate": ("ecp210.rig.cli.emulate", "serve the SIL plant behind the serial/CAN protocol"),
    "rig": ("ecp210.rig.cli.rig", "bring-up checks of a real rig"),
    "identify": ("ecp210.rig.cli.identify", "system identification: fit [model] from an "
                 "experiment"),
}


def build_parser(command: str | None) -> argparse.ArgumentParser:
    """The parser with every command listed and, when given, ``command`` fully registered."""
    from ecp210 import __version__
    from ecp210.rig.cli import output

    parser = argparse.ArgumentParser(
        prog="ecp210",
        description="Sliding-mode + H∞ control stack for the ECP Model 210 rectilinear rig.",
    )
    parser.add_argument("--version", action="version",
                        version=f"ecp210 {__version__}")
    output.add_verbosity(parser, False)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name, (module, help_) in COMMANDS.items():
        if name == command:
            importlib.import_module(module).register(sub)
        else:
            sub.add_parser(name, help=help_, add_help=False)
    output.finish(parser)
    return parser


def _complete(parser: argparse.ArgumentParser) -> None:
    """Answer the shell's completion request, if this is one (argcomplete; exits)."""
    try:
        import argcomplete
    except ImportError:  # only its shell hook asks, and that comes with it
        return
    argcomplete.autocomplete(parser)


def _command(words: list[str]) -> str | None:
    """The command named in ``words`` (the first word not an option), if it is one."""
    name = next((a for a in words if not a.startswith("-")), None)
    return name if name in COMMANDS else None


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the console script; returns the process exit code (the program ``ecp210
    run`` itself ends in :func:`_end` instead)."""
    args_list = list(sys.argv[1:] if argv is None else argv)
    command = _command(args_list)
    program = command == "run" and argv is None  # not a caller's in-process run
    if program:
        signals.guard_startup()  # before the heavy imports: a signal gets one line, 128 + N
    try:
        code = _main(args_list, command, program)
    except signals.Interrupted as exc:
        print(f"ecp210: {exc}", file=sys.stderr)
        code = exc.exit_code
    if program:
        _end(code)
    return code


def _end(code: int) -> None:
    """End the process now with exit status ``code``: the exit handlers run (``atexit``: logging,
    coverage, numba's own) and the output is flushed, but the interpreter's teardown of every
    module and object is skipped -- with numba's kernels loaded it takes 0.2 s here on a quiet
    machine (0.5 s and more under load), of a 10 s lockstep run's 1.5 s whole process
    (docs/benchmarks.md, ``## startup``). The run's log is closed by then. A thread still
    running, or output that cannot be flushed (a closed pipe): returns, and the interpreter
    exits as usual."""
    main_thread = threading.main_thread()
    if any(t.is_alive() and not t.daemon and t is not main_thread
           for t in threading.enumerate()):
        return
    try:
        sys.stdout.flush()
        sys.stderr.flush()
    except (OSError, ValueError):
        return
    atexit._run_exitfuncs()
    with contextlib.suppress(OSError, ValueError):  # what the handlers printed
        sys.stdout.flush()
        sys.stderr.flush()
    os._exit(code)


def _main(args_list: list[str], command: str | None, program: bool) -> int:
    from ecp210.errors import ConfigError, Ecp210Error
    from ecp210.rig.cli import output

    if "_ARGCOMPLETE" in os.environ:  # the shell completes a partial line: register its command
        line = os.environ.get("COMP_LINE", "")[:int(os.environ.get("COMP_POINT", "0") or 0)]
        skip = int(os.environ["_ARGCOMPLETE"] or 1)  # words before the arguments (the program)
        try:
            words = shlex.split(line)[skip:]
        except ValueError:  # an open quote
            words = line.split()[skip:]
        _complete(build_parser(_command(words[:-1] if line[-1:] != " " else words)))
    parser = build_parser(command)
    args = parser.parse_args(args_list)
    args.program = program  # this process is `ecp210 run` itself (run.py: its kernels)
    if output.verbose(args):  # ecp210's own messages (not every library's debug output)
        handler = logging.StreamHandler()
        handler.setFormatter(logging.Formatter("%(name)s: %(levelname)s: %(message)s"))
        logging.getLogger("ecp210").addHandler(handler)
        logging.getLogger("ecp210").setLevel(logging.DEBUG)
    try:
        return int(args.func(args) or 0)
    except ConfigError as exc:
        _trace(args)
        print(f"ecp210: config error: {exc}", file=sys.stderr)
        return 2
    except Ecp210Error as exc:
        _trace(args)
        print(f"ecp210: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:  # e.g. `ecp210 synth | head`: the reader left, not an error of ours
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141


def _trace(args: argparse.Namespace) -> None:
    """The traceback of the error being handled, with ``--verbose``."""
    from ecp210.rig.cli import output

    if output.verbose(args):
        traceback.print_exc(file=sys.stderr)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
