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
from collections.abc import Callable, Mapping
from typing import Any, TypeVar

from ecp210.errors import ConfigError

Check = Callable[[Any], str | None]
"""A check returns ``None`` when the value is allowed, else a description of what is allowed."""

S = TypeVar("S", bound="Settings")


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

    return check


def positive() -> Check:
    """A finite number > 0."""
    return real(0.0, lo_open=True)


def nonneg() -> Check:
    """A finite number >= 0."""
    return real(0.0)


def integer(lo: int | None = None, hi: int | None = None) -> Check:
    """An integer in ``[lo, hi]``."""
    parts = [f">= {lo}" if lo is not None else "", f"<= {hi}" if hi is not None else ""]
    allowed = "an integer " + " and ".join(p for p in parts if p) if any(parts) else "an integer"

    def check(v: Any) -> str | None:
        if not isinstance(v, int) or isinstance(v, bool):
            return allowed.strip()
        if (lo is not None and v < lo) or (hi is not None and v > hi):
            return allowed.strip()
        return None

    return check


def choice(*options: Any) -> Check:
    """One of a fixed set of values."""
    allowed = "one of " + ", ".join(repr(o) for o in options)

    def check(v: Any) -> str | None:
        return None if isinstance(v, type(options[0])) and v in options else allowed

    return check


def boolean() -> Check:
    """``true`` or ``false``."""
    return lambda v: None if isinstance(v, bool) else "true or false"


def text() -> Check:
    """Any string without a NUL character (none can reach a path, a URL or a log)."""
    return lambda v: None if isinstance(v, str) and "\0" not in v else "a string without NUL"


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

    return check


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

    return check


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

    return check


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
