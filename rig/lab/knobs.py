"""The search space of ``ecp210 tune``: the knobs of the law it starts from (``Law.knobs`` of
:mod:`ecp210.control.registry`, declared with the law: :mod:`ecp210.control.laws`), each a
setting mapped linearly or logarithmically from a normalised coordinate in [0, 1] (CMA-ES runs
bounded there).

The sliding-mode family's: β, δ0, α, p of (15)/(16) (not ``hinf``'s, which has no sliding
terms); the observer gains of (44), cart 1 and cart 2 tied (k1 = k5, k2 = k6, k3 = k7,
k4 = k8); the H∞ gains K1 = P[0][0] and K2 = P[0][1] of u∞ = −g2ᵀ P q (42) with g2 = e1, the
other entries of P the start's (P[1][1], which does not enter u∞, is raised to 2 K2²/K1 when
needed: for a block-diagonal P such as robust's that keeps P positive definite; otherwise a
candidate with P not positive definite is refused); ki3, i3_zone and i3_vmax of the q3 integral
(configs/robust.toml) (not ``smc``'s, which has no u∞). The PID family's gains, ``place``'s
five poles, ``lqr``'s weights. Every other setting is the start configuration's.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from ecp210.control.registry import Knob, find
from ecp210.errors import ConfigError
from ecp210.rig.config import Config


def knobs_of(cfg: Config) -> tuple[Knob, ...]:
    """The knobs of ``cfg``'s law; ConfigError when it has none (a ``python:`` class, a law
    that declares no knobs)."""
    law = find(cfg.controller.type)
    if law is None or not law.knobs:
        raise ConfigError(f"tune: [controller] type {cfg.controller.type!r} declares no knobs "
                          f"to search (a registered law's Law.knobs)")
    return law.knobs


def _p_matrix(cfg: Config) -> list[list[float]]:
    """The P of ``cfg``'s H∞ stage as a matrix (the printed or synthesized one resolved)."""
    from ecp210.control.hinf import hinf_design

    h = cfg.hinf
    if isinstance(h.P, tuple):
        return [list(r) for r in h.P]
    d = hinf_design(cfg.model, gamma=h.gamma, rho=h.rho, eps=h.eps, P=h.P, g2=h.g2)
    return [[float(v) for v in r] for r in d.P]


def _setting(cfg: Config, k: Knob) -> Any:
    """The value of the knob ``k``'s first key in ``cfg`` (``options.KEY``: the law's own
    setting, its default when the file does not write it)."""
    key = k.keys[0]
    if key.startswith("options."):
        return getattr(find(cfg.controller.type).options_of(cfg.controller),  # type: ignore[union-attr]
                       key.removeprefix("options."))
    return getattr(getattr(cfg, k.section), key)


def _put(section: dict[str, Any], key: str, v: Any) -> None:
    """``key`` (``options.KEY``: into the law's own table) set to ``v`` in ``section``."""
    if key.startswith("options."):
        section.setdefault("options", {})[key.removeprefix("options.")] = v
    else:
        section[key] = v


def knob_values(cfg: Config) -> list[float]:
    """The settings of ``cfg`` on its law's knobs (K1, K2 from its P)."""
    P = _p_matrix(cfg) if any(k.section == "hinf" for k in knobs_of(cfg)) else []
    out = []
    for k in knobs_of(cfg):
        if k.section == "hinf":
            out.append(P[0][0] if k.keys == ("K1",) else P[0][1])
        else:
            v = _setting(cfg, k)
            out.append(float(v if k.index is None else v[k.index]))
    return out


def overrides(base: Config, z: Sequence[float]) -> dict[str, dict[str, Any]]:
    """The config sections that set ``base``'s knobs to normalised coordinates ``z`` (only
    the sections those knobs are in; ``[hinf]`` P and g2 = e1 only for a law with the H∞
    gains among its knobs)."""
    knobs = knobs_of(base)
    out: dict[str, dict[str, Any]] = {}
    vectors: dict[str, list[float]] = {}
    hinf = any(k.section == "hinf" for k in knobs)
    P = _p_matrix(base) if hinf else []
    for k, zi in zip(knobs, z, strict=True):
        v = k.value(zi)
        if k.keys == ("K1",):
            P[0][0] = v
        elif k.keys == ("K2",):
            P[0][1] = P[1][0] = v
        elif k.index is not None:
            vec = vectors.setdefault(k.name.partition("[")[0], list(_setting(base, k)))
            vec[k.index] = v
            _put(out.setdefault(k.section, {}), k.keys[0], vec)
        else:
            for key in k.keys:
                _put(out.setdefault(k.section, {}), key, v)
    if hinf:
        P[1][1] = max(P[1][1], 2.0 * P[0][1] ** 2 / P[0][0])
        out["hinf"] = {"g2": "e1", "P": P}
    return out


def candidate(base: Config, z: Sequence[float]) -> Config:
    """``base`` with the knobs at ``z``, validated like a config file (ranges, (18)) and by the
    controller's design checks (P > 0, observer (47), a pole placement); raises
    ConfigError."""
    from ecp210.rig.session import controller_for

    cfg = base.with_overrides(**overrides(base, z))
    controller_for(cfg)
    return cfg


def settings_of(base: Config, z: Sequence[float]) -> dict[str, float]:
    """The knob settings at ``z``, by name."""
    return {k.name: k.value(v) for k, v in zip(knobs_of(base), z, strict=True)}


def knob_tables() -> str:
    """The search space of every registered law as markdown (docs/report.md, "Tuning",
    between its ``knobs`` markers: ``python tools/knob_tables.py`` rewrites them)."""
    from ecp210.control.registry import laws

    out = []
    for law in laws():
        rows = [f"| `[{k.section}] {k.name}` | {k.lo:g} | {k.hi:g} | "
                f"{'log' if k.log else 'linear'} | {k.doc.replace('|', chr(92) + '|')} |"
                for k in law.knobs]
        out += [f"`{law.name}`:", "", "| setting | low | high | scale | what |",
                "|---|---|---|---|---|", *rows, ""]
    return "\n".join(out).rstrip("\n")
