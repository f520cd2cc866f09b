"""The Rerun sink of a run works in a writer process: nothing of Rerun in the loop's process
(threads, interpreter time, the module itself), a bounded backlog with exact drop counts, and a
writer that outlives a crash of the loop's process."""

from __future__ import annotations

import os
import select
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from test_rerun import rows_of, scalar_rows

from ecp210.control.controllers import SLIDING_FIELDS
from ecp210.rig.telemetry.blueprint import layout
from ecp210.rig.telemetry.handoff import TICK_BASE_FIELDS, Telemetry
from ecp210.rig.telemetry.rerun_sink import RerunSink
from ecp210.rig.telemetry.rerun_writer import RerunWriter

FIELDS = TICK_BASE_FIELDS + SLIDING_FIELDS
POSITION = next(g for g in layout(FIELDS)[0] if g.entity == "position")
X2 = POSITION.fields.index("x2")


def _threads() -> set[int]:
    return {int(t) for t in os.listdir("/proc/self/task")}


def _wait_reader_gone(fd: int) -> None:
    """Until the pipe ``fd`` writes to has no reader (POLLERR; a killed process closes its
    files only when its last thread is gone)."""
    poll = select.poll()
    poll.register(fd, select.POLLOUT)
    while not any(ev & select.POLLERR for _, ev in poll.poll(10)):
        time.sleep(0.01)


def _feed(sink: RerunSink | RerunWriter, rows: np.ndarray, batch: int) -> float:
    """Hand ``rows`` to the sink as the telemetry thread would; the CPU time it took here."""
    spent = 0.0
    for a in range(0, len(rows), batch):
        t0 = time.thread_time()
        sink.write_ticks(rows[a:a + batch])
        sink.flush()
        spent += time.thread_time() - t0
    return spent


def test_rerun_runs_in_a_writer_process_and_costs_the_caller_little(tmp_path: Path) -> None:
    """Same .rrd content as the in-process writer, no thread started here, and a small
    fraction of the in-process writer's interpreter time on the calling thread."""
    rows = rows_of(6000)
    inproc = RerunWriter("save", str(tmp_path / "inproc.rrd"), batch=100)
    inproc.open(FIELDS)
    cost_inproc = _feed(inproc, rows, 100)
    inproc.close()

    before = _threads()
    sink = RerunSink("save", str(tmp_path / "proc.rrd"), batch=100)
    sink.open(FIELDS)
    assert sink.enabled and sink.pid not in (0, os.getpid())
    assert _threads() == before  # Rerun's batcher/writer threads live in the writer process
    cost_proc = _feed(sink, rows, 100)
    sink.close()
    assert sink.sent == len(rows) and sink.dropped == 0
    assert cost_proc < 0.2 * cost_inproc, (cost_proc, cost_inproc)
    for name in ("inproc.rrd", "proc.rrd"):
        tick, values = scalar_rows(tmp_path / name, "position")
        assert np.array_equal(tick, np.arange(len(rows)))
        assert np.array_equal(values[:, X2], rows[:, FIELDS.index("x2")] * POSITION.scale)


def test_a_stalled_writer_never_blocks_the_caller_and_drops_are_exact(tmp_path: Path) -> None:
    """A writer that stops reading (SIGSTOP): the pipe and the backlog fill, the rows beyond
    are dropped and counted; resumed, it writes every row that was not dropped."""
    out = tmp_path / "stalled.rrd"
    rows = rows_of(40000)
    sink = RerunSink("save", str(out), batch=100, backlog=1 << 16)
    sink.open(FIELDS)
    os.kill(sink.pid, signal.SIGSTOP)
    try:
        _feed(sink, rows, 100)  # would hang here if a write could block
        dropped = sink.dropped
    finally:
        os.kill(sink.pid, signal.SIGCONT)
    sink.close()
    assert dropped > 0
    assert sink.sent + sink.dropped == len(rows)
    tick, values = scalar_rows(out, "position")
    assert len(tick) == sink.sent and len(np.unique(tick)) == len(tick)
    assert np.array_equal(values[:, X2],
                          rows[tick.astype(int), FIELDS.index("x2")] * POSITION.scale)


def test_a_dead_writer_disables_the_sink_and_the_run_goes_on(tmp_path: Path) -> None:
    sink = RerunSink("save", str(tmp_path / "dead.rrd"), batch=100)
    rows = rows_of(3000)
    with Telemetry(FIELDS, [sink]) as tel:
        for r in rows[:1000].tolist():
            tel.push(tuple(r))
        time.sleep(0.2)  # let the telemetry thread hand those over
        os.kill(sink.pid, signal.SIGKILL)
        _wait_reader_gone(sink._fd)
        for r in rows[1000:].tolist():
            tel.push(tuple(r))
    stats = tel.close()
    assert stats.written == len(rows)
    assert len(stats.sink_errors) == 1 and "writer process ended" in stats.sink_errors[0]


_CRASH = """
import os, sys
import numpy as np
from ecp210.control.controllers import SLIDING_FIELDS
from ecp210.rig.telemetry.blueprint import layout
from ecp210.rig.telemetry.rerun_sink import RerunSink
from ecp210.rig.telemetry.handoff import TICK_BASE_FIELDS
fields = TICK_BASE_FIELDS + SLIDING_FIELDS
rows = np.random.default_rng(3).normal(size=(1500, len(fields)))
rows[:, 0] = np.arange(1500); rows[:, 1] = np.arange(1500) * 1e-3
sink = RerunSink("save", sys.argv[1], batch=100)
sink.open(fields)
for a in range(0, 1500, 10):
    sink.write_ticks(rows[a:a + 10])
assert not sink._out  # all of it is in the pipe
assert "rerun" not in sys.modules  # nothing of Rerun is loaded (and locked) in the loop's process
print(sink.pid, flush=True)
os._exit(9)  # like a SIGKILL: no close, no atexit
"""


@pytest.mark.filterwarnings("ignore:RRD file has no footer")
def test_the_writer_finishes_the_recording_when_the_loop_process_dies(tmp_path: Path) -> None:
    out = tmp_path / "crash.rrd"
    done = subprocess.run([sys.executable, "-c", _CRASH, str(out)], capture_output=True,
                          text=True, timeout=120)
    assert done.returncode == 9, done.stderr
    pid = int(done.stdout.split()[0])
    for _ in range(600):  # the orphaned writer reads the end of its input and closes the file
        if not Path(f"/proc/{pid}").exists():
            break
        time.sleep(0.05)
    tick, _ = scalar_rows(out, "position")
    assert np.array_equal(tick, np.arange(1500))


@pytest.mark.slow  # CPU placement, which a loaded machine blurs
@pytest.mark.skipif(len(os.sched_getaffinity(0)) < 2, reason="needs two CPUs")
def test_the_writer_keeps_off_the_loops_cpu(tmp_path: Path) -> None:
    """With ``[loop] cpu`` set, the writer process and every thread Rerun starts in it run on
    the other CPUs."""
    loop_cpu = min(os.sched_getaffinity(0))
    sink = RerunSink("save", str(tmp_path / "pinned.rrd"), avoid_cpu=loop_cpu)
    sink.open(FIELDS)
    try:
        tids = os.listdir(f"/proc/{sink.pid}/task")
        assert len(tids) > 1  # the SDK's threads are up
        for tid in tids:
            assert loop_cpu not in os.sched_getaffinity(int(tid))
    finally:
        sink.close()
    free = RerunSink("save", str(tmp_path / "free.rrd"))
    free.open(FIELDS)
    try:
        assert loop_cpu in os.sched_getaffinity(free.pid)
    finally:
        free.close()
