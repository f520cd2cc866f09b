"""SI units of the tick fields, for the MCAP channel metadata and the exports.

The tick record holds SI values only (counts stay inside the drivers): positions in m,
velocities in m/s, forces in N, the tick time in s and the timings in µs. The controller
signals follow the paper's coordinates: ``q1``, ``q3`` (and their estimates) are the position
errors of (8) in m, ``q2``, ``q4`` the velocities in m/s; ``s`` of (14) adds ``q1`` and ``q2``
with unit weights and is given in m/s (the unit of ``q2``), ``u∞`` of (42) enters (15) beside
``-q1 - q2`` inside ``m1 [...]`` and is an acceleration (m/s^2); ``N(s)`` of (16), flags and
codes are dimensionless (``"1"``). A field this table does not know gets ``""`` (unit unknown).
"""

from __future__ import annotations

from collections.abc import Sequence

FIELDS: dict[str, tuple[str, str]] = {
    "seq": ("1", "tick number k on the clock grid (gaps are missed ticks)"),
    "t": ("s", "scheduled time of the tick"),
    "x1": ("m", "cart 1 position, measured"),
    "x2": ("m", "cart 2 position, measured"),
    "u_cmd": ("N", "force the controller asked for"),
    "u": ("N", "force written (after the safety filter)"),
    "fault": ("1", "fault code of the safety supervisor (0 = ok)"),
    "late_us": ("µs", "start lateness of the tick"),
    "read_us": ("µs", "time in driver.read"),
    "compute_us": ("µs", "time in controller.step and the safety filter"),
    "write_us": ("µs", "time in driver.write"),
    "push_us": ("µs", "the previous tick's telemetry hand-off"),
    "rig_t": ("s", "the sample's time on the rig's own clock (unwrapped)"),
    "host_us": ("µs", "when the tick's read began, host clock, since the loop started"),
    "x1d": ("m", "cart 1 setpoint x1d of (9)/(10)"),
    "x2d": ("m", "cart 2 setpoint"),
    "q1": ("m", "position error q1 = x1 - x1d of (8)"),
    "q2": ("m/s", "velocity q2 of (8), observed"),
    "q3": ("m", "position error q3 = x2 - x2d of (8)"),
    "q4": ("m/s", "velocity q4 of (8), observed"),
    "qhat1": ("m", "observer estimate of q1 (44)"),
    "qhat2": ("m/s", "observer estimate of q2 (44)"),
    "qhat3": ("m", "observer estimate of q3 (44)"),
    "qhat4": ("m/s", "observer estimate of q4 (44)"),
    "s": ("m/s", "sliding variable s of (14)"),
    "n_s": ("1", "reaching law N(s) of (16)"),
    "uinf": ("m/s^2", "H-infinity term u-infinity of (42)"),
    "warmup": ("1", "1 while the warm-up holds 0 N"),
}
"""Unit and one-line description of each known tick field."""

UNITS: dict[str, str] = {name: unit for name, (unit, _) in FIELDS.items()}
"""Unit of each known tick field; every field whose name starts with ``u_`` is a force (N)."""


def unit_of(field: str) -> str:
    """The SI unit of tick field ``field`` (``""`` when unknown)."""
    if field in UNITS:
        return UNITS[field]
    return "N" if field.startswith("u_") else ""


def units_of(fields: Sequence[str]) -> dict[str, str]:
    """Field -> unit for a tick field list, in field order."""
    return {f: unit_of(f) for f in fields}


def description_of(field: str) -> str:
    """One line on what tick field ``field`` holds (``""`` when unknown; ``u_*``: a force
    term of the control law)."""
    if field in FIELDS:
        return FIELDS[field][1]
    return "force term of the control law" if field.startswith("u_") else ""
