"""The sweep's compiled loop: N scenarios × T ticks of the single run's lockstep tick.

Each tick of each scenario is what ``ecp210 run --lockstep`` does on ``sim://``, by the same
kernels: the host's measured positions (the encoder counts times the driver's scales,
:func:`ecp210.drivers.base.host_scales`), the controller
(:func:`ecp210.control.kernel.controller_step`), the safety filter
(:func:`ecp210.rig.safety.check`; a fault ends the scenario at that tick, 0 N), the DAC command
(:func:`ecp210.drivers.base.dac_counts`), and the SIL rig's tick
(:func:`ecp210.sim.rig.tick`: actuator, the actuation delay of ``[plant] delay``, one plant
period, the encoders' counts with the noise the scenario's seeded generator draws), the very
function whose steps the ``sim://`` firmware runs. Scenarios run in parallel (``prange``), in
chunks between which the progress callback is told how many scenario-ticks are done.

The controllers written as kernels are the registered laws with a kernel id (``Law.kernel``,
:func:`kernel_types`); the others (state feedback, a lab's Python law, ``python:`` classes)
have only their Python step and go through the per-run path, as does a ``[reference]``
profile (the loop follows the constant setpoint the parameters hold; a single
run updates them per tick, :func:`ecp210.control.kernel.retarget`). The parameters are a row
per scenario: the configuration's, or with a setpoint ``x2d`` of its own written by the
controller's live change of the setpoint (``prepare(..., x2d)``: ``Reference.hold`` at t = 0,
then :func:`~ecp210.control.kernel.retarget`), as the scenario's configuration builds them.
:func:`evaluate` is the narrow entry point (a block of scenarios in, metrics out) for the
sweep, the tuner and a cluster's workers.
"""

from __future__ import annotations

import functools
import random
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from ecp210.control import kernel as ck
from ecp210.control.layout import SIG_Q2, SIG_Q4, SIGNALS
from ecp210.control.registry import find, laws
from ecp210.drivers.base import dac_counts, host_scales
from ecp210.errors import ConfigError
from ecp210.jit import kernel, parallel_kernel, prange
from ecp210.rig.config import Config
from ecp210.rig.lab.metrics import run_metrics
from ecp210.rig.safety import check
from ecp210.sim import rig
from ecp210.sim.params import pack
from ecp210.sim.sensors import sense
from ecp210.sim.settings import PlantSettings

METRICS = ("settle_time", "steady_error", "overshoot", "u_rms", "u_max", "chattering",
           "time_stuck", "faults")
"""The columns :func:`evaluate` returns, in order."""
CHUNK = 16
"""Scenarios per compiled call (the progress callback runs between calls)."""

(M1_INV, M2_INV, NPC, COUNTS, NOISY, DELAY) = range(6)
"""Per-scenario host scales and options: the driver's metres per count, newtons per DAC count
and largest count, whether encoder noise is drawn, the actuation delay in plant steps
(ticks)."""
IO_SIZE = 6


def kernel_types() -> tuple[str, ...]:
    """The ``[controller] type`` values the compiled loop runs (laws with ``Law.kernel``)."""
    return tuple(law.name for law in laws() if law.kernel is not None)


def refusal(cfg: Config) -> str:
    """Why ``cfg`` cannot run in the compiled loop, in one phrase (``""``: it can). The loop
    follows a constant setpoint only: a ``[reference]`` profile takes the per-run path."""
    law = find(cfg.controller.type)
    if law is None or law.kernel is None:
        return (f"[controller] type {cfg.controller.type!r} has no kernel (those with one: "
                f"{', '.join(kernel_types())})")
    if cfg.reference.profile.strip():
        return "a [reference] profile (the compiled loop follows a constant setpoint only)"
    return ""


def compiled(cfg: Config) -> bool:
    """Whether ``cfg`` runs in the compiled loop (:func:`refusal`)."""
    return not refusal(cfg)


def _io(cfg: Config, plant: PlantSettings) -> tuple[np.ndarray, ...]:
    """A scenario read off its opened ``sim://`` driver (the very scales a single run uses):
    the host's scales and options (:data:`IO_SIZE`), the rig's
    (:func:`ecp210.sim.rig.rig_vector`), the plant's start state and flow table of the
    period. They depend on the driver's settings, the period and the plant only, not on the
    controller: :func:`_scenario_io` keeps them (a tuner runs the same plants for every
    candidate; opening the driver and its flow table was ~15 % of a candidate)."""
    return _scenario_io(cfg.driver, cfg.loop.period, plant)


