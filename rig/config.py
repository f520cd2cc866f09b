"""The one configuration file: TOML with sections ``[plant] [model] [controller] [reference]
[observer] [hinf] [loop] [safety] [driver] [log] [sweep]``.

Defaults are Table 1 and the gains of §6 of the paper. Unknown keys, wrong types and
out-of-range values are rejected with one line naming the file, the key, the value and what is
allowed -- before anything moves.
"""

from __future__ import annotations

import dataclasses
import math
import textwrap
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ecp210 import schema
from ecp210.control.model import Mechanics, x1d_from_x2d
from ecp210.control.reference import Reference, check_reference, reference_from_settings
from ecp210.control.registry import find
from ecp210.control.settings import (
    ControllerSettings,
    HinfSettings,
    ObserverSettings,
    ReferenceSettings,
)
from ecp210.drivers.settings import DriverSettings
from ecp210.errors import ConfigError
from ecp210.rig.settings import LogSettings, LoopSettings, SafetySettings, SweepSettings
from ecp210.settings import Settings, from_mapping
from ecp210.sim.settings import PlantSettings
from ecp210.textfile import read_text_file

CONFIG_LIMIT = 1 << 20
"""Largest configuration file (bytes): a full configuration is ~5 kB."""

CONFIG_DIR = Path(__file__).parent / "configs"
"""Configurations shipped with the package (copies of the repository's ``configs/``)."""


@dataclass(frozen=True)
class Config(Settings):
    """The whole effective configuration of a run."""

    plant: PlantSettings = PlantSettings()
    model: Mechanics = Mechanics()
    controller: ControllerSettings = ControllerSettings()
    reference: ReferenceSettings = ReferenceSettings()
    observer: ObserverSettings = ObserverSettings()
    hinf: HinfSettings = HinfSettings()
    loop: LoopSettings = LoopSettings()
    safety: SafetySettings = SafetySettings()
    driver: DriverSettings = DriverSettings()
    log: LogSettings = LogSettings()
    sweep: SweepSettings = SweepSettings()

    def validate(self) -> None:
        """Checks across sections: the setpoint (or every segment of the reference profile,
        its speed and acceleration) inside the travel window, and the law's design condition
        (``Law.design``: (18) for the sliding laws) unless ``[controller] sliding_check =
        "warn"``."""
        c, s = self.controller, self.safety
        if self.reference.profile.strip():
            r = self.reference
            try:
                check_reference(self.setpoints(), x1=(s.x1_min, s.x1_max),
                                x2=(s.x2_min, s.x2_max), v_max=r.v_max, a_max=r.a_max,
                                either_side=c.geometry == "state")
            except ConfigError as exc:
                raise ConfigError(f"[reference] profile = {r.profile!r}: {exc}") from None
        else:
            self.check_setpoint(c.x2d)
        if law := find(c.type):
            law.options_of(c)
        elif c.options:
            raise ConfigError(f"[controller.options]: type {c.type!r} is no registered law; "
                              "only a registered law has settings of its own")
        if c.sliding_check == "refuse" and (why := self._sliding_violation()):
            raise ConfigError(f"[controller] beta = {c.beta!r}: {why}; set [controller] "
                              "sliding_check = \"warn\" to run it anyway")

    def check_setpoint(self, x2d: float, where: str = "[controller] x2d") -> None:
        """A constant setpoint ``x2d`` (m) and its x1d inside the [safety] travel windows, else
        a one-line ConfigError (the config's step, or a live ``Reference.hold`` before it is
        applied): x1d of (9)/(10), or with ``[controller] geometry = "state"`` both
        x2d ± c/2 (cart 1 rests on whichever side moves cart 2 to its target)."""
        s, c = self.safety, self.model.c
        if not s.x2_min <= x2d <= s.x2_max:
            raise ConfigError(f"{where} = {x2d!r}: outside the [safety] travel window of cart "
                              f"2 [{s.x2_min:g}, {s.x2_max:g}] m")
        rests = ((x2d - 0.5 * c, x2d + 0.5 * c) if self.controller.geometry == "state"
                 else (x1d_from_x2d(x2d, c),))
        for x1d in rests:
            if not s.x1_min <= x1d <= s.x1_max:
                raise ConfigError(f"{where} = {x2d!r}: puts cart 1 at x1d = {x1d:g} m, "
                                  f"outside the [safety] travel window [{s.x1_min:g}, "
                                  f"{s.x1_max:g}] m")

    def setpoints(self) -> Reference:
        """A fresh :class:`~ecp210.control.reference.Reference` of this run (the profile of
        ``[reference]``, or the constant ``[controller] x2d``); CSV waypoints read now."""
        return reference_from_settings(self.reference, self.controller.x2d, self.model)

    def _sliding_violation(self) -> str:
        """What is wrong with the law's design condition, (18) for a sliding law ('' when it
        holds or the law has none)."""
        law = find(self.controller.type)
        return law.design(self.controller, self.model) if law and law.design else ""

    def warnings(self) -> list[str]:
        """Conditions the configuration runs with on purpose, for the start line and the log."""
        why = self._sliding_violation()
        return [f"[controller] beta = {self.controller.beta!r} {why}"] if why else []

    def with_overrides(self, **sections: dict[str, Any]) -> Config:
        """A copy with some keys changed, e.g. ``with_overrides(controller={"x2d": 0.01})``;
        validated like the file."""
        data = self.to_dict()
        for name, keys in sections.items():
            if name not in data:
                raise ConfigError(f"unknown section [{name}]; allowed: {', '.join(data)}")
            data[name] = _merge(data[name], keys)
        return config_from_dict(data, "override")


