"""A sweep folder's summary: status counts, the grid, metric quantiles, the best and worst runs.

A sweep folder holds ``results.parquet`` (one row per run: ``run_id``, ``status`` in
``ok``/``diverged``/``error``, ``error``, ``wall_time_s``, ``host``, one column per swept grid
key named as the key, then one column per metric of ``metrics.json``), ``sweep.json``
(``{"name", "grid": {key: [values]}, "argv": [base flags]}``), the kept runs' folders under
``runs/<run_id>/``, and its study figures (``*.png``) and ``report.md`` at the top level.
"""

from __future__ import annotations

import json
import math
import shlex
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from teleop.errors import ConfigError
from teleop.review.folders import RECORDING_FILE, RESULTS_FILE
from teleop.review.table import format_value, render

SPEC_FILE = "sweep.json"
RUNS_DIR = "runs"
REPORT_FILE = "report.md"
FIXED_COLUMNS = ("run_id", "status", "error", "wall_time_s", "host", "argv")
REQUIRED_COLUMNS = ("run_id", "status")
STATUSES = ("ok", "diverged", "error")
#: The metric the best and worst runs are ranked by (lower is better).
RANK_METRIC = "rms_error_last3s_rad"
#: How many best and worst runs the summary lists.
DEFAULT_TOP = 5
#: How many error messages the summary quotes.
MAX_ERRORS_SHOWN = 5
QUANTILES = (0.0, 0.25, 0.5, 0.75, 1.0)
QUANTILE_NAMES = ("min", "p25", "median", "p75", "max")


@dataclass(frozen=True, eq=False)
class Sweep:
    """A loaded sweep folder.

    Attributes:
        path: The folder, as given.
        columns: Column name -> the values of every row (``None`` for nulls), struct columns
            flattened into dotted names.
        types: Column name -> its Arrow type.
        name: The sweep's name (``sweep.json``), or None.
        grid: Grid key -> its values (``sweep.json``); empty without it.
        argv: The base flags of every run (``sweep.json``).
        has_spec: Whether ``sweep.json`` was there.
    """

    path: Path
    columns: dict[str, list[Any]]
    types: dict[str, pa.DataType]
    name: str | None
    grid: dict[str, list[Any]]
    argv: list[str]
    has_spec: bool

    def __len__(self) -> int:
        return len(self.columns["run_id"])

    @property
    def metric_columns(self) -> list[str]:
        """Every column that is neither a fixed one nor a grid key, in table order."""
        return [c for c in self.columns if c not in FIXED_COLUMNS and c not in self.grid]


def read_table(path: Path) -> pa.Table:
    """``results.parquet`` (a file or a dataset folder), struct columns flattened.

    Raises:
        ConfigError: if it cannot be read or lacks ``run_id``/``status``.
    """
    file = path / RESULTS_FILE
    try:
        table = pq.read_table(file)
    except (OSError, pa.ArrowException) as exc:
        raise ConfigError(RESULTS_FILE, str(file), f"cannot be read ({exc})") from None
    while any(pa.types.is_struct(f.type) for f in table.schema):
        table = table.flatten()
    missing = [c for c in REQUIRED_COLUMNS if c not in table.column_names]
    if missing:
        raise ConfigError(RESULTS_FILE, str(file), f"has no column {', '.join(missing)}")
    return table


def read_spec(path: Path) -> dict[str, Any] | None:
    """``sweep.json``, or None if there is none.

    Raises:
        ConfigError: if it is unreadable or malformed.
    """
    file = path / SPEC_FILE
    if not file.exists():
        return None
    try:
        spec = json.loads(file.read_text())
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise ConfigError(SPEC_FILE, str(file), f"cannot be read ({exc})") from None
    grid = spec.get("grid", {}) if isinstance(spec, dict) else None
    if not isinstance(grid, dict) or not all(isinstance(v, list) for v in grid.values()):
        raise ConfigError(SPEC_FILE, str(file), 'must be {"name", "grid": {key: [values]}, ...}')
    return spec


def load_sweep(path: Path) -> Sweep:
    """Read a sweep folder's ``results.parquet`` and ``sweep.json``.

    Raises:
        ConfigError: see :func:`read_table` and :func:`read_spec`.
    """
    table = read_table(path)
    spec = read_spec(path)
    return Sweep(
        path=path,
        columns={name: table.column(name).to_pylist() for name in table.column_names},
        types={f.name: f.type for f in table.schema},
        name=None if spec is None else spec.get("name"),
        grid={} if spec is None else dict(spec["grid"]),
        argv=[] if spec is None else [str(a) for a in spec.get("argv", [])],
        has_spec=spec is not None,
    )


def _number(value: Any) -> float | None:
    if isinstance(value, bool) or not isinstance(value, int | float):
        return None
    return float(value)


def _list_max(value: Any) -> float | None:
    numbers = [n for n in map(_number, value or []) if n is not None]
    return max(numbers) if numbers else None


