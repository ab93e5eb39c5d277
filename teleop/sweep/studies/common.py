"""What the study reports share: the results table as columns, Markdown, heat maps.

:func:`load` reads ``out/results.parquet`` and ``out/sweep.json`` into :class:`Results`: the
columns as lists (``None`` for null) and the part of the spec each row comes from (the table's
``part`` column). Every
number a report prints goes through :func:`fmt`, so a test can recompute it from the table.

Figures follow :mod:`teleop.experiment.figures`: a bare :class:`~matplotlib.figure.Figure` on
the Agg canvas, constrained layout, no pyplot; heat maps draw diverged cells hatched with a
cross, error cells grey with "err", cells no run covers blank.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow.parquet as pq
from matplotlib import patheffects
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.colors import LogNorm, Normalize
from matplotlib.figure import Figure
from matplotlib.patches import Rectangle

from teleop.errors import ConfigError
from teleop.experiment.figures import DPI
from teleop.link.config import LinkConfig
from teleop.settings.link import config_from_settings, parse_assignments
from teleop.sweep.session import RESULTS, SPEC
from teleop.sweep.worker import DIVERGED, ERROR, OK

REPORT = "report.md"
#: Cell styles of the heat maps.
DIVERGED_HATCH = "xx"
ERROR_COLOR = "0.75"
MISSING = "—"  # how a null number is printed
_OUTLINE = [patheffects.withStroke(linewidth=1.5, foreground="black")]


@dataclass(frozen=True)
class Results:
    """A sweep's table, column by column.

    Attributes:
        columns: Column name → one value per row (``None`` for null).
        part: The index (into ``doc["parts"]``) of the spec part each row comes from, -1 if
            none matches.
        doc: ``sweep.json`` (empty if absent).
    """

    columns: Mapping[str, list[Any]]
    part: np.ndarray
    doc: Mapping[str, Any]

    @property
    def n(self) -> int:
        """Rows."""
        return len(self.part)

    def has(self, name: str) -> bool:
        return name in self.columns

    def values(self, name: str) -> list[Any]:
        """The column's values; all ``None`` if there is no such column."""
        return list(self.columns.get(name, [None] * self.n))

    def num(self, name: str) -> np.ndarray:
        """The column as floats, NaN where null (or not a number)."""
        return np.array([_float(v) for v in self.values(name)], dtype=float)

    def flag(self, name: str) -> np.ndarray:
        """True where the column is true (null is false)."""
        return np.array([v is True for v in self.values(name)], dtype=bool)

    def known(self, name: str) -> np.ndarray:
        """True where the column is not null."""
        return np.array([v is not None for v in self.values(name)], dtype=bool)

    def text(self, name: str) -> np.ndarray:
        """The column as text, ``""`` where null."""
        return np.array(["" if v is None else str(v) for v in self.values(name)], dtype=object)

    @property
    def status(self) -> np.ndarray:
        return self.text("status")

    @property
    def ok(self) -> np.ndarray:
        return self.status == OK

    @property
    def diverged(self) -> np.ndarray:
        return self.status == DIVERGED

    @property
    def error(self) -> np.ndarray:
        return self.status == ERROR

    def counts(self) -> dict[str, int]:
        """Rows per status (ok, diverged, error)."""
        return {s: int(np.sum(self.status == s)) for s in (OK, DIVERGED, ERROR)}


def _float(v: Any) -> float:
    if v is None or isinstance(v, str | list):
        return math.nan
    try:
        return float(v)
    except (TypeError, ValueError):
        return math.nan


