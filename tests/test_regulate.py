"""Regulation from anywhere (issue 21): cart 2 reaches its setpoint from any start and after
any change of the setpoint, because where cart 1 rests (x1d = x2d ± c/2) is decided from where
cart 2 is (``[controller] geometry = "state"``), not from the plan of setpoints.

Each built-in law of ``ecp210 experiment compare`` runs from x2(0) in {−30, 0, +35} mm, cart 1
at rest against cart 2 on the side that must go round the backlash gap, to x2d = 20 mm, and
through profiles that step down to 10 mm before cart 2 arrives (45 ms, 300 ms) and after it
has arrived (3 s). The pass line is docs/report.md's settling band, ±0.5 mm, reached within
2.5 s of the last change and kept. The laws that cannot meet it by design are named in
:data:`BY_DESIGN` with what they do instead (docs/report.md, "Regulation from anywhere").
"""

from __future__ import annotations

import threading
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from live_client import wait_for

import ecp210

BAND = 0.5e-3
"""The settling band of docs/report.md (m)."""
WITHIN = 2.5
"""Seconds after the last change of the setpoint by which cart 2 is in the band for good."""
C = 0.01
"""The backlash clearance of Table 1 (m)."""

LAWS = {"robust": ("robust", "smc-hinf"), "tuned": ("tuned", "smc-hinf"),
        "pi": ("paper", "pi"), "pd1": ("paper", "pd1"), "pid1": ("paper", "pid1"),
        "pd2": ("paper", "pd2"), "place": ("paper", "place"), "lqr": ("paper", "lqr")}
"""The laws of ``experiment compare`` with the configuration they run with."""

BY_DESIGN = {
    "pd1": "collocated PD without integral: cart 2 stops 0.73 mm short (Fc2 and the spring)",
    "pd2": "PD on cart 2 without integral: stiction leaves cart 2 1.3 mm off",
    "pi": "the PI's gains settle in 3.5-4 s, not 2.5 s",
    "pid1": "the PID's integral settles in 3-3.4 s",
}
"""The laws that cannot settle into ±0.5 mm within 2.5 s by their design (and what they do
instead); for them the test asserts what docs/report.md reports: they end on the right side
of the gap, within :data:`BY_DESIGN_ERROR` of the target and settle within
:data:`BY_DESIGN_WITHIN` where they settle at all."""
BY_DESIGN_ERROR = 1.5e-3
BY_DESIGN_WITHIN = 4.5

STARTS = {"from -30 mm": -0.03, "from 0": 0.0, "from +35 mm": 0.035}
PROFILES = {"down at 45 ms": ("0.02@0.045, 0.01@6", 0.045),
            "down at 300 ms": ("0.02@0.3, 0.01@6", 0.3),
            "down after arrival": ("0.02@3, 0.01@5", 3.0)}


def run(law: str, *, x20: float = 0.0, profile: str = "", duration: float = 6.0,
        **sections: dict[str, Any]) -> Any:
    """One lockstep run of a law; cart 1 starts at rest against cart 2 on the far side of
    the gap from x2d = 20 mm (it must go round to push cart 2 there)."""
    name, kind = LAWS[law]
    over: dict[str, dict[str, Any]] = {"controller": {"type": kind, "x2d": 0.02}, **sections}
    if x20:
        side = 1.0 if x20 > 0.02 else -1.0
        over["plant"] = {**over.get("plant", {}), "x2_0": x20, "x1_0": x20 + side * C / 2}
    if profile:
        over["reference"] = {"profile": profile}
    cfg = ecp210.load_config(name).with_overrides(**over)
    result = ecp210.run(cfg, out="", duration=duration, handle_signals=False)
    assert result.exit_code == 0, result.message
    return result


def column(result: Any, name: str) -> np.ndarray:
    return result.data[:, result.fields.index(name)]


def settled_after(result: Any) -> float:
    """The time (s) from which |x2 − x2d| stays within the band (inf: never)."""
    t, e = column(result, "t"), np.abs(column(result, "x2") - column(result, "x2d"))
    if e[-1] > BAND:
        return np.inf
    out = np.nonzero(e > BAND)[0]
    return float(t[out[-1] + 1]) if len(out) else 0.0


def check(law: str, result: Any, last_change: float) -> None:
    x2, x2d = column(result, "x2"), column(result, "x2d")
    late = settled_after(result) - last_change
    if law in BY_DESIGN:
        assert abs(x2[-1] - x2d[-1]) < BY_DESIGN_ERROR, (law, x2[-1], x2d[-1])
        assert late <= BY_DESIGN_WITHIN or np.isinf(late), (law, late)
    else:
        assert late <= WITHIN, (f"{law}: in the band {late:.3f} s after the last change, "
                                f"ends {1e3 * (x2[-1] - x2d[-1]):+.3f} mm off")


@pytest.mark.slow
@pytest.mark.parametrize("start", STARTS)
@pytest.mark.parametrize("law", LAWS)
def test_every_law_regulates_from_any_start(law: str, start: str) -> None:
    check(law, run(law, x20=STARTS[start]), 0.0)


@pytest.mark.slow
@pytest.mark.parametrize("profile", PROFILES)
@pytest.mark.parametrize("law", LAWS)
def test_every_law_follows_a_step_down_at_any_time(law: str, profile: str) -> None:
    text, at = PROFILES[profile]
    check(law, run(law, profile=text, duration=at + 5.0), at)


