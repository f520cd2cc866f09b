"""The STM32F4 port's QEMU build as a box for the tests: ``qemu-system-arm -M netduinoplus2``
with two pseudo-terminals, USART1 the serial wire and USART2 the CAN wire as an slcan adapter
(``firmware/README.md``, the QEMU build), and the slcan bus a host opens on the second.

QEMU notices a new reader of its pty within about a second and until then drops what the box
sends, and often what the host wrote too: a host repeats its first request until the box answers
(``first_info`` in ``test_protocol_conformance.py`` on serial, :func:`open_can` on CAN).
"""

from __future__ import annotations

import contextlib
import os
import re
import select
import subprocess
import time
from collections.abc import Iterator

import can
import pytest
from firmware_build import QEMU_ELF, build

from ecp210.drivers.canmsg import CanCodec
from ecp210.drivers.slcan import BufferedSlcanBus

PATIENCE = 60.0
"""How long QEMU may take to start and to notice a reader (s): a loaded VM is not a failure."""


def start_qemu() -> tuple[subprocess.Popen[str], str, str]:
    """The QEMU build running: its process, the pty of its serial wire and that of its CAN wire
    (QEMU gives its n-th ``-serial`` to the n-th USART of the STM32F405)."""
    build("qemu")
    proc = subprocess.Popen(["qemu-system-arm", "-M", "netduinoplus2", "-nographic",
                             "-monitor", "none", "-serial", "pty", "-serial", "pty",
                             "-kernel", str(QEMU_ELF)],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    out = proc.stdout.fileno()  # type: ignore[union-attr]
    seen = ""
    deadline = time.monotonic() + PATIENCE
    while time.monotonic() < deadline:  # wait for QEMU to name its pseudo-terminals
        ready, _, _ = select.select((out,), (), (), 1.0)
        if ready:
            chunk = os.read(out, 4096).decode(errors="replace")  # both lines may come at once
            seen += chunk
            ptys = re.findall(r"/dev/pts/\d+", seen)
            if len(ptys) == 2:
                return proc, ptys[0], ptys[1]
            if not chunk:
                break
    proc.kill()
    pytest.fail(f"qemu-system-arm named no two pseudo-terminals: {seen!r}")


def open_can(port: str) -> BufferedSlcanBus:
    """python-can's slcan bus on the QEMU box's CAN pty, open once the box answers: the adapter
    is opened (``O``) again until a HEARTBEAT (every 100 ms from power-up while open) arrives,
    which is consumed."""
    heartbeat = CanCodec().ids["HEARTBEAT"]
    bus = BufferedSlcanBus(channel=port, sleep_after_open=0)
    deadline = time.monotonic() + PATIENCE
    while time.monotonic() < deadline:
        bus.open()
        end = time.monotonic() + 0.5
        while (left := end - time.monotonic()) > 0:
            msg = bus.recv(left)
            if msg is not None and msg.arbitration_id == heartbeat:
                return bus
    bus.shutdown()
    pytest.fail(f"the QEMU box's CAN wire sent no HEARTBEAT within {PATIENCE:.0f} s")


@contextlib.contextmanager
def qemu_can_box() -> Iterator[can.BusABC]:
    """A QEMU box of its own, its CAN wire open (:func:`open_can`); afterwards the adapter closed
    (``C``: the box sends nothing more) and QEMU ended, so no idle box is left sending into a
    pty nobody reads (QEMU then spins in its blocking write) while other tests run."""
    proc, _, port = start_qemu()
    try:
        bus = open_can(port)
        try:
            yield bus
        finally:
            bus.shutdown()
    finally:
        end_box(proc)


def end_box(proc: subprocess.Popen[str]) -> None:
    """A box's process (QEMU, an emulator) ended: SIGTERM, then SIGKILL if it is still there
    after 10 s (a box still sending into a pty nobody reads holds QEMU in its blocking write,
    deaf to SIGTERM)."""
    proc.terminate()
    try:
        proc.communicate(timeout=10)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.communicate(timeout=10)