def load(out: Path) -> Results:
    """The results of the sweep in ``out``.

    Raises:
        ConfigError: no readable ``results.parquet`` in ``out``.
    """
    path = Path(out) / RESULTS
    try:
        columns = pq.read_table(path).to_pydict()
    except (OSError, ValueError) as exc:  # pyarrow's errors derive from these
        raise ConfigError("report", str(path), f"needs a readable results table: {exc}") from None
    doc_path = Path(out) / SPEC
    doc = json.loads(doc_path.read_text()) if doc_path.exists() else {}
    n = len(columns.get("run_id", []))
    labels = [str(p.get("name", i + 1)) for i, p in enumerate(doc.get("parts", []))]
    if "part" in columns:  # a sweep of several parts: the table names each row's part
        part = np.array([labels.index(str(v)) if str(v) in labels else -1 for v in columns["part"]])
    else:
        part = np.zeros(n, dtype=int)
    return Results(columns, part, doc)


# --- text --------------------------------------------------------------------------------


def fmt(value: Any, digits: int = 3) -> str:
    """A cell or a number in a sentence: ``digits`` significant digits, "—" for null/NaN."""
    if value is None:
        return MISSING
    if isinstance(value, bool | np.bool_):
        return "yes" if value else "no"
    if isinstance(value, int | np.integer):
        return str(int(value))
    if isinstance(value, float | np.floating):
        if not math.isfinite(value):
            return MISSING
        text = f"{float(value):.{digits}g}"
        return "0" if text == "-0" else text
    return str(value)


