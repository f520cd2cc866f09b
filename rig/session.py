"""One session builder: the driver, controller, safety supervisor, telemetry and clock of a run.

Everything that runs the loop -- ``ecp210 run``, the experiment set, the sweep, the tools, the
tests and the public :func:`ecp210.run` -- builds it here, from a :class:`~ecp210.rig.config.Config`
and optional overrides::

    session = build(cfg, controller=MyLaw(), out="run.mcap")   # driver opened, log ready
    result = session.run()                                     # 0 N and closed on every way out

``build`` opens the driver (the log's configuration message carries the rig's INFO) and owns
it from then on: if anything after the open fails, the driver gets 0 N and is closed before the
error propagates. A session that is never run is released by :meth:`Session.close` (or ``with``).

Clock: ``[loop] clock = auto`` is lockstep when the driver has a virtual clock (``sim://``),
the hardware's sample clock when the driver offers one (``"hardware"`` in its ``clocks``:
``serial://...?stream=1``), real time otherwise.
"""

from __future__ import annotations

import inspect
import sys
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ecp210.control.model import Mechanics
from ecp210.control.reference import Reference
from ecp210.drivers.base import Driver, RigInfo
from ecp210.errors import ConfigError, ControllerError
from ecp210.rig.clock import Clock, HardwareClock, LockstepClock, RealTimeClock, clock_name
from ecp210.rig.config import Config, load_config
from ecp210.rig.loop import Executive, Live, RunResult
from ecp210.rig.safety import SafetySupervisor
from ecp210.rig.telemetry.handoff import TICK_BASE_FIELDS, Telemetry, TelemetryPort
from ecp210.sample import Controller, Output, Sample

if TYPE_CHECKING:
    from ecp210.rig.remote.change import ChangeQueue


def as_config(config: Config | str | Path) -> Config:
    """``config`` itself, or the file / shipped name it gives (``"paper"``) loaded."""
    if isinstance(config, Config):
        return config
    if isinstance(config, str | Path):
        return load_config(config)
    raise ConfigError(f"config {config!r}: give a Config, a TOML path or a shipped name")


def controller_for(cfg: Config) -> Controller:
    """The controller of ``[controller] type``: a built-in one with the model, observer, H∞
    settings and the control period of ``cfg``, or the user class of a
    ``python:package.module:Class`` type (:func:`user_controller`)."""
    from ecp210.control.controllers import make_controller
    from ecp210.control.settings import PYTHON_PREFIX

    if cfg.controller.type.startswith(PYTHON_PREFIX):
        return user_controller(cfg.controller.type, cfg)
    return make_controller(cfg.controller, cfg.model, cfg.observer, cfg.hinf, cfg.loop.period,
                           cfg.setpoints())


def user_controller(spec: str, cfg: Config) -> Controller:
    """Import ``Class`` of ``python:package.module:Class`` (the module from ``sys.path``),
    build it -- ``Class(config=cfg)`` when its constructor takes ``config``, else ``Class()``
    -- and adapt it as :func:`as_controller` does for ``ecp210.run(controller=...)``.

    Every failure up to a built object is a one-line :class:`ConfigError` (exit 2, before the
    driver opens) naming the type.
    """
    import importlib

    from ecp210.control.settings import PYTHON_PREFIX

    where = f"[controller] type = {spec!r}"
    module_name, _, class_name = spec[len(PYTHON_PREFIX):].partition(":")
    try:
        module = importlib.import_module(module_name)
    except Exception as exc:  # any import failure is the user's configuration
        raise ConfigError(f"{where}: cannot import {module_name!r} "
                          f"({type(exc).__name__}: {exc})") from None
    cls = getattr(module, class_name, None)
    if not isinstance(cls, type):
        raise ConfigError(f"{where}: module {module_name!r} has no class {class_name!r}")
    try:
        takes_config = "config" in inspect.signature(cls).parameters
    except (TypeError, ValueError):
        takes_config = False
    try:
        user = cls(config=cfg) if takes_config else cls()
    except Exception as exc:  # the user's constructor refused the config
        raise ConfigError(f"{where}: {class_name}() failed ({type(exc).__name__}: {exc})"
                          ) from None
    return as_controller(user, cfg)


