"""The ``can://`` URL (``drivers/can.py``): ecp210's options, python-can's keywords and the
interface's own (typed from its bus class's signature), python-can's configuration file when
the URL asks for it (``can.util.load_config``), and one line for a missing vendor library."""

from __future__ import annotations

import configparser
import contextlib
import inspect
import logging
import os
from collections.abc import Iterator
from typing import Any

import can
from can.exceptions import CanInterfaceNotImplementedError
from can.interface import _get_class_for_interface

from ecp210.drivers import COMMON_OPTIONS, URL_FORMS, parse_option
from ecp210.drivers.boxstream import stream_period_us
from ecp210.errors import DriverConfigError, MissingSdkError

OWN_OPTIONS = {"stream": "1 = the box streams samples on its timer (protocol 2, hardware clock); "
                         "0 = poll every tick (protocol 1, the default)",
               "base_id": "the box's base id (0x110 default; every id is base + offset)",
               "config": "default (python-can's config files and CAN_* variables) or a path",
               "section": "section of the python-can config file (default: default)"}
"""ecp210's own ``can://`` options."""
PYTHON_CAN_OPTIONS: dict[str, type] = {"bitrate": int, "data_bitrate": int, "fd": bool,
                                       "receive_own_messages": bool}
"""python-can keywords every interface is given (those that do not use one ignore it)."""
NOT_OPTIONS = {"self", "channel", "interface", "bustype", "can_filters", "kwargs", "context",
               "config"}
"""Bus keywords a URL cannot set (the driver sets them, or they are not values)."""
SDK_HINTS = {
    "kvaser": "Kvaser's CANlib (the Kvaser drivers and SDK, kvaser.com)",
    "neovi": "python-ics (pip install 'python-can[neovi]')",
    "pcan": "PEAK's PCAN-Basic library (peak-system.com; libpcanbasic on Linux)",
    "vector": "Vector's XL Driver Library (Windows)",
    "ixxat": "HMS IXXAT's VCI driver",
    "nican": "NI-CAN (Windows)",
    "nixnet": "NI-XNET and nixnet (pip install 'python-can[nixnet]')",
    "cantact": "cantact (pip install 'python-can[cantact]')",
    "gs_usb": "gs_usb (pip install 'python-can[gs-usb]')",
    "etas": "ETAS's ECI/BOA driver",
}
"""What to install for interfaces that need a vendor library."""


@contextlib.contextmanager
def quiet_python_can() -> Iterator[None]:
    """python-can's backends log warnings on import when their library is missing ("Kvaser
    canlib is unavailable."): the driver says that once, in its own one line."""
    log = logging.getLogger("can")
    level = log.level
    log.setLevel(logging.ERROR)
    try:
        yield
    finally:
        log.setLevel(level)


def missing_sdk(url: str, interface: str, exc: BaseException) -> MissingSdkError:
    """The one line for an interface whose vendor library is not there."""
    what = SDK_HINTS.get(interface, "its vendor library")
    return MissingSdkError(f"driver URL {url!r}: python-can's {interface} interface cannot "
                           f"load ({exc}); install {what}")


def bus_class(url: str, interface: str) -> type[can.BusABC]:
    """python-can's bus class of ``interface`` (imported: its options come from its
    signature)."""
    if interface not in can.interfaces.VALID_INTERFACES:
        raise DriverConfigError(
            f"driver URL {url!r}: unknown python-can interface {interface!r}; one of "
            f"{', '.join(sorted(can.interfaces.VALID_INTERFACES))}")
    try:
        with quiet_python_can():
            return _get_class_for_interface(interface)
    except CanInterfaceNotImplementedError as exc:
        raise missing_sdk(url, interface, exc) from None


def interface_options(cls: type[can.BusABC]) -> dict[str, type | None]:
    """The named keywords of a bus class -> the type of their default (None: untyped, cast
    as python-can casts its config file's strings)."""
    out: dict[str, type | None] = {}
    for name, p in inspect.signature(cls.__init__).parameters.items():
        if name in NOT_OPTIONS or name in COMMON_OPTIONS or p.kind in (p.VAR_KEYWORD,
                                                                       p.VAR_POSITIONAL):
            continue
        d = p.default
        out[name] = type(d) if isinstance(d, bool | int | float) else None
    return out


