"""Reading a delay trace from CSV, at the process edge.

The file has a header row naming at least the columns ``t_s`` (sample time [s], strictly
increasing) and ``delay_s`` (delay [s], >= 0); other columns are ignored, blank lines and lines
starting with ``#`` are skipped. :func:`teleop.settings.link.apply_settings` reads no files, so
a process turns ``trace_file=PATH`` into ``trace_t_s``/``trace_delay_s`` lists with
:func:`resolve_trace_file` before it builds the configuration.
"""

from __future__ import annotations

import csv
from collections.abc import Mapping
from pathlib import Path

from teleop.errors import ConfigError
from teleop.link.profiles import TraceDelay


def load_trace_csv(path: str | Path, start_s: float = 0.0) -> TraceDelay:
    """Load a replayable delay trace.

    Args:
        path: CSV file with columns ``t_s`` and ``delay_s``.
        start_s: Link time in [s] at which the trace's t = 0 plays.

    Returns:
        The validated trace profile.

    Raises:
        ConfigError: (field ``trace_file``) the file cannot be read, lacks a column, or has a
            non-numeric cell; (fields ``t_s``/``delay_s``) the samples are invalid.
    """
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as e:
        raise ConfigError("trace_file", str(path), f"cannot be read ({e.strerror})") from None
    lines = [ln for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    reader = csv.DictReader(lines)
    columns = [c.strip() for c in reader.fieldnames or ()]
    for col in ("t_s", "delay_s"):
        if col not in columns:
            raise ConfigError("trace_file", str(path), f"has no column {col!r} (has {columns})")
    reader.fieldnames = columns
    t, d = [], []
    for row_no, row in enumerate(reader, start=2):
        try:
            t.append(float(row["t_s"]))
            d.append(float(row["delay_s"]))
        except (TypeError, ValueError):
            raise ConfigError("trace_file", str(path), f"row {row_no} is not numeric") from None
    return TraceDelay(t_s=t, delay_s=d, start_s=start_s)


def resolve_trace_file(changes: Mapping[str, object]) -> dict[str, object]:
    """Replace a ``trace_file`` key by the ``trace_t_s``/``trace_delay_s`` lists it holds.

    Args:
        changes: Settings in KEY=VALUE or dict form.

    Returns:
        A copy of ``changes`` without ``trace_file``; unchanged if it had none.

    Raises:
        ConfigError: the file cannot be loaded (see :func:`load_trace_csv`).
    """
    out = dict(changes)
    if "trace_file" in out:
        trace = load_trace_csv(str(out.pop("trace_file")))
        out["trace_t_s"] = trace.t_s.tolist()
        out["trace_delay_s"] = trace.delay_s.tolist()
    return out
