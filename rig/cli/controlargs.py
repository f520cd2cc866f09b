"""The options ``ecp210 set`` and ``ecp210 get`` share: where the run listens and its token."""

from __future__ import annotations

import argparse

from ecp210.rig.remote.auth import TOKEN_ENV
from ecp210.rig.remote.client import Client, connect


def add_control_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--control", required=True, metavar="ADDR",
                   help="the run's control socket: a Unix socket path or tcp://127.0.0.1:PORT")
    p.add_argument("--log", metavar="FILE.mcap",
                   help="the run's log: a TCP socket's token is read from FILE.mcap.token "
                        f"beside it (else ${TOKEN_ENV}, else --token)")
    p.add_argument("--token", metavar="TOKEN",
                   help="the run's token for a TCP socket, as `ecp210 run` printed it (other "
                        f"users see a command line: prefer --log or ${TOKEN_ENV})")
    p.add_argument("--timeout", type=float, default=5.0, metavar="S",
                   help="seconds to wait for the reply (default 5)")


def connect_to(args: argparse.Namespace) -> Client:
    """The client of the run the options name."""
    return connect(args.control, token=args.token, log=args.log, timeout=args.timeout)
