"""``ecp210 run``: the 1 kHz loop against a driver (default ``sim://``), logged to MCAP.

Exit codes: 0 ok, 1 fault (or driver error), 2 config error, 128 + N for a stop signal N
(130 SIGINT, 143 SIGTERM, 129 SIGHUP, 131 SIGQUIT; also during the start-up, before anything
moved: one line, and no log file left behind). Every
option is a key of the configuration and goes through ``Config.with_overrides`` (validated like
the file). ``--lockstep`` / ``--realtime`` override ``[loop] clock``; ``auto`` is lockstep for
``sim://`` and real time for every other driver. ``--control ADDR`` takes live changes while
the loop runs (``ecp210 set``, ``ecp210 get``; docs/live.md); only loopback unless
``--control-remote``; a TCP socket takes the run's token, printed at the start and written
(mode 0600) to FILE.mcap.token beside the log.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
from pathlib import Path
from typing import Any

from ecp210.control.registry import names as laws
from ecp210.errors import Ecp210Error
from ecp210.rig.cli.output import print_json, quiet
from ecp210.rig.config import Config, shipped
from ecp210.rig.signals import Interrupted, ignore_stops, pending


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("run", help="run the 1 kHz loop against a driver (default sim://)",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--config", default="paper", metavar="FILE",
                   help=f"TOML file or shipped name ({', '.join(shipped())}); default: paper")
    p.add_argument("--driver", metavar="URL", help="driver URL; default [driver] url (sim://)")
    p.add_argument("--controller", metavar="TYPE",
                   help=f"control law ([controller] type): {', '.join(laws())} or "
                        "python:package.module:Class")
    p.add_argument("--x2d", type=exact_float, metavar="METRES", help="cart-2 setpoint (m)")
    p.add_argument("--reference", metavar="PROFILE",
                   help="setpoint profile ([reference] profile), segments KIND:ARGS@SECONDS "
                        "separated by commas, e.g. '0.01@4,0.02@4,0.03@4' (steps), "
                        "'minjerk:0.02@1.5,hold@3', 'sine:0.002/0.5@8', 'ramp:0.03@2', "
                        "'chirp:0.002/0.2/2@10', 'csv:waypoints.csv'")
    p.add_argument("--repeat", type=int, metavar="N",
                   help="run the profile N times ([reference] repeat)")
    p.add_argument("--duration", type=exact_float, metavar="S",
                   help="run length (s; at least one period)")
    clock = p.add_mutually_exclusive_group()
    clock.add_argument("--lockstep", dest="clock", action="store_const", const="lockstep",
                       help="virtual time, as fast as the CPU allows (default for sim://)")
    clock.add_argument("--realtime", dest="clock", action="store_const", const="realtime",
                       help="host-paced absolute deadlines (default for every other driver)")
    p.add_argument("--out", metavar="FILE.mcap", help="MCAP log ([log] out; '' = none)")
    p.add_argument("--force", action="store_true",
                   help="replace an existing log file ([log] overwrite)")
    live = p.add_mutually_exclusive_group()
    live.add_argument("--live", action="store_true", help="stream to a spawned Rerun viewer")
    live.add_argument("--rerun-save", metavar="FILE.rrd", help="stream to a .rrd file")
    live.add_argument("--rerun-connect", metavar="ADDR",
                      help="stream to a Rerun server (rerun+http://host:port/proxy)")
    p.add_argument("--control", metavar="ADDR",
                   help="take live changes (ecp210 set/get, ecp210.connect) on this socket "
                        "while the loop runs: a Unix socket path or tcp://127.0.0.1:PORT "
                        "(docs/live.md)")
    p.add_argument("--control-remote", action="store_true",
                   help="let a tcp:// --control listen on a host that is not loopback (whoever "
                        "reaches it and has the run's token can change gains and the setpoint)")
    p.add_argument("--require-rt", action="store_true",
                   help="fail unless every real-time knob is applied")
    p.add_argument("--json", action="store_true",
                   help="print the summary as one JSON object (SI units, timing in µs, null "
                        "where undefined) instead of the text")
    p.set_defaults(func=main, clock=None)


def exact_float(text: str) -> float:
    """A finite number as written: one that a double cannot hold (``1e308 * 10``, or
    ``1e-1000``, which would become 0) is refused, not rounded."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"{text!r}: must be a finite number")
    if v == 0.0 and any(d in "123456789" for d in text.lower().partition("e")[0]):
        raise argparse.ArgumentTypeError(f"{text!r} is below the resolution of a double (it "
                                         "would be 0)")
    return v