def md_table(header: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    """A Markdown table; cells that are not text go through :func:`fmt`."""
    lines = ["| " + " | ".join(h.replace("|", "\\|") for h in header) + " |",
             "|" + "---|" * len(header)]  # fmt: skip
    for row in rows:
        cells = [c if isinstance(c, str) else fmt(c) for c in row]
        lines.append("| " + " | ".join(c.replace("|", "\\|") for c in cells) + " |")
    return "\n".join(lines)


def rows_table(res: Results, rows: Sequence[int], columns: Sequence[tuple[str, str]]) -> str:
    """A Markdown table of some rows: ``(header, column name)`` per table column."""
    values = {name: res.values(name) for _, name in columns}
    body = [[values[name][i] for _, name in columns] for i in rows]
    return md_table([h for h, _ in columns], body)


def runs_section(res: Results) -> list[str]:
    """How many runs, how many per status, and the error rows' messages."""
    c = res.counts()
    planned = res.doc.get("runs")
    of = f" of the {planned} planned" if planned is not None else ""
    lines = [
        "## Runs",
        "",
        f"{res.n} runs in the table{of}: {c[OK]} ok, {c[DIVERGED]} diverged, {c[ERROR]} error.",
    ]
    if c[ERROR]:
        lines += [
            'Error rows have no metrics: the figures draw them grey ("err") and the tables '
            "show them with status `error`. Their messages:",
            "",
        ]
        ids, errors = res.text("run_id"), res.text("error")
        for i in np.nonzero(res.error)[0]:
            lines.append(f"- `{ids[i]}`: {errors[i] or '(no message)'}")
    return [*lines, ""]


def settings_section(res: Results) -> list[str]:
    """The sweep's machine-independent settings, from ``sweep.json``."""
    doc = res.doc
    if not doc:
        return ["## Settings", "", "No sweep.json beside the table.", ""]
    base = " ".join(doc.get("argv", [])) or "(defaults)"
    lines = [
        "## Settings (sweep.json)",
        "",
        f"- sweep `{doc.get('name')}`, teleop {doc.get('teleop')}, {doc.get('runs')} runs "
        f"planned, plan digest `{doc.get('plan_digest')}`",
        f"- base scenario flags: `{base}`",
    ]
    for p, spec in enumerate(doc.get("parts", [])):
        lines.append(f"- part {p + 1}:")
        for key, values in spec.get("grid", {}).items():
            shown = ", ".join(f"`{v}`" for v in values)
            lines.append(f"  - {key} ({len(values)} values): {shown}")
        for key, value in spec.get("set", {}).items():
            lines.append(f"  - {key} = `{value}` (fixed)")
        if spec.get("replicates", 1) != 1:
            lines.append(f"  - replicates: {spec['replicates']}")
    return [*lines, ""]


def write_report(out: Path, title: str, sections: Sequence[Sequence[str]], res: Results) -> Path:
    """``out/report.md``: the title, the runs and settings, then ``sections`` (lines each)."""
    lines = [f"# {title}", ""]
    lines += runs_section(res) + settings_section(res)
    for section in sections:
        lines += [*section, ""]
    path = Path(out) / REPORT
    path.write_text("\n".join(lines).rstrip() + "\n", encoding="utf-8")
    return path


# --- link settings of a case --------------------------------------------------------------


def link_config(bundle: str, prefix: str = "link.") -> LinkConfig | None:
    """The link configuration a case's bundle sets on one path (``link.`` or ``state_link.``),
    over the link's defaults; None if the bundle sets nothing there or does not parse."""
    try:
        words = parse_assignments(bundle)
    except ConfigError:
        return None
    settings = {k[len(prefix) :]: v for k, v in words.items() if k.startswith(prefix)}
    if not settings:
        return None
    try:
        return config_from_settings(settings)
    except ConfigError:
        return None


def describe(model: Any) -> str:
    """A link model value as text: its kind and the fields that differ from their defaults."""
    parts = [str(getattr(model, "kind", type(model).__name__))]
    for f in dataclasses.fields(model):
        value = getattr(model, f.name)
        if f.default is not dataclasses.MISSING and value == f.default:
            continue
        parts.append(f"{f.name}={fmt(value)}")
    return " ".join(parts)


# --- grids -------------------------------------------------------------------------------


def key(x: float) -> float:
    """A grid value rounded so that 0.1 + 0.2 and 0.3 fall in one cell."""
    return round(float(x), 6)


def axis_values(x: np.ndarray) -> list[float]:
    """The distinct finite values of ``x``, sorted."""
    return sorted({key(v) for v in x if math.isfinite(v)})


def cell_index(
    x: np.ndarray, y: np.ndarray, xs: Sequence[float], ys: Sequence[float]
) -> list[tuple[int, int, int]]:
    """(row i, y index, x index) of every row whose (x, y) is on the grid."""
    xi = {v: k for k, v in enumerate(xs)}
    yi = {v: k for k, v in enumerate(ys)}
    found = []
    for i, (a, b) in enumerate(zip(x, y, strict=True)):
        if math.isfinite(a) and math.isfinite(b) and key(a) in xi and key(b) in yi:
            found.append((i, yi[key(b)], xi[key(a)]))
    return found


@dataclass(frozen=True)
class Cells:
    """One heat map's cells: the mean value and what the runs in each cell did."""

    xs: list[float]
    ys: list[float]
    value: np.ndarray  # (len(ys), len(xs)), NaN where no run has a number
    runs: np.ndarray  # runs in the cell
    diverged: np.ndarray  # some run diverged
    error: np.ndarray  # some run is an error row


def cells(
    res: Results, mask: np.ndarray, x: str, y: str, value: np.ndarray, *, xs=None, ys=None
) -> Cells:
    """The rows under ``mask`` laid on the grid of columns ``x`` × ``y``."""
    xv, yv = res.num(x), res.num(y)
    xs = axis_values(xv[mask]) if xs is None else list(xs)
    ys = axis_values(yv[mask]) if ys is None else list(ys)
    shape = (len(ys), len(xs))
    total, count = np.zeros(shape), np.zeros(shape)
    runs, div, err = np.zeros(shape, int), np.zeros(shape, bool), np.zeros(shape, bool)
    for i, r, c in cell_index(xv, yv, xs, ys):
        if not mask[i]:
            continue
        runs[r, c] += 1
        div[r, c] |= bool(res.diverged[i])
        err[r, c] |= bool(res.error[i])
        if math.isfinite(value[i]):
            total[r, c] += value[i]
            count[r, c] += 1
    with np.errstate(invalid="ignore"):
        mean = np.where(count > 0, total / np.maximum(count, 1), np.nan)
    return Cells(xs, ys, mean, runs, div, err)


# --- figures -----------------------------------------------------------------------------


def figure(figsize_in: tuple[float, float], title: str) -> Figure:
    """A bare Agg figure with constrained layout and a suptitle."""
    fig = Figure(figsize=figsize_in, dpi=DPI, layout="constrained")
    FigureCanvasAgg(fig)
    fig.suptitle(title)
    return fig


def save(fig: Figure, path: Path) -> Path:
    """Write the PNG and free the figure."""
    fig.savefig(path, dpi=fig.dpi)
    fig.clear()
    return path


def norm_for(values: Sequence[np.ndarray], *, log: bool) -> Normalize:
    """One colour scale over several panels' values (log: over the positive ones)."""
    flat = np.concatenate([np.ravel(v) for v in values]) if values else np.zeros(0)
    flat = flat[np.isfinite(flat)]
    if log:
        flat = flat[flat > 0]
        if flat.size == 0:
            return LogNorm(1e-3, 1.0)
        lo, hi = float(flat.min()), float(flat.max())
        return LogNorm(lo, hi if hi > lo else lo * 10)
    if flat.size == 0:
        return Normalize(0.0, 1.0)
    lo, hi = float(flat.min()), float(flat.max())
    return Normalize(lo, hi if hi > lo else lo + 1.0)


def heatmap(
    ax: Axes,
    grid: Cells,
    norm: Normalize,
    *,
    cmap: str = "viridis",
    xlabel: str,
    ylabel: str,
    title: str,
    annotate: Callable[[float], str] | None = None,
    unmarked: np.ndarray | None = None,
):
    """Draw ``grid`` on ``ax``, categorical axes (one column per value); returns the image.

    Diverged cells are hatched with a cross, error cells grey with "err". ``unmarked`` (a
    bool array of the grid's shape) marks extra cells with a dot (e.g. "never settled").
    """
    ny, nx = grid.value.shape
    data = np.ma.masked_invalid(grid.value)
    if isinstance(norm, LogNorm):
        data = np.ma.masked_where(~(grid.value > 0), grid.value)
    image = ax.imshow(data, origin="lower", cmap=cmap, norm=norm, aspect="auto",
                      interpolation="nearest")  # fmt: skip
    for r in range(ny):
        for c in range(nx):
            if grid.error[r, c] and grid.runs[r, c] and not math.isfinite(grid.value[r, c]):
                ax.add_patch(Rectangle((c - 0.5, r - 0.5), 1, 1, color=ERROR_COLOR, lw=0))
                ax.text(c, r, "err", ha="center", va="center", fontsize=7, color="0.2")
                continue
            if grid.diverged[r, c]:
                ax.add_patch(Rectangle((c - 0.5, r - 0.5), 1, 1, fill=False,
                                       hatch=DIVERGED_HATCH, edgecolor="black", lw=0))  # fmt: skip
            if unmarked is not None and unmarked[r, c]:
                ax.plot(c, r, "o", ms=3, color="white", mec="black", mew=0.5)
            elif annotate is not None and math.isfinite(grid.value[r, c]):
                ax.text(c, r, annotate(grid.value[r, c]), ha="center", va="center", fontsize=7,
                        color="white", path_effects=_OUTLINE)  # fmt: skip
    ax.set_xticks(range(nx), [fmt(v) for v in grid.xs], fontsize=8,
                  rotation=45 if nx > 8 else 0)  # fmt: skip
    ax.set_yticks(range(ny), [fmt(v) for v in grid.ys], fontsize=8)
    ax.set_xlim(-0.5, nx - 0.5)
    ax.set_ylim(-0.5, ny - 0.5)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=10)
    return image


def legend_note() -> str:
    """The sentence explaining the heat maps' cell marks."""
    return (
        "In the heat maps a cell hatched with a cross holds a diverged run, a grey cell "
        'marked "err" an error row (no metrics) and a blank cell no run.'
    )
