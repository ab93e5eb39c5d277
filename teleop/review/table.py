"""Plain-text tables for the terminal, and compact renderings of metric values."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

#: Significant digits of a float in a table.
DIGITS = 4
#: Significant digits of each element of a list value.
LIST_DIGITS = 3
#: Longest list shown element by element; longer ones are summarized.
LIST_MAX_SHOWN = 8
MISSING = "-"


def format_value(value: Any) -> str:
    """A metric value in a few characters.

    Floats get :data:`DIGITS` significant digits; ``None`` is ``null`` (as in JSON); lists of
    numbers are ``[a b c ...]`` with :data:`LIST_DIGITS` digits each (longer than
    :data:`LIST_MAX_SHOWN`: first and last three, and the length).
    """
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return f"{value:.{DIGITS}g}" if math.isfinite(value) else str(value)
    if isinstance(value, list | tuple):
        items = [_element(v) for v in value]
        if len(items) > LIST_MAX_SHOWN:
            items = [*items[:3], "…", *items[-3:], f"(n={len(value)})"]
        return "[" + " ".join(items) + "]"
    return str(value)


def _element(value: Any) -> str:
    if isinstance(value, float) and math.isfinite(value):
        return f"{value:.{LIST_DIGITS}g}"
    return format_value(value)


def flatten(metrics: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """Nested objects as dotted keys (``operator.ticks``); everything else as is, in order."""
    flat: dict[str, Any] = {}
    for key, value in metrics.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            flat.update(flatten(value, f"{name}."))
        else:
            flat[name] = value
    return flat


def render(header: Sequence[str], rows: Sequence[Sequence[str]], indent: str = "") -> str:
    """An aligned table: the first column left-aligned, the others right-aligned.

    Args:
        header: Column titles.
        rows: Cells, each row as long as ``header``.
        indent: Put before every line.

    Returns:
        The lines, joined by newlines (no trailing newline).
    """
    widths = [max(len(r[i]) for r in [header, *rows]) for i in range(len(header))]

    def line(cells: Sequence[str]) -> str:
        first = cells[0].ljust(widths[0])
        rest = [c.rjust(w) for c, w in zip(cells[1:], widths[1:], strict=True)]
        return indent + "  ".join([first, *rest]).rstrip()

    rule = indent + "  ".join("-" * w for w in widths)
    return "\n".join([line(header), rule, *(line(r) for r in rows)])


def metrics_table(labels: Sequence[str], metrics: Sequence[Mapping[str, Any]]) -> str:
    """One column per run, one row per metric (the union of the runs' keys, first seen first).

    Nested objects (``teleop demo``'s ``operator``, ``link``...) become dotted rows; a metric a
    run lacks shows as ``-``.
    """
    flat = [flatten(m) for m in metrics]
    keys = list(dict.fromkeys(k for f in flat for k in f))
    rows = [[k, *(format_value(f[k]) if k in f else MISSING for f in flat)] for k in keys]
    return render(["metric", *labels], rows)