def _merge(base: dict[str, Any], extra: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for k, v in extra.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def config_from_dict(data: dict[str, Any], where: str = "config") -> Config:
    """Build a :class:`Config` from a parsed TOML document."""
    fields = {f.name: f for f in dataclasses.fields(Config)}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise ConfigError(f"{where}: unknown section [{unknown[0]}]; allowed sections: "
                          f"{', '.join('[' + n + ']' for n in fields)}")
    sections: dict[str, Any] = {}
    for name, f in fields.items():
        kind: Any = type(f.default)
        sections[name] = from_mapping(kind, data.get(name, {}), f"{where}: [{name}]")
    return Config(**sections)


def shipped() -> list[str]:
    """Names of the shipped configurations."""
    return sorted(c.stem for c in CONFIG_DIR.glob("*.toml"))


def resolve_path(path: str | Path) -> Path:
    """A config path as given, or the name of a shipped config (``paper``, ``w1.toml``...).

    Only a bare name (no folder in it) falls back to the shipped configs, after a file of that
    name in the working directory; anything with a folder is a path, and must exist.
    """
    p = Path(path)
    if p.is_file():
        return p
    if p.parent == Path(".") and not str(path).startswith("."):
        for cand in (CONFIG_DIR / p.name, CONFIG_DIR / f"{p.name}.toml"):
            if cand.is_file():
                return cand
        raise ConfigError(f"config {str(path)!r}: no such file and no shipped config of that "
                          f"name (shipped: {', '.join(shipped())})")
    what = "is not a file" if p.exists() else "not found"
    raise ConfigError(f"config file {str(path)!r}: {what} (a path must name an existing file; "
                      f"a bare name picks a shipped config: {', '.join(shipped())})")


def load_config(path: str | Path | None = None) -> Config:
    """Read and validate a TOML configuration; ``None`` gives the paper's defaults."""
    if path is None:
        return Config()
    p = resolve_path(path)
    text = read_text_file(p, str(p), CONFIG_LIMIT)
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{p}: not valid TOML: {exc}") from None
    except RecursionError:
        raise ConfigError(f"{p}: not valid TOML: arrays or tables nested too deep") from None
    return config_from_dict(data, str(p))


def toml_value(v: Any) -> str:
    """A value as TOML text (``true``, ``"text"``, ``0.02``, ``inf``, ``[1.0, 2.0]``)."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, float):
        return repr(v) if math.isfinite(v) else ("nan" if math.isnan(v) else
                                                 ("inf" if v > 0 else "-inf"))
    if isinstance(v, list | tuple):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    return str(v)


def dump_config(cfg: Settings | dict[str, Any], *, units: bool = False,
                describe: bool = False) -> str:
    """The configuration as TOML text (round-trips through :func:`load_config`); ``units``:
    each key's unit as a trailing comment (``delay = 0.004  # s``); ``describe``: each key's
    description and allowed values as comment lines above it (a Settings object only)."""
    data = cfg.to_dict() if isinstance(cfg, Settings) else cfg
    meta = {k.path: k for k in schema.keys(cfg)} if isinstance(cfg, Settings) else {}
    lines: list[str] = []

    def table(path: tuple[str, ...], d: dict[str, Any]) -> None:
        lines.append(f"[{'.'.join(path)}]")
        subs = []
        for k, v in d.items():
            if isinstance(v, dict):
                subs.append((k, v))
                continue
            key = meta.get((*path, k))
            if describe and key is not None:
                lines.extend(textwrap.wrap(f"{key.doc} (allowed: {key.allowed})", 98,
                                           initial_indent="# ", subsequent_indent="# "))
            note = key.unit if units and key is not None else ""
            lines.append(f"{k} = {toml_value(v)}" + (f"  # {note}" if note else ""))
        lines.append("")
        for k, v in subs:
            if v:  # an empty table (a law with no [controller.options]) is no table
                table((*path, k), v)

    for name, section in data.items():
        table((name,), section)
    return "\n".join(lines)
