"""``ecp210 experiment paper|compare|sweep``: the experiment set of §6, the comparison of the
classical controllers and the robustness map, in SIL.

``paper``: nominal (configs/paper.toml), perturbation (48) (configs/w1.toml) and the 105 N/m
plant with the 375 N/m model (configs/k105.toml), each with the controllers smc-hinf (printed
P), smc-hinf (synthesized P), hinf, pi and robust (configs/robust.toml); lockstep, one MCAP log
per run in DIR, figures per experiment in DIR/<experiment>/, the table in DIR/metrics.md.

``compare``: the same experiments and ``push`` (configs/push.toml: at 5 s a [plant.w2] pulse
pushes the settled cart 2 about 10 mm past x2d) with the paper's law (printed P), the PI
baseline and the classical controllers pd1, pid1, pd2, place, lqr (Kalman filter) and
lqr-observer (Luenberger); table (settling, steady error, overshoot, peak force, chattering,
actuator work) in DIR/metrics.md, overlay figures per experiment in DIR/<experiment>/.

``sweep``: every controller over a grid of plants (spring k, Coulomb levels, w1 amplitude,
m2; or any ``[sweep]`` axis, the actuation delay and the setpoint x2d among them) with the
model fixed at Table 1, batched, in local processes or on Dask (``--cluster``,
docs/cluster.md); heat maps DIR/sweep-<controller>.png, metrics DIR/sweep-<controller>.npz,
summary DIR/sweep.md. The summary lists every controller swept into DIR over the same grid and
duration (so controllers can be swept one at a time).

``--docs FILE`` also rewrites the generated tables of FILE (between ``<!-- begin NAME -->``
and ``<!-- end NAME -->`` markers) and copies the figures next to it (``figures/``).
"""

from __future__ import annotations

import argparse
import io
import sys
from pathlib import Path

from ecp210.rig.cli.gridargs import add_grid_options, grid_of
from ecp210.rig.cli.output import quiet, say

DEFAULT_SWEEP = ("smc-hinf-printed", "pi", "robust")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("experiment", help="the paper's experiments, the classical controllers "
                       "compared and the robustness sweep",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    esub = p.add_subparsers(dest="action", metavar="ACTION", required=True)

    from ecp210.rig.lab.experiment import COMPARE_EXPERIMENTS, EXPERIMENTS

    pp = esub.add_parser("paper", help="the experiment set of §6 in SIL (lockstep)")
    _experiment_set_args(pp, "runs/paper", "all five", EXPERIMENTS)
    pp.set_defaults(func=_paper)

    cp = esub.add_parser("compare", help="the classical controllers on the §6 experiments "
                         "and the push")
    _experiment_set_args(cp, "runs/compare", "smc-hinf-printed, pi, pd1, pid1, pd2, place, "
                                             "lqr, lqr-observer", COMPARE_EXPERIMENTS)
    cp.set_defaults(func=_compare)

    sp = esub.add_parser("sweep", help="robustness map over a grid of plants (compiled SIL)")
    sp.add_argument("--config", action="append", default=[], metavar="FILE",
                    help="controller to sweep: a variant name (smc-hinf-printed, "
                         "smc-hinf-synth, hinf, pi, robust, pd1, ...) or a TOML file, run as "
                         "written: its [plant] is the grid's base (the axes applied on top), "
                         "its [model] the controller's, its [reference] profile followed in "
                         "every scenario (per-run path); repeat for several (default: "
                         f"{', '.join(DEFAULT_SWEEP)})")
    add_grid_options(sp)
    sp.add_argument("--duration", type=float, default=10.0, metavar="S",
                    help="length of each scenario (default 10 s)")
    sp.add_argument("--out", default="runs/sweep", metavar="DIR",
                    help="heat maps, metrics and summary (default: runs/sweep)")
    sp.add_argument("--jobs", type=int, default=2,
                    help="threads (kernel) or worker processes (runs), default 2")
    sp.add_argument("--block", type=int, default=125,
                    help="scenarios per block (default 125)")
    sp.add_argument("--backend", choices=("kernel", "runs"), default="",
                    help="kernel: the compiled loop, parallel over scenarios (default for "
                         "the laws with a kernel, e.g. smc-hinf, pi, pd1, with a constant "
                         "setpoint); "
                         "runs: one single lockstep run per scenario (the only one for the "
                         "other controllers and [reference] profiles)")
    sp.add_argument("--cluster", default="", metavar="SPEC",
                    help="run the blocks on Dask: local[:N] starts a local cluster of N "
                         "worker processes, tcp://HOST:8786 uses a running scheduler "
                         "(needs ecp210[cluster]; docs/cluster.md)")
    sp.add_argument("--replot", action="store_true",
                    help="do not run: redraw the heat maps and the summary from the sweeps "
                         "saved in DIR (same grid and duration)")
    _common(sp)
    sp.set_defaults(func=_sweep)


def _experiment_set_args(p: argparse.ArgumentParser, out: str, variants: str,
                         experiments: tuple) -> None:
    """The options of ``paper`` and ``compare``: output folder, duration, subsets (of
    ``experiments``, the default), docs."""
    p.add_argument("--out", default=out, metavar="DIR",
                   help=f"logs, figures and table (default: {out})")
    p.add_argument("--duration", type=float, default=10.0, metavar="S",
                   help="length of each run (default 10 s)")
    p.add_argument("--controllers", metavar="LIST", default="",
                   help=f"comma-separated variants, registered laws (ecp210 run --help "
                        f"lists them) or config files (default: {variants})")
    p.add_argument("--experiments", metavar="LIST", default="",
                   help="comma-separated subset of "
                        f"{','.join(e.name for e in experiments)} (default: all)")
    p.set_defaults(experiment_set=experiments)
    _common(p)


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--docs", metavar="FILE", default="",
                   help="also update the generated tables of FILE and copy its figures")
    from ecp210.rig.lab.figures import DPI

    p.add_argument("--dpi", type=int, default=DPI, help=f"figure resolution (default {DPI})")


