"""Drivers: the ``Driver`` protocol, the URL registry and the sim / serial / CAN backends.

:func:`open_driver` picks the backend from the URL scheme, in the manner of pyserial's
``serial_for_url``; backends are imported only when used::

    sim://                                       in-process SIL plant (lockstep by default)
    sim://?lockstep=0                            the same plant advanced by the wall clock
    serial:///dev/ttyUSB0?baudrate=1000000&timeout=0.005
    serial:///dev/ttyUSB0?stream=1               the box streams on its timer (protocol v2)
    serial://socket://host:5000                  any pyserial URL (socket, rfc2217, loop...)
    can://socketcan/can0?bitrate=1000000         any python-can interface / channel, its options
    can://virtual/rig   can://slcan//dev/ttyACM0   can://?config=default (python-can's config)
    can://socketcan/can0?stream=1&base_id=0x110  the box streams (protocol v2); its base id
    quanser://0?board=q8_usb                     a Quanser HIL board (the Quanser SDK's Python API)
    nidaqmx://Dev1?enable=port0/line0            an NI-DAQmx card (pip install 'ecp210[nidaqmx]')

Common options: ``timeout`` (read timeout, s), ``watchdog`` (rig-side watchdog period requested
in the handshake, s), ``max_errors`` (failed reads in a row that fault the driver).

A malformed URL or an unknown option is a :class:`~ecp210.errors.DriverConfigError` (a
configuration error: exit 2), raised before anything is opened.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any
from urllib.parse import parse_qs, urlsplit

from ecp210.drivers import protocol
from ecp210.drivers.settings import DriverSettings
from ecp210.errors import ConfigError, DriverConfigError

if TYPE_CHECKING:
    from ecp210.drivers.base import DriverBase

BACKENDS: dict[str, tuple[str, str]] = {
    "sim": ("ecp210.drivers.sim", "SimDriver"),
    "serial": ("ecp210.drivers.serial", "SerialDriver"),
    "can": ("ecp210.drivers.can", "CanDriver"),
    "quanser": ("ecp210.drivers.quanser", "QuanserDriver"),
    "nidaqmx": ("ecp210.drivers.nidaq", "NidaqDriver"),
}
"""URL scheme -> (module, class)."""

URL_FORMS: dict[str, str] = {
    "sim": "sim://[?lockstep=1|0]",
    "serial": "serial://<device or pyserial URL>[?baudrate=1000000&timeout=0.005&stream=0|1] "
              "(e.g. serial:///dev/ttyUSB0, serial://socket://host:5000, "
              "serial://rfc2217://host:2217)",
    "can": "can://<interface>/<channel>[?bitrate=1000000&stream=0|1&base_id=0x110&<python-can "
           "keyword>=...&config=default|PATH&section=NAME] (e.g. can://socketcan/can0, "
           "can://virtual/rig, can://slcan//dev/ttyACM0, can://?config=default)",
    "quanser": "quanser://<board id>[?board=q8_usb&enc1=0&enc2=1&ao=0&n_per_v=5.25&v_max=10]",
    "nidaqmx": "nidaqmx://<device>[?ctr1=ctr0&ctr2=ctr1&ao=ao0&enable=port0/line0&n_per_v=5.25]",
}
"""URL scheme -> the expected shape, quoted in error messages."""

COMMON_OPTIONS: dict[str, tuple[str, type]] = {
    "timeout": ("read_timeout", float),
    "watchdog": ("watchdog", float),
    "max_errors": ("max_errors", int),
}
"""Query options every backend accepts -> (DriverSettings field, type)."""


def expected_forms() -> str:
    """The URL shapes of every backend, for error messages."""
    return "; ".join(URL_FORMS.values())


def _backend(scheme: str) -> type[DriverBase]:
    module, cls = BACKENDS[scheme]
    return getattr(importlib.import_module(module), cls)


def split_url(url: str) -> tuple[str, str, dict[str, str]]:
    """``scheme``, ``location`` (netloc + path) and the single-valued query options of a URL."""
    if not isinstance(url, str) or "://" not in url:
        raise DriverConfigError(
            f"driver URL {url!r}: not a URL; expected one of {expected_forms()}")
    parts = urlsplit(url)
    try:
        query = parse_qs(parts.query, keep_blank_values=True, strict_parsing=bool(parts.query))
    except ValueError:
        raise DriverConfigError(
            f"driver URL {url!r}: malformed query {parts.query!r}") from None
    options: dict[str, str] = {}
    for key, values in query.items():
        if len(values) != 1:
            raise DriverConfigError(f"driver URL {url!r}: option {key!r} given twice")
        options[key] = values[0]
    return parts.scheme.lower(), parts.netloc + parts.path, options


def open_driver(url: str, *, settings: DriverSettings | None = None, period: float = 1e-3,
                **backend_options: Any) -> DriverBase:
    """The driver for ``url`` (not yet opened: call ``open()`` or use it in ``with``).

    Parameters
    ----------
    url
        Driver URL; its scheme picks the backend (:data:`BACKENDS`).
    settings
        Timeouts, watchdog and fallback scales; the URL's common options override them.
    period
        Control period (s).
    **backend_options
        Keywords only some backends take, listed in their ``backend_options``: ``sim://``
        takes ``plant`` (the simulated plant's settings) and ``lockstep`` (force the virtual
        clock on or off).

    Raises
    ------
    DriverConfigError
        Unknown scheme, URL option or backend keyword (one line, naming it and what is allowed).
    """
    scheme, location, options = split_url(url)
    if scheme not in BACKENDS:
        raise DriverConfigError(
            f"driver URL {url!r}: unknown scheme {scheme + '://'!r}; expected one of "
            f"{expected_forms()}")
    cls = _backend(scheme)
    extra = sorted(set(backend_options) - set(cls.backend_options))
    if extra:
        takes = ", ".join(f"{k}=" for k in cls.backend_options) or "none"
        raise DriverConfigError(
            f"driver URL {url!r}: {scheme}:// takes no {extra[0]}= (its backend options: "
            f"{takes})")
    allowed = {**{k: "" for k in COMMON_OPTIONS}, **cls.options}
    unknown = sorted(set(options) - set(allowed))
    if unknown and not cls.checks_options:
        raise DriverConfigError(
            f"driver URL {url!r}: unknown option {unknown[0]!r}; allowed: "
            f"{', '.join(sorted(allowed))} (expected {cls.url_form})")
    settings = settings if settings is not None else DriverSettings()
    changes = {}
    for key, (field, typ) in COMMON_OPTIONS.items():
        if key in options:
            changes[field] = parse_option(url, key, options.pop(key), typ)
    try:
        settings = settings.replace(url=url, **changes)
    except ConfigError as exc:
        raise DriverConfigError(f"driver URL {url!r}: {exc}") from None
    asks = [k for k in ("zero_on_open", "store_scales") if getattr(settings, k)]
    if asks and not cls.calibrates:
        raise DriverConfigError(f"driver URL {url!r}: [driver] {asks[0]}: {scheme}:// cannot "
                                "zero its encoders or store their scales (serial://, can:// "
                                "and sim:// can: protocol 3)")
    if settings.store_scales and not protocol.scales_ok(settings.counts_per_m1,
                                                        settings.counts_per_m2):
        lo, hi = protocol.SCALES_RANGE
        raise DriverConfigError(
            f"driver URL {url!r}: [driver] store_scales: counts_per_m1 = "
            f"{settings.counts_per_m1:g}, counts_per_m2 = {settings.counts_per_m2:g}; a box "
            f"stores {lo:g} to {hi:g} counts/m")
    return cls.from_url(url, location, options, settings=settings, period=period,
                        **backend_options)


def parse_option(url: str, key: str, value: str, typ: type) -> object:
    """A URL option value as ``typ`` (bool accepts 0/1/true/false), or a one-line error."""
    if typ is bool:
        if value.lower() in ("1", "true", "yes", "on"):
            return True
        if value.lower() in ("0", "false", "no", "off"):
            return False
        raise DriverConfigError(f"driver URL {url!r}: option {key}={value!r}: "
                                "must be 0/1/true/false")
    try:
        return typ(value)
    except ValueError:
        raise DriverConfigError(
            f"driver URL {url!r}: option {key}={value!r}: must be {typ.__name__}") from None