class UserController:
    """Adapts a user's controller to the :class:`~ecp210.sample.Controller` contract.

    The user object needs ``step(t, sample)`` returning the force in N (a float); optionally
    ``reset(sample)`` or ``reset()`` (called with the first sample), ``name`` (default: the class
    name) and ``fields``, the names of extra signals to log: then ``step`` returns
    ``(u, signals)`` with one float per name. An :class:`~ecp210.sample.Output` (which can also
    hand the safety supervisor velocity estimates) is taken as it is. A ``step`` that returns
    anything else is a :class:`~ecp210.errors.ControllerError` (the run faults, 0 N).

    The setpoint: a ``step`` with a ``setpoint`` parameter gets the tick's
    :class:`~ecp210.control.reference.Setpoint` (``x1d x2d v a``, of ``reference``: the run's
    ``[reference]`` profile or constant ``[controller] x2d``) as ``step(t, sample,
    setpoint=...)``; with a ``[reference]`` profile (``log_setpoint``) the signals ``x1d``
    and ``x2d`` are logged ahead of the user's own (unless it logs fields of those names).
    """

    def __init__(self, user: Any, reference: Reference | None = None,
                 log_setpoint: bool = False) -> None:
        step = getattr(user, "step", None)
        if not callable(step):
            raise ConfigError(f"controller {user!r}: needs a step(t, sample) method returning "
                              "the force in N")
        self.name = str(getattr(user, "name", "") or type(user).__name__)
        fields = getattr(user, "fields", ())
        if isinstance(fields, str) or not all(isinstance(f, str) for f in fields):
            raise ConfigError(f"controller {self.name}: fields = {fields!r}: must be a "
                              "sequence of signal names")
        self.reference = Reference.constant(0.0, Mechanics()) if reference is None else reference
        try:
            self._wants = "setpoint" in inspect.signature(step).parameters
        except (TypeError, ValueError):
            self._wants = False
        self._log = log_setpoint and not {"x1d", "x2d"} & set(fields)
        self.fields = (("x1d", "x2d") if self._log else ()) + tuple(fields)
        self._step = step
        reset = getattr(user, "reset", None)
        self._reset: Any = None
        if callable(reset):
            takes = len(inspect.signature(reset).parameters)
            self._reset = reset if takes else (lambda sample: reset())

    def reset(self, sample: Sample) -> None:
        if self._reset is not None:
            self._reset(sample)

    def step(self, t: float, sample: Sample) -> Output:
        sp = self.reference.at(t)
        out = self._step(t, sample, setpoint=sp) if self._wants else self._step(t, sample)
        head = (sp.x1d, sp.x2d) if self._log else ()
        if isinstance(out, Output):
            return out._replace(signals=head + tuple(out.signals)) if head else out
        user = self.fields[len(head):]
        try:
            if user:
                u, signals = out
                signals = tuple(float(v) for v in signals)
                if len(signals) != len(user):
                    raise ValueError
                return Output(float(u), head + signals)
            return Output(float(out), head)
        except (TypeError, ValueError):
            want = (f"(u, {len(user)} signals {', '.join(user)})" if user
                    else "the force in N (a float)")
            raise ControllerError(f"controller {self.name}: step returned {out!r}; expected "
                                  f"{want}") from None


def as_controller(controller: Any, cfg: Config | None = None) -> Controller:
    """A built-in controller (a :class:`~ecp210.control.controllers.ControllerBase`) as it
    is, any other object through :class:`UserController` (following the reference of
    ``cfg``)."""
    from ecp210.control.controllers import ControllerBase

    if isinstance(controller, ControllerBase):
        return controller
    if cfg is None:
        return UserController(controller)
    return UserController(controller, cfg.setpoints(), bool(cfg.reference.profile.strip()))


def _is_lockstep(cfg: Config, driver: Driver) -> bool:
    mode = cfg.loop.clock
    if mode == "auto":
        return bool(driver.lockstep)
    if (mode == "lockstep") != bool(driver.lockstep):
        raise ConfigError(f"[loop] clock = {mode!r}: driver {driver.url} "
                          f"{'has' if driver.lockstep else 'has no'} virtual clock")
    return mode == "lockstep"


def _clock_for(cfg: Config, driver: Driver) -> Clock:
    """The clock ``[loop] clock`` asks for, with what the driver offers (see the module
    docstring); a hardware clock the driver cannot pace is a ConfigError."""
    lp = cfg.loop
    if _is_lockstep(cfg, driver):
        return LockstepClock(lp.period)
    clocks = getattr(driver, "clocks", ("realtime",))
    if lp.clock == "hardware" and "hardware" not in clocks:
        raise ConfigError(f"[loop] clock = 'hardware': driver {driver.url} offers "
                          f"{', '.join(clocks)}; a box streams with serial://...?stream=1 or can://...?stream=1")
    if lp.clock in ("auto", "hardware") and "hardware" in clocks:
        return HardwareClock(lp.period, driver.wait_sample,  # type: ignore[attr-defined]
                             timeout=cfg.driver.read_timeout, overrun=lp.overrun)
    return RealTimeClock(lp.period, spin=lp.spin, hold=lp.hold, overrun=lp.overrun)


