"""What a settings tree says about itself: every key with its type, default, allowed values,
unit and description, and the JSON Schema of the whole tree.

Both are read from the declarations (:func:`~ecp210.settings.param` fields, the checks of
:func:`~ecp210.settings.rule`), walking the dataclasses, so a key added to a settings class
appears in ``ecp210 config schema``, ``ecp210 config show --describe`` and docs/config.md by
regeneration alone.
"""

from __future__ import annotations

import dataclasses
import inspect
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

from ecp210.settings import Settings, allowed, schema_of

SCHEMA_DIALECT = "http://json-schema.org/draft-07/schema#"
"""Draft 7: the newest dialect taplo (and so VS Code's Even Better TOML) validates."""


@dataclass(frozen=True)
class Key:
    """One key of a settings tree (a leaf: not a sub-table)."""

    path: tuple[str, ...]
    """Tables then the key, e.g. ``("plant", "w1", "kind")``."""
    type: str
    """JSON type(s): ``number``, ``integer``, ``string``, ``boolean``, ``array``, ``a or b``."""
    default: Any
    """The default value as TOML holds it (lists for tuples)."""
    allowed: str
    """What the key's check allows, as its refusal says it."""
    unit: str
    doc: str
    schema: dict[str, Any]
    """The key's JSON Schema (check, description, default)."""

    @property
    def table(self) -> str:
        """The TOML table the key sits in, e.g. ``plant.w1``."""
        return ".".join(self.path[:-1])

    @property
    def name(self) -> str:
        return self.path[-1]


def keys(settings: Settings, prefix: tuple[str, ...] = ()) -> Iterator[Key]:
    """Every leaf key of ``settings`` (its values as the defaults), depth first in
    declaration order; a sub-table's keys follow the keys of its table."""
    subs = []
    for f in dataclasses.fields(settings):
        value = getattr(settings, f.name)
        if isinstance(value, Settings):
            subs.append((f.name, value))
            continue
        yield _key(f, value, (*prefix, f.name))
    for name, value in subs:
        yield from keys(value, (*prefix, name))


def _key(f: dataclasses.Field, value: Any, path: tuple[str, ...]) -> Key:
    check = f.metadata.get("check")
    fragment = schema_of(check) if check is not None else {}
    unit, doc = f.metadata.get("unit", ""), f.metadata.get("doc", "")
    default = _plain(value)
    schema = {**fragment, "description": doc + (f" [{unit}]" if unit else ""),
              "default": default}
    if unit:
        schema["x-unit"] = unit
    return Key(path, type_name(fragment), default, allowed(check) if check else "", unit, doc,
               schema)


def _plain(value: Any) -> Any:
    if isinstance(value, tuple | list):
        return [_plain(v) for v in value]
    return value


def type_name(schema: dict[str, Any]) -> str:
    """The JSON type(s) a schema fragment accepts, as text (``"any"`` when it says none)."""
    if "enum" in schema:
        names = [_json_type(v) for v in schema["enum"]]
    elif "anyOf" in schema:
        names = [type_name(s) for s in schema["anyOf"]]
    elif "type" in schema:
        names = [schema["type"]]
    else:
        names = ["any"]
    return " or ".join(dict.fromkeys(names))


def _json_type(value: Any) -> str:
    if isinstance(value, bool):
        return "boolean"
    if isinstance(value, int):
        return "integer"
    if isinstance(value, float):
        return "number"
    return "string"


def tables(settings: Settings, prefix: str = "") -> dict[str, str]:
    """Every sub-table of ``settings`` (``plant``, ``plant.w1`` ...) -> its class's
    :func:`summary`, in the order :func:`keys` meets them."""
    out: dict[str, str] = {}
    for f in dataclasses.fields(settings):
        value = getattr(settings, f.name)
        if isinstance(value, Settings):
            out[prefix + f.name] = summary(type(value))
            out |= tables(value, f"{prefix}{f.name}.")
    return out


def summary(cls: type) -> str:
    """The first paragraph of a class's docstring, on one line."""
    doc = inspect.getdoc(cls) or ""
    return " ".join(doc.split("\n\n")[0].split())


def json_schema(settings: Settings, title: str) -> dict[str, Any]:
    """The JSON Schema (draft 7) of a document holding ``settings`` as TOML tables: one object
    per settings class, no key beyond the declared ones, each key's type, range or enum,
    description (with its unit) and default. Cross-key rules (``validate``) are left to the
    program; a file the schema accepts may still be refused by them."""
    return {"$schema": SCHEMA_DIALECT, "title": title, **_object(settings)}


def _object(settings: Settings) -> dict[str, Any]:
    props: dict[str, Any] = {}
    for f in dataclasses.fields(settings):
        value = getattr(settings, f.name)
        if isinstance(value, Settings):
            props[f.name] = _object(value)
        else:
            props[f.name] = _key(f, value, (f.name,)).schema
    return {"type": "object", "description": summary(type(settings)), "properties": props,
            "additionalProperties": False}
