"""Self-describing Parquet files: the unit of every column and what the rows are of, inside the file.

A Parquet file written by tsfnn keeps its meaning when it is copied away from its folder:

- each column's field metadata holds ``unit``: an SI unit as text (``"m"``, ``"m/s"``, ``"N"``, ``"N s/m"``, ``"1"``
  for a dimensionless number, ``""`` for text and identifiers, and for a controller's internals in signals.parquet,
  whose units a controller does not declare);
- the file's schema metadata holds ``tsfnn``: a JSON object with at least ``tsfnn`` (the package version) and, for
  the files of one run, ``label`` (the run's name), ``controller`` (its ``[controller] type``) and ``config_hash``
  (:func:`tsfnn.configtools.config_hash` of its resolved configuration, the same as its batch case id).

pandas (``read_parquet``) and polars (``read_parquet``) read these files exactly as before: they keep or ignore the
extra metadata. Read it back with :func:`read_table_metadata`.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

__all__ = ["TRAJECTORY_UNITS", "METADATA_KEY", "annotate", "column", "float64_column", "read_table_metadata"]


def float64_column(values) -> pa.Array:
    """A float64 Arrow column over the array's own memory. Built from its buffer because ``pa.array`` asks whether
    the values are a pandas Series, which imports pandas (0.3-0.8 s of a process's start-up) wherever it is
    installed."""
    values = np.ascontiguousarray(values, dtype=np.float64)
    return pa.Array.from_buffers(pa.float64(), len(values), [None, pa.py_buffer(values)])


def column(values: list, kind: str | None = None) -> pa.Array | None:
    """An Arrow column of Python scalars, None for a null, built from its buffers as :func:`float64_column` (no
    pandas). ``kind``: "float64" (numbers) or "string"; None infers what ``pa.array`` would for the scalars of a
    results table: all bool -> bool, all int -> int64, numbers -> float64, all str -> string, no value -> string;
    anything else None (the caller writes each value's text)."""
    n = len(values)
    valid = np.array([v is not None for v in values], dtype=bool)
    present = [v for v in values if v is not None]
    if kind is None:
        if all(isinstance(v, bool) for v in present) and present:
            kind = "bool"
        elif all(isinstance(v, int) and not isinstance(v, bool) for v in present) and present:
            kind = "int64"
        elif all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in present) and present:
            kind = "float64"
        elif all(isinstance(v, str) for v in present):
            kind = "string"
        else:
            return None
    bitmap = None if valid.all() else pa.py_buffer(np.packbits(valid, bitorder="little"))
    null_count = n - int(valid.sum())
    if kind == "string":
        data = [v.encode() if v is not None else b"" for v in values]
        offsets = np.zeros(n + 1, dtype=np.int32)
        np.cumsum([len(b) for b in data], out=offsets[1:])
        buffers = [bitmap, pa.py_buffer(offsets), pa.py_buffer(b"".join(data))]
        return pa.Array.from_buffers(pa.string(), n, buffers, null_count)
    if kind == "bool":
        bits = np.packbits(np.array([bool(v) for v in values], dtype=bool), bitorder="little")
        return pa.Array.from_buffers(pa.bool_(), n, [bitmap, pa.py_buffer(bits)], null_count)
    typ, dtype = (pa.int64(), np.int64) if kind == "int64" else (pa.float64(), np.float64)
    data = np.array([v if v is not None else 0 for v in values], dtype=dtype)
    return pa.Array.from_buffers(typ, n, [bitmap, pa.py_buffer(data)], null_count)


#: The schema metadata key of tsfnn's JSON object.
METADATA_KEY = b"tsfnn"

#: Units of trajectory.parquet's columns (tsfnn.sim.COLUMNS, MEASURED_COLUMNS and BUMP_COLUMN).
TRAJECTORY_UNITS = {
    "t": "s",
    "z_s": "m", "dz_s": "m/s", "z_u": "m", "dz_u": "m/s",
    "z_r": "m", "dz_r": "m/s", "ddz_s": "m/s^2",
    "u_cmd": "N", "u": "N", "F_z": "N",
    "K_a": "N/m", "C_a": "N s/m", "K_t": "N/m", "C_t": "N s/m",
    "z_s_meas": "m", "dz_s_meas": "m/s", "z_u_meas": "m", "dz_u_meas": "m/s",
    "F_bump": "N",
}  # fmt: skip


def annotate(table: pa.Table, units: dict[str, str], **fields: Any) -> pa.Table:
    """``table`` with ``units[name]`` on each column it names and ``fields`` (JSON values) as its tsfnn metadata.

    Every column must have a unit: a column missing from ``units`` is a bug in the writer (KeyError), not in the
    input. None-valued fields are left out.
    """
    from . import __version__

    schema = pa.schema(
        [f.with_metadata({**(f.metadata or {}), b"unit": units[f.name].encode()}) for f in table.schema],
        metadata={
            **(table.schema.metadata or {}),
            METADATA_KEY: json.dumps(
                {"tsfnn": __version__, **{k: v for k, v in fields.items() if v is not None}}, sort_keys=True
            ).encode(),
        },
    )
    return pa.Table.from_arrays(table.columns, schema=schema)


def read_table_metadata(path: str | Path) -> tuple[dict[str, str], dict[str, Any]]:
    """(unit of each column, the tsfnn metadata object) of a Parquet file written with :func:`annotate`."""
    schema = pq.read_schema(path)
    units = {f.name: (f.metadata or {}).get(b"unit", b"").decode() for f in schema}
    meta = json.loads((schema.metadata or {}).get(METADATA_KEY, b"{}"))
    return units, meta
