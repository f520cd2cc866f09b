"""``python -m ecp210.rig.lab.warm``: compile (or load) every kernel and mark the cache
(:mod:`ecp210.jit`); ``ecp210 run`` starts it in the background when the cache is cold, and
it can run after an install to fill the cache up front."""

from __future__ import annotations

import time
from pathlib import Path

from ecp210.jit import COMPILED, marker


def warm() -> Path:
    """Compile (or load) every kernel by running a short compiled sweep of the paper's
    configuration (exact and substep plants, encoder noise; the sliding law and the PI) and a
    single run; then write the :func:`~ecp210.jit.marker`. Returns it."""
    from ecp210.rig.config import load_config
    from ecp210.rig.lab.experiment import run_sil
    from ecp210.rig.lab.kernel import trajectories
    from ecp210.sim.settings import EncoderSettings

    cfg = load_config("paper").with_overrides(loop={"duration": 0.05}, log={"out": ""},
                                              controller={"warmup": 0.0})
    p = cfg.plant
    for c in (cfg, cfg.with_overrides(controller={"type": "pi"})):
        trajectories(c, [p, p.replace(integrator="substep"),
                         p.replace(encoder=EncoderSettings(noise=1e-6))])
        run_sil(c)
    done = marker()
    done.parent.mkdir(parents=True, exist_ok=True)
    done.write_text(f"compiled {time.strftime('%Y-%m-%d %H:%M:%S')}\n", encoding="utf-8")
    done.with_suffix(".lock").unlink(missing_ok=True)
    return done


if __name__ == "__main__":
    if COMPILED:
        print(f"kernels compiled and cached: {warm()}")
    else:
        print("kernels not compiled in this process (ECP210_JIT=python or NUMBA_DISABLE_JIT=1)")