@functools.lru_cache(maxsize=4096)
def _scenario_io(driver: Any, period: float, plant: PlantSettings) -> tuple[np.ndarray, ...]:
    """:func:`_io` of a (driver settings, period, plant); the arrays are read-only (the
    loop stacks copies of them)."""
    from ecp210.drivers import open_driver

    drv = open_driver("sim://", settings=driver, period=period, plant=plant, lockstep=True)
    info = drv.open()
    try:
        fw = drv.firmware  # type: ignore[attr-defined]
        out = (np.array([*host_scales(info), plant.encoder.noise > 0.0, fw.delay.steps]),
               rig.rig_vector(fw.encoder, fw.actuator, fw.newtons_per_count),
               fw.plant.state.vector.copy(), np.array(fw.plant.prepare(period)))
    finally:
        drv.close()
    for a in out:
        a.flags.writeable = False
    return out


def _noise(plant: PlantSettings, n_ticks: int) -> np.ndarray:
    """The encoder noise of a run, ``(n_ticks, 2)`` m: the draws of the scenario's seeded
    generator, in the order the firmware makes them (x1 then x2, one sample a tick)."""
    e = plant.encoder
    g = random.Random(e.seed).gauss
    return np.array([g(0.0, e.noise) for _ in range(2 * n_ticks)]).reshape(n_ticks, 2)


@kernel
def _scenario(p: np.ndarray, fl: np.ndarray, io: np.ndarray, r: np.ndarray, s: np.ndarray,
              st: np.ndarray, prm: np.ndarray, lim: np.ndarray, noise: np.ndarray,
              period: float, x1r: np.ndarray, x2r: np.ndarray, ur: np.ndarray
              ) -> tuple[int, int]:
    """One scenario, tick by tick as the lockstep single run, from the plant state ``s`` (the
    rig's scales ``r``); records the measured positions and the force written. Returns
    ``(ticks run, fault code)``."""
    ring = np.zeros(int(io[DELAY]))
    steps = 0
    rig_t = 0.0
    sig = np.zeros(SIGNALS)
    n = len(x1r)
    noisy = io[NOISY] > 0.0
    c1, c2 = sense(s[rig.X1], s[rig.X2], r[rig.CPM1], r[rig.CPM2],
                   noise[0, 0] if noisy else 0.0, noise[0, 1] if noisy else 0.0)
    for k in range(n):
        t = k * period
        m1 = c1 * io[M1_INV]
        m2 = c2 * io[M2_INV]
        if k == 0:
            ck.controller_reset(st, prm, m1, m2)
        u_cmd = ck.controller_step(st, prm, t, m1, m2, rig_t, sig)
        code, u = check(lim, m1, m2, rig_t, False, False, u_cmd, sig.sum(), sig[SIG_Q2],
                        sig[SIG_Q4], False)
        x1r[k], x2r[k], ur[k] = m1, m2, u
        if code:
            return k + 1, code
        rig_t += period
        j = k + 1 if noisy and k + 1 < n else 0
        c1, c2, taken = rig.tick(s, ring, steps, r, p, fl, dac_counts(u, io[NPC], io[COUNTS]),
                                 period, rig_t, noise[j, 0] if noisy else 0.0,
                                 noise[j, 1] if noisy else 0.0)
        steps += taken
    return n, 0


@parallel_kernel
def _run(P: np.ndarray, FL: np.ndarray, IO: np.ndarray, R: np.ndarray, S: np.ndarray,
         ST: np.ndarray, PRM: np.ndarray, lim: np.ndarray, noise: np.ndarray, period: float,
         X1: np.ndarray, X2: np.ndarray, U: np.ndarray, ends: np.ndarray, codes: np.ndarray
         ) -> None:
    """:func:`_scenario` of every row, in parallel (rows: scenarios)."""
    for i in prange(P.shape[0]):
        ends[i], codes[i] = _scenario(P[i], FL[i], IO[i], R[i], S[i], ST[i], PRM[i], lim,
                                      noise[i], period, X1[i], X2[i], U[i])


