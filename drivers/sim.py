"""``sim://``: the SIL plant in-process, behind the rig firmware model.

Lockstep (the default): each :meth:`write` advances the plant by one control period, and
:meth:`read` returns the current sample at once; ``seq`` counts the periods. Real time
(``sim://?lockstep=0``): the plant advances by the wall time elapsed since :meth:`open`; ``seq``
counts the readings. The watchdog runs on the same clock as the plant.
"""

from __future__ import annotations

import time
from typing import ClassVar

from ecp210.drivers import URL_FORMS, parse_option
from ecp210.drivers.base import DriverBase, RawSample, RigInfo
from ecp210.drivers.box.firmware import Firmware
from ecp210.drivers.protocol import Scales
from ecp210.drivers.settings import DriverSettings
from ecp210.errors import DriverConfigError
from ecp210.sim.settings import PlantSettings

REALTIME_QUANTUM = 1e-4
"""Plant step of the real-time mode (s); lockstep steps one control period per write."""


class SimDriver(DriverBase):
    """In-process plant; see the module docstring."""

    scheme = "sim"
    url_form = URL_FORMS["sim"]
    options: ClassVar[dict[str, str]] = {
        "lockstep": "1 = virtual clock advanced by each write, 0 = wall clock"}
    backend_options = ("plant", "lockstep")
    calibrates = True

    def __init__(self, url: str = "sim://", settings: DriverSettings | None = None,
                 period: float = 1e-3, plant: PlantSettings | None = None,
                 lockstep: bool = True) -> None:
        """``plant``: the simulated plant's settings."""
        super().__init__(url, settings, period)
        self.plant_settings = plant if plant is not None else PlantSettings()
        self.lockstep = lockstep
        self.firmware: Firmware | None = None
        self._t = 0.0
        self._t0 = 0.0
        self._seq = 0

    @classmethod
    def from_url(cls, url: str, location: str, options: dict[str, str], *,
                 settings: DriverSettings, period: float, plant: PlantSettings | None = None,
                 lockstep: bool | None = None) -> SimDriver:
        """``plant``: the simulated plant (default :class:`PlantSettings`); ``lockstep``:
        force the virtual clock on or off (it must agree with the URL's ``lockstep``)."""
        if location:
            raise DriverConfigError(
                f"driver URL {url!r}: sim:// takes no host or path; expected {cls.url_form}")
        if "lockstep" in options:
            opt = parse_option(url, "lockstep", options["lockstep"], bool)
            if lockstep is not None and lockstep != opt:
                raise DriverConfigError(
                    f"driver URL {url!r}: lockstep={options['lockstep']} contradicts the "
                    f"requested clock (lockstep={lockstep})")
            lockstep = bool(opt)
        return cls(url, settings, period, plant, True if lockstep is None else lockstep)

    def _now(self) -> float:
        return self._t if self.lockstep else time.monotonic() - self._t0

    def _open_internal(self) -> RigInfo:
        fw = Firmware(self.plant_settings, watchdog=self.settings.watchdog,
                      quantum=self.period if self.lockstep else REALTIME_QUANTUM)
        self.firmware = fw
        self._t0 = time.monotonic() - fw.plant.state.t
        self._t = fw.plant.state.t
        self._seq = 0
        info = fw.hello(self._now(), self.settings.watchdog)
        s = self.settings
        if s.store_scales:  # the box's SCALES (open_driver checked they are in its range)
            fw.store_scales(*Scales.of(s.counts_per_m1, s.counts_per_m2))
            info = fw.info()
        if self.settings.zero_on_open:  # the box's ZERO: disabled after the HELLO, so done
            self.zeroed = fw.zero_encoders(self._now())[1:]
        return info

    def _read_internal(self, timeout: float) -> RawSample:
        fw = self.firmware
        assert fw is not None  # DriverBase.read: open
        if self.lockstep:
            t = self._t
            enc1, enc2, status = fw.sample(t)
        else:
            t = self._now()
            enc1, enc2, status = fw.sample(t)
            self._seq += 1
        return RawSample(self._seq, t, enc1, enc2, status)

    def _write_internal(self, counts: int, enable: bool) -> None:
        fw = self.firmware
        assert fw is not None  # DriverBase.write: open
        if self.lockstep:
            fw.command(self._t, self._seq, counts, enable)
            self._t += self.period
            self._seq += 1
            fw.advance(self._t)
        else:
            fw.command(self._now(), self._seq, counts, enable)

    def _close_internal(self) -> None:
        self.firmware = None
