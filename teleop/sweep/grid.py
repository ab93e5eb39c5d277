"""Grid values and sweep specs: ``KEY=V1,V2``, ``KEY=START:STOP:STEP``, and spec files.

A spec file (TOML) names a sweep::

    name = "my-sweep"
    replicates = 1                  # seeds per grid point (default 1)
    [set]                           # fixed settings, in the grid's key space
    duration_s = 6
    [grid]                          # the swept keys, in order (the last one varies fastest)
    delay_s = "0.1:1.2:0.1"         # a range: START:STOP:STEP, STOP included
    initial_estimate_s = [0, 0.5]   # or a list (of numbers or text)
    controller = "adaptive,fixed"   # or comma-separated text
    [cases]                         # axes whose values set several keys at once
    profile = ["ramp_to_s=1.2 ramp_duration_s=2", "state_link.delay_s=0.1"]

Instead of one ``[grid]``, ``[[part]]`` tables (each with its own ``[part.set]``,
``[part.grid]``, ``[part.cases]``) make a sweep of several grids, run one after another; the
top-level tables apply to every part.

Numbers are kept as text in the form they parse back from (``0.30000000000000004`` is written
``0.3``), so that a run's configuration, and with it its run_id, does not depend on how a value
was typed.
"""

from __future__ import annotations

import itertools
import math
import tomllib
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path

from teleop.errors import ConfigError
from teleop.sweep.keys import CASE, REPLICATE, Key, case_key, check_distinct, parse_case, resolve

#: Most values one range may give (a typo such as 0:1:0.0001 fails instead of running for days).
MAX_RANGE_VALUES = 10_000


