"""Export a log's ticks as CSV, Parquet or a MATLAB ``.mat`` file (``ecp210 log export``).

Every format holds every tick read (:func:`~ecp210.rig.telemetry.reader.read_log`: truncated
logs up to the break) with its exact value, one signal per field, and the units of
:mod:`~ecp210.rig.telemetry.units`:

- ``csv``: a header row of field names, a second row of units, then one row per tick; floats
  are written as Python's shortest round-trip repr (``nan``, ``inf`` for non-finite values), so
  ``pandas.read_csv(f, skiprows=[1])`` gives back the values bit for bit (pandas >= 3; older
  pandas needs ``float_precision="round_trip"``). ``excel=True``: for a spreadsheet, one header
  row with the unit in each name (``late_us [µs]``) and a UTF-8 byte order mark, by which
  Excel knows the encoding (else it shows ``µs`` as ``Âµs``).
- ``parquet``: one column per field (``seq`` int64, the rest float64). The units and
  descriptions are file-level key/value metadata, where DuckDB (``parquet_kv_metadata``) and
  polars (``read_parquet_metadata``) look: ``ecp210.units`` (JSON, field -> unit) and
  ``ecp210.columns`` (JSON, field -> ``{"unit", "description"}``), beside the configuration
  and the run's meta (``ecp210.config``, ``ecp210.meta``); pyarrow also finds each field's
  ``unit`` and ``description`` in its field metadata. Needs pyarrow (``ecp210[frames]``).
- ``mat``: one variable per signal (an n-by-1 column; ``seq`` int64, the rest double) and the
  structs ``config`` (the effective configuration), ``meta``, ``units`` (field -> unit) and
  ``events`` (``t`` [s], ``kind``, ``text``), as written by ``scipy.io.savemat`` (MAT 5, long
  field names, compressed). Every string is ASCII (:func:`ascii_text`: ``µs`` is ``us``,
  ``m/s²`` is ``m/s^2``): scipy writes text as UTF-8 with its length counted in characters, so
  Octave and MATLAB would read a non-ASCII string short.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path
from typing import Any

import numpy as np

from ecp210.errors import ConfigError
from ecp210.rig.telemetry.reader import Log, optional_module
from ecp210.rig.telemetry.units import description_of, units_of

FORMATS = ("csv", "parquet", "mat")
"""Formats of :func:`export`; each is also the file suffix."""
_MAT_STRUCTS = ("config", "meta", "units", "events")
_ASCII = str.maketrans({"µ": "u", "μ": "u", "²": "^2", "³": "^3", "°": "deg", "±": "+/-",
                        "×": "x", "·": "*", "−": "-", "–": "-", "—": "--", "≤": "<=",
                        "≥": ">=", "≈": "~", "∞": "inf", "‖": "||"})


def ascii_text(text: str) -> str:
    """``text`` in ASCII, as the ``.mat`` export writes it: the SI prefix µ as ``u``, powers
    as ``^2`` / ``^3``, a few signs spelled out (``deg``, ``+/-``, ``<=``, ``inf`` ...), any
    other non-ASCII character as a Python escape (``\\u03bb``)."""
    return text.translate(_ASCII).encode("ascii", "backslashreplace").decode("ascii")


def export(log: Log, fmt: str, out: str | Path, *, excel: bool = False) -> Path:
    """Write the ticks of ``log`` to ``out`` in format ``fmt`` (see the module docstring);
    ``excel``: the CSV for a spreadsheet (``csv`` only)."""
    if fmt not in FORMATS:
        raise ConfigError(f"export format {fmt!r}: must be one of {', '.join(FORMATS)}")
    if excel and fmt != "csv":
        raise ConfigError(f"excel: a CSV option; not for format {fmt!r}")
    out = Path(out)
    if fmt == "csv":
        _csv(log, out, excel)
    else:
        {"parquet": _parquet, "mat": _mat}[fmt](log, out)
    return out


def _csv(log: Log, out: Path, excel: bool) -> None:
    units = units_of(log.fields)
    columns = [log.ticks[f].tolist() for f in log.fields]
    with open(out, "w", newline="", encoding="utf-8-sig" if excel else "utf-8") as f:
        w = csv.writer(f)
        if excel:
            w.writerow([f"{name} [{units[name]}]" if units[name] else name
                        for name in log.fields])
        else:
            w.writerow(log.fields)
            w.writerow([units[name] for name in log.fields])
        w.writerows(zip(*columns, strict=True))


def _parquet(log: Log, out: Path) -> None:
    pa = optional_module("pyarrow", "parquet export")
    pq = optional_module("pyarrow.parquet", "parquet export")
    units = units_of(log.fields)
    columns = {f: {"unit": units[f], "description": description_of(f)} for f in log.fields}
    schema = pa.schema([pa.field(f, pa.int64() if f == "seq" else pa.float64(),
                                 metadata=columns[f]) for f in log.fields],
                       metadata={"ecp210.units": json.dumps(units, ensure_ascii=False),
                                 "ecp210.columns": json.dumps(columns, ensure_ascii=False),
                                 "ecp210.config": json.dumps(log.config, default=str),
                                 "ecp210.meta": json.dumps(log.meta, default=str)})
    pq.write_table(pa.table([log.ticks[f] for f in log.fields], schema=schema), out)


def _mat(log: Log, out: Path) -> None:
    from scipy.io import savemat

    clash = [f for f in log.fields if f in _MAT_STRUCTS]
    if clash:
        raise ConfigError(f"mat export: tick field {clash[0]!r} is also the name of a struct "
                          f"of the file ({', '.join(_MAT_STRUCTS)})")
    variables: dict[str, Any] = {f: log.ticks[f].reshape(-1, 1) for f in log.fields}
    variables["config"] = _mat_value(log.config)
    variables["meta"] = _mat_value(log.meta)
    variables["units"] = {f: ascii_text(u) for f, u in units_of(log.fields).items()}
    variables["events"] = {
        "t": np.array([ev.t for ev in log.events], dtype=np.float64).reshape(-1, 1),
        "kind": _cells([ascii_text(ev.kind) for ev in log.events]),
        "text": _cells([ascii_text(ev.text) for ev in log.events])}
    savemat(out, variables, long_field_names=True, do_compression=True, oned_as="column")


def _cells(items: list[Any]) -> np.ndarray:
    """A MATLAB cell array (n-by-1) of ``items`` (strings, structs)."""
    cells = np.empty((len(items), 1), dtype=object)
    for i, item in enumerate(items):
        cells[i, 0] = item
    return cells


def _mat_value(value: Any) -> Any:
    """A configuration value as savemat takes it: dicts -> structs, None -> [], lists of
    numbers -> arrays, other lists -> cell arrays, anything else unknown -> its str; every
    string ASCII (:func:`ascii_text`)."""
    if isinstance(value, dict):
        return {ascii_text(str(k)): _mat_value(v) for k, v in value.items()}
    if value is None:
        return np.zeros((0, 0))
    if isinstance(value, str):
        return ascii_text(value)
    if isinstance(value, bool | int | float):
        return value
    if isinstance(value, list | tuple):
        if all(isinstance(v, int | float) and not isinstance(v, bool) for v in value):
            return np.array(value, dtype=np.float64)
        return _cells([_mat_value(v) for v in value])
    return ascii_text(str(value))
