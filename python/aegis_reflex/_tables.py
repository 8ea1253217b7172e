"""Tables (pandas DataFrames, dicts of arrays) as the CSV bytes the command line
reads, so that the Python functions parse exactly what ``aegis`` parses."""

from __future__ import annotations

import csv
import io
import math
import os
from collections.abc import Mapping
from typing import Any

import numpy as np

Table = Any  # a pandas DataFrame or a mapping of column name -> 1-D array-like


def _columns(table: Table, what: str) -> dict[str, np.ndarray]:
    if (
        hasattr(table, "columns")
        and hasattr(table, "__getitem__")
        and not isinstance(table, Mapping)
    ):
        return {str(c): np.asarray(table[c].to_numpy()) for c in table.columns}
    if isinstance(table, Mapping):
        cols = {str(k): np.asarray(v) for k, v in table.items()}
        lengths = {k: v.shape[0] if v.ndim else 1 for k, v in cols.items()}
        if len(set(lengths.values())) > 1:
            detail = ", ".join(f"{k}: {n}" for k, n in lengths.items())
            raise ValueError(f"{what}: the columns differ in length ({detail})")
        for k, v in cols.items():
            if v.ndim != 1:
                raise ValueError(f"{what}: column {k!r} is not one-dimensional")
        return cols
    raise TypeError(
        f"{what}: expected a pandas DataFrame, a dict of columns or a path, "
        f"got {type(table).__name__}"
    )


def _cell(v: Any) -> str:
    if isinstance(v, (bool, np.bool_)):
        return "1" if v else "0"
    if isinstance(v, (np.integer, int)):
        return str(int(v))
    if isinstance(v, (np.floating, float)):
        f = float(v)
        if math.isnan(f):
            return ""  # pandas' missing value: an empty cell, as the CSV tables write it
        if math.isinf(f):
            return "inf" if f > 0 else "-inf"
        if f.is_integer() and abs(f) < 2**53:
            return str(int(f))
        return repr(f)  # the shortest text that reads back to the same double
    if v is None or type(v).__name__ in ("NAType", "NaTType"):
        return ""  # None, pandas.NA: missing
    return str(v)


def to_csv_bytes(table: Table, what: str) -> bytes:
    """The table as CSV, one row per entry, numbers written exactly."""
    cols = _columns(table, what)
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(list(cols))
    n = next(iter(cols.values())).shape[0] if cols else 0
    values = [c.tolist() if c.dtype == object else c for c in cols.values()]
    for i in range(n):
        writer.writerow([_cell(c[i]) for c in values])
    return out.getvalue().encode()


def table_arg(table: Table, what: str) -> Any:
    """A path as a path; a DataFrame or dict as ``(name, csv_bytes)``."""
    if isinstance(table, (str, os.PathLike)):
        return os.fspath(table)
    return (f"<{what}>", to_csv_bytes(table, what))