def _text(value: object) -> str:
    """A TOML or command-line value as the text the keys parse."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return _number_text(value)
    return str(value).strip()


def _number_text(x: float) -> str:
    """``x`` rounded to 12 significant digits, as ``repr`` writes it (drops a range's noise)."""
    return repr(float(f"{x:.12g}"))


def parse_range(key: str, text: str) -> list[str]:
    """``START:STOP:STEP`` → the values from START to STOP (included) in steps of STEP.

    Raises:
        ConfigError: a part is not a number, STEP is not > 0, STOP < START, or the range has
            more than :data:`MAX_RANGE_VALUES` values.
    """
    parts = text.split(":")
    try:
        start, stop, step = (float(p) for p in parts)
    except ValueError:
        raise ConfigError(key, text, "a range is START:STOP:STEP, three numbers") from None
    if not all(math.isfinite(v) for v in (start, stop, step)) or not step > 0:
        raise ConfigError(key, text, "a range needs finite numbers and STEP > 0")
    if stop < start:
        raise ConfigError(key, text, "a range needs STOP >= START")
    n = math.floor((stop - start) / step + 1e-9) + 1
    if n > MAX_RANGE_VALUES:
        raise ConfigError(key, text, f"gives {n} values; at most {MAX_RANGE_VALUES}")
    integral = all(p.strip().lstrip("+-").isdigit() for p in parts)
    return [
        str(int(start + i * step)) if integral else _number_text(start + i * step) for i in range(n)
    ]


def parse_values(key: str, value: object) -> list[str]:
    """A grid entry's values: a list, a range text or comma-separated text.

    Raises:
        ConfigError: an empty list, an empty item, a bad range, or a value given twice.
    """
    if isinstance(value, list):
        out = [_text(v) for v in value]
    elif (
        isinstance(value, str)
        and value.count(":") == 2
        and "," not in value
        and _numeric(value.split(":")[0])
    ):
        out = parse_range(key, value)
    elif isinstance(value, str):
        out = [v.strip() for v in value.split(",")]
    else:
        out = [_text(value)]
    if not out or any(v == "" for v in out):
        raise ConfigError(key, value, "needs one or more values, none empty")
    if len(set(out)) != len(out):
        raise ConfigError(key, value, "gives a value twice")
    return out


def _numeric(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def parse_assignment(word: str, flag: str) -> tuple[str, str]:
    """``KEY=VALUES`` → (key, values text).

    Raises:
        ConfigError: naming ``flag`` if there is no ``=`` or no key.
    """
    key, sep, values = word.partition("=")
    if not sep or not key.strip():
        raise ConfigError(flag, word, "must be written KEY=VALUES")
    return key.strip(), values


@dataclass(frozen=True)
class Grid:
    """One product grid: what it varies and fixes.

    Attributes:
        name: The sweep's name (the default output folder's name).
        part: The part's label in a sweep of several parts (its ``name``, else its number).
        axes: Key → its values (text), in order; the last axis varies fastest. A case axis's
            values are bundles of settings (see :func:`teleop.sweep.keys.parse_case`).
        fixed: Key → value (text) set on every run, before the axes.
        replicates: Runs per grid point, each with its own seed.
    """

    name: str = "sweep"
    part: str = ""
    axes: tuple[tuple[Key, tuple[str, ...]], ...] = ()
    fixed: tuple[tuple[Key, str], ...] = ()
    replicates: int = field(default=1)

    def __post_init__(self) -> None:
        r = self.replicates
        if isinstance(r, bool) or not isinstance(r, int) or r < 1:
            raise ConfigError("replicates", r, "must be an integer >= 1")
        check_distinct([k for k, _ in self.axes])
        check_distinct([k for k, _ in self.fixed])
        if any(k.target == REPLICATE for k, _ in self.axes + self.fixed) and r > 1:
            raise ConfigError("replicates", r, "give replicates or a replicate axis, not both")
        for key, values in self.axes:
            if key.target == CASE:
                for text in values:
                    parse_case(text)

    @property
    def size(self) -> int:
        """The number of runs."""
        return math.prod(len(v) for _, v in self.axes) * self.replicates

    def points(self) -> Iterator[tuple[dict[Key, str], int]]:
        """Every run's (key → value, replicate index), in order (the last axis fastest)."""
        keys = [k for k, _ in self.axes]
        for combo in itertools.product(*(v for _, v in self.axes)):
            for r in range(self.replicates):
                yield dict(zip(keys, combo, strict=True)), r

    def overridden(
        self,
        axes: Mapping[str, object],
        fixed: Mapping[str, object],
        replicates: int | None = None,
        cases: Mapping[str, object] | None = None,
    ) -> Grid:
        """This grid with axes, cases and fixed values added or replaced (by key as written)."""
        new_axes = dict((k.text, (k, v)) for k, v in self.axes)
        new_fixed = dict((k.text, (k, v)) for k, v in self.fixed)
        for text, value in fixed.items():
            key = resolve(text)
            new_axes.pop(text, None)
            new_fixed[text] = (key, _single(text, value))
        for text, value in axes.items():
            key = resolve(text)
            new_fixed.pop(text, None)
            new_axes[text] = (key, tuple(parse_values(text, value)))
        for text, value in (cases or {}).items():
            if not isinstance(value, list) or not value:
                raise ConfigError(f"[cases] {text}", value, "must be a list of KEY=VALUE texts")
            new_axes[text] = (case_key(text), tuple(str(v) for v in value))
        return Grid(
            name=self.name,
            part=self.part,
            axes=tuple(new_axes.values()),
            fixed=tuple(new_fixed.values()),
            replicates=self.replicates if replicates is None else replicates,
        )


@dataclass(frozen=True)
class Sweep:
    """A named sweep: one grid or several (``[[part]]`` in a spec file), run one after another.

    Attributes:
        name: The sweep's name.
        parts: Its grids.
    """

    name: str
    parts: tuple[Grid, ...]

    @property
    def size(self) -> int:
        """The number of runs (before identical configurations are merged)."""
        return sum(g.size for g in self.parts)

    def overridden(
        self, axes: Mapping[str, object], fixed: Mapping[str, object], replicates: int | None
    ) -> Sweep:
        """Every part with the command line's axes and fixed values (see Grid.overridden)."""
        return Sweep(self.name, tuple(g.overridden(axes, fixed, replicates) for g in self.parts))


def _single(key: str, value: object) -> str:
    if isinstance(value, list):
        raise ConfigError(key, value, "a fixed setting takes one value (put lists in [grid])")
    return _text(value)


def load_spec(path: Path) -> Sweep:
    """A sweep spec from a TOML file (see the module docstring).

    Raises:
        ConfigError: the file cannot be read or parsed, has unknown tables or keys, or a bad
            value; the message names the file.
    """
    try:
        data = tomllib.loads(path.read_text())
    except OSError as exc:
        raise ConfigError("spec", str(path), f"cannot be read: {exc.strerror}") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError("spec", str(path), f"is not valid TOML: {exc}") from None
    return spec_from_dict(data, default_name=path.stem, source=str(path))


_TABLES = ("set", "grid", "cases")


def _tables(data: Mapping[str, object], where: str) -> dict[str, dict]:
    out = {}
    for table in _TABLES:
        value = data.get(table, {})
        if not isinstance(value, dict):
            raise ConfigError(f"{where} [{table}]", value, "must be a table")
        out[table] = value
    return out


def spec_from_dict(data: Mapping[str, object], default_name: str, source: str) -> Sweep:
    """A sweep spec from its parsed TOML.

    Raises:
        ConfigError: as :func:`load_spec`.
    """
    allowed = {"name", "description", "replicates", "part", *_TABLES}
    if unknown := sorted(set(data) - allowed):
        raise ConfigError(source, unknown, f"unknown entries; allowed: {sorted(allowed)}")
    parts = data.get("part", [{}])
    if not isinstance(parts, list) or not all(isinstance(p, dict) for p in parts):
        raise ConfigError(f"{source} [[part]]", parts, "must be an array of tables")
    name = str(data.get("name", default_name))
    top = _tables(data, source)
    grids = []
    try:
        for i, part in enumerate(parts):
            where = f"{source} part {i + 1}"
            if unknown := sorted(set(part) - {"name", *_TABLES}):
                raise ConfigError(where, unknown, f"unknown entries; allowed: {list(_TABLES)}")
            mine = _tables(part, where)
            grid = Grid(name=name, part=str(part.get("name", i + 1))).overridden(
                {**top["grid"], **mine["grid"]},
                {**top["set"], **mine["set"]},
                replicates=data.get("replicates", 1),  # type: ignore[arg-type]
                cases={**top["cases"], **mine["cases"]},
            )
            grids.append(grid)
    except ConfigError as exc:
        raise ConfigError(f"{source}: {exc.field}", exc.value, exc.requirement) from None
    return Sweep(name, tuple(grids))
