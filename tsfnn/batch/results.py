"""The results store: a finished case's row, the results table (``results.parquet``) and reading it back."""

from __future__ import annotations

import itertools
import json
import sys
from pathlib import Path
from typing import Any, Iterable

from ..config import CORNERS, ConfigError
from ..configtools import read_toml
from ..io import atomic_path, json_safe, read_json, read_or_refuse
from .sweep import Case, _lookup

FIXED_COLUMNS = ("case_id", "status", "error", "wall_s", "name", "label", "controller.type")
"""The columns every results table starts with, in order. Per row, ``case_id`` is the configuration's hash
(``tsfnn.configtools.config_hash``), ``label`` what the row stands for (the case's name, else its controller type)."""

#: Units of the metrics by the suffix of their names (the longest suffix that matches); "1": a pure number.
_METRIC_UNITS = (
    ("_radps1p75", "rad/s^1.75"),
    ("_radps2", "rad/s^2"),
    ("_mps1p75", "m/s^1.75"),
    ("_mps2", "m/s^2"),
    ("_m2ps", "m^2/s"),
    ("_m2s", "m^2 s"),
    ("_mps", "m/s"),
    ("_ratio", "1"),
    ("_count", "1"),
    ("_pct", "%"),
    ("_si", "SI units, mixed"),
    ("_Hz", "Hz"),
    ("_J", "J"),
    ("_W", "W"),
    ("_N", "N"),
    ("_s", "s"),
    ("_m", "m"),
)


#: The corner suffix a half or full car's per-corner metric carries after its unit (``travel_peak_m_fl``).
_CORNER_SUFFIXES = tuple(f"_{c}" for c in CORNERS["full_car"] + CORNERS["half_car"])


def metric_unit(name: str) -> str:
    """The unit a metric's name ends in (``zs_rms_m`` -> ``m``, ``ddzs_wk_rms_mps2`` -> ``m/s^2``), before a corner
    suffix (``travel_peak_m_fl`` -> ``m``); "" if none."""
    for suffix, unit in _METRIC_UNITS:
        if name.endswith(suffix):
            return unit
    for corner in _CORNER_SUFFIXES:
        if name.endswith(corner):
            return metric_unit(name[: -len(corner)])
    return ""


def _column_value(v: Any) -> Any:
    """A scalar for a Parquet cell: arrays and tables as inline TOML text."""
    from ..config import toml_value

    if v is None or isinstance(v, (bool, int, float, str)):
        return v
    try:
        return toml_value(v)
    except (TypeError, ValueError):
        return json.dumps(v)


def decode_cell(text: Any) -> Any:
    """A results cell as the value it was: an array or table (inline TOML, or JSON when it held a null) decoded,
    anything else as it is. The inverse of how the table stores them."""
    if not isinstance(text, str) or not text.startswith(("[", "{")):
        return text
    try:
        return json.loads(text)
    except RecursionError:  # nested deeper than any value of a sweep: shown as written
        return text
    except ValueError:
        import tomllib

        try:
            return tomllib.loads(f"v = {text}")["v"]
        except (tomllib.TOMLDecodeError, RecursionError):
            return text


def _row(case: Case, record: dict[str, Any], override_keys: Iterable[str]) -> dict[str, Any]:
    row = {
        "case_id": case.case_id,
        "status": record["status"],
        "error": record.get("error"),
        "wall_s": record.get("wall_s"),
        "name": case.name,
        "label": case.label,
        "controller.type": case.config.controller.TYPE,
    }
    for key in override_keys:  # the value in this case's resolved config, overridden here or not
        found, value = _lookup(case.mapping, key)
        if not found and key in case.overrides:
            found, value = True, case.overrides[key]
        if key not in row:
            row[key] = _column_value(value) if found else None
    for k, v in (record.get("metrics") or {}).items():
        row[sys.intern(f"metric:{k}")] = v  # one string of each name for all the rows a batch keeps
    return row


def _metric_column_reference(values: list):
    """A metric's column, plainly: each value made JSON-safe (NaN and infinities null), then a float64 column."""
    from ..tablemeta import column

    return column([json_safe(v) for v in values], "float64")


def _metric_column(values: list):
    """:func:`_metric_column_reference`, the same array, converted by numpy at once (a table rewrite converts every
    row's metrics: 10,000 rows, 30 metrics, in a tenth of the time); values numpy cannot take go the plain way."""
    import numpy as np
    import pyarrow as pa

    try:
        data = np.array(values, dtype=np.float64)  # None -> NaN
    except (TypeError, ValueError, OverflowError):
        return _metric_column_reference(values)
    if data.ndim != 1:  # a sequence among the values
        return _metric_column_reference(values)
    valid = np.isfinite(data)
    data[~valid] = 0.0
    n, nulls = len(values), len(values) - int(valid.sum())
    bitmap = pa.py_buffer(np.packbits(valid, bitorder="little")) if nulls else None
    return pa.Array.from_buffers(pa.float64(), n, [bitmap, pa.py_buffer(data)], nulls)