def overrides(args: argparse.Namespace) -> dict[str, dict[str, Any]]:
    """The command-line options as config overrides (section -> keys)."""
    out: dict[str, dict[str, Any]] = {}

    def put(section: str, key: str, value: Any) -> None:
        if value is not None:
            out.setdefault(section, {})[key] = value

    put("driver", "url", args.driver)
    put("controller", "type", args.controller)
    put("controller", "x2d", args.x2d)
    put("reference", "profile", args.reference)
    put("reference", "repeat", args.repeat)
    put("loop", "duration", args.duration)
    put("loop", "clock", args.clock)
    put("loop", "require_rt", True if args.require_rt else None)
    put("log", "out", args.out)
    put("log", "overwrite", True if args.force else None)
    if args.live:
        put("log", "rerun", "spawn")
    if args.rerun_save:
        put("log", "rerun", "save")
        put("log", "rerun_addr", args.rerun_save)
    if args.rerun_connect:
        put("log", "rerun", "connect")
        put("log", "rerun_addr", args.rerun_connect)
    return out


SHORT_RUN = 5.0
"""The longest lockstep run (s) that runs its kernels uncompiled: numba's start-up and the
kernels' cache load cost a process ~0.6 s here, and an uncompiled paper tick ~0.07 ms more
than a compiled one, so a paper run breaks even at ~8 s (docs/benchmarks.md ## startup: the
2 s runs)."""


def kernel_mode(cfg: Config) -> str | None:
    """The ``ECP210_JIT`` (:mod:`ecp210.jit`) of this run when the environment names none:
    ``python`` for a lockstep SIL run of at most :data:`SHORT_RUN` (it answers sooner, with the
    same ticks); none (compiled, in the foreground) for a real-time SIL run, whose plant's
    steps would take most of each period uncompiled; else ``auto`` (compiled once the cache
    holds the kernels; a rig's first run on a cold cache never waits for a compilation)."""
    from ecp210.drivers import parse_option, split_url

    scheme, _, options = split_url(cfg.driver.url)
    if scheme != "sim":
        return "auto"
    lockstep = parse_option(cfg.driver.url, "lockstep", options.get("lockstep", "1"), bool)
    if cfg.loop.clock in ("auto", "lockstep") and lockstep:
        return "python" if cfg.loop.duration <= SHORT_RUN else "auto"
    return None


def main(args: argparse.Namespace) -> int:
    from ecp210.rig.config import load_config

    cfg = load_config(args.config).with_overrides(**overrides(args))  # refused before the
    # loop's imports; they import the kernels, as this process asks when it is `ecp210 run`
    # itself (an in-process caller's kernels stay as its environment says)
    mode = kernel_mode(cfg) if args.program and "ECP210_JIT" not in os.environ \
        and "ecp210.jit" not in sys.modules else None
    if mode is not None:
        os.environ["ECP210_JIT"] = mode
    try:
        from ecp210.rig.lab.progress import LiveStatus
        from ecp210.rig.remote.auth import token_path
        from ecp210.rig.remote.server import ControlServer
        from ecp210.rig.session import build
    finally:  # not this process's children's (the kernels' background compilation has it)
        if mode is not None:
            del os.environ["ECP210_JIT"]

    server = (ControlServer(args.control, allow_remote=args.control_remote,
                            token_file=token_path(cfg.log.out) if cfg.log.out else None)
              if args.control else None)  # listening (or refused) before the driver opens
    if server is not None and (line := server.announce()) is not None:
        print(line, file=sys.stderr, flush=True)
    log = Path(cfg.log.out) if cfg.log.out else None
    fresh = log is not None and not log.exists()
    try:
        session = build(cfg)
        changes = server.serve(session) if server is not None else None
        reference = session.reference
        result = session.run(live=None if quiet(args) else LiveStatus(), changes=changes)
    except (Interrupted, Ecp210Error) as exc:
        # a signal that landed in a C callback of the start-up (numba's compiler) could not
        # unwind it, and what it broke fails later: the signal is still the cause
        stopped = exc if isinstance(exc, Interrupted) else (
            Interrupted(signum) if (signum := pending()) else None)
        if stopped is None:
            raise
        if fresh and log is not None:  # before the loop started: the log of a run that never
            log.unlink(missing_ok=True)  # ran is ours
        raise stopped from None
    finally:
        if server is not None:
            server.close()
    ignore_stops()  # the run is over: a late signal (the second of two) must not cut the
    # summary short
    if args.json:
        print_json({**result.summary_data(), "log": cfg.log.out or None,
                    **({"control": server.summary()} if server is not None else {})})
    elif not quiet(args):
        print("\n".join(result.summary()))
        if cfg.reference.profile.strip() and reference is not None and len(result.data):
            from ecp210.rig.lab.metrics import segment_metrics

            for m in segment_metrics(result.ticks, reference.table()):
                print(m.describe())
        if server is not None:
            print(server.summary())
        if cfg.log.out:
            print(f"log: {cfg.log.out}")
    if result.exit_code:
        print(f"ecp210: {result.message}", file=sys.stderr)
    return result.exit_code