def _variants(specs: list[str]) -> list:
    from ecp210.rig.lab.experiment import variant_of

    return [variant_of(s.strip()) for s in specs if s.strip()]


def _paper(args: argparse.Namespace) -> int:
    from ecp210.rig.lab.experiment import VARIANTS

    return _experiment_set(args, list(VARIANTS.values()), "paper-table", "paper")


def _compare(args: argparse.Namespace) -> int:
    from ecp210.rig.lab.experiment import COMPARE
    from ecp210.rig.lab.report import COMPARE_COLUMNS

    return _experiment_set(args, list(COMPARE), "compare-table", "compare",
                           columns=COMPARE_COLUMNS)


def _experiment_set(args: argparse.Namespace, default: list, marker: str, prefix: str,
                    columns: tuple | None = None) -> int:
    """Run the experiments × variants of ``args`` (default variants ``default``), print the
    table and, with ``--docs``, write it between the ``marker`` markers and copy the figures
    as ``figures/<prefix>-<experiment>-<name>.png``."""
    from ecp210.errors import ConfigError
    from ecp210.rig.lab.experiment import copy_figures, report_paper, run_paper, update_generated

    variants = _variants(args.controllers.split(",")) or default
    names = [s.strip() for s in args.experiments.split(",") if s.strip()]
    known = {e.name: e for e in args.experiment_set}
    bad = [n for n in names if n not in known]
    if bad:
        raise ConfigError(f"--experiments {bad[0]!r}: allowed {', '.join(known)}")
    experiments = [known[n] for n in names] or list(args.experiment_set)
    runs = run_paper(args.out, duration=args.duration, experiments=experiments,
                     variants=variants, live=sys.stderr.isatty() and not quiet(args))
    table, figures = report_paper(runs, args.out, dpi=args.dpi, columns=columns)
    say(args, table)
    say(args, f"logs, figures and metrics.md in {args.out}/")
    if args.docs:
        doc = Path(args.docs)
        update_generated(doc, {marker: table})
        copied = copy_figures(figures, doc.parent / "figures", prefix)
        say(args, f"updated {doc} and {len(copied)} figures in {doc.parent / 'figures'}/")
    return 0


def _sweep(args: argparse.Namespace) -> int:
    import shutil
    from contextlib import nullcontext

    from ecp210.rig.lab.experiment import VARIANTS, study_config, update_generated
    from ecp210.rig.lab.sweep import (
        load_results,
        plot_heatmaps,
        summary_table,
        sweep,
    )

    variants = _variants(args.config or list(DEFAULT_SWEEP))
    grid = grid_of(args)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if args.cluster:
        from ecp210.rig.lab.cluster import connect, parse_cluster

        parse_cluster(args.cluster)
    with connect(args.cluster) if args.cluster and not args.replot else nullcontext() as ex:
        for v in [] if args.replot else variants:
            cfg = study_config(v, args.duration)
            res = sweep(cfg, grid, name=v.name, backend=args.backend, jobs=args.jobs,
                        block=args.block, executor=ex,
                        stream=io.StringIO() if quiet(args) else None)
            res.save(out / f"sweep-{v.name}.npz")
            plot_heatmaps(res, out / f"sweep-{v.name}.png", dpi=args.dpi)
            where = ex.label if ex is not None else (
                f"{args.jobs} {'threads' if res.backend == 'kernel' else 'jobs'}")
            say(args, f"{v.name}: {grid.size} scenarios × {args.duration:g} s in "
                      f"{res.wall:.1f} s ({res.backend}, {where})")
    results = load_results(out, grid, args.duration)
    if args.replot:
        wanted = {v.name for v in variants} if args.config else None
        results = [r for r in results if wanted is None or r.name in wanted]
        for r in results:
            plot_heatmaps(r, out / f"sweep-{r.name}.png", dpi=args.dpi)
    order = list(VARIANTS)
    results.sort(key=lambda r: (order.index(r.name) if r.name in order else len(order),
                                r.name))
    maps = [out / f"sweep-{r.name}.png" for r in results]
    table = summary_table(results)
    (out / "sweep.md").write_text(table + "\n", encoding="utf-8")
    say(args, table)
    if args.docs:
        doc = Path(args.docs)
        update_generated(doc, {"sweep-table": table})
        dest = doc.parent / "figures"
        dest.mkdir(parents=True, exist_ok=True)
        for m in maps:
            shutil.copyfile(m, dest / m.name)
        say(args, f"updated {doc} and {len(maps)} heat maps in {dest}/")
    return 0
