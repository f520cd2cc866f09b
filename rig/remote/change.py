"""Live-settable keys, their validation, and the change handed to the loop (docs/live.md).

A request ``{"controller.beta": 0.5, "reference.x2d": 0.01}`` becomes a :class:`Change` on the
control server's thread: the keys must be in :func:`live_keys` (the running law's gains of
``Law.live`` of :mod:`ecp210.control.registry`, the setpoint, the safety limits), the new
configuration is built through :meth:`Config.with_overrides` -- exactly the checks of the file,
cross-section ones included (the setpoint and its x1d inside the travel window, the sliding
condition (18), the gains' upper bounds) -- a gain moves at most :data:`LIVE_FACTOR` times per
change, a safety limit may only become tighter, and the controller builds its part
(:meth:`prepare`) there and then. The loop takes the finished, immutable change from a
:class:`ChangeQueue` at a tick boundary and applies the whole group at once.
"""

from __future__ import annotations

import dataclasses
import json
from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from ecp210.errors import ChangeRejected, ConfigError
from ecp210.rig.config import Config

if TYPE_CHECKING:
    from ecp210.rig.loop import Executive

SETPOINT = "reference.x2d"
"""The cart-2 setpoint; ``controller.x2d`` is the same key."""

ALIASES = {"controller.x2d": SETPOINT}

SAFETY_TIGHTER: dict[str, int] = {
    "force_limit": -1, "x1_min": 1, "x1_max": -1, "x2_min": 1, "x2_max": -1,
    "dx_limit": -1, "v_limit": -1, "stale_ticks": -1,
}
"""Live ``[safety]`` keys and the only direction each may move: -1 down, +1 up (tighter)."""

MAX_KEYS = 64
"""Keys in one request at most."""

LIVE_FACTOR = 10.0
"""The step limit of a live change: a nonzero gain (each element of a list) moves at most this
factor up or down in one change, keeping its sign; from or to 0 only its bounds apply."""


def live_keys(cfg: Config, controller: Any = None) -> tuple[str, ...]:
    """Every key a run of ``cfg`` takes while it runs (canonical names): the safety limits,
    and for a registered law (``controller``, when given, must be one: a user's object has no
    ``prepare``) the setpoint and its live gains (``Law.live``; those of ``Law.hinf_keys``,
    the q3 integral's, only while ``[hinf]`` is enabled, as u∞ carries it)."""
    from ecp210.control.registry import find

    law = find(cfg.controller.type)
    builtin = law is not None and (controller is None or hasattr(controller, "prepare"))
    live, via_hinf = (law.live, law.hinf_keys) if law else ((), ())
    gains = [g for g in live if cfg.hinf.enabled or g not in via_hinf]
    own = ((SETPOINT, *(f"controller.{g}" for g in gains)) if builtin else ())
    return own + tuple(f"safety.{k}" for k in SAFETY_TIGHTER)


def config_keys(cfg: Config) -> tuple[str, ...]:
    """Every ``section.key`` of the configuration (what ``get`` can read)."""
    return tuple(f"{s}.{k}" for s, sec in cfg.to_dict().items() for k in sec)


def canonical(key: object) -> str:
    """The canonical name of a key (``controller.x2d`` is ``reference.x2d``)."""
    if not isinstance(key, str):
        raise ChangeRejected(f"key {key!r}: must be a string 'section.key'")
    return ALIASES.get(key, key)


def value_of(cfg: Config, key: str) -> Any:
    """The value of ``section.key`` in ``cfg`` (tuples as lists; ``controller.options.KEY``:
    a registered law's own setting); ChangeRejected if unknown."""
    section, name = split(key)
    data = getattr(cfg, section, None) if section in _sections() else None
    head, _, rest = name.partition(".")
    if data is None or head not in {f.name for f in dataclasses.fields(data)}:
        raise ChangeRejected(f"{key!r}: no such key (section.key, e.g. controller.beta)")
    v = getattr(data, head)
    if rest:  # controller.options.KEY: the law's own setting, its default if not written
        from ecp210.control.registry import find

        law = find(cfg.controller.type) if section == "controller" else None
        own = law.options_of(data) if law is not None and law.options is not None else None
        if own is None or rest not in {f.name for f in dataclasses.fields(own)}:
            raise ChangeRejected(f"{key!r}: no such key (section.key, e.g. controller.beta)")
        v = getattr(own, rest)
    return v.to_dict() if hasattr(v, "to_dict") else _thaw(v)


def nested(name: str, value: Any) -> dict[str, Any]:
    """``{"options": {"kp": v}}`` of ``("options.kp", v)``: a key of a section as the
    overrides of :meth:`Config.with_overrides` take it."""
    head, _, rest = name.partition(".")
    return {head: nested(rest, value) if rest else value}


def split(key: str) -> tuple[str, str]:
    """``(section, name)`` of a key in the configuration (``reference.x2d``: the
    ``[controller] x2d`` of today's constant setpoint)."""
    key = canonical(key)
    if key == SETPOINT:
        return "controller", "x2d"
    section, _, name = key.partition(".")
    return section, name


def _sections() -> tuple[str, ...]:
    return tuple(f.name for f in dataclasses.fields(Config))


