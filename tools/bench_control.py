"""Per-tick cost of ``Controller.step`` (issue 3): p50/p99 per controller, as a ratio to a
reference measured in the same run.

    python tools/bench_control.py [--ticks 20000] [--repeat 5] [--no-write]

The samples are recorded once from a closed-loop run of ``configs/paper.toml`` (plant, encoder,
the paper's controller), then replayed into a fresh controller of each kind, timing every
``step`` with ``perf_counter_ns`` and the garbage collector off (as the loop runs it). The
reference is a trivial Python call ``ref(t, sample)`` timed the same way, so the ratio carries
the timer and call overhead on both sides and is comparable across machines. Goal: step p99
<= 20 µs here. The ``## control`` section of docs/benchmarks.md is replaced (``--no-write``: not).
"""

from __future__ import annotations

import argparse
import gc
import platform
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
from benchdoc import write_section  # tools/ is on the path of a script in it

from ecp210.rig.config import Config, load_config
from ecp210.rig.session import controller_for
from ecp210.sample import Sample
from ecp210.sim.plant import Plant
from ecp210.sim.sensors import Encoder

ROOT = Path(__file__).resolve().parent.parent
GOAL_US = 20.0
VARIANTS = {
    "smc-hinf (paper)": {},
    "smc-hinf, implicit observer": {"observer": {"discretisation": "implicit"}},
    "smc-hinf, step profile": {"reference": {"profile": "0.02@3600"}},
    "smc-hinf, sine profile": {"reference": {"profile": "sine:0.003/0.5@3600"}},
    "hinf": {"controller": {"type": "hinf"}},
    "smc": {"controller": {"type": "smc"}},
    "pi": {"controller": {"type": "pi"}},
    "pd1": {"controller": {"type": "pd1"}},
    "pid1": {"controller": {"type": "pid1"}},
    "pd2": {"controller": {"type": "pd2"}},
    "place (Kalman)": {"controller": {"type": "place"}},
    "lqr (Kalman)": {"controller": {"type": "lqr"}},
    "lqr (Luenberger)": {"controller": {"type": "lqr", "sf_estimator": "observer"}},
}


def record(cfg: Config, ticks: int) -> list[Sample]:
    """Samples of a closed-loop run of the paper's controller (what a rig would deliver)."""
    dt = cfg.loop.period
    plant, enc = Plant(cfg.plant), Encoder(cfg.plant.encoder)
    ctl = controller_for(cfg)
    c1, c2 = enc.counts_per_m1, enc.counts_per_m2
    out: list[Sample] = []
    for i in range(ticks):
        n1, n2 = enc.counts(plant.state.x1, plant.state.x2)
        s = Sample(i, i * dt, n1 / c1, n2 / c2)
        if i == 0:
            ctl.reset(s)
        out.append(s)
        plant.step(ctl.step(s.t, s).u, dt)
    return out


def ref(t: float, sample: Sample) -> float:
    """The reference: one trivial Python call with the same arguments."""
    return t


def time_calls(fn: Callable[[float, Sample], object], samples: list[Sample]) -> np.ndarray:
    """Nanoseconds of each ``fn(t, sample)`` call."""
    clock = time.perf_counter_ns
    ns = np.empty(len(samples))
    for i, s in enumerate(samples):
        t0 = clock()
        fn(s.t, s)
        ns[i] = clock() - t0
    return ns


def measure(samples: list[Sample], repeat: int) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Reference and per-variant timings (ns), best of ``repeat`` passes per percentile."""
    base = load_config(ROOT / "configs" / "paper.toml")
    refs, steps = [], {name: [] for name in VARIANTS}
    gc.collect()
    gc.disable()
    try:
        for _ in range(repeat):
            refs.append(time_calls(ref, samples))
            for name, over in VARIANTS.items():
                cfg = base.with_overrides(**over)
                ctl = controller_for(cfg)
                ctl.reset(samples[0])
                steps[name].append(time_calls(ctl.step, samples))
    finally:
        gc.enable()
    return np.stack(refs), {k: np.stack(v) for k, v in steps.items()}


def pct(runs: np.ndarray, q: float) -> float:
    """Percentile ``q`` in µs, the smallest over the repeated passes (least disturbed)."""
    return float(np.min(np.percentile(runs, q, axis=1))) / 1e3


def report(ticks: int, repeat: int) -> str:
    """The ``## control`` section as markdown."""
    samples = record(load_config(ROOT / "configs" / "paper.toml"), ticks)
    refs, steps = measure(samples, repeat)
    r50, r99 = pct(refs, 50), pct(refs, 99)
    lines = [
        "## control",
        "",
        f"`python tools/bench_control.py --ticks {ticks} --repeat {repeat}` "
        f"(Python {platform.python_version()}, {platform.machine()}, "
        f"{time.strftime('%Y-%m-%d')}). Per-tick cost of `Controller.step` on samples "
        "recorded from the paper's closed loop; reference = a trivial Python call "
        f"`ref(t, sample)` timed the same way: p50 {r50:.2f} µs, p99 {r99:.2f} µs. "
        f"Best of {repeat} passes per percentile, GC off. Goal: p99 <= {GOAL_US:g} µs.",
        "",
        "| controller | p50 (µs) | p99 (µs) | p50 / ref p50 | p99 / ref p99 | goal |",
        "|---|---|---|---|---|---|",
    ]
    for name, runs in steps.items():
        p50, p99 = pct(runs, 50), pct(runs, 99)
        ok = "ok" if p99 <= GOAL_US else "MISSED"
        lines.append(f"| {name} | {p50:.2f} | {p99:.2f} | {p50 / r50:.1f} | {p99 / r99:.1f} "
                     f"| {ok} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ticks", type=int, default=20000, help="samples per pass")
    ap.add_argument("--repeat", type=int, default=5, help="passes")
    ap.add_argument("--no-write", action="store_true", help="do not edit docs/benchmarks.md")
    args = ap.parse_args(argv)
    section = report(args.ticks, args.repeat)
    print(section, end="")
    if not args.no_write:
        write_section(section)
    return 0


if __name__ == "__main__":
    sys.exit(main())
