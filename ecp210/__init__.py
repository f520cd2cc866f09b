"""ecp210: real-time sliding-mode + H-infinity control of the ECP Model 210 rectilinear rig.

The public Python API (the command line is ``ecp210`` or ``python -m ecp210``)::

    import ecp210

    result = ecp210.run("paper", duration=5, out="run.mcap")       # the paper's SIL experiment
    result = ecp210.run("paper", controller=MyLaw(), out="my.mcap")  # any step(t, sample) -> N
    log = ecp210.read_log("my.mcap")                                # .ticks .events .config
    ecp210.connect("/tmp/rig.sock").set({"controller.beta": 0.5})   # a running loop, live
    frame = log.to_pandas()                                         # or .to_polars(), .to_arrow()

- :func:`run` -- build and run one session (:func:`ecp210.rig.session.run`);
- :func:`build` -- the same, without running it yet (:func:`ecp210.rig.session.build`);
- :func:`read_log` -- an MCAP log read back, truncated ones too
  (:func:`ecp210.rig.telemetry.reader.read_log`);
- :func:`load_config` -- a TOML file or shipped name (``"paper"``) as a validated ``Config``;
- :func:`connect` -- the client of a running loop's control socket (``ecp210 run --control``:
  ``.set(...)``, ``.get()``, docs/live.md);
- :class:`Sample` -- what a controller's ``step(t, sample)`` receives (SI units).

Layers (``docs/design.md``): ``ecp210.control`` (pure math), ``ecp210.sim`` (plant),
``ecp210.drivers`` (I/O), ``ecp210.rig`` (executive, telemetry, CLI, lab). The names above are
imported, and ``__version__`` read, on first use, so ``import ecp210`` stays light.
"""

from __future__ import annotations

import importlib
from typing import Any

from ecp210.sample import Sample

_LAZY = {
    "run": ("ecp210.rig.session", "run"),
    "build": ("ecp210.rig.session", "build"),
    "read_log": ("ecp210.rig.telemetry.reader", "read_log"),
    "load_config": ("ecp210.rig.config", "load_config"),
    "connect": ("ecp210.rig.remote.client", "connect"),
}

__all__ = ["Sample", "__version__", "build", "connect", "load_config", "read_log", "run"]


def _version() -> str:
    """The installed distribution's version (its metadata read on first use of
    ``__version__``: ``importlib.metadata`` is not imported by ``import ecp210``)."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("ecp210")
    except PackageNotFoundError:  # pragma: no cover - running from a bare checkout
        return "0.0.0"


def __getattr__(name: str) -> Any:
    if name == "__version__":
        globals()[name] = found = _version()  # read once
        return found
    if name in _LAZY:
        module, attr = _LAZY[name]
        return getattr(importlib.import_module(module), attr)
    raise AttributeError(f"module 'ecp210' has no attribute {name!r}")