class _Setup:
    """What every scenario of a configuration shares: the controller (built once by the
    session builder, as a single run builds it) and its parameters, the safety limits, the
    ticks."""

    def __init__(self, cfg: Config, first: PlantSettings) -> None:
        from ecp210.drivers import open_driver
        from ecp210.rig.session import build

        if why := refusal(cfg):
            raise ConfigError(f"compiled sweep: {why}; use the per-run path")
        self.period = cfg.loop.period
        self.n_ticks = max(1, round(cfg.loop.duration / self.period))
        self.cfg = cfg = cfg.with_overrides(driver={"url": "sim://"}, loop={"clock": "lockstep"})
        drv = open_driver("sim://", settings=cfg.driver, period=self.period, plant=first,
                          lockstep=True)
        try:
            session = build(cfg, driver=drv, telemetry=None)
            self.controller = session.controller
            self.prm = session.controller.params.copy()  # type: ignore[attr-defined]
            self.lim = session.safety.limits
        finally:
            drv.close()
        self._rows: dict[float, np.ndarray] = {}

    def params(self, x2d: float) -> np.ndarray:
        """The controller's parameters for the setpoint ``x2d`` (m): the scenario's
        configuration validated (ConfigError: one line), the setpoint written by the
        controller's own change of it, taken at t = 0."""
        row = self._rows.get(x2d)
        if row is None:
            c = self.cfg.with_overrides(controller={"x2d": x2d}).controller
            self.controller.prepare(c, x2d)(0.0)  # type: ignore[attr-defined]
            row = self._rows[x2d] = self.controller.params.copy()  # type: ignore[attr-defined]
        return row

    def run(self, plants: Sequence[PlantSettings], x2d: Sequence[float] | None = None
            ) -> tuple[np.ndarray, ...]:
        """``(x1, x2, u, ends, codes)`` of the plants (with their setpoints ``x2d``, m; None:
        the configuration's): measured positions and force written per tick (rows:
        scenarios; valid up to ``ends``), the fault code of each (0 none)."""
        m, n_ticks, period = len(plants), self.n_ticks, self.period
        PRM = (np.tile(self.prm, (m, 1)) if x2d is None
               else np.stack([self.params(float(x)) for x in x2d]))
        P = np.stack([pack(p) for p in plants])
        IO, R, S, FL = (np.stack(rows) for rows in zip(*(_io(self.cfg, p) for p in plants),
                                                        strict=True))
        noise = (np.stack([_noise(p, n_ticks) for p in plants]) if (IO[:, NOISY] > 0.0).any()
                 else np.zeros((m, 1, 2)))
        X1, X2, U = (np.zeros((m, n_ticks)) for _ in range(3))
        ends, codes = np.zeros(m, np.int64), np.zeros(m, np.int64)
        _run(P, FL, IO, R, S, np.zeros((m, ck.STATE)), PRM, self.lim, noise, period, X1, X2,
             U, ends, codes)
        return X1, X2, U, ends, codes


def trajectories(cfg: Config, plants: Sequence[PlantSettings],
                 x2d: Sequence[float] | None = None) -> tuple[np.ndarray, ...]:
    """``(x1, x2, u, ends, codes)`` of ``cfg``'s controller on each plant in the compiled loop
    (with the setpoint ``x2d[i]`` of its own, m, if given): per tick the measured positions
    (m) and the force written (N), valid up to ``ends`` ticks, and the fault code of each
    scenario (``ecp210.rig.safety.FAULT_CODE``, 0 none)."""
    if not plants:
        raise ConfigError("compiled sweep: no scenarios")
    return _Setup(cfg, plants[0]).run(plants, x2d)


def evaluate(cfg: Config, plants: Sequence[PlantSettings],
             progress: Callable[[int], Any] | None = None,
             x2d: Sequence[float] | None = None) -> np.ndarray:
    """Metrics (rows: the plants, columns: :data:`METRICS`) of ``cfg``'s controller, one
    lockstep run of ``[loop] duration`` on each plant, in the compiled loop; with ``x2d``,
    scenario ``i`` runs to and is measured against the setpoint ``x2d[i]`` (m). ``progress``
    is called with the scenario-ticks done since its last call. Raises ConfigError for a
    controller without a kernel (:func:`kernel_types`) or a setpoint its configuration refuses."""
    out = np.empty((len(plants), len(METRICS)))
    if not plants:
        return out
    if x2d is not None and len(x2d) != len(plants):
        raise ConfigError(f"compiled sweep: {len(x2d)} setpoints for {len(plants)} plants")
    setup = _Setup(cfg, plants[0])
    t = np.arange(setup.n_ticks) * setup.period
    seq = np.arange(setup.n_ticks)
    goals = [cfg.controller.x2d] * len(plants) if x2d is None else [float(x) for x in x2d]
    for a in range(0, len(plants), CHUNK):
        X1, X2, U, ends, codes = setup.run(plants[a:a + CHUNK],
                                           None if x2d is None else goals[a:a + CHUNK])
        for j, e in enumerate(ends):
            fault = np.zeros(e)
            fault[-1] = codes[j]
            r = run_metrics({"t": t[:e], "x1": X1[j, :e], "x2": X2[j, :e], "u": U[j, :e],
                             "fault": fault, "seq": seq[:e]}, goals[a + j])
            out[a + j] = [getattr(r, f) for f in METRICS]
        if progress is not None:
            progress(len(ends) * setup.n_ticks)
    return out
