"""Validated settings dataclasses shared by every sub-package.

A settings class is a frozen dataclass deriving from :class:`Settings`; each field carries a
check in its metadata (see :func:`param`). Construction validates every field and raises
:class:`~ecp210.errors.ConfigError` with one line naming the key, the value and what is allowed.
:func:`from_mapping` builds a settings object from a TOML table and rejects unknown keys.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import typing
from collections.abc import Callable, Iterator, Mapping
from typing import Any, TypeVar

from ecp210.errors import ConfigError

Check = Callable[[Any], str | None]
"""A check returns ``None`` when the value is allowed, else a description of what is allowed.

The checks built here also say what they allow as data (:func:`rule`): the text of
:func:`allowed` and the JSON Schema fragment of :func:`schema_of`, from which the config's JSON
Schema and its reference (docs/config.md) are generated."""

S = TypeVar("S", bound="Settings")


def rule(check: Check, allowed: str, schema: dict[str, Any]) -> Check:
    """``check`` carrying what it allows: ``allowed`` (its refusal's text) and the JSON Schema
    fragment ``schema`` that accepts the same values (as far as JSON Schema can say)."""
    check.allowed = allowed  # type: ignore[attr-defined]
    check.schema = schema  # type: ignore[attr-defined]
    return check


def allowed(check: Check) -> str:
    """What ``check`` allows, as text ("" for a check not made by :func:`rule`)."""
    return str(getattr(check, "allowed", ""))


def schema_of(check: Check) -> dict[str, Any]:
    """The JSON Schema fragment of ``check`` (``{}``, anything, for one not made by
    :func:`rule`)."""
    return dict(getattr(check, "schema", {}))


def bounds(lo: float, hi: float, lo_open: bool = False, hi_open: bool = False) -> dict[str, Any]:
    """JSON Schema bounds of the interval from ``lo`` to ``hi`` (infinite ends: none)."""
    out: dict[str, Any] = {}
    if math.isfinite(lo):
        out["exclusiveMinimum" if lo_open else "minimum"] = lo
    if math.isfinite(hi):
        out["exclusiveMaximum" if hi_open else "maximum"] = hi
    return out


def param(default: Any, check: Check, doc: str = "", unit: str = "") -> Any:
    """A dataclass field with a validity check, a one-line description and a unit."""
    return dataclasses.field(default=default, metadata={"check": check, "doc": doc, "unit": unit})


def _finite(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


def real(lo: float = -math.inf, hi: float = math.inf, *, lo_open: bool = False,
         hi_open: bool = False) -> Check:
    """A finite real number in an interval; ``real(0, lo_open=True)`` is ``> 0``."""
    lb = "(" if lo_open else "["
    rb = ")" if hi_open else "]"
    if math.isinf(lo) and math.isinf(hi):
        allowed = "a finite number"
    elif math.isinf(hi):
        allowed = f"a finite number {'>' if lo_open else '>='} {lo:g}"
    elif math.isinf(lo):
        allowed = f"a finite number {'<' if hi_open else '<='} {hi:g}"
    else:
        allowed = f"a finite number in {lb}{lo:g}, {hi:g}{rb}"

    def check(v: Any) -> str | None:
        if not _finite(v):
            return allowed
        if (v <= lo if lo_open else v < lo) or (v >= hi if hi_open else v > hi):
            return allowed
        return None

    return rule(check, allowed, {"type": "number", **bounds(lo, hi, lo_open, hi_open)})


def positive(hi: float = math.inf) -> Check:
    """A finite number > 0 (and <= ``hi``)."""
    return real(0.0, hi, lo_open=True)


def nonneg(hi: float = math.inf) -> Check:
    """A finite number >= 0 (and <= ``hi``)."""
    return real(0.0, hi)


def integer(lo: int | None = None, hi: int | None = None) -> Check:
    """An integer in ``[lo, hi]``."""
    parts = [f">= {lo}" if lo is not None else "", f"<= {hi}" if hi is not None else ""]
    allowed = "an integer " + " and ".join(p for p in parts if p) if any(parts) else "an integer"

    allowed = allowed.strip()

    def check(v: Any) -> str | None:
        if not isinstance(v, int) or isinstance(v, bool):
            return allowed
        if (lo is not None and v < lo) or (hi is not None and v > hi):
            return allowed
        return None

    return rule(check, allowed, {"type": "integer", **bounds(
        -math.inf if lo is None else lo, math.inf if hi is None else hi)})


def choice(*options: Any) -> Check:
    """One of a fixed set of values."""
    allowed = "one of " + ", ".join(repr(o) for o in options)

    def check(v: Any) -> str | None:
        return None if isinstance(v, type(options[0])) and v in options else allowed

    return rule(check, allowed, {"enum": list(options)})


def boolean() -> Check:
    """``true`` or ``false``."""
    return rule(lambda v: None if isinstance(v, bool) else "true or false", "true or false",
                {"type": "boolean"})


def text() -> Check:
    """Any string without a NUL character (none can reach a path, a URL or a log)."""
    return rule(lambda v: None if isinstance(v, str) and "\0" not in v
                else "a string without NUL", "a string without NUL",
                {"type": "string", "pattern": "^[^\\u0000]*$"})


def matrix(n: int, m: int) -> Check:
    """An ``n`` x ``m`` nested list of finite numbers."""
    allowed = f"a {n}x{m} array of finite numbers"

    def check(v: Any) -> str | None:
        if not isinstance(v, list | tuple) or len(v) != n:
            return allowed
        for row in v:
            if not isinstance(row, list | tuple) or len(row) != m or not all(map(_finite, row)):
                return allowed
        return None

    row = {"type": "array", "items": {"type": "number"}, "minItems": m, "maxItems": m}
    return rule(check, allowed, {"type": "array", "items": row, "minItems": n, "maxItems": n})


def vector(n: int, lo: float = -math.inf, hi: float = math.inf, *,
           hi_open: bool = False) -> Check:
    """A list of ``n`` finite numbers, each in ``[lo, hi]`` (``hi_open``: ``[lo, hi)``)."""
    rb = ")" if hi_open else "]"
    allowed = f"a list of {n} finite numbers" + (
        f" in [{lo:g}, {hi:g}{rb}" if math.isfinite(lo) or math.isfinite(hi) else "")

    def check(v: Any) -> str | None:
        if (not isinstance(v, list | tuple) or len(v) != n
                or not all(_finite(x) and lo <= x and (x < hi if hi_open else x <= hi)
                           for x in v)):
            return allowed
        return None

    return rule(check, allowed, {"type": "array", "items": {"type": "number", **bounds(lo, hi)},
                                 "minItems": n, "maxItems": n})


def either(*checks: Check) -> Check:
    """Allowed when any of the checks allows the value."""

    def check(v: Any) -> str | None:
        reasons = []
        for c in checks:
            r = c(v)
            if r is None:
                return None
            reasons.append(r)
        return " or ".join(reasons)

    check.allowed = Deferred(lambda: " or ".join(map(allowed, checks)))  # type: ignore[attr-defined]
    check.schema = Deferred(lambda: {"anyOf": [schema_of(c) for c in checks]})  # type: ignore[attr-defined]
    return check


class Deferred(Mapping[str, Any]):
    """A check's ``allowed`` text or ``schema`` fragment computed when it is read, for a check
    whose values are known only then (the registered control laws: a lab's entry points load
    on first use, not when the settings are declared)."""

    def __init__(self, make: Callable[[], Any]) -> None:
        self._make = make

    def __getitem__(self, key: str) -> Any:
        return self._make()[key]

    def __iter__(self) -> Iterator[str]:
        return iter(self._make())

    def __len__(self) -> int:
        return len(self._make())

    def __str__(self) -> str:
        return str(self._make())


def _freeze(v: Any) -> Any:
    if isinstance(v, list):
        return tuple(_freeze(x) for x in v)
    return v


@dataclasses.dataclass(frozen=True)
class Settings:
    """Base of validated frozen settings; subclasses declare fields with :func:`param`."""

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if isinstance(v, Settings):
                continue
            check = f.metadata.get("check")
            if check is None:
                continue
            reason = check(v)
            if reason is not None:
                unit = f.metadata.get("unit")
                suffix = f" ({unit})" if unit else ""
                raise ConfigError(f"{f.name} = {v!r}: must be {reason}{suffix}")
            if isinstance(v, int) and not isinstance(v, bool) and isinstance(f.default, float):
                object.__setattr__(self, f.name, float(v))
            elif isinstance(v, list):
                object.__setattr__(self, f.name, _freeze(v))
        self.validate()

    def validate(self) -> None:
        """Cross-field checks; override and raise :class:`ConfigError`."""

    def replace(self: S, **changes: Any) -> S:
        """A copy with some fields changed, validated again."""
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        """Plain nested dict (tuples as lists), the form written back to TOML."""
        out: dict[str, Any] = {}
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            out[f.name] = v.to_dict() if isinstance(v, Settings) else _thaw(v)
        return out


def _thaw(v: Any) -> Any:
    if isinstance(v, tuple):
        return [_thaw(x) for x in v]
    return v


def from_mapping(cls: type[S], data: Mapping[str, Any], where: str) -> S:
    """Build ``cls`` from a TOML table; ``where`` prefixes errors (``"paper.toml: [plant]"``).

    Unknown keys, wrong types and out-of-range values raise :class:`ConfigError` with one line.
    Nested settings (sub-tables such as ``[plant.w1]``) are built recursively.
    """
    if not isinstance(data, Mapping):
        raise ConfigError(f"{where}: must be a table, got {data!r}")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise ConfigError(
            f"{where}: unknown key {unknown[0]!r}; allowed keys: {', '.join(sorted(fields))}"
        )
    kwargs: dict[str, Any] = {}
    for name, value in data.items():
        f = fields[name]
        sub = f.type if isinstance(f.type, type) else _resolve(cls, f.name)
        if isinstance(sub, type) and issubclass(sub, Settings):
            kwargs[name] = from_mapping(sub, value, f"{where[:-1]}.{name}]"
                                        if where.endswith("]") else f"{where}.{name}")
        else:
            kwargs[name] = value
    try:
        return cls(**kwargs)
    except ConfigError as exc:
        raise ConfigError(f"{where} {exc}") from None


@functools.cache
def _hints(cls: type) -> dict[str, Any]:
    """The resolved annotations of a settings class (evaluating them costs ~0.1 ms a class)."""
    return typing.get_type_hints(cls)


def _resolve(cls: type, name: str) -> Any:
    return _hints(cls).get(name)
