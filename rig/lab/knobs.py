"""The search space of ``ecp210 tune``: the controller settings it varies, each mapped linearly
or logarithmically from a normalised coordinate in [0, 1] (CMA-ES runs bounded there).

:data:`KNOBS`: β, δ0, α, p of (15)/(16); the observer gains of (44), cart 1 and cart 2 tied
(k1 = k5, k2 = k6, k3 = k7, k4 = k8); the H∞ gains K1 = P[0][0] and K2 = P[0][1] of
u∞ = −g2ᵀ P q (42) with g2 = e1, the other entries of P the start's (P[1][1], which does not
enter u∞, is raised to 2 K2²/K1 when needed: for a block-diagonal P such as robust's that keeps
P positive definite; otherwise a candidate with P not positive definite is refused); ki3,
i3_zone and i3_vmax of the q3 integral (configs/robust.toml). Every other setting is the start
configuration's.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from ecp210.rig.config import Config


@dataclass(frozen=True)
class Knob:
    """One searched setting: ``[section] keys`` (all set to one value) over ``[lo, hi]``."""

    section: str
    keys: tuple[str, ...]
    lo: float
    hi: float
    log: bool
    doc: str

    @property
    def name(self) -> str:
        return "=".join(self.keys)

    def value(self, z: float) -> float:
        """The setting at normalised coordinate ``z`` ∈ [0, 1], to 6 significant digits (what
        is run is what the config file says)."""
        z = min(1.0, max(0.0, float(z)))
        v = (math.exp(math.log(self.lo) + z * math.log(self.hi / self.lo)) if self.log
             else self.lo + z * (self.hi - self.lo))
        return float(f"{v:.6g}")

    def coord(self, v: float) -> float:
        """The normalised coordinate of setting ``v`` (clipped to [0, 1])."""
        z = (math.log(v / self.lo) / math.log(self.hi / self.lo) if self.log
             else (v - self.lo) / (self.hi - self.lo))
        return min(1.0, max(0.0, z))


KNOBS = (
    Knob("controller", ("beta",), 0.2, 3.0, True, "discontinuous gain β of (15) (m/s²)"),
    Knob("controller", ("delta0",), 0.02, 1.0, True, "reaching law δ0 of (16)"),
    Knob("controller", ("alpha",), 1.0, 1e7, True, "reaching law α of (16)"),
    Knob("controller", ("p",), 1.0, 4.0, False, "reaching law exponent p of (16)"),
    Knob("observer", ("k1", "k5"), 0.5, 50.0, True, "observer (44) k1 = k5"),
    Knob("observer", ("k2", "k6"), 1.0, 200.0, True, "observer (44) k2 = k6"),
    Knob("observer", ("k3", "k7"), 0.5, 50.0, True, "observer (44) k3 = k7"),
    Knob("observer", ("k4", "k8"), 1.0, 1000.0, True, "observer (44) k4 = k8"),
    Knob("hinf", ("K1",), 10.0, 1000.0, True, "u∞ gain on q1, P[0][0] of (42)"),
    Knob("hinf", ("K2",), 1.0, 100.0, True, "u∞ gain on q2, P[0][1] of (42)"),
    Knob("controller", ("ki3",), 0.0, 500.0, False, "integral gain on q3 (1/s³)"),
    Knob("controller", ("i3_zone",), 5e-4, 1e-2, True, "|q3| below which ki3 integrates (m)"),
    Knob("controller", ("i3_vmax",), 1e-3, 5e-2, True, "|q̂4| below which ki3 integrates (m/s)"),
)
"""The documented search space."""


def _p_matrix(cfg: Config) -> list[list[float]]:
    """The P of ``cfg``'s H∞ stage as a matrix (the printed or synthesized one resolved)."""
    from ecp210.control.hinf import hinf_design

    h = cfg.hinf
    if isinstance(h.P, tuple):
        return [list(r) for r in h.P]
    d = hinf_design(cfg.model, gamma=h.gamma, rho=h.rho, eps=h.eps, P=h.P, g2=h.g2)
    return [[float(v) for v in r] for r in d.P]


def knob_values(cfg: Config) -> list[float]:
    """The settings of ``cfg`` on :data:`KNOBS` (K1, K2 from its P)."""
    P = _p_matrix(cfg)
    out = []
    for k in KNOBS:
        if k.section == "hinf":
            out.append(P[0][0] if k.keys == ("K1",) else P[0][1])
        else:
            out.append(float(getattr(getattr(cfg, k.section), k.keys[0])))
    return out


def overrides(base: Config, z: Sequence[float]) -> dict[str, dict[str, Any]]:
    """The config sections that set :data:`KNOBS` to normalised coordinates ``z``."""
    out: dict[str, dict[str, Any]] = {"controller": {}, "observer": {}, "hinf": {"g2": "e1"}}
    P = _p_matrix(base)
    for k, zi in zip(KNOBS, z, strict=True):
        v = k.value(zi)
        if k.keys == ("K1",):
            P[0][0] = v
        elif k.keys == ("K2",):
            P[0][1] = P[1][0] = v
        else:
            out[k.section].update(dict.fromkeys(k.keys, v))
    P[1][1] = max(P[1][1], 2.0 * P[0][1] ** 2 / P[0][0])
    out["hinf"]["P"] = P
    return out


def candidate(base: Config, z: Sequence[float]) -> Config:
    """``base`` with the knobs at ``z``, validated like a config file (ranges, (18)) and by the
    controller's design checks (P > 0, observer (47)); raises ConfigError."""
    from ecp210.rig.session import controller_for

    cfg = base.with_overrides(**overrides(base, z))
    controller_for(cfg)
    return cfg


def settings_of(z: Sequence[float]) -> dict[str, float]:
    """The knob settings at ``z``, by name."""
    return {k.name: k.value(v) for k, v in zip(KNOBS, z, strict=True)}


def knob_table() -> str:
    """The search space as markdown (docs)."""
    rows = [f"| `[{k.section}] {k.name}` | {k.lo:g} | {k.hi:g} | {'log' if k.log else 'linear'} "
            f"| {k.doc.replace('|', chr(92) + '|')} |" for k in KNOBS]
    return "\n".join(["| setting | low | high | scale | what |", "|---|---|---|---|---|", *rows])
