"""Section ``[driver]``: which rig to talk to and how to convert its units."""

from __future__ import annotations

from dataclasses import dataclass

from ecp210.settings import Settings, boolean, integer, param, positive, real, text


@dataclass(frozen=True)
class DriverSettings(Settings):
    """How the host reaches the rig; the rig's INFO frame overrides the unit conversions."""

    url: str = param("sim://", text(), "driver URL (sim://, serial:///dev/..., can://...)")
    read_timeout: float = param(0.005, real(1e-4, 10.0), "time to wait for a sample", "s")
    watchdog: float = param(0.010, real(1e-3, 10.0), "rig-side watchdog period", "s")
    open_timeout: float = param(0.5, real(0.01, 60.0), "time the box has to answer each "
                                "HELLO (ZERO, SCALES) at open, tried 3 times: longer for a "
                                "slow bridge (rfc2217:// over a network)", "s")
    max_errors: int = param(5, integer(1, 10_000), "consecutive bad frames/timeouts -> fault")
    counts_per_m1: float = param(226_000.0, positive(), "cart 1 encoder scale if the rig "
                                 "does not report it", "counts/m")
    counts_per_m2: float = param(226_000.0, positive(), "cart 2 encoder scale", "counts/m")
    newtons_per_count: float = param(20.0 / 32767, positive(), "DAC scale if not reported", "N")
    zero_on_open: bool = param(False, boolean(), "zero both encoders at open (the box's ZERO, "
                               "protocol 3): positions count from where the carts rest then, "
                               "not from the box's power-up; a box that cannot zero is refused")
    store_scales: bool = param(False, boolean(), "store counts_per_m1/counts_per_m2 in the box "
                               "at open (its SCALES, protocol 3): its INFO reports them from "
                               "then on, to every host, until its power-up; a box that cannot "
                               "is refused")