def _driver_for(cfg: Config) -> Driver:
    from ecp210.drivers import open_driver, split_url

    url, mode = cfg.driver.url, cfg.loop.clock
    lockstep = None if mode == "auto" else mode == "lockstep"
    if split_url(url)[0] == "sim":
        return open_driver(url, settings=cfg.driver, period=cfg.loop.period, plant=cfg.plant,
                           lockstep=lockstep)
    if lockstep:
        raise ConfigError(f"[loop] clock = 'lockstep' needs a virtual clock; only sim:// has "
                          f"one, not {url}")
    return open_driver(url, settings=cfg.driver, period=cfg.loop.period)


def telemetry_for(cfg: Config, fields: tuple[str, ...], meta: Mapping[str, Any], *,
                  realtime: bool) -> Telemetry | None:
    """The telemetry with the sinks of ``[log]`` (MCAP file, Rerun), or None when there are
    none (``realtime``: a full buffer drops records rather than waits)."""
    log = cfg.log
    sinks: list[Any] = []
    if log.out:
        from ecp210.rig.telemetry.mcap_sink import McapSink

        sinks.append(McapSink(log.out, cfg.to_dict(), dict(meta), log.flush, zstd=log.zstd,
                              chunk_size=log.chunk_size, overwrite=log.overwrite))
    if log.rerun != "off":
        from ecp210.rig.telemetry.marks import segment_edges
        from ecp210.rig.telemetry.rerun_sink import RerunSink
        from ecp210.rig.telemetry.rerun_writer import limits_of

        sinks.append(RerunSink(log.rerun, log.rerun_addr, batch=log.batch,
                               avoid_cpu=cfg.loop.cpu, limits=limits_of(cfg.to_dict()),
                               edges=segment_edges(meta.get("reference"))))
    if not sinks:
        return None
    return Telemetry(fields, sinks, capacity=log.queue, realtime=realtime)