def metric_rows(sweep: Sweep) -> tuple[list[list[str]], list[str]]:
    """The quantile rows of the numeric metrics and one line per other metric.

    Numbers: over the rows that have a finite value (non-finite ones are counted). Lists of
    numbers: over each row's largest element. Booleans: how many are true. Text: the most
    common values.
    """
    rows, lines = [], []
    for name in sweep.metric_columns:
        kind, values = sweep.types[name], sweep.columns[name]
        present = [v for v in values if v is not None]
        if pa.types.is_boolean(kind):
            lines.append(f"{name}: true in {sum(present)} of {len(present)} runs")
            continue
        if pa.types.is_integer(kind) or pa.types.is_floating(kind):
            numbers, label = [float(v) for v in present], name
        elif pa.types.is_list(kind) or pa.types.is_large_list(kind):
            maxima = [_list_max(v) for v in present]
            numbers, label = [m for m in maxima if m is not None], f"max({name})"
        elif pa.types.is_string(kind) or pa.types.is_large_string(kind):
            common = Counter(present).most_common(5)
            lines.append(f"{name}: " + ", ".join(f"{v} {n}" for v, n in common))
            continue
        else:
            lines.append(f"{name}: not summarized ({kind})")
            continue
        arr = np.asarray(numbers, dtype=float)
        finite = arr[np.isfinite(arr)]
        q = np.quantile(finite, QUANTILES) if finite.size else [math.nan] * len(QUANTILES)
        bad = arr.size - finite.size
        rows.append([label, str(finite.size), *(format_value(float(x)) for x in q),
                     str(bad) if bad else ""])  # fmt: skip
    return rows, lines


def ranked(sweep: Sweep, metric: str = RANK_METRIC) -> list[int]:
    """Row indices with a value of ``metric`` (not null, not NaN), best (lowest) first.

    Ties go by ``run_id``; +inf (a diverged run) sorts last.
    """
    values = sweep.columns.get(metric)
    if values is None:
        return []
    keep = [i for i, v in enumerate(values) if _number(v) is not None and not math.isnan(v)]
    return sorted(keep, key=lambda i: (float(values[i]), str(sweep.columns["run_id"][i])))


def open_hint(sweep: Sweep, run_id: str) -> str:
    """How to look at one run: its recording if kept, else the command that re-runs it."""
    run_dir = sweep.path / RUNS_DIR / run_id
    if (run_dir / RECORDING_FILE).is_file():
        return f"rerun {shlex.quote(str(run_dir / RECORDING_FILE))}"
    rerun = f"teleop sweep --rerun {shlex.quote(run_id)} --out {shlex.quote(str(sweep.path))}"
    if run_dir.is_dir():
        return f"kept without a recording: teleop review {shlex.quote(str(run_dir))}, or {rerun}"
    return f"not kept: {rerun}"


def _cell(sweep: Sweep, column: str, i: int) -> str:
    values = sweep.columns.get(column)
    return "-" if values is None else format_value(values[i])


def runs_table(sweep: Sweep, indices: Sequence[int], metric: str = RANK_METRIC) -> str:
    """The runs at ``indices``: id, status, swept values and ``metric``."""
    keys = [k for k in sweep.grid if k in sweep.columns]
    header = ["run_id", "status", *keys, metric]
    rows = [[str(sweep.columns["run_id"][i]), _cell(sweep, "status", i),
             *(_cell(sweep, k, i) for k in keys), _cell(sweep, metric, i)]
            for i in indices]  # fmt: skip
    return render(header, rows, indent="  ")


def summary(sweep: Sweep, top: int = DEFAULT_TOP) -> str:
    """The whole text summary of a sweep folder (see the module docstring)."""
    out: list[str] = []
    title = f"sweep {sweep.name}" if sweep.name else "sweep"
    out.append(f"{title} in {sweep.path}: {len(sweep)} runs")
    if sweep.argv:
        out.append(f"base flags: {shlex.join(sweep.argv)}")
    status = Counter(str(s) for s in sweep.columns["status"])
    listed = [*STATUSES, *sorted(set(status) - set(STATUSES))]
    out.append("status: " + ", ".join(f"{s} {status[s]}" for s in listed))
    errors = sweep.columns.get("error") or []
    failed = [(r, e) for r, e in zip(sweep.columns["run_id"], errors, strict=True) if e]
    for run_id, message in failed[:MAX_ERRORS_SHOWN]:
        out.append(f"  {run_id}: {str(message).splitlines()[0] if message else ''}")
    if len(failed) > MAX_ERRORS_SHOWN:
        out.append(f"  ... and {len(failed) - MAX_ERRORS_SHOWN} more errors")

    out.append("")
    if not sweep.has_spec:
        out.append(f"grid: unknown (no {SPEC_FILE}); every other column is taken as a metric")
    else:
        points = math.prod(len(v) for v in sweep.grid.values()) if sweep.grid else 0
        out.append(f"grid ({len(sweep.grid)} keys, {points} points):")
        for key, values in sweep.grid.items():
            note = "" if key in sweep.columns else f"  (no column in {RESULTS_FILE})"
            out.append(f"  {key}: {', '.join(format_value(v) for v in values)}{note}")

    rows, lines = metric_rows(sweep)
    out.append("")
    out.append("metrics (over the runs that have them):")
    if rows:
        out.append(render(["metric", "n", *QUANTILE_NAMES, "non-finite"], rows, indent="  "))
    out.extend(f"  {line}" for line in lines)

    order = ranked(sweep)
    shown: list[int] = []
    if not order:
        out += ["", f"no run has a {RANK_METRIC} to rank by"]
    else:
        k = min(top, len(order))
        for what, indices in (("best", order[:k]), ("worst", order[::-1][:k])):
            out += ["", f"{what} {k} by {RANK_METRIC}:", runs_table(sweep, indices)]
            shown += [i for i in indices if i not in shown]
        out += ["", "to look at them:"]
        for i in shown:
            run_id = str(sweep.columns["run_id"][i])
            out.append(f"  {run_id}: {open_hint(sweep, run_id)}")

    out.append("")
    figures = sorted(p.name for p in sweep.path.glob("*.png"))
    where = f"figures in {sweep.path}:"
    out.append(f"{where} {', '.join(figures)}" if figures else f"{where} none")
    report = sweep.path / REPORT_FILE
    out.append(f"report: {report}" if report.is_file() else f"report: none ({REPORT_FILE})")
    return "\n".join(out)
