"""``ecp210 identify``: identify m1, m2, k, σ01, σ02, Fc1, Fc2, the backlash gap c (and the
force scale) from an experiment's log, and write them as a ``[model]`` section.

Live (default): runs the designed excitation (a square-wave reference for cart 1 under a
gentle PD plus a pseudo-random force; ``docs/identification.md``) on ``--driver`` (default
``[driver] url`` of ``--config``: the SIL plant), logs it (``--save``), then fits. From logs:
``--from LOG.mcap ...`` fits existing logs (any run that kept both carts moving), with
``--added-mass DM1,DM2`` (kg, once per log, in order) for logs taken with known masses added
to the carts; such a log makes the force scale identifiable (estimated unless ``--scale`` is
given; otherwise the scale is 1: the driver's calibration).

The fit reads the logged positions, force written and tick times only, never ``[plant]``.
Exit codes: 0 ok, 1 the experiment faulted (the log has the event), 2 bad input (config,
options, a log without the signals or without enough motion), 130/143 signals.
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
import tomllib
from pathlib import Path
from typing import Any

from ecp210.errors import ConfigError


def register(sub: argparse._SubParsersAction) -> None:
    from ecp210.rig.lab.excitation import ExcitationSettings

    p = sub.add_parser("identify", help="system identification: fit [model] from an experiment",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--config", default="paper", metavar="FILE",
                   help="TOML file or shipped name: driver, [safety] window, (SIL) [plant]; "
                        "also the base of --out")
    p.add_argument("--driver", metavar="URL", help="driver URL; default [driver] url (sim://)")
    p.add_argument("--from", dest="logs", nargs="+", default=[], metavar="LOG.mcap",
                   help="fit these logs instead of running the experiment")
    p.add_argument("--added-mass", action="append", default=[], metavar="DM1,DM2",
                   help="kg added to cart 1 and cart 2 in the matching --from log")
    p.add_argument("--scale", type=float, metavar="G",
                   help="force scale, applied N per commanded N (default 1, or estimated when "
                        "a log has an added mass)")
    p.add_argument("--save", default="", metavar="LOG.mcap",
                   help="keep the experiment's log here (default: a temporary file)")
    p.add_argument("--out", default="identified.toml", metavar="FILE.toml",
                   help="--config with the identified [model] (default identified.toml)")
    p.add_argument("--plant", action="store_true",
                   help="also write the identified values as [plant] (a SIL twin of the rig)")
    p.add_argument("--force", action="store_true", help="replace existing --save / --out files")
    p.add_argument("--bootstrap", type=int, default=200, metavar="N",
                   help="bootstrap replicates for the intervals (default 200)")
    p.add_argument("--window", type=float, default=0.1, metavar="S",
                   help="length of the derivative kernel (default 0.1 s)")
    exp = p.add_argument_group("experiment (live only)")
    for f in ExcitationSettings.__dataclass_fields__.values():
        unit = f" ({f.metadata['unit']})" if f.metadata.get("unit") else ""
        exp.add_argument(f"--{f.name}", type=type(f.default), metavar="X",
                         help=f"{f.metadata['doc']}{unit}; default {f.default:g}")
    p.set_defaults(func=main)


def added_masses(specs: list[str], n: int) -> list[tuple[float, float]]:
    """``DM1,DM2`` per log (kg, >= 0); none given: no masses added."""
    if not specs:
        return [(0.0, 0.0)] * n
    if len(specs) != n:
        raise ConfigError(f"--added-mass given {len(specs)} times for {n} --from logs; give it "
                          "once per log, in order")
    out = []
    for spec in specs:
        try:
            dm1, dm2 = (float(x) for x in spec.split(","))
        except ValueError:
            raise ConfigError(f"--added-mass {spec!r}: expected DM1,DM2 in kg, e.g. 0.5,0"
                              ) from None
        if not (math.isfinite(dm1) and math.isfinite(dm2) and dm1 >= 0 and dm2 >= 0):
            raise ConfigError(f"--added-mass {spec!r}: masses must be finite and >= 0 kg")
        out.append((dm1, dm2))
    return out


def model_toml(fit: Any, base: Any, plant: bool, source: str) -> str:
    """The TOML written to ``--out``: the fit table as comments, then the configuration
    ``base`` with the identified ``[model]`` (and ``[plant]`` mechanics), checked by the
    configuration loader before it is written."""
    from ecp210.rig.config import config_from_dict, dump_config

    mech = fit.mechanics().to_dict()
    cfg = base.with_overrides(model=mech, **({"plant": mech} if plant else {}))
    text = "\n".join([f"# ecp210 identify from {source}",
                      *(f"# {line}" for line in fit.lines()),
                      "# [model]" + (" and [plant]" if plant else "") + " identified; every "
                      "other section is the --config the fit was run with", "",
                      dump_config(cfg)])
    config_from_dict(tomllib.loads(text), "identified")
    return text


def _progress(done: int, total: int) -> None:
    """The bootstrap's progress on stderr: redrawn on a terminal, its end line otherwise."""
    if sys.stderr.isatty() and done % max(1, total // 20) == 0 and done < total:
        print(f"\rbootstrap {done}/{total}", end="", file=sys.stderr, flush=True)
    elif done == total:
        print(f"\rbootstrap {done}/{total} done", file=sys.stderr, flush=True)


def main(args: argparse.Namespace) -> int:
    from ecp210.rig.config import load_config
    from ecp210.rig.lab.excitation import ExcitationSettings, run_experiment
    from ecp210.rig.lab.identify import fit, record_from_log
    from ecp210.rig.lab.progress import LiveStatus
    from ecp210.rig.telemetry.reader import read_log

    out = Path(args.out)
    if out.exists() and not args.force:
        raise ConfigError(f"--out {args.out!r} exists; give --force to replace it")
    if args.bootstrap < 0:
        raise ConfigError(f"--bootstrap {args.bootstrap}: must be >= 0")
    if not (math.isfinite(args.window) and 0.005 <= args.window <= 1.0):
        raise ConfigError(f"--window {args.window!r}: must be in [0.005, 1] s")
    names = ExcitationSettings.__dataclass_fields__
    given = {n: getattr(args, n) for n in names if getattr(args, n) is not None}
    tmp = None
    cfg = load_config(args.config)
    if args.driver:
        cfg = cfg.with_overrides(driver={"url": args.driver})
    if args.logs:
        if given:
            raise ConfigError(f"--{next(iter(given))} sets the live experiment; not with --from")
        paths = list(args.logs)
        masses = added_masses(args.added_mass, len(paths))
    else:
        if args.added_mass:
            raise ConfigError("--added-mass describes --from logs; load the masses, run "
                              "once per loading with --save, then fit with --from")
        exc = ExcitationSettings(**given)
        exc.check(cfg.safety)
        if args.save:
            path = args.save
        else:
            tmp = tempfile.TemporaryDirectory(prefix="ecp210-identify-")
            path = str(Path(tmp.name) / "identify.mcap")
        print(f"identification experiment: {exc.duration:g} s on {cfg.driver.url} "
              f"(±{exc.amplitude * 1e3:g} mm square wave every {exc.period:g} s, "
              f"±{exc.dither:g} N PRBS)", file=sys.stderr)
        result = run_experiment(cfg, exc, path, live=LiveStatus(), overwrite=args.force)
        # the summary's setpoint line is about [controller] x2d, which this run does not use
        print("\n".join(ln for ln in result.summary() if not ln.startswith("x2d")))
        if result.exit_code:
            print(f"ecp210: {result.message}", file=sys.stderr)
            return int(result.exit_code)
        paths, masses = [path], [(0.0, 0.0)]
    try:
        records = [record_from_log(read_log(p), *m) for p, m in zip(paths, masses, strict=True)]
        scale = args.scale if args.scale is not None else (
            None if any(dm1 or dm2 for dm1, dm2 in masses) else 1.0)
        result_fit = fit(records, scale=scale, window=args.window, bootstrap=args.bootstrap,
                         progress=_progress if args.bootstrap else None)
    finally:
        if tmp is not None:
            tmp.cleanup()
    print("\n".join(result_fit.lines()))
    mech = result_fit.mechanics()
    before = cfg.model.to_dict()
    print("against the --config [model]: " + ", ".join(
        f"{k} {before[k]:g} -> {v:.4g}" + (f" ({100 * (v / before[k] - 1):+.0f} %)"
                                           if before[k] else "")
        for k, v in mech.to_dict().items()))
    text = model_toml(result_fit, cfg, args.plant, ", ".join(args.logs) or
                      (args.save or "a live experiment"))
    out.write_text(text, encoding="utf-8")
    print(f"wrote {out} ([model]{' and [plant]' if args.plant else ''}); use it: "
          f"ecp210 run --config {out}")
    return 0
