"""What every command shares: the global ``--quiet`` / ``--verbose``, help texts as plain text,
one JSON object on stdout (``--json``) and shell completion.

:func:`finish` is applied by :mod:`ecp210.rig.cli.main` to the whole parser once the commands
are registered, so a command module only adds its own options: ``-q`` / ``-v`` are accepted
before the command and after it (``ecp210 -q run``, ``ecp210 run -q``), and docstrings used as
descriptions lose their reST markup (argparse prints help as plain text).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import re
import sys
from collections.abc import Iterator, Mapping
from typing import Any

_ROLE = re.compile(r":(?:class|mod|func|meth|attr|data|exc|obj|ref):`(~?)([^`]+)`")
_LITERAL = re.compile(r"``([^`]+)``|`([^`]+)`")


def plain(text: str | None) -> str | None:
    """reST markup out of a help text: ``` ``x`` ``` and `` `x` `` -> x, ``:class:`~a.B` `` -> B
    (``:class:`a.B` `` -> a.B)."""
    if not text or text is argparse.SUPPRESS:
        return text
    text = _ROLE.sub(lambda m: m[2].rsplit(".", 1)[-1] if m[1] else m[2], text)
    return _LITERAL.sub(lambda m: m[1] or m[2], text)


def parsers(parser: argparse.ArgumentParser) -> Iterator[argparse.ArgumentParser]:
    """``parser`` and every sub-parser registered under it, depth first."""
    yield parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for pseudo in action._choices_actions:
                pseudo.help = plain(pseudo.help)
            for sub in dict.fromkeys(action.choices.values()):  # aliases once
                yield from parsers(sub)


def add_verbosity(parser: argparse.ArgumentParser, default: Any) -> None:
    """``-q/--quiet`` and ``-v/--verbose`` on ``parser`` (``default``: their value when not
    given; sub-parsers use SUPPRESS so they do not reset what was given before the command)."""
    g = parser.add_mutually_exclusive_group()
    g.add_argument("-q", "--quiet", action="store_true", default=default,
                   help="print nothing but errors, warnings and what was asked for (--json)")
    g.add_argument("-v", "--verbose", action="store_true", default=default,
                   help="more detail: ecp210's log messages, a traceback with an error")


def finish(parser: argparse.ArgumentParser) -> None:
    """Plain-text help everywhere and ``-q``/``-v`` on every (sub-)parser that has a command
    (a parser registered only for the list of commands is left alone)."""
    for p in parsers(parser):
        p.description = plain(p.description)
        p.epilog = plain(p.epilog)
        for action in p._actions:
            action.help = plain(action.help)
        if p is not parser and p.add_help:
            with contextlib.suppress(argparse.ArgumentError):  # the command has its own -q/-v
                add_verbosity(p, argparse.SUPPRESS)


def quiet(args: argparse.Namespace) -> bool:
    """``--quiet`` was given (before or after the command)."""
    return bool(getattr(args, "quiet", False))


def verbose(args: argparse.Namespace) -> bool:
    """``--verbose`` was given (before or after the command)."""
    return bool(getattr(args, "verbose", False))


def say(args: argparse.Namespace, text: str) -> None:
    """``text`` on stdout unless ``--quiet``: a command's report of what it did."""
    if not quiet(args):
        print(text)


def jsonable(value: Any) -> Any:
    """``value`` as plain JSON types: numpy scalars and arrays as numbers and lists, non-finite
    floats as null (JSON has no NaN), tuples as lists, dataclass-like objects by ``to_dict``."""
    import numpy as np  # here: the parser (``ecp210 --version``, ``--help``) does not load it

    if isinstance(value, Mapping):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple, np.ndarray)):
        return [jsonable(v) for v in value]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if hasattr(value, "to_dict"):
        return jsonable(value.to_dict())
    if value is None or isinstance(value, (bool, int, str)):
        return value
    return str(value)


def print_json(value: Any) -> None:
    """One JSON object on one line of stdout (machine-readable, strict JSON)."""
    sys.stdout.write(json.dumps(jsonable(value), allow_nan=False, ensure_ascii=False) + "\n")
    sys.stdout.flush()
