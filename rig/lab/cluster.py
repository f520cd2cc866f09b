"""Sweeps and tuning on Dask (``--cluster local[:N]`` or ``--cluster tcp://HOST:PORT``).

The unit of work is a :class:`~ecp210.rig.lab.sweep.Block` (a configuration and a run of
scenario plants); :func:`~ecp210.rig.lab.sweep.run_block` of it is a pure function, so a
block computed on any worker, or computed again after a worker was lost, gives the same
metrics bit for bit. Each block is a Dask task with its own key and ``retries``; a worker that
dies mid-block makes the scheduler run that block again elsewhere (and an exception in the
task is retried ``retries`` times). Results are gathered by block index and checked by
scenario index (:func:`~ecp210.rig.lab.sweep.gather`): none lost, none twice.

Needs ``distributed`` (``pip install 'ecp210[cluster]'``); every worker must run the same
ecp210 (and numpy) as the client.
"""

from __future__ import annotations

import logging
import os
import uuid
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from typing import Any

import numpy as np

from ecp210.errors import ConfigError
from ecp210.rig.lab.sweep import Block, run_block

INSTALL = "--cluster needs Dask's distributed: pip install 'ecp210[cluster]'"


def parse_cluster(spec: str) -> tuple[str, int]:
    """``local`` / ``local:N`` -> (``"local"``, N; 0 = one worker per core); ``tcp://HOST:PORT``
    (or ``tls://``) -> (address, 0). Anything else raises ConfigError."""
    if spec == "local" or spec.startswith("local:"):
        n = spec.partition(":")[2]
        if n and (not n.isdigit() or int(n) < 1):
            raise ConfigError(f"--cluster {spec!r}: N of local:N must be a positive integer")
        return "local", int(n) if n else 0
    scheme, sep, rest = spec.partition("://")
    host, _, port = rest.rpartition(":")
    if sep and scheme in ("tcp", "tls") and host and port.isdigit():
        return spec, 0
    raise ConfigError(f"--cluster {spec!r}: allowed local, local:N or tcp://HOST:PORT "
                      "(a running dask scheduler)")


class DaskBlocks:
    """An :class:`~ecp210.rig.lab.sweep.Executor` on a ``distributed.Client``; ``on_block``
    (block index) is called in the client as each block's result arrives."""

    def __init__(self, client: Any, *, retries: int = 3,
                 on_block: Callable[[int], None] | None = None) -> None:
        self.client, self.retries, self.on_block = client, retries, on_block
        n = len(client.scheduler_info().get("workers", {}))
        self.label = f"dask {client.scheduler.address}, {n} workers"

    def map(self, blocks: Sequence[Block], poll: Callable[[int], None]) -> list[np.ndarray]:
        from distributed import as_completed

        tag = uuid.uuid4().hex[:12]
        futures = [self.client.submit(run_block, b, key=f"ecp210-block-{tag}-{i}",
                                      retries=self.retries, pure=False)
                   for i, b in enumerate(blocks)]
        index = {f.key: i for i, f in enumerate(futures)}
        results: list[np.ndarray | None] = [None] * len(blocks)
        done = 0
        try:
            for fut, value in as_completed(futures, with_results=True):
                i = index[fut.key]
                if results[i] is not None:
                    raise RuntimeError(f"dask: block {i} arrived twice")
                results[i] = value
                done += blocks[i].ticks
                poll(done)
                if self.on_block is not None:
                    self.on_block(i)
        finally:
            self.client.cancel(futures)
        missing = [i for i, r in enumerate(results) if r is None]
        if missing:
            raise RuntimeError(f"dask: blocks {missing} never arrived")
        return [r for r in results if r is not None]


@contextmanager
def connect(spec: str) -> Iterator[DaskBlocks]:
    """A :class:`DaskBlocks` on the cluster of ``spec`` (see :func:`parse_cluster`); a local
    cluster is started (worker processes, one thread each) and stopped with the context."""
    address, n = parse_cluster(spec)
    try:
        from distributed import Client, LocalCluster
    except ImportError:
        raise ConfigError(INSTALL) from None
    if address == "local":
        with LocalCluster(n_workers=n or os.cpu_count() or 1, threads_per_worker=1,
                          processes=True, dashboard_address=None,
                          silence_logs=logging.ERROR) as cluster, Client(cluster) as client:
            yield DaskBlocks(client)
        return
    try:
        client = Client(address, timeout=10)
    except OSError as exc:
        raise ConfigError(f"--cluster {spec!r}: no dask scheduler answers there ({exc})"
                          ) from None
    with client:
        yield DaskBlocks(client)
