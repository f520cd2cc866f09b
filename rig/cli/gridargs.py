"""The scenario-grid options shared by ``ecp210 experiment sweep`` and ``ecp210 tune``:
``--grid FILE`` (its ``[sweep]`` section), ``--n NK NFC NW NM`` and ``--axis NAME=LO:HI:N``."""

from __future__ import annotations

import argparse
from typing import Any

from ecp210.errors import ConfigError


def add_grid_options(p: argparse.ArgumentParser) -> None:
    """Add ``--n``, ``--grid`` and ``--axis`` to ``p``."""
    from ecp210.rig.settings import SweepSettings  # light: the parser is built on every call

    p.add_argument("--n", type=int, nargs=4, default=None, metavar=("NK", "NFC", "NW", "NM"),
                   help="points on the k, Fc factor, w1 amplitude and m2 factor axes "
                        "(default 10 5 4 5 = 1000 scenarios)")
    p.add_argument("--grid", default="", metavar="FILE",
                   help="a TOML file whose [sweep] section gives the grid (default: 10 k x 5 "
                        "Fc factors x 4 w1 amplitudes x 5 m2 factors)")
    axes = ", ".join(SweepSettings.__dataclass_fields__)
    p.add_argument("--axis", action="append", default=[], metavar="NAME=LO:HI:N",
                   help=f"set one axis of the grid ({axes}; delay: the actuation delay in s, "
                        "x2d: the setpoint in m; N points over [LO, HI]), or NAME=off to drop "
                        "it; repeatable")


def grid_of(args: argparse.Namespace) -> Any:
    """The grid of ``--grid`` FILE's ``[sweep]`` (or the default one), then ``--n`` (points
    of k, fc, w1, m2) and each ``--axis``; validated like a ``[sweep]`` section."""
    from ecp210.rig.config import Config, load_config
    from ecp210.rig.lab.sweep import AXES, Grid

    spec = load_config(args.grid).sweep if args.grid else Config().sweep
    changes: dict[str, Any] = {}
    if args.n:
        if any(n < 1 for n in args.n):
            raise ConfigError(f"--n {' '.join(map(str, args.n))}: give 4 positive integers "
                              f"(points of {', '.join(AXES)})")
        changes = {a: (*getattr(spec, a)[:2], n) if getattr(spec, a) else ()
                   for a, n in zip(AXES, args.n, strict=True)}
    for item in args.axis:
        name, _, value = item.partition("=")
        try:
            changes[name] = () if value == "off" else tuple(
                float(x) if i < 2 else int(x) for i, x in enumerate(value.split(":", 2)))
        except ValueError:
            raise ConfigError(f"--axis {item!r}: expected NAME=LO:HI:N (N a whole number) or "
                              f"NAME=off") from None
        if name not in spec.__dataclass_fields__:
            raise ConfigError(f"--axis {item!r}: unknown axis {name!r}; allowed: "
                              f"{', '.join(spec.__dataclass_fields__)}")
    try:
        spec = spec.replace(**changes)
    except ConfigError as exc:
        raise ConfigError(f"[sweep]: {exc}") from None
    return Grid.from_settings(spec)
