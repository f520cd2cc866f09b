"""The experiment set of §6 in SIL (lockstep), one MCAP log per run, and its report.

Experiments (plant side, each a shipped configuration):

- ``nominal``: ``configs/paper.toml`` (Figs. 5, 7);
- ``perturbed``: ``configs/w1.toml``, the matched perturbation (48) (Figs. 6, 8);
- ``k105``: ``configs/k105.toml``, a 105 N/m plant spring, model 375 N/m (Figs. 9, 10);
- ``push`` (``ecp210 experiment compare`` only, beyond the paper): ``configs/push.toml``, the
  nominal set-up and at 5 s a ``[plant.w2]`` pulse that pushes the settled cart 2 about 10 mm
  past x2d (:data:`PUSH`).

Controller variants (controller side, applied on top of the experiment's configuration):
``smc-hinf-printed`` (the paper's law with the printed P_ε), ``smc-hinf-synth`` (P solved from
(41)), ``hinf`` (our stand-in of the §6.1 H∞ controller), ``pi`` (the classical baseline) and
``robust`` (``configs/robust.toml``: the sections ``[controller] [observer] [hinf]`` written in
that file); for ``ecp210 experiment compare`` also the classical controllers of
:data:`CLASSICAL` (``pd1``, ``pid1``, ``pd2``, ``place``, ``lqr``, ``lqr-observer``). A variant
never touches ``[plant]`` or ``[model]``: plant ≠ model stays the experiment's choice.
"""

from __future__ import annotations

import shutil
import sys
import time
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

from ecp210.control.layout import SLIDING_LAW
from ecp210.control.registry import find, laws, names
from ecp210.errors import ConfigError
from ecp210.rig.config import CONFIG_DIR, Config, load_config, resolve_path

CONTROLLER_SECTIONS = ("controller", "observer", "hinf")
"""What a controller variant may set in the experiment set (``paper``, ``compare``)."""
STUDY_SECTIONS = ("plant", "model", "reference", "controller", "observer", "hinf", "loop",
                  "safety")
"""What a swept or tuned file sets (``experiment sweep --config``, ``tune --start``): every
section but where a run goes (``[driver]``, ``[log]``: SIL, no log) and the grid (``[sweep]``,
read by ``--grid FILE``)."""


@dataclass(frozen=True)
class Experiment:
    """A plant-side set-up of §6: a shipped configuration."""

    name: str
    config: str
    doc: str

    @property
    def path(self) -> Path:
        """The shipped file (not a same-named file or folder of the working directory)."""
        return CONFIG_DIR / f"{self.config}.toml"


EXPERIMENTS = (
    Experiment("nominal", "paper", "nominal, Table 1 plant and model (Figs. 5, 7)"),
    Experiment("perturbed", "w1", "perturbation (48) w1 = 0.03 sin(t) N (Figs. 6, 8)"),
    Experiment("k105", "k105", "plant spring 105 N/m, model 375 N/m (Figs. 9, 10)"),
)
"""The experiments of §6 (``ecp210 experiment paper``)."""

PUSH = Experiment("push", "push", "nominal, then at 5 s a 50 ms push of 3.75 N on cart 2 "
                  "([plant.w2]), about 10 mm past x2d")
"""Disturbance rejection: the pulse starts at ``[plant.w2] t0``."""

COMPARE_EXPERIMENTS = (*EXPERIMENTS, PUSH)
"""The experiments of ``ecp210 experiment compare``: §6's and the push."""


@dataclass(frozen=True)
class Variant:
    """A controller-side configuration: explicit overrides and/or the controller sections of
    a TOML file (only the keys written there)."""

    name: str
    doc: str
    overrides: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)
    file: str = ""

    def sections(self, which: Sequence[str] = CONTROLLER_SECTIONS) -> dict[str, dict[str, Any]]:
        """The overrides this variant applies (of the sections ``which``), file first, then
        the explicit ones."""
        out: dict[str, dict[str, Any]] = {}
        if self.file:
            out = controller_sections(self.file, which)
        for name, keys in self.overrides.items():
            out.setdefault(name, {}).update(keys)
        return out

    def apply(self, cfg: Config) -> Config:
        """``cfg`` with this variant's controller, observer and H∞ settings."""
        return cfg.with_overrides(**self.sections())


def controller_sections(path: str | Path, which: Sequence[str] = CONTROLLER_SECTIONS
                        ) -> dict[str, dict[str, Any]]:
    """The keys of the sections ``which`` (default ``[controller] [observer] [hinf]``)
    written in a TOML file (validated by loading the whole file first)."""
    load_config(path)
    p = resolve_path(path)
    data = tomllib.loads(p.read_text(encoding="utf-8"))
    return {s: dict(data[s]) for s in which if s in data}


