"""``ecp210 emulate serial|can``: serve the SIL plant in real time behind the wire protocols.

The first line on stdout is the driver URL for the host (``ecp210 run --driver URL``); the
emulator then runs until interrupted, ``--duration`` or the injected disconnect, and prints its
counters on stderr. ``ecp210 emulate serial --listen tcp://HOST:PORT`` serves on TCP (the host
opens ``serial://socket://HOST:PORT``); ``--baud`` is the serial line's rate, which the box's
transmit queue drains at (a frame that does not fit is dropped and reported, as on a board).
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import threading

from ecp210.rig.config import shipped


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("emulate", help="serve the SIL plant behind the serial/CAN protocol",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    wires = p.add_subparsers(dest="wire", metavar="WIRE", required=True)
    s = wires.add_parser("serial", help="the serial protocol (docs/protocol.md) on a "
                         "pseudo-terminal or a TCP port",
                         description="Serve the serial protocol of docs/protocol.md on a "
                         "pseudo-terminal (default; prints serial:///dev/pts/N) or, with "
                         "--listen, on TCP (prints serial://socket://HOST:PORT).")
    s.add_argument("--listen", metavar="tcp://HOST:PORT", default=None,
                   help="serve on TCP instead of a pseudo-terminal, one host at a time (port 0: "
                        "any free port, the printed URL names it); e.g. tcp://0.0.0.0:5000 to "
                        "reach the emulated rig from another machine")
    s.add_argument("--baud", default=None, metavar="BIT/S",
                   help="the line rate (default 1000000, the host driver's): the box's transmit "
                        "queue (1023 bytes, the board ports') drains at BIT/S / 10 bytes a "
                        "second; a frame that does not fit is dropped, counted and reported "
                        "(FAULT 255 'tx overflow: N frames lost')")
    s.add_argument("--firmware", choices=("python", "c"), default="python",
                   help="the box's protocol logic: the Python model (default) or the C core of "
                        "firmware/ (build it with: make -C firmware host)")
    _common(s, "a byte is corrupted")
    c = wires.add_parser("can", help="the CAN protocol (drivers/ecp210.dbc) over slcan or a "
                         "python-can bus",
                         description="Serve the CAN protocol of drivers/ecp210.dbc over a "
                         "pseudo-terminal speaking slcan (default; prints "
                         "can://slcan//dev/pts/N) or a python-can interface.")
    c.add_argument("--interface", default="slcan",
                   help="slcan (a pseudo-terminal speaking slcan, default) or a python-can "
                        "interface name (e.g. socketcan, udp_multicast)")
    c.add_argument("--channel", default=None, help="python-can channel (not for slcan)")
    c.add_argument("--bitrate", type=int, default=1_000_000, help="CAN bit rate (bit/s)")
    c.add_argument("--base-id", type=lambda v: int(v, 0), default=None,
                   help="the box's CAN base id, e.g. 0x300 (default: the DBC's BaseId, 0x110); "
                        "the printed URL carries it")
    c.add_argument("--firmware", choices=("python", "c"), default="python",
                   help="the box's protocol logic: the Python model (default) or the C core of "
                        "firmware/ (build it with: make -C firmware host)")
    _common(c, "a frame's data is corrupted")
    p.set_defaults(func=_run)


def _common(p: argparse.ArgumentParser, corrupt: str) -> None:
    """The options of both wires: configuration, real time, fault injection."""
    p.add_argument("--config", default=None, help="TOML file or shipped name "
                   f"({', '.join(shipped())}); its [plant] moves, its [driver] watchdog is the "
                   "rig's default")
    p.add_argument("--watchdog", type=float, default=None,
                   help="rig default watchdog period (s); the host's HELLO may change it")
    p.add_argument("--duration", type=float, default=None, help="stop after this many s")
    p.add_argument("--priority", type=int, default=85,
                   help="SCHED_FIFO priority (default above the loop's 80: the rig never waits "
                        "for the host; 0 = leave the scheduler; ignored where not permitted)")
    p.add_argument("--uncalibrated", action="store_true",
                   help="report scales of 0 in INFO (the host uses its [driver] scales)")
    f = p.add_argument_group("fault injection")
    f.add_argument("--drop", type=float, default=0.0, help="probability a frame is lost")
    f.add_argument("--corrupt", type=float, default=0.0, help=f"probability {corrupt}")
    f.add_argument("--latency", type=float, default=0.0, help="extra reply delay (ms)")
    f.add_argument("--disconnect-after", type=float, default=0.0,
                   help="close the line this many s after the host's first command "
                        "(0 = never)")
    f.add_argument("--stall", type=float, default=0.0, help="freeze for this many ms ...")
    f.add_argument("--stall-at", type=float, default=1.0, help="... this many s after start")
    f.add_argument("--estop-at", type=float, default=0.0,
                   help="press the emergency stop this many s after the host's handshake "
                   "(0 = never)")
    f.add_argument("--hang-at", type=float, default=0.0,
                   help="the box's main loop hangs this many s after the host's handshake: "
                   "its hardware watchdog resets it (0 = never)")
    f.add_argument("--seed", type=int, default=0, help="seed of the fault generator")


def _realtime(priority: int) -> None:
    """SCHED_FIFO for this process when permitted (one line on stderr when not)."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (OSError, AttributeError, ValueError) as exc:
        print(f"emulator: SCHED_FIFO {priority} not applied ({exc})", file=sys.stderr)


def _run(args: argparse.Namespace) -> int:
    from ecp210.drivers.box.emulator import Faults
    from ecp210.rig.config import load_config

    cfg = load_config(args.config)
    faults = Faults(drop=args.drop, corrupt=args.corrupt, latency=args.latency * 1e-3,
                    disconnect_after=args.disconnect_after, stall=args.stall * 1e-3,
                    stall_at=args.stall_at, estop_at=args.estop_at, hang_at=args.hang_at,
                    seed=args.seed)
    watchdog = cfg.driver.watchdog if args.watchdog is None else args.watchdog
    if args.wire == "serial":
        from ecp210.drivers.box.emulator import SerialEmulator
        from ecp210.drivers.protocol import BAUD

        kind = SerialEmulator
        if args.firmware == "c":
            from ecp210.drivers.box.cfirmware import CSerialEmulator as kind
        em = kind(cfg.plant, watchdog=watchdog, faults=faults, calibrated=not args.uncalibrated,
                  listen=args.listen, baud=BAUD if args.baud is None else args.baud)
    else:
        from ecp210.drivers.box.can_emulator import CanEmulator

        kind = CanEmulator
        if args.firmware == "c":
            from ecp210.drivers.box.cfirmware import CCanEmulator as kind
        em = kind(cfg.plant, interface=args.interface, channel=args.channel,
                  bitrate=args.bitrate, base_id=args.base_id, watchdog=watchdog, faults=faults,
                  calibrated=not args.uncalibrated)
    if args.priority > 0:
        _realtime(args.priority)
    print(em.url, flush=True)
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, lambda *_: em.stop())
    try:
        stats = em.serve(args.duration)
    except KeyboardInterrupt:
        em.close()
        stats = em.stats
    print("emulator: " + " ".join(f"{k}={v}" for k, v in stats.to_dict().items()),
          file=sys.stderr, flush=True)
    return 0