def test_cart_2_past_its_target_is_brought_back() -> None:
    """The issue's case: both carts at 30 mm, x2d = 20 mm. With the planned side cart 1
    regulates to the edge of the gap, 10 mm from cart 2, and nothing moves it again."""
    plant = {"x1_0": 0.03, "x2_0": 0.03}
    state = run("robust", plant=plant)
    assert settled_after(state) <= WITHIN
    assert column(state, "x1d")[-1] == pytest.approx(0.02 - C / 2)  # pushes back from above
    plan = run("robust", plant=plant, controller={"geometry": "plan"})
    assert abs(column(plan, "x2")[-1] - 0.03) < 1e-3  # the paper's geometry: stuck


def test_a_step_down_before_cart_2_arrives_is_followed() -> None:
    """The issue's lockstep case: 20 mm, then 10 mm at 45 ms while cart 2 is still near 0."""
    result = run("robust", profile="0.02@0.045, 0.01@6", duration=4.0)
    assert settled_after(result) - 0.045 <= WITHIN
    plan = run("robust", profile="0.02@0.045, 0.01@6", duration=4.0,
               controller={"geometry": "plan"})
    assert abs(column(plan, "x2")[-1]) < 1e-3  # the planned side: cart 2 never leaves 0


@pytest.mark.parametrize("at", [0.001, 0.02, 0.1, 0.6, 1.5])
def test_a_hold_at_any_tick_is_followed(at: float) -> None:
    """A live change is a hold of the reference from the tick it lands at; the lockstep
    profile with the step at that time is the same change, at any tick of the transient."""
    result = run("robust", profile=f"0.02@{at}, 0.01@6", duration=at + 3.0)
    assert settled_after(result) - at <= WITHIN


@pytest.mark.slow
def test_a_live_set_early_in_a_realtime_run_is_followed(tmp_path: Path) -> None:
    """``ecp210 set reference.x2d=0.01`` landing in the first tens of ticks of a real-time SIL
    run of ``robust`` (the issue: applied at tick 45, cart 2 then stayed at 0.2 mm)."""
    sock, out = str(tmp_path / "c.sock"), tmp_path / "run.mcap"
    replies: dict[str, Any] = {}

    def client() -> None:
        with wait_for(sock) as rig:
            replies["set"] = rig.set({"reference.x2d": 0.01})

    cfg = ecp210.load_config("robust").with_overrides(
        loop={"clock": "realtime", "max_missed": 1000}, driver={"watchdog": 0.5},
        safety={"stale_ticks": 1000})
    th = threading.Thread(target=client)
    th.start()
    result = ecp210.run(cfg, control=sock, out=out, duration=5.0)
    th.join(10)
    assert result.exit_code == 0, result.message
    assert replies["set"]["values"] == {"reference.x2d": 0.01}  # applied, or queued if the
    log = ecp210.read_log(out)  # host stalled past the acknowledgement's wait: the log says
    seq, x2, x2d, t = (log.ticks[k] for k in ("seq", "x2", "x2d", "t"))
    tick = int(seq[np.argmax(x2d == 0.01)])
    assert np.all(x2d[seq >= tick] == 0.01)
    e = np.abs(x2 - x2d)
    assert e[-1] < BAND
    landed = float(t[seq >= tick][0])
    out_of_band = t[(e > BAND) & (seq >= tick)]
    assert out_of_band[-1] - landed <= WITHIN, (tick, out_of_band[-1])


DEFAULT_CASES = {"down after arrival": ("0.02@3, 0.01@5", 8.0),
                 "down and up": ("0.02@6, 0.01@6, 0.02@8", 20.0),
                 "smooth moves": ("minjerk:0.02@1.5, hold@3, minjerk:-0.01@1.5, hold@4", 10.0)}


@pytest.mark.parametrize("case", DEFAULT_CASES)
def test_the_default_law_comes_to_rest_near_every_setpoint(case: str) -> None:
    """The default configuration (the paper's gains) after a reverse move: cart 1 goes round
    the gap at ``side_rate`` and cart 2 comes to rest within 1.5 mm of its target (the paper's
    gains have no integral on q3: stiction leaves up to 0.9 mm). With ``side_rate = 0`` (a step
    of c) cart 1 crosses the gap at the law's own speed, carries cart 2 ~4 mm past, goes round
    again: a limit cycle of several mm that never ends."""
    text, duration = DEFAULT_CASES[case]

    def tail(**controller: float) -> np.ndarray:
        cfg = ecp210.load_config(None).with_overrides(reference={"profile": text},
                                                      controller=controller)
        result = ecp210.run(cfg, out="", duration=duration, handle_signals=False)
        assert result.exit_code == 0, result.message
        t = column(result, "t")
        return (column(result, "x2") - column(result, "x2d"))[t > duration - 1.0]

    ramped = tail()
    assert np.ptp(ramped) < 0.05e-3 and np.max(np.abs(ramped)) < BY_DESIGN_ERROR, (
        f"x2 − x2d in {1e3 * ramped.min():+.2f}..{1e3 * ramped.max():+.2f} mm in the last s")
    stepped = tail(side_rate=0.0)
    assert np.ptp(stepped) > 2e-3  # the cycle the ramp removes