PAPER_GEOMETRY = {"geometry": "plan"}
"""The paper's variants rest cart 1 where (9)/(10) puts it, whatever cart 2 does: the paper's
law exactly (``[controller] geometry``; what the state's choice changes is in docs/report.md,
"Regulation from anywhere")."""

VARIANTS = {v.name: v for v in (
    Variant("smc-hinf-printed", "sliding mode + H∞, printed P_ε (42)",
            {"controller": {"type": "smc-hinf", **PAPER_GEOMETRY}, "hinf": {"P": "paper"}}),
    Variant("smc-hinf-synth", "sliding mode + H∞, P solved from (41)",
            {"controller": {"type": "smc-hinf", **PAPER_GEOMETRY}, "hinf": {"P": "synthesized"}}),
    Variant("hinf", "H∞ stage alone: (15) without the sliding terms",
            {"controller": {"type": "hinf", **PAPER_GEOMETRY}}),
    Variant("pi", "PI baseline on x2", {"controller": {"type": "pi"}}),
    Variant("robust", "configs/robust.toml (beyond the paper)",
            file=str(CONFIG_DIR / "robust.toml")),
)}
"""The controller variants of the experiment set, by name."""



def law_variant(name: str) -> Variant:
    """The registered law ``name`` as a variant: ``[controller] type`` = it, the rest the
    experiment's."""
    law = find(name)
    if law is None:
        raise ConfigError(f"variant {name!r}: no registered law of that name")
    return Variant(law.name, law.doc, {"controller": {"type": law.name}})


CLASSICAL = {v.name: v for v in (
    *(law_variant(law.name) for law in laws()
      if law.kernel != SLIDING_LAW and law.name not in VARIANTS),
    Variant("lqr-observer", "LQR + ∫e3, Luenberger observer",
            {"controller": {"type": "lqr", "sf_estimator": "observer"}}),
)}
"""The classical controllers of ``ecp210 experiment compare``, by name: every registered law
outside the sliding-mode kernel's family (whose laws are the variants above) but the PI
baseline (``pi``, a variant above), then ``lqr`` with the Luenberger observer."""

COMPARE = (VARIANTS["smc-hinf-printed"], VARIANTS["pi"], *CLASSICAL.values())
"""What ``ecp210 experiment compare`` runs by default: the paper's law as printed, the PI
baseline and the classical controllers."""


def variant_of(spec: str) -> Variant:
    """A variant by name, a registered law by its name (``[controller] type`` = it, the rest
    the experiment's), or ``FILE`` (a TOML file or shipped name: its controller sections)."""
    known = {**VARIANTS, **CLASSICAL}
    if spec in known:
        return known[spec]
    if find(spec):
        return law_variant(spec)
    try:
        p = resolve_path(spec)
    except ConfigError:
        raise ConfigError(f"variant {spec!r}: not one of {', '.join(known)}, not a registered "
                          f"law ({', '.join(names())}) and not a config file") from None
    return Variant(p.stem, f"controller sections of {p}", file=str(p))


def experiment_config(experiment: Experiment, variant: Variant, duration: float) -> Config:
    """The configuration of one run: experiment, then variant, then the duration."""
    cfg = variant.apply(load_config(experiment.path))
    return cfg.with_overrides(loop={"duration": duration}, log={"out": ""})


def study_config(variant: Variant, duration: float) -> Config:
    """The configuration a sweep or a tuning of ``variant`` runs: the nominal experiment with
    every section the variant's file writes (:data:`STUDY_SECTIONS`: its ``[plant]`` is the
    grid's base, its ``[model]`` the controller's, its ``[reference]`` followed in every
    scenario), ``duration`` long."""
    cfg = load_config(EXPERIMENTS[0].path).with_overrides(**variant.sections(STUDY_SECTIONS))
    return cfg.with_overrides(loop={"duration": duration}, log={"out": ""})


def run_sil(cfg: Config, out: str | Path | None = None, meta: Mapping[str, Any] | None = None,
            *, live: Any = None, handle_signals: bool = False) -> Any:
    """One lockstep SIL run of ``cfg`` on ``sim://`` (logged to ``out`` if given, replacing a
    log of that name: the experiment set regenerates its folder); returns the
    :class:`~ecp210.rig.loop.RunResult`. The same path as ``ecp210 run --lockstep``."""
    from ecp210.rig.session import build

    cfg = cfg.with_overrides(driver={"url": "sim://"}, loop={"clock": "lockstep"})
    return build(cfg, out=out or "", overwrite=True, meta=meta).run(
        live=live, handle_signals=handle_signals)


