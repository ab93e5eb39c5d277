"""The results table, ``results.parquet``: one row per run, written atomically, read to resume.

Columns, in order: ``run_id``; ``status`` (ok / diverged / error); ``error`` (the message of an
error row, else null); one column per key the sweep varies (the axes; a case's keys; a part's fixed
settings that not every part shares), named as written, holding the run's value (true/false as
bool, numbers as float64 or int64, other values as text; where a run's part does not set the
key: the metric of that name, else null); every metric of ``metrics.json`` under its
name (null in error rows; a metric named like a grid key is that key's column); ``wall_time_s``
and ``host`` (the timing columns); ``argv`` (the flags of ``teleop experiment`` that re-run it).
Rows are in the grid's order, whatever order the runs finished in.

The file is rewritten whole after runs finish, through a temporary file and a rename, so a
killed sweep leaves the previous complete table, never a torn one.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq

from teleop.errors import ConfigError

#: The columns that vary between two runs of the same sweep (compare tables without them).
TIMING_COLUMNS = ("wall_time_s", "host")
_HEAD = ("run_id", "status", "error")


def _typed(texts: Sequence[str | None]) -> list[object]:
    """A grid column's values: bools if all are true/false, ints if all are integers, floats if
    all are numbers, else text.

    None (a key that another part of the sweep does not set) stays None.
    """
    if texts and all(t in (None, "true", "false") for t in texts):
        return [None if t is None else t == "true" for t in texts]
    for kind in (int, float):
        try:
            return [None if t is None else kind(t) for t in texts]
        except ValueError:
            continue
    return list(texts)


def build_table(
    rows: Iterable[Mapping[str, Any]],
    params: Mapping[str, Mapping[str, str]],
    argv: Mapping[str, Sequence[str]],
    order: Sequence[str],
    keys: Sequence[str],
) -> pa.Table:
    """The results table.

    Args:
        rows: The finished runs' rows (as :func:`teleop.sweep.worker.run_job` returns them).
        params: run_id → grid key → value text.
        argv: run_id → its scenario flags.
        order: The run_ids in the grid's order (rows not finished are left out).
        keys: The grid keys, in order.
    """
    by_id = {r["run_id"]: r for r in rows}
    ids = [i for i in order if i in by_id]
    metric_names: list[str] = []
    for i in ids:
        for name in by_id[i]:
            skip = (*_HEAD, *TIMING_COLUMNS, "argv", *keys, *metric_names)
            if name not in skip:
                metric_names.append(name)
    columns: dict[str, list[object]] = {name: [by_id[i].get(name) for i in ids] for name in _HEAD}
    for key in keys:
        columns[key] = _typed([_param(params[i].get(key), by_id[i].get(key)) for i in ids])
    for name in metric_names:
        columns[name] = [by_id[i].get(name) for i in ids]
    for name in TIMING_COLUMNS:
        columns[name] = [by_id[i].get(name) for i in ids]
    columns["argv"] = [list(argv[i]) for i in ids]
    types = {"run_id": pa.string(), "status": pa.string(), "error": pa.string()}
    return pa.table({name: _array(v, types.get(name)) for name, v in columns.items()})


def _param(text: str | None, metric: object) -> str | None:
    """A run's value of a key; where its part does not set the key, the metric of that name."""
    if text is not None or metric is None or isinstance(metric, list | dict):
        return text
    if isinstance(metric, bool):
        return "true" if metric else "false"
    return repr(metric) if isinstance(metric, float) else str(metric)


def _array(values: list[object], kind: pa.DataType | None = None) -> pa.Array:
    if kind is not None:
        return pa.array(values, type=kind)
    if values and all(v is None for v in values):
        return pa.array(values, type=pa.float64())  # a metric no run produced: nulls
    if any(isinstance(v, float) for v in values) and all(
        v is None or isinstance(v, int | float) and not isinstance(v, bool) for v in values
    ):
        values = [None if v is None else float(v) for v in values]
    return pa.array(values)


def write_table(path: Path, table: pa.Table) -> None:
    """Write ``table`` to ``path`` atomically (a temporary file renamed over it)."""
    tmp = path.with_name(path.name + ".tmp")
    pq.write_table(table, tmp)
    os.replace(tmp, path)


def read_rows(path: Path) -> list[dict[str, Any]]:
    """The rows of an existing table (empty if there is none).

    Raises:
        ConfigError: the file exists but is no readable Parquet table.
    """
    if not path.exists():
        return []
    try:
        return pq.read_table(path).to_pylist()
    except (OSError, pa.ArrowException) as exc:
        raise ConfigError("results", str(path), f"is not a readable Parquet table: {exc}") from None