def _table(rows: list[dict[str, Any]], override_keys: Iterable[str], seed_keys: Iterable[str]):
    """The results table: fixed columns, overridden keys, metrics (a union over the rows, first-seen order)."""
    import pyarrow as pa

    from ..tablemeta import annotate, column

    override_keys = [k for k in override_keys if k not in FIXED_COLUMNS]
    every_key = dict.fromkeys(itertools.chain.from_iterable(rows))  # first-seen order; at C speed
    metric_keys = {k[len("metric:") :]: None for k in every_key if k.startswith("metric:")}
    cols: dict[str, Any] = {}
    for name in FIXED_COLUMNS:
        cols[name] = column([r.get(name) for r in rows], "float64" if name == "wall_s" else "string")
    for key in override_keys:
        values = [r.get(key) for r in rows]
        cols[key] = column(values)
        if cols[key] is None:  # mixed types: the text of each value
            cols[key] = column([None if v is None else str(v) for v in values], "string")
    for key in metric_keys:
        if key in cols:
            raise RuntimeError(f"metric {key!r} has the name of a results column")  # a bug in tsfnn
        cols[key] = _metric_column([r.get(f"metric:{key}") for r in rows])
    meta = {
        b"tsfnn.override_keys": json.dumps(override_keys).encode(),
        b"tsfnn.metric_keys": json.dumps(list(metric_keys)).encode(),
        b"tsfnn.seed_keys": json.dumps(list(seed_keys)).encode(),
    }
    # Units: text and ids "", wall_s in s, metrics by their names; an overridden key's unit is its configuration
    # key's (the metric table of docs/experiments.md), which the file does not repeat.
    units = {name: "" for name in cols}
    units["wall_s"] = "s"
    units.update({key: metric_unit(key) for key in metric_keys})
    return annotate(
        pa.table(cols).replace_schema_metadata(meta),
        units,
        rows="cases",
        config_hash_column="case_id",
        label_column="label",
        controller_column="controller.type",
    )


def _write_results(path: Path, rows, override_keys, seed_keys) -> None:
    import pyarrow.parquet as pq

    table = _table(rows, override_keys, seed_keys)
    with atomic_path(path) as tmp:
        pq.write_table(table, tmp)


def read_results(out_dir: str | Path):
    """The results table of a batch folder as a pyarrow Table.

    Read from ``results.parquet``, or rebuilt from ``cases/*.json`` when that is missing or lacks a case of the
    folder's sweep that has its case file (a batch killed between a case file and the next rewrite of the table).
    Only the cases of the sweep in ``sweep.resolved.toml`` count: after a ``--resume`` with a changed sweep the
    folder still holds the old sweep's case files, which are not this batch's results.
    """
    import pyarrow.parquet as pq

    out_dir = Path(out_dir)
    results = out_dir / "results.parquet"
    case_files = sorted((out_dir / "cases").glob("*.json"))
    resolved = out_dir / "sweep.resolved.toml"
    if resolved.is_file():
        try:
            ids = {c["id"] for c in read_toml(resolved).get("case", [])}
        except (KeyError, TypeError) as err:
            raise ConfigError(str(resolved), f"not a batch's sweep.resolved.toml ({err})") from None
        case_files = [f for f in case_files if f.stem in ids]
    if results.is_file():
        table = read_or_refuse(pq.read_table, results, "not a Parquet results table")
        if {f.stem for f in case_files} <= set(table.column("case_id").to_pylist()):
            return table
    if not case_files and not results.is_file():
        raise ConfigError(str(out_dir), "no results.parquet and no cases/*.json: not a batch folder")
    rows, keys, seed_keys = [], {}, []
    for f in case_files:
        rec = read_json(f, "not a tsfnn case file")
        if not isinstance(rec, dict) or "row" not in rec:
            raise ConfigError(str(f), "not a tsfnn case file (no row)")
        rows.append(rec["row"])
        for k in rec.get("overrides", {}):
            keys.setdefault(k, None)
        seed_keys = rec.get("seed_keys", seed_keys)
    return _table(rows, keys, seed_keys)


def read_rows(out_dir: str | Path, columns: Iterable[str] = (), of: str = "") -> list[dict[str, Any]]:
    """The rows of :func:`read_results` as dicts; a ConfigError naming the folder when the table lacks one of
    ``columns`` (the folder is not a batch of the sweep ``of`` that the caller, a table script, reads)."""
    table = read_results(out_dir)
    missing = [c for c in columns if c not in table.column_names]
    if missing:
        what = f"a batch of {of}" if of else "the batch expected"
        raise ConfigError(str(out_dir), f"not {what}: its results have no {', '.join(missing)}")
    return table.to_pylist()
