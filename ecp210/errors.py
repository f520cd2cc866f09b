"""One error family for the whole stack, in the manner of ``can/exceptions.py``.

Every error raised on purpose by ecp210 derives from :class:`Ecp210Error`, and also from the
builtin that fits, so ``except TimeoutError`` or ``except ValueError`` keep working.
"""


class Ecp210Error(Exception):
    """Base of every error raised by ecp210."""


class ConfigError(Ecp210Error, ValueError):
    """A configuration value, key or file is not acceptable (raised before anything moves)."""


class DesignError(ConfigError):
    """A controller design condition does not hold (e.g. observer inequality (47))."""


class DriverError(Ecp210Error, OSError):
    """The rig (or its interface box, or the simulated plant behind a driver) failed."""


class DriverInitializationError(DriverError):
    """A driver could not be opened: unknown URL, unreachable port, failed handshake."""


class DriverConfigError(DriverInitializationError, ConfigError):
    """A driver cannot be opened because of its configuration -- a malformed URL, an unknown
    option, a port that is not a terminal, a control period the rig's watchdog cannot follow --
    as opposed to a rig that does not answer. The CLI exits 2 on it, like every ConfigError."""


class MissingSdkError(DriverConfigError):
    """A driver's vendor SDK is not installed (``quanser://``, ``nidaqmx://``); the message says
    what to install. ``ecp210`` exits 2 on it, as on every configuration error."""


class DriverTimeoutError(DriverError, TimeoutError):
    """No valid sample arrived in time."""


class InvalidForceError(DriverError, ValueError):
    """A non-finite force was commanded; 0 N was written instead."""


class ProtocolError(DriverError):
    """A frame on the wire is malformed: bad COBS, CRC, length, type or version."""


class ControllerError(Ecp210Error, TypeError):
    """A controller broke its contract (e.g. ``step`` returned something that is not a force)."""


class ChangeRejected(ConfigError):
    """A live change (``ecp210 set``, :meth:`ecp210.connect` ``.set``) was refused: the key is
    not live-settable, the value out of range, a safety limit widened; the run is untouched."""


class ControlError(Ecp210Error, ConnectionError):
    """The control socket of a run (``ecp210 run --control``) cannot be reached or broke off."""