@dataclass
class PaperRun:
    """One run of the experiment set."""

    experiment: Experiment
    variant: Variant
    log: Path
    status: str
    wall: float


def run_paper(out: str | Path, *, duration: float = 10.0,
              experiments: Sequence[Experiment] = EXPERIMENTS,
              variants: Sequence[Variant] = tuple(VARIANTS.values()),
              stream: TextIO | None = None, live: bool = False) -> list[PaperRun]:
    """Every experiment × variant, one MCAP log each in ``out`` (``<experiment>-<variant>``),
    with a progress line per run on ``stream`` (default stderr) and, when ``live``, the loop's
    progress bar during each run."""
    from ecp210.rig.lab.progress import LiveStatus, bar

    stream = stream if stream is not None else sys.stderr
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    total = len(experiments) * len(variants)
    done: list[PaperRun] = []
    for e in experiments:
        for v in variants:
            n = len(done) + 1
            path = out / f"{e.name}-{v.name}.mcap"
            stream.write(f"{bar(n / total, 15)} [{n}/{total}] {e.name} / {v.name} -> {path}\n")
            stream.flush()
            cfg = experiment_config(e, v, duration)
            w0 = time.perf_counter()
            result = run_sil(cfg, path, {"label": v.name, "experiment": e.name,
                                         "experiment_doc": e.doc, "variant_doc": v.doc},
                             live=LiveStatus(stream) if live else None, handle_signals=True)
            wall = time.perf_counter() - w0
            if result.status == "sigint":
                raise KeyboardInterrupt
            status = result.status if result.status != "completed" else "ok"
            if result.status == "fault":
                status = f"fault {result.fault_reason} at {result.data[-1, 1]:.3f} s"
            stream.write(f"    {status}; {result.summary()[1] if len(result.data) else ''} "
                         f"({wall:.1f} s)\n")
            done.append(PaperRun(e, v, path, status, wall))
    return done


def report_paper(runs: Sequence[PaperRun], out: str | Path, *, dpi: int | None = None,
                 columns: Sequence[tuple[str, str]] | None = None
                 ) -> tuple[str, dict[str, list[Path]]]:
    """Figures of each experiment (its variants overlaid) in ``out/<experiment>/`` and the
    combined metrics table (markdown, one row per run, the experiment first; ``columns``:
    default :data:`~ecp210.rig.lab.report.COLUMNS`)."""
    from ecp210.rig.lab.report import COLUMNS, load_run, markdown_table, write_report

    out = Path(out)
    rows, figures = [], {}
    for e in dict.fromkeys(r.experiment for r in runs):
        mine = [r for r in runs if r.experiment == e]
        loaded = [load_run(r.log) for r in mine]
        _, files = write_report(loaded, out / e.name, dpi=dpi, terms=True,
                                title=f"{e.name}: {e.doc}")
        figures[e.name] = [f for f in files if f.suffix == ".png"]
        rows += [{"experiment": e.name, **lr.row()} for lr in loaded]
    table = markdown_table(rows, (("experiment", "experiment"), *(columns or COLUMNS)))
    (out / "metrics.md").write_text(table + "\n", encoding="utf-8")
    return table, figures


def update_generated(doc: str | Path, blocks: Mapping[str, str]) -> None:
    """Replace the text between ``<!-- begin NAME -->`` and ``<!-- end NAME -->`` in ``doc``
    for each NAME of ``blocks`` (a missing marker raises ConfigError naming it)."""
    p = Path(doc)
    text = p.read_text(encoding="utf-8")
    for name, body in blocks.items():
        begin, end = f"<!-- begin {name} -->", f"<!-- end {name} -->"
        i, j = text.find(begin), text.find(end)
        if i < 0 or j < i:
            raise ConfigError(f"{p}: markers {begin!r} ... {end!r} not found")
        text = text[:i + len(begin)] + "\n" + body.rstrip("\n") + "\n" + text[j:]
    p.write_text(text, encoding="utf-8")


def copy_figures(figures: Mapping[str, Sequence[Path]], dest: str | Path, prefix: str,
                 keep: Sequence[str] = ("positions", "control", "error")) -> list[Path]:
    """Copy the figures named in ``keep`` to ``dest/<prefix>-<experiment>-<name>.png``."""
    dest = Path(dest)
    dest.mkdir(parents=True, exist_ok=True)
    copied = []
    for exp, files in figures.items():
        for f in files:
            if f.stem in keep:
                target = dest / f"{prefix}-{exp}-{f.name}"
                shutil.copyfile(f, target)
                copied.append(target)
    return copied
