"""``ecp210 tune``: CMA-ES over the knobs of the law it starts from (the sliding-mode family:
β, δ0, α, p, observer gains, the H∞ gains K1/K2 of P, ki3 and its zone; the PID family's
gains; place's poles; lqr's weights: ``Law.knobs`` of the controller registry) against the
worst case over the sweep's grid of plants.

The start runs as its file is written: its ``[plant]`` is the grid's base (the axes applied on
top), its ``[model]`` the controller's, its ``[reference]`` profile followed in every scenario
(per-run path). The best configuration so far is written to ``--out`` (the sections the start
writes, with the knobs changed, like configs/robust.toml, with the seed, budget, objective
and grid in its header), so
``ecp210 run --config OUT`` and ``ecp210 experiment sweep --config OUT`` take it. A checkpoint
(``OUT.ckpt``) is written after every generation: after an interruption, the same command with
``--resume`` continues where it stopped (``--budget`` may be raised). Search space, objective
and penalties: docs/report.md, "Tuning".

Racing (default; ``--no-race`` turns it off): each generation's candidates run first on the
grid's corners (``--race-first`` scenarios, default 16: the corners of the default grid), then
on twice as many (the corners and a seeded random subset), and so on to the whole grid; after
each round only the better half whose objective so far (a lower bound of the grid's) is below
the best so far goes on. The best is always a candidate that ran every scenario of the grid.
"""

from __future__ import annotations

import argparse
import shlex
import sys

from ecp210.rig.cli.gridargs import add_grid_options, grid_of


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("tune", help="search controller settings for the worst case over a grid",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--budget", type=int, default=200, metavar="N",
                   help="candidate evaluations, the start included (default 200)")
    p.add_argument("--start", default="robust", metavar="FILE",
                   help="where the search starts and what it leaves alone: a variant name "
                        "(robust, pd1, lqr, ...) or a TOML file; the knobs searched are its "
                        "law's (default: robust)")
    p.add_argument("--seed", type=int, default=1, help="CMA-ES seed, >= 1 (default 1)")
    p.add_argument("--sigma", type=float, default=0.1,
                   help="initial step in normalised coordinates (default 0.1)")
    p.add_argument("--popsize", type=int, default=0,
                   help="candidates per generation (default: cma's, 11 for the 13 settings)")
    add_grid_options(p)
    p.add_argument("--duration", type=float, default=10.0, metavar="S",
                   help="length of each scenario (default 10 s)")
    p.add_argument("--u-max", type=float, default=5.0, metavar="N",
                   help="peak force bound of the objective (default 5 N)")
    p.add_argument("--chattering", type=float, default=500.0, metavar="N/S",
                   help="chattering bound of the objective (default 500 N/s)")
    p.add_argument("--max-error", type=float, default=None, metavar="M",
                   help="steady-error bound of every scenario (default 0.0005 m, the settling "
                        "band; smaller asks for a margin inside it)")
    p.add_argument("--no-race", dest="race", action="store_false",
                   help="run every candidate on the whole grid (default: racing, above)")
    p.add_argument("--race-first", type=int, default=16, metavar="N",
                   help="scenarios of racing's first round: the grid's corners, then a seeded "
                        "random subset if N is more (default 16, the default grid's corners)")
    p.add_argument("--out", default="runs/tune/tuned.toml", metavar="FILE",
                   help="best configuration so far (default runs/tune/tuned.toml)")
    p.add_argument("--checkpoint", default="", metavar="FILE",
                   help="checkpoint file (default: OUT.ckpt)")
    p.add_argument("--resume", action="store_true",
                   help="continue the search of the checkpoint (same options; --budget may grow)")
    p.add_argument("--jobs", type=int, default=2,
                   help="threads (kernel) or worker processes (runs), default 2")
    p.add_argument("--block", type=int, default=125, help="scenarios per block (default 125)")
    p.add_argument("--backend", choices=("kernel", "runs"), default="",
                   help="how a block is computed (default: the sweep's)")
    p.add_argument("--cluster", default="", metavar="SPEC",
                   help="evaluate on Dask: local[:N] or tcp://HOST:8786 (docs/cluster.md)")
    p.set_defaults(func=_tune)


def _tune(args: argparse.Namespace) -> int:
    from ecp210.rig.lab.sweep import default_backend, local_executor
    from ecp210.rig.lab.tune import Objective, Setup, base_config, stopped, tune

    setup = Setup(start=args.start, grid=grid_of(args), duration=args.duration,
                  seed=args.seed, sigma=args.sigma, popsize=args.popsize, backend=args.backend,
                  block=args.block, race=args.race, race_first=args.race_first,
                  objective=Objective(**({} if args.max_error is None
                                         else {"max_error": args.max_error}),
                                      u_max=args.u_max, chattering=args.chattering))
    setup.check()
    local = local_executor(args.backend or default_backend(base_config(setup)), args.jobs)
    if args.cluster:
        from ecp210.rig.lab.cluster import connect, parse_cluster

        parse_cluster(args.cluster)
    command = "ecp210 " + shlex.join(sys.argv[1:]) if sys.argv[1:2] == ["tune"] else ""
    try:
        with connect(args.cluster) if args.cluster else local as ex:
            state = tune(setup, args.budget, args.out, executor=ex,
                         checkpoint=args.checkpoint or None, resume=args.resume,
                         command=command)
    except KeyboardInterrupt:
        print(f"\ninterrupted; the same command with --resume continues from the last "
              f"generation (best so far in {args.out})", file=sys.stderr)
        raise
    s, s0 = state.best.score, state.start_score
    print(f"start:  f = {s0['f']:.4g}, worst settle {s0['worst_settle']:.4g} s, "
          f"{s0['failed']}/{s0['scenarios']} failed")
    print(f"best:   f = {s['f']:.4g}, worst settle {s['worst_settle']:.4g} s, "
          f"{s['failed']}/{s['scenarios']} failed, peak |u| {s['u_max']:.3g} N, chattering "
          f"{s['chattering']:.4g} N/s ({state.evals} evaluations, {state.generation} "
          f"generations)")
    for name, v in state.best.settings.items():
        print(f"  {name:10s} {v:.6g}")
    if why := stopped(state, args.budget):
        print(f"ended at {state.evals} of {args.budget} evaluations: {why}")
    print(f"written: {args.out}")
    return 0
