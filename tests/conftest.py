"""Helpers shared by the wire tests (serial and CAN emulators driven by a plain host loop)."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterator
from typing import Any, TypeVar

import pytest
from hypothesis import settings

E = TypeVar("E")

settings.register_profile("ecp210", deadline=None)
settings.load_profile("ecp210")
"""No per-example deadline: the first call of a compiled kernel loads (or, after a change of
its source, compiles) it, which takes seconds once; timing is never a test's verdict here."""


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


def _estop_check(d: Any, em: Any, says: str) -> None:
    """An emergency stop pressed ``em.faults.estop_at`` after the handshake of ``d`` (just
    opened) while the host commands 1 N: the rig
    obeys no command from the press on and applies 0 N, every later sample says ESTOP|FAULT
    (never ENABLED), the host keeps the rig's reason (``says``), and a re-arm brings it back."""
    from ecp210.drivers.base import Status

    tripped = Status.ESTOP | Status.FAULT
    fw = em.firmware
    samples = _host_loop(d, em.faults.estop_at + 0.3, lambda t, s: 1.0)
    first = next(i for i, s in enumerate(samples) if s.status & Status.ESTOP)
    assert first > 0 and samples[first - 1].status & Status.ENABLED
    assert all(s.status & tripped == tripped and not s.status & Status.ENABLED
               for s in samples[first:])
    assert fw.force == 0.0 and fw.rig_faults == 1
    assert fw.trace and all(t <= fw.fault_time for t, _ in fw.trace)  # no CMD obeyed after it
    assert d.rig_fault == says
    d.rearm()
    d.write(1.0)
    s = d.read()
    assert s.status & Status.ENABLED and not s.status & tripped
    assert fw.force == pytest.approx(1.0, abs=d.info.newtons_per_count)


@pytest.fixture
def estop_check() -> Callable[[Any, Any, str], None]:
    """The emergency-stop behaviour of :func:`_estop_check`, for either wire."""
    return _estop_check
