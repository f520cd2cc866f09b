"""Builds of ``firmware/`` for the tests: ``make -C firmware <target>``, once per session.

A missing compiler fails the test (CI installs gcc, gcc-arm-none-eabi and qemu-system-arm), it
does not skip it. The test workers (pytest-xdist) build one at a time: a lock file beside the
build folder.
"""

from __future__ import annotations

import fcntl
import functools
import subprocess
from pathlib import Path

import pytest

FIRMWARE = Path(__file__).resolve().parents[1] / "firmware"
QEMU_ELF = FIRMWARE / "build" / "qemu" / "box.elf"


@functools.cache
def _make(target: str) -> str:
    try:
        with open(FIRMWARE / ".build.lock", "a") as lock:
            fcntl.flock(lock, fcntl.LOCK_EX)
            done = subprocess.run(["make", "-C", str(FIRMWARE), target], capture_output=True,
                                  text=True, timeout=300)
    except FileNotFoundError as exc:
        return f"make -C firmware {target}: {exc}"
    if done.returncode:
        return f"make -C firmware {target} failed:\n{done.stdout[-2000:]}{done.stderr[-2000:]}"
    return ""


def build(target: str) -> None:
    """Build ``target`` (``host``, ``qemu``, ``cross``) or fail the calling test."""
    error = _make(target)
    if error:
        pytest.fail(error)