def bus_options(url: str, interface: str, options: dict[str, str]) -> dict[str, Any]:
    """The URL's python-can options, typed; an unknown one is a one-line DriverConfigError
    listing what ``interface`` takes."""
    own = interface_options(bus_class(url, interface))
    allowed = {**dict.fromkeys(own), **PYTHON_CAN_OPTIONS, **own}
    kwargs: dict[str, Any] = {}
    for key, value in options.items():
        if key not in allowed:
            names = sorted({*allowed, *OWN_OPTIONS, *COMMON_OPTIONS})
            raise DriverConfigError(
                f"driver URL {url!r}: unknown option {key!r} for python-can's {interface} "
                f"interface; allowed: {', '.join(names)} (expected {URL_FORMS['can']})")
        typ = allowed[key]
        if typ is None:
            kwargs[key] = can.util.cast_from_string(value)
        elif typ is int:
            kwargs[key] = parse_int(url, key, value)
        else:
            kwargs[key] = parse_option(url, key, value, typ)
    return kwargs


def parse_int(url: str, key: str, value: str) -> int:
    """An integer option, decimal or 0x-hex."""
    try:
        return int(value, 0)
    except ValueError:
        raise DriverConfigError(f"driver URL {url!r}: option {key}={value!r}: must be an "
                                "integer (decimal or 0x...)") from None


def file_config(url: str, source: str, section: str, given: dict[str, Any]) -> dict[str, Any]:
    """python-can's configuration (``can.util.load_config``: ``given``, then the ``CAN_*``
    environment variables, then the file(s), section ``section`` before ``default``)."""
    path = None if source == "default" else os.path.expanduser(source)
    if path is not None and not os.path.isfile(path):
        raise DriverConfigError(f"driver URL {url!r}: config={source!r}: no such file; "
                                "allowed: default (python-can's own files) or a file's path")
    try:
        return dict(can.util.load_config(path=path, config=given, context=section))
    except CanInterfaceNotImplementedError:
        raise DriverConfigError(
            f"driver URL {url!r}: no python-can interface in the URL or in config={source!r} "
            f"[{section}]; expected {URL_FORMS['can']}") from None
    except (ValueError, TypeError) as exc:
        raise DriverConfigError(f"driver URL {url!r}: config={source!r}: {exc}") from None
    except (configparser.Error, UnicodeDecodeError):  # its text would quote the file's lines
        raise DriverConfigError(f"driver URL {url!r}: config={source!r}: not a python-can "
                                "config file (INI sections such as [default])") from None


def parse_can_url(url: str, location: str, options: dict[str, str], period: float,
                  ) -> tuple[str, str, dict[str, Any], bool, int | None]:
    """``(interface, channel, bus keywords, stream, base id)`` of a ``can://`` URL split by
    ``open_driver`` (common options already taken out); a one-line DriverConfigError for
    anything not acceptable, before anything is opened."""
    options = dict(options)
    own = {k: options.pop(k) for k in OWN_OPTIONS if k in options}
    interface, _, channel = location.partition("/")
    if "section" in own and "config" not in own:
        raise DriverConfigError(f"driver URL {url!r}: section= names a section of "
                                "python-can's config file: give config= too")
    from_file: dict[str, Any] = {}
    if "config" in own:
        given = {k: v for k, v in (("interface", interface), ("channel", channel)) if v}
        from_file = file_config(url, own["config"], own.get("section", "default"), given)
        interface = from_file.pop("interface")
        channel = from_file.pop("channel", None) or channel
    if not interface or not channel:
        raise DriverConfigError(f"driver URL {url!r}: needs an interface and a channel; "
                                f"expected {URL_FORMS['can']}")
    kwargs = {**from_file, **bus_options(url, interface, options)}
    stream = bool(parse_option(url, "stream", own.get("stream", "0"), bool))
    if stream:
        stream_period_us(url, period)
    base_id = parse_int(url, "base_id", own["base_id"]) if "base_id" in own else None
    return interface, str(channel), kwargs, stream, base_id
