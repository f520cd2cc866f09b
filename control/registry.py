"""The controller registry: one declaration (:class:`Law`) per control law.

A law says once what every part of the stack needs to know about it: its name, the
``[controller]`` settings it reads (their checks and units are the settings' own,
:class:`~ecp210.control.settings.ControllerSettings`) and its own settings
(``[controller.options]``, :attr:`Law.options`), the signals it logs with their units,
the keys ``ecp210 set`` may change while it runs, the knobs ``ecp210 tune`` searches (with
their ranges and scaling), the id of its compiled kernel when it has one (the sweep's compiled
loop runs those; the others sweep through single runs), the factory that builds it and the
design condition a configuration of it must meet. ``make_controller``, the configuration's
checks, ``ecp210 set/get``, the sweep, ``ecp210 tune``, the CLI help and docs read it here.

The built-in laws are declared in :mod:`ecp210.control.laws`. A lab's own package adds one
with an entry point of the group :data:`GROUP` naming a :class:`Law` (python-can's
``can.interface`` pattern), e.g. in its ``pyproject.toml``::

    [project.entry-points."ecp210.controller"]
    mylaw = "mylab.mylaw:LAW"

or in code with :func:`register`. Entry points are read on the first look-up.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from ecp210.errors import ConfigError
from ecp210.settings import Deferred, Settings

if TYPE_CHECKING:
    from ecp210.control.model import Mechanics
    from ecp210.control.reference import Reference
    from ecp210.control.settings import ControllerSettings, HinfSettings, ObserverSettings
    from ecp210.sample import Controller

GROUP = "ecp210.controller"
"""The entry-point group a package registers laws in (each entry point: a :class:`Law`)."""


@dataclass(frozen=True)
class Knob:
    """One setting ``ecp210 tune`` searches: ``[section] keys`` (all set to one value; element
    ``index`` of a list setting when given) over ``[lo, hi]``, linear or logarithmic (``lo``
    and ``hi`` of one sign) in a normalised coordinate in [0, 1]. Section ``hinf`` keys
    ``K1`` / ``K2`` are the u∞ gains P[0][0] / P[0][1] of (42) (:mod:`ecp210.rig.lab.knobs`)."""

    section: str
    keys: tuple[str, ...]
    lo: float
    hi: float
    log: bool
    doc: str
    index: int | None = None

    def __post_init__(self) -> None:
        if self.log and not (self.lo * self.hi > 0.0):
            raise ConfigError(f"knob {self.name}: a log scale needs lo and hi of one sign, "
                              f"not {self.lo:g}, {self.hi:g}")

    @property
    def name(self) -> str:
        return "=".join(self.keys) + ("" if self.index is None else f"[{self.index}]")

    def value(self, z: float) -> float:
        """The setting at normalised coordinate ``z`` ∈ [0, 1], to 6 significant digits (what
        is run is what the config file says)."""
        z = min(1.0, max(0.0, float(z)))
        if self.log:
            sign = math.copysign(1.0, self.lo)
            lo = abs(self.lo)
            v = sign * math.exp(math.log(lo) + z * math.log(self.hi / self.lo))
        else:
            v = self.lo + z * (self.hi - self.lo)
        return float(f"{v:.6g}")

    def coord(self, v: float) -> float:
        """The normalised coordinate of setting ``v`` (clipped to [0, 1]; a value outside a
        log knob's sign: its nearest end)."""
        if self.log:
            if v / self.lo <= 0.0:
                return 0.0
            z = math.log(v / self.lo) / math.log(self.hi / self.lo)
        else:
            z = (v - self.lo) / (self.hi - self.lo)
        return min(1.0, max(0.0, z))


Factory = Callable[..., "Controller"]
"""``factory(law, controller, model, observer, hinf, period, reference) -> Controller``: the
settings sections, the model, the control period (s) and the setpoints to follow; raises
:class:`~ecp210.errors.DesignError` when a design condition fails. A controller that takes live
changes has ``prepare(controller, x2d) -> apply(t)`` (docs/live.md)."""


@dataclass(frozen=True)
class Law:
    """One control law, declared once (module docstring)."""

    name: str
    doc: str
    factory: Factory
    signals: tuple[tuple[str, str], ...]
    """The signals a tick logs (the controller's ``fields``), each with its unit."""
    settings: tuple[str, ...] = ()
    """The ``[controller]`` keys the law reads (beside the setpoint, warm-up, time base and
    the setpoint geometry)."""
    live: tuple[str, ...] = ()
    """The ``[controller]`` keys ``ecp210 set`` may change while it runs (beside x2d)."""
    knobs: tuple[Knob, ...] = ()
    """What ``ecp210 tune --start`` a configuration of this law searches."""
    kernel: float | None = None
    """The law's id in the compiled controller kernel (:data:`ecp210.control.kernel.LAW`),
    None when it has a Python step only."""
    design: Callable[[ControllerSettings, Mechanics], str] | None = None
    """The condition a configuration must meet, checked when it is loaded: '' when it holds,
    else why not (the sliding laws' (18); ``[controller] sliding_check`` says whether that
    refuses the file or warns)."""
    options: type[Settings] | None = None
    """The law's own settings (``[controller.options]``: a :class:`~ecp210.settings.Settings`
    class whose fields carry the checks, descriptions and units); None: it has none. A live
    key or knob of one is ``options.KEY``."""
    hinf_keys: tuple[str, ...] = ()
    """The live keys that act through the H∞ stage (the q3 integral of u∞): live only while
    ``[hinf]`` is enabled."""

    @property
    def fields(self) -> tuple[str, ...]:
        return tuple(n for n, _ in self.signals)

    def options_of(self, controller: ControllerSettings) -> Any:
        """The law's own settings of ``controller`` (``[controller.options]`` built into
        :attr:`options`, validated: ConfigError naming the key); ConfigError when the table
        is set for a law that has none."""
        from ecp210.settings import from_mapping

        if self.options is None:
            if controller.options:
                raise ConfigError(f"[controller.options]: law {self.name!r} has no settings of "
                                  f"its own (keys given: {', '.join(controller.options)})")
            return None
        return from_mapping(self.options, controller.options, "[controller.options]")

    def build(self, controller: ControllerSettings, model: Mechanics,
              observer: ObserverSettings, hinf: HinfSettings, period: float,
              reference: Reference | None = None) -> Controller:
        return self.factory(self, controller, model, observer, hinf, period, reference)


_LAWS: dict[str, Law] = {}
_loaded = False


def register(law: Law, *, replace: bool = False) -> Law:
    """Add ``law`` (ConfigError when its name is taken, unless ``replace``, or is not a law
    name: letters, digits, ``-`` and ``_``, not ``python:...``)."""
    if not isinstance(law, Law):
        raise ConfigError(f"controller registry: {law!r} is not an ecp210.control.registry.Law")
    name = law.name
    if not name or not all(ch.isalnum() or ch in "-_" for ch in name):
        raise ConfigError(f"controller {name!r}: a law's name is letters, digits, '-' and '_'")
    _load()
    if name in _LAWS and not replace and _LAWS[name] is not law:
        raise ConfigError(f"controller {name!r}: already registered")
    _LAWS[name] = law
    return law


def unregister(name: str) -> None:
    """Remove a registered law (a test's, a lab's)."""
    _load()
    _LAWS.pop(name, None)


def _load() -> None:
    """The built-in laws, then every entry point of :data:`GROUP` (once)."""
    global _loaded
    if _loaded:
        return
    _loaded = True
    from importlib.metadata import entry_points

    import ecp210.control.laws  # noqa: F401  (registers the built-in laws)

    for ep in entry_points(group=GROUP):
        try:
            law = ep.load()
        except Exception as exc:  # a broken plug-in is a configuration error, one line
            raise ConfigError(f"entry point {ep.name} = {ep.value!r} ({GROUP}): cannot "
                              f"load: {exc}") from None
        if not isinstance(law, Law) or law.name != ep.name:
            raise ConfigError(f"entry point {ep.name} = {ep.value!r} ({GROUP}): must name "
                              f"a Law called {ep.name!r}")
        register(law)


def names() -> tuple[str, ...]:
    """The registered laws' names (built-in first)."""
    _load()
    return tuple(_LAWS)


def laws() -> tuple[Law, ...]:
    """Every registered law."""
    _load()
    return tuple(_LAWS.values())


def find(name: str) -> Law | None:
    """The law called ``name`` (None: no such law)."""
    _load()
    return _LAWS.get(name)


def law(name: str, where: str = "[controller] type") -> Law:
    """The law called ``name``; ConfigError naming ``where`` and the laws there are."""
    found = find(name)
    if found is None:
        raise ConfigError(f"{where} = {name!r}: no such controller (registered: "
                          f"{', '.join(names())}; or 'python:package.module:Class')")
    return found


def registered() -> Any:
    """A settings check: the name of a registered law (its ``allowed`` text and schema are
    the names registered when they are read)."""
    def text() -> str:
        return "one of " + ", ".join(repr(n) for n in names())

    def check(v: Any) -> str | None:
        return None if isinstance(v, str) and find(v) is not None else text()

    check.allowed = Deferred(text)  # type: ignore[attr-defined]
    check.schema = Deferred(lambda: {"enum": list(names())})  # type: ignore[attr-defined]
    return check
