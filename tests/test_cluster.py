"""Sweeps on Dask (``--cluster``): same metrics as the local processes, bit for bit, and a
worker killed mid-sweep loses and duplicates no scenario."""

from __future__ import annotations

import io
import os
import signal
import subprocess
import sys
from collections.abc import Iterator

import numpy as np
import pytest

from ecp210.errors import ConfigError
from ecp210.rig.lab.experiment import EXPERIMENTS, VARIANTS, experiment_config
from ecp210.rig.lab.sweep import Grid, SweepResult, sweep

distributed = pytest.importorskip("distributed")

from ecp210.rig.lab.cluster import DaskBlocks, connect, parse_cluster  # noqa: E402

pytestmark = pytest.mark.xdist_group("test_cluster")
"""The module's fixtures are built once: its tests run on one worker (pytest-xdist)."""

GRID = Grid(k=(105.0, 200.0, 290.0, 375.0), fc=(0.5, 2.0), w1=(0.0,), m2=(1.0,))


@pytest.fixture(scope="module")
def cfg():  # type: ignore[no-untyped-def]
    return experiment_config(EXPERIMENTS[0], VARIANTS["robust"], 1.5)


@pytest.fixture(scope="module")
def local(cfg) -> SweepResult:  # type: ignore[no-untyped-def]
    return sweep(cfg, GRID, backend="runs", jobs=2, block=1, stream=io.StringIO())


@pytest.fixture(scope="module")
def dask2() -> Iterator[DaskBlocks]:
    with connect("local:2") as ex:
        yield ex


def test_cluster_specs_are_checked() -> None:
    assert parse_cluster("local") == ("local", 0)
    assert parse_cluster("local:3") == ("local", 3)
    assert parse_cluster("tcp://10.0.0.5:8786") == ("tcp://10.0.0.5:8786", 0)
    for bad in ("local:0", "local:x", "tcp://host", "http://h:1", "somewhere"):
        with pytest.raises(ConfigError, match="--cluster"):
            parse_cluster(bad)


@pytest.mark.slow
def test_sweep_on_two_dask_workers_equals_the_local_run(cfg, local, dask2) -> None:  # type: ignore[no-untyped-def]
    assert len(dask2.client.scheduler_info()["workers"]) == 2
    res = sweep(cfg, GRID, backend="runs", block=1, stream=io.StringIO(), executor=dask2)
    assert res.values.shape == local.values.shape
    np.testing.assert_array_equal(res.values, local.values)
    # the scenarios differ (a sweep of one plant eight times would also be "equal")
    assert len({float(v) for v in local.metric("u_rms").ravel()}) == GRID.size


@pytest.mark.slow
def test_a_worker_killed_mid_sweep_loses_and_duplicates_no_scenario(cfg, local, dask2) -> None:  # type: ignore[no-untyped-def]
    client = dask2.client
    pids = client.run(os.getpid)
    arrived: list[int] = []
    killed: list[int] = []

    def on_block(i: int) -> None:
        arrived.append(i)
        if killed:
            return
        busy = [w for w, keys in client.processing().items() if keys]
        assert busy, "no block in flight after the first result: the grid is too small"
        pid = pids[busy[0]]
        os.kill(pid, signal.SIGKILL)
        killed.append(pid)

    ex = DaskBlocks(client, on_block=on_block)
    res = sweep(cfg, GRID, backend="runs", block=1, stream=io.StringIO(), executor=ex)
    assert len(killed) == 1
    with pytest.raises(ProcessLookupError):
        os.kill(killed[0], 0)
    # every block (one scenario each) arrived exactly once, and the metrics are the local ones
    assert sorted(arrived) == list(range(GRID.size))
    np.testing.assert_array_equal(res.values, local.values)
    # the nanny brought a new worker process up in place of the killed one
    client.wait_for_workers(2, timeout=30)
    assert killed[0] not in client.run(os.getpid).values()


@pytest.mark.slow
def test_cli_sweep_on_a_local_cluster(tmp_path) -> None:  # type: ignore[no-untyped-def]
    out = subprocess.run(
        [sys.executable, "-m", "ecp210.rig.cli.main", "experiment", "sweep", "--config", "pi",
         "--n", "2", "1", "1", "1", "--duration", "0.5", "--block", "1", "--backend", "runs",
         "--cluster", "local:2", "--out", str(tmp_path)],
        capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert "dask" in out.stdout and "2 workers" in out.stdout
    assert (tmp_path / "sweep-pi.npz").is_file()


@pytest.mark.slow
def test_tune_on_dask_is_the_local_search(dask2, tmp_path) -> None:  # type: ignore[no-untyped-def]
    pytest.importorskip("cma")
    from ecp210.rig.lab.sweep import ProcessBlocks
    from ecp210.rig.lab.tune import Setup, tune

    def search(executor: object, name: str):  # type: ignore[no-untyped-def]
        setup = Setup(grid=Grid.make((2, 1, 1, 1)), duration=1.5, popsize=4, backend="runs",
                      block=1)
        return tune(setup, 9, tmp_path / f"{name}.toml", executor=executor,  # type: ignore[arg-type]
                    stream=io.StringIO())

    here, there = search(ProcessBlocks(2), "local"), search(dask2, "dask")
    assert there.generation == here.generation == 2
    assert there.history == here.history and there.best.z == here.best.z
    assert (tmp_path / "dask.toml").read_text() == (tmp_path / "local.toml").read_text()
