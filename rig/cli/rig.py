"""``ecp210 rig check --driver URL``: bring-up checks of a rig with a small force.

Centre both carts (encoders zeroed there) before running. The check pulses cart 1 each way with
``--force`` N (clipped to the rig's and ``[safety]``'s limits) and verifies: the handshake, quiet
encoders at rest, the direction of both encoders, that 0 N stops cart 1, the travel of each
pulse against the configured model (a wrong counts/m or N/count shows as a ratio far from 1),
and the rig-side watchdog (trips when commands stop, zeroes the force, re-arms). Any reading
outside the ``[safety]`` travel window aborts with 0 N. Exit code 0 only if nothing failed.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from typing import TYPE_CHECKING

from ecp210.rig.config import shipped

if TYPE_CHECKING:
    from ecp210.drivers.base import DriverBase
    from ecp210.rig.config import Config
    from ecp210.sample import Sample

QUIET_COUNTS = 2
"""Largest encoder change (counts) accepted at rest."""
RATIO_BAND = (0.5, 2.0)
"""Accepted measured/model travel ratio."""


class Abort(Exception):
    """A reading left the safety window; 0 N has been commanded."""


@dataclass
class Row:
    name: str
    result: str
    detail: str


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("rig", help="bring-up checks of a real rig")
    rsub = p.add_subparsers(dest="action", metavar="ACTION", required=True)
    c = rsub.add_parser("check", help="pulse cart 1 each way; check directions, scales, "
                        "watchdog", description=__doc__,
                        formatter_class=argparse.RawDescriptionHelpFormatter)
    c.add_argument("--driver", required=True, help="driver URL (serial://, can://, sim://)")
    c.add_argument("--config", default=None, help="TOML file or shipped name "
                   f"({', '.join(shipped())}): its model and safety sections")
    c.add_argument("--force", type=float, default=0.6, help="pulse force (N)")
    c.add_argument("--pulse", type=float, default=0.4, help="pulse length (s)")
    c.add_argument("--rate", type=float, default=500.0, help="check loop rate (Hz)")
    c.set_defaults(func=_check)


class RigCheck:
    """The sequence of checks; each appends a :class:`Row`."""

    def __init__(self, driver: DriverBase, cfg: Config, force: float, pulse: float,
                 period: float) -> None:
        from ecp210.rig.clock import LockstepClock, RealTimeClock

        self.d = driver
        self.cfg = cfg
        self.force = force
        self.pulse = pulse
        self.period = period
        self.clock = LockstepClock(period) if driver.lockstep else RealTimeClock(period)
        self.rows: list[Row] = []
        self.last: Sample | None = None

    def row(self, name: str, ok: bool | None, detail: str) -> bool:
        self.rows.append(Row(name, "SKIP" if ok is None else ("PASS" if ok else "FAIL"), detail))
        return bool(ok)

    def hold(self, force: float, duration: float, latched: bool = False) -> list[Sample]:
        """Command ``force`` each tick for ``duration`` s; the samples read. Unless
        ``latched`` is expected, a rig that reports a trip aborts the check."""
        from ecp210.drivers.base import Status

        self.clock.start()
        out = []
        s = self.cfg.safety
        while (t := self.clock.wait_next()) < duration:
            x = self.d.read()
            self.last = x
            out.append(x)
            if not (s.x1_min <= x.x1 <= s.x1_max and s.x2_min <= x.x2 <= s.x2_max
                    and abs(x.x1 - x.x2) <= s.dx_limit):
                self.d.write(0.0)
                raise Abort(f"x1 = {x.x1 * 1e3:+.1f} mm, x2 = {x.x2 * 1e3:+.1f} mm left the "
                            f"[safety] window at t = {t:.2f} s")
            if x.status & Status.TRIPPED and not latched:
                self.d.write(0.0)
                raise Abort(f"the rig tripped (status 0x{x.status:02x}) at t = {t:.2f} s; "
                            "did the host stall longer than the watchdog?")
            self.d.write(force)
        return out

    def model_travel(self, start: Sample, force: float) -> float:
        """Cart-1 travel of the configured model under ``force`` for the pulse, from rest at
        ``start`` (computed after the motion: it takes longer than a watchdog period)."""
        from ecp210.sim.plant import Plant
        from ecp210.sim.settings import PlantSettings

        m = self.cfg.model
        plant = Plant(PlantSettings(**m.to_dict(), x1_0=start.x1, x2_0=start.x2))
        plant.step(force, self.pulse)
        return plant.state.x1 - start.x1

    def run(self) -> list[Row]:
        from ecp210.drivers.base import Status
        from ecp210.errors import DriverError

        info = self.d.info
        q1, q2 = 1.0 / info.counts_per_m1, 1.0 / info.counts_per_m2
        self.row("handshake", True,
                 f"protocol {info.protocol}, {info.counts_per_m1:.0f}/{info.counts_per_m2:.0f} "
                 f"counts/m, {info.newtons_per_count:.3g} N/count, limit {info.force_limit:g} N, "
                 f"watchdog {info.watchdog * 1e3:g} ms, {info.name!r}")
        force = min(self.force, info.force_limit, self.cfg.safety.force_limit)
        pulses: list[tuple[float, Sample, float]] = []
        try:
            rest = self.hold(0.0, 0.2)
            d1 = round(abs(rest[-1].x1 - rest[0].x1) / q1)
            d2 = round(abs(rest[-1].x2 - rest[0].x2) / q2)
            self.row("encoders quiet at rest", max(d1, d2) <= QUIET_COUNTS,
                     f"changed {d1} / {d2} counts in 0.2 s at 0 N")
            for sign, name in ((1.0, "+F moves cart 1 towards +x"),
                               (-1.0, "-F moves cart 1 towards -x")):
                start = self.last
                moved = self.hold(sign * force, self.pulse)[-1]
                dx1, dx2 = moved.x1 - start.x1, moved.x2 - start.x2
                self.row(name, sign * dx1 > 10 * q1, f"dx1 = {dx1 * 1e3:+.2f} mm at "
                         f"{sign * force:+.2f} N for {self.pulse:g} s")
                if abs(dx2) > 10 * q2:
                    self.row(f"encoder 2 direction ({'+' if sign > 0 else '-'} pulse)",
                             sign * dx2 > 0, f"dx2 = {dx2 * 1e3:+.2f} mm, pushed through "
                             "the spring")
                pulses.append((sign, start, dx1))
                self.row("0 N stops cart 1", *self.stops())
            self.watchdog(force, Status)
        except Abort as exc:
            self.row("check completed", False, f"aborted, 0 N commanded: {exc}")
        except DriverError as exc:
            self.row("check completed", False, f"driver fault: {exc}")
        for sign, start, dx1 in pulses:
            predicted = self.model_travel(start, sign * force)
            ratio = dx1 / predicted if predicted else float("nan")
            self.row(f"travel vs model ({'+' if sign > 0 else '-'} pulse)",
                     RATIO_BAND[0] <= ratio <= RATIO_BAND[1],
                     f"{ratio:.2f} x the model's {predicted * 1e3:+.2f} mm "
                     "(counts/m or N/count off if far from 1)")
        return self.rows

    def stops(self, within: float = 1.0) -> tuple[bool, str]:
        """Hold 0 N until cart 1 is still for 0.1 s (at most ``within`` s)."""
        window = max(2, round(0.1 / self.period))
        xs = [s.x1 for s in self.hold(0.0, within)]
        for i in range(window, len(xs)):
            if max(xs[i - window:i]) - min(xs[i - window:i]) == 0.0:
                return True, f"at rest {(i - window) * self.period:.2f} s after 0 N"
        return False, f"still moving {within:g} s after 0 N"

    def watchdog(self, force: float, status: type) -> None:
        import time

        if self.d.lockstep:
            self.row("watchdog trips when commands stop", None, "lockstep driver: no wall clock")
            return
        wd = self.d.info.watchdog
        self.hold(0.0, 0.05)
        self.d.write(0.5 * force)
        time.sleep(max(3 * wd, 0.05))  # no command for three watchdog periods
        s = self.d.read()
        tripped = bool(s.status & status.WATCHDOG) and not s.status & status.ENABLED
        self.row("watchdog trips when commands stop", tripped,
                 f"status 0x{s.status:02x} after {max(3 * wd, 0.05) * 1e3:.0f} ms without CMD")
        if not tripped:
            return
        held = self.hold(0.5 * force, 0.3, latched=True)  # commands ignored while latched
        tail = [x.x1 for x in held[len(held) // 2:]]
        self.row("latched rig ignores commands",
                 all(x.status & status.WATCHDOG for x in held) and max(tail) == min(tail),
                 f"WATCHDOG flag in every sample, cart 1 still at {0.5 * force:+.2f} N "
                 f"(moved {(max(tail) - min(tail)) * 1e3:.2f} mm in the last "
                 f"{0.15:g} s)")
        self.d.rearm()
        s = self.hold(0.0, 0.05)[-1]
        self.row("re-arm clears the latch", not s.status & status.WATCHDOG
                 and bool(s.status & status.ENABLED), f"status 0x{s.status:02x}")


def table(url: str, rows: list[Row]) -> str:
    """The pass/fail table."""
    w = max(len(r.name) for r in rows)
    lines = [f"ecp210 rig check  {url}", f"  {'check':<{w}}  result  measured"]
    lines += [f"  {r.name:<{w}}  {r.result:<6}  {r.detail}" for r in rows]
    failed = sum(r.result == "FAIL" for r in rows)
    passed = sum(r.result == "PASS" for r in rows)
    lines.append(f"result: {passed} passed, {failed} failed, "
                 f"{len(rows) - passed - failed} skipped -> {'FAIL' if failed else 'PASS'}")
    return "\n".join(lines)


def _check(args: argparse.Namespace) -> int:
    from ecp210.drivers import open_driver, split_url
    from ecp210.errors import ConfigError
    from ecp210.rig.config import load_config

    if not (args.force > 0 and args.pulse > 0 and args.rate > 0):
        raise ConfigError("rig check: --force, --pulse and --rate must be > 0")
    cfg = load_config(args.config)
    period = 1.0 / args.rate
    plant = {"plant": cfg.plant} if split_url(args.driver)[0] == "sim" else {}
    with open_driver(args.driver, settings=cfg.driver, period=period, **plant) as d:
        rows = RigCheck(d, cfg, args.force, args.pulse, period).run()
        print(table(args.driver, rows), flush=True)  # before close(), which may fail too
    return 1 if any(r.result == "FAIL" for r in rows) else 0