@dataclass
class Session:
    """Everything of one run, built by :func:`build`; :meth:`run` runs it once."""

    config: Config
    driver: Driver
    controller: Controller
    safety: SafetySupervisor
    clock: Clock
    telemetry: TelemetryPort | None
    info: RigInfo
    meta: dict[str, Any] = field(default_factory=dict)
    """What the log's configuration message says of the run (driver, controller, clock...)."""
    _done: bool = False

    @property
    def reference(self) -> Reference | None:
        """The setpoint profile the controller follows (None for a controller of its own
        making); :meth:`~ecp210.control.reference.Reference.hold` on it, between ticks,
        replaces the rest of the profile by a constant step (a live ``x2d`` change)."""
        ref = getattr(self.controller, "reference", None)
        return ref if isinstance(ref, Reference) else None

    def run(self, *, live: Live | None = None, handle_signals: bool = True,
            apply_knobs: bool = True, changes: ChangeQueue | None = None) -> RunResult:
        """Run the loop once (:class:`~ecp210.rig.loop.Executive`): to the end of
        ``[loop] duration``, a fault or a signal; the driver gets 0 N and is closed, the
        telemetry closed, whatever happens.

        ``handle_signals``: turn SIGINT/SIGTERM into a clean stop (main thread only);
        ``apply_knobs``: apply the real-time knobs of ``[loop]`` (lockstep runs: only the gc);
        ``changes``: the hand-off of live changes (``ecp210.rig.remote.server``).
        """
        if self._done:
            raise ConfigError("this session has run already; build a new one")
        try:
            ex = Executive(self.config, self.driver, self.controller, self.safety,
                           self.telemetry, self.clock, live=live,
                           handle_signals=handle_signals, apply_knobs=apply_knobs,
                           changes=changes)
        except BaseException:
            self.close()
            raise
        self._done = True
        return ex.run()

    def close(self) -> None:
        """Release a session that was not run: 0 N, driver and telemetry closed."""
        if self._done:
            return
        self._done = True
        try:
            self.driver.close()
        finally:
            if self.telemetry is not None:
                self.telemetry.close()

    def __enter__(self) -> Session:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def build(config: Config | str | Path, *, controller: Any = None, driver: Driver | None = None,
          out: str | Path | None = None, duration: float | None = None,
          overwrite: bool | None = None, telemetry: TelemetryPort | bool | None = True,
          clock: Clock | None = None, meta: Mapping[str, Any] | None = None) -> Session:
    """Build (and open the driver of) one run.

    Parameters
    ----------
    config : Config, path or shipped name
        The configuration; ``out``, ``overwrite`` and ``duration`` override ``[log] out``,
        ``[log] overwrite`` (replace an existing log file) and ``[loop] duration``.
    controller : object, optional
        Default: the built-in controller of ``[controller] type``. Any object with
        ``step(t, sample) -> float`` (see :class:`UserController`).
    driver : Driver, optional
        Default: the driver of ``[driver] url`` (``sim://`` with ``[plant]``). Opened here if
        it is not open yet; owned by the session from then on.
    telemetry : TelemetryPort, None or True
        True (default): the sinks of ``[log]``; None: no telemetry; or one of the caller's.
    clock : Clock, optional
        Default: lockstep or real time as ``[loop] clock`` and the driver say.
    meta : mapping, optional
        Extra entries of the log's configuration message (e.g. ``label``).
    """
    cfg = as_config(config)
    log_over: dict[str, Any] = {} if out is None else {"out": str(out)}
    if overwrite is not None:
        log_over["overwrite"] = overwrite
    loop_over: dict[str, Any] = {} if duration is None else {"duration": duration}
    if log_over or loop_over:
        cfg = cfg.with_overrides(log=log_over, loop=loop_over)
    ctrl = controller_for(cfg) if controller is None else as_controller(controller, cfg)
    if cfg.log.out and telemetry is True:
        from ecp210.rig.telemetry.mcap_sink import check_output

        check_output(cfg.log.out, cfg.log.overwrite)  # before the driver opens
    drv = _driver_for(cfg) if driver is None else driver
    tel: TelemetryPort | None = None
    try:
        info = drv.open()
        if clock is None:
            clock = _clock_for(cfg, drv)
        lockstep = not clock.realtime
        lp = cfg.loop
        fields = TICK_BASE_FIELDS + tuple(ctrl.fields)
        info_meta = {"driver_url": drv.url, "rig_info": info.to_dict(),
                     "controller": ctrl.name, "clock": clock_name(clock),
                     "argv": sys.argv[1:], "epoch_ns": time.time_ns(), **(meta or {})}
        reference = getattr(ctrl, "reference", None)
        if cfg.reference.profile.strip() and isinstance(reference, Reference):
            info_meta["reference"] = reference.table()
        tel = (telemetry_for(cfg, fields, info_meta, realtime=not lockstep)
               if telemetry is True else telemetry or None)
        safety = SafetySupervisor(cfg.safety, lp.max_missed)
        return Session(cfg, drv, ctrl, safety, clock, tel, info, info_meta)
    except BaseException:
        try:
            drv.close()
        finally:
            if tel is not None:
                tel.close()
        raise


def run(config: Config | str | Path, *, controller: Any = None, driver: Driver | None = None,
        out: str | Path | None = None, duration: float | None = None,
        overwrite: bool | None = None, meta: Mapping[str, Any] | None = None,
        live: Live | None = None, handle_signals: bool = True,
        control: str | None = None, control_token: str | None = None) -> RunResult:
    """Build one run (:func:`build`) and run it; the public :func:`ecp210.run`.

    ``out``: the MCAP log (default ``[log] out``; ``""`` for none); ``control``: serve live
    changes on this address while it runs (a Unix socket path or ``tcp://127.0.0.1:PORT``,
    docs/live.md), a TCP one with ``control_token`` (default: a new one, written to the token
    file beside the log, ``RUN.mcap.token``). Returns the :class:`~ecp210.rig.loop.RunResult`
    (exit code, message, ticks, counters).
    """
    if control is None:
        session = build(config, controller=controller, driver=driver, out=out,
                        duration=duration, overwrite=overwrite, meta=meta)
        return session.run(live=live, handle_signals=handle_signals)
    from ecp210.rig.remote.auth import token_path
    from ecp210.rig.remote.server import ControlServer

    log = as_config(config).log.out if out is None else str(out)
    with ControlServer(control, token=control_token,  # listening before the driver opens
                       token_file=token_path(log) if log else None) as server:
        session = build(config, controller=controller, driver=driver, out=out,
                        duration=duration, overwrite=overwrite, meta=meta)
        return session.run(live=live, handle_signals=handle_signals,
                           changes=server.serve(session))
