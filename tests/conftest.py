"""Helpers shared by the wire tests (serial and CAN emulators driven by a plain host loop)."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterator
from typing import Any, TypeVar

import pytest

E = TypeVar("E")


@pytest.fixture
def serve() -> Iterator[Callable[[E], E]]:
    """Serve emulators on threads; each is stopped and joined when the test ends."""
    started: list[tuple[Any, threading.Thread]] = []

    def start(em: E) -> E:
        th = threading.Thread(target=em.serve, daemon=True)  # type: ignore[attr-defined]
        th.start()
        started.append((em, th))
        return em

    yield start
    for em, th in started:
        em.stop()
        th.join(5)


def _host_loop(d: Any, duration: float, law: Callable[[float, Any], float],
               period: float = 1e-3) -> list:
    """A plain real-time loop: read, compute, write at absolute deadlines (late ticks skipped)."""
    out = []
    t0 = time.monotonic()
    k = 0
    while (now := time.monotonic() - t0) < duration:
        s = d.read()
        d.write(law(k * period, s))
        out.append(s)
        k = max(k + 1, int(now / period) + 1)
        time.sleep(max(0.0, t0 + k * period - time.monotonic()))
    return out


@pytest.fixture
def host_loop() -> Callable[..., list]:
    """The plain host loop of :func:`_host_loop`."""
    return _host_loop
