"""Helpers shared by the wire tests (serial and CAN emulators driven by a plain host loop)."""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Generator, Iterator
from pathlib import Path
from typing import Any, TypeVar

import pytest
from hypothesis import settings

E = TypeVar("E")

settings.register_profile("ecp210", deadline=None)
settings.load_profile("ecp210")
"""No per-example deadline: the first call of a compiled kernel loads (or, after a change of
its source, compiles) it, which takes seconds once; timing is never a test's verdict here."""


def pytest_xdist_auto_num_workers(config: pytest.Config) -> int | None:
    """``-n auto`` (pyproject's addopts): for the suite or a folder, one worker per CPU, and
    one more for the fast subset (``-m "not slow"``: a third of its time is waiting, the
    wall-clock tests and the processes tests start; 1:50 here instead of 2:05 on 2 CPUs) --
    not beside the ``slow`` tests, which need a quiet machine; a run of named test files or
    tests stays in this process (its workers would each import what the whole run imports, for
    a few tests). ``PYTEST_XDIST_AUTO_NUM_WORKERS`` still says otherwise."""
    if any(Path(arg.split("::")[0]).is_file() for arg in config.args):
        return 0
    if os.environ.get("PYTEST_XDIST_AUTO_NUM_WORKERS"):
        return None
    fast = "not slow" in (config.getoption("markexpr", "") or "")
    return len(os.sched_getaffinity(0)) + fast


def pytest_sessionstart(session: pytest.Session) -> None:
    """Before the workers start (``-n``, pyproject's addopts): compile every kernel once into
    numba's cache (``python -m ecp210.rig.lab.warm``) if this version's kernels are not all
    there, so that the workers load them rather than each compiling them (half a minute of CPU
    each on a fresh clone)."""
    config = session.config
    if hasattr(config, "workerinput") or not config.getoption("numprocesses", None):
        return
    compile_bytecode()
    from ecp210.jit import COMPILED, WARM, marker

    if COMPILED and not marker().exists():
        subprocess.run([sys.executable, "-m", WARM], check=True, stdout=subprocess.DEVNULL)


def compile_bytecode() -> None:
    """Write the package's bytecode, as an install from a wheel does (an editable one does
    not): under ``PYTHONDONTWRITEBYTECODE`` each of the suite's ~100 ``ecp210`` processes
    would compile every module it imports from source again (~0.1 s of CPU each here)."""
    import compileall

    import ecp210

    package = Path(ecp210.__file__).resolve().parent
    for folder in (package, *(p.resolve() for p in package.iterdir() if p.is_symlink())):
        if folder.is_dir():  # compileall does not follow the package's links to its folders
            compileall.compile_dir(folder, quiet=1, workers=0)


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """Tests marked ``realtime`` (they run on the wall clock) form one xdist group: they run
    one after another on one worker, never beside each other (the other workers' tests still
    keep a core busy, which every test outside ``slow`` must bear)."""
    for item in items:
        if item.get_closest_marker("realtime"):
            item.add_marker(pytest.mark.xdist_group("realtime"))


STALL_PROBE = 0.02
"""The sleep (s) of :func:`stall_probe`'s thread; what it overshoots by is a stall."""


@pytest.fixture(autouse=True)
def stall_probe(request: pytest.FixtureRequest) -> Iterator[None]:
    """During a ``slow`` test (one that needs a quiet machine), a thread measures the longest
    time this process went unscheduled (how far a 20 ms sleep overshoots); a failure's report
    says it and the load average (:func:`pytest_runtest_makereport`)."""
    if request.node.get_closest_marker("slow") is None:
        yield
        return
    worst = [0.0]
    done = threading.Event()

    def probe() -> None:
        while not done.is_set():
            t = time.monotonic()
            time.sleep(STALL_PROBE)
            worst[0] = max(worst[0], time.monotonic() - t - STALL_PROBE)

    th = threading.Thread(target=probe, daemon=True)
    th.start()
    request.node.stash[_STALL] = worst
    yield
    done.set()
    th.join(1.0)


_STALL = pytest.StashKey[list[float]]()


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo[None]
                              ) -> Generator[None, Any, None]:
    """A failed ``slow`` test's report says whether the machine stalled meanwhile."""
    outcome = yield
    report = outcome.get_result()
    worst = item.stash.get(_STALL, None)
    if worst is None or not report.failed:
        return
    load = " / ".join(f"{x:.1f}" for x in os.getloadavg())
    verdict = ("the machine stalled: rerun it on a quiet one before suspecting the code"
               if worst[0] > 0.05 else "no stall over 50 ms: the machine is not the likely cause")
    report.sections.append(("machine", f"longest stall of this process during the test "
                            f"{worst[0] * 1e3:.0f} ms, load average {load} "
                            f"({os.cpu_count()} CPUs): {verdict}"))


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
