"""Argument checks of the design functions (python-control style: keyword-only arguments, so an
unknown keyword is a ``TypeError`` naming it; a bad value is a :class:`DesignError` naming it).

Reuses the checks of :mod:`ecp210.settings`, so a design function and a config file reject the
same values with the same words.
"""

from __future__ import annotations

from typing import Any

from ecp210.errors import DesignError
from ecp210.settings import Check


def require(name: str, value: Any, check: Check, where: str = "") -> None:
    """Raise :class:`DesignError` ``"<where>: <name> = <value>: must be <allowed>"`` unless
    ``check`` allows ``value``."""
    reason = check(value)
    if reason is not None:
        prefix = f"{where}: " if where else ""
        raise DesignError(f"{prefix}{name} = {value!r}: must be {reason}")
