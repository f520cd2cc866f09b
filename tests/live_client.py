"""A client of a running loop's control socket for the tests (docs/live.md)."""

from __future__ import annotations

import time

import ecp210
from ecp210.errors import ControlError
from ecp210.rig.remote.client import Client


def wait_for(address: str, tick: int = 0, timeout: float = 60.0) -> Client:
    """A client of the run on ``address`` once its loop has passed ``tick`` (0: as soon as
    the socket answers; it listens from before the set-up and answers after it)."""
    deadline = time.monotonic() + timeout
    while True:
        try:
            rig = ecp210.connect(address, timeout=timeout)
            break
        except ControlError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.005)
    while tick and rig.request({"op": "get"})["tick"] < tick:
        assert time.monotonic() < deadline, "the loop did not reach the tick"
        time.sleep(0.01)
    return rig