def _thaw(v: Any) -> Any:
    return [_thaw(x) for x in v] if isinstance(v, tuple) else v


@dataclass(frozen=True)
class Change:
    """One validated group of keys, built before the loop sees it."""

    id: int
    config: Config
    """The whole configuration once applied."""
    values: tuple[tuple[str, Any], ...]
    """Canonical key -> new value, in request order."""
    was: tuple[tuple[str, Any], ...]
    """The same keys' values before."""
    controller: Callable[[float], None] | None
    """Applies the controller's part in the tick thread, given the tick's time (None: no
    controller key)."""
    safety: Any
    """The new :class:`~ecp210.rig.settings.SafetySettings` (None: unchanged)."""
    text: str
    """The ``set`` event's JSON after its tick and time: ``"id": .., "set": {..}, "was": {..}}``."""


def prepare_change(cfg: Config, controller: Any, request: object, change_id: int) -> Change:
    """Validate ``request`` (a mapping ``section.key`` -> value) against the running ``cfg``
    and build the :class:`Change`; :class:`ChangeRejected` with one line otherwise."""
    if not isinstance(request, Mapping) or not request:
        raise ChangeRejected("'set' needs a non-empty object {\"section.key\": value, ...}")
    if len(request) > MAX_KEYS:
        raise ChangeRejected(f"{len(request)} keys in one change; at most {MAX_KEYS}")
    allowed = live_keys(cfg, controller)
    values: dict[str, Any] = {}
    for raw, value in request.items():
        key = canonical(raw)
        if key in values:
            raise ChangeRejected(f"{raw!r}: given twice (controller.x2d is reference.x2d)")
        if key not in allowed:
            value_of(cfg, key)  # an unknown key says so
            name = getattr(controller, "name", cfg.controller.type)
            raise ChangeRejected(f"{raw!r}: not live-settable with controller "
                                 f"{name!r}; live keys: {', '.join(allowed)}")
        values[key] = value
    over: dict[str, dict[str, Any]] = {}
    for key, value in values.items():
        section, name = split(key)
        head, part = next(iter(nested(name, value).items()))
        sec = over.setdefault(section, {})
        sec[head] = {**sec.get(head, {}), **part} if isinstance(part, dict) else part
    try:
        new = cfg.with_overrides(**over)
    except ConfigError as exc:
        raise ChangeRejected(str(exc).removeprefix("override: ")) from None
    was = {k: value_of(cfg, k) for k in values}
    for key in values:
        section, _, name = key.partition(".")
        if section == "safety":
            _tighter(name, was[key], getattr(new.safety, name))
        elif key != SETPOINT:
            _step(key, was[key], value_of(new, key))
    x2d = new.controller.x2d if SETPOINT in values else None
    apply = None
    try:
        if x2d is not None:  # with a [reference] profile the config's x2d is not checked
            new.check_setpoint(x2d, SETPOINT)
        if "controller" in over:
            apply = controller.prepare(new.controller, x2d)
    except ConfigError as exc:
        raise ChangeRejected(str(exc)) from None
    now = {k: value_of(new, k) for k in values}
    text = (f'"id": {change_id}, "set": {json.dumps(now, allow_nan=False)}, '
            f'"was": {json.dumps(was, allow_nan=False)}}}')
    return Change(change_id, new, tuple(now.items()), tuple(was.items()), apply,
                  new.safety if "safety" in over else None, text)


def _tighter(name: str, old: float, new: float) -> None:
    way = SAFETY_TIGHTER[name]
    if (new - old) * way < 0:
        word = "raised" if way < 0 else "lowered"
        raise ChangeRejected(f"safety.{name} = {new!r}: a running loop's limits only get "
                             f"tighter; it cannot be {word} past {old!r}")


def _step(key: str, old: Any, new: Any) -> None:
    pairs = zip(old, new, strict=True) if isinstance(old, list) else ((old, new),)
    for a, b in pairs:
        if a and b and not (a * b > 0 and abs(a) / LIVE_FACTOR <= abs(b) <= abs(a) * LIVE_FACTOR):
            raise ChangeRejected(f"{key} = {new!r}: a live change moves a gain at most "
                                 f"{LIVE_FACTOR:g}x from its value {old!r} (set it in steps)")


class ChangeQueue:
    """The hand-off between the control server's thread and the loop, without a lock: the
    server appends finished :class:`Change` objects to ``inbox`` (``deque.append`` is atomic),
    the loop checks ``inbox`` once a tick (one truth test), applies what it pops and appends
    ``(id, tick, t)`` to ``applied``; ``config`` is what the loop runs with now, ``closed``
    that it takes no more (the run ended)."""

    def __init__(self, config: Config) -> None:
        self.inbox: deque[Change] = deque()
        self.applied: deque[tuple[int, int, float]] = deque()
        self.config = config
        self.closed = False
        self.executive: Executive | None = None
        """The running loop (its tick time ``t`` dates the server's events)."""
        self.report: Callable[[], str] | None = None
        """What the server has seen, for the loop's ``control`` event before its ``stop``."""

    @property
    def t(self) -> float:
        """The loop's latest tick time (s), 0 before it runs."""
        ex = self.executive
        return ex.t if ex is not None else 0.0
