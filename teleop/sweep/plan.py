"""The resolved runs of a sweep: each one's configuration, ``run_id`` and seed.

``run_id`` is a hash of the run's fully resolved configuration — the flags that rebuild its
scenario (:func:`teleop.experiment.flags.scenario_argv`: every field and both links' settings,
floats exact), the content of its waypoint file, its replicate index — and of the package
version. The link's seed derives from it (unless the sweep sets ``link_seed`` itself), so a
run gives the same result wherever and in whatever order it runs.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, replace
from pathlib import Path

from teleop import __version__
from teleop.errors import ConfigError
from teleop.experiment.flags import scenario_argv
from teleop.experiment.scenario import Scenario
from teleop.sweep import keys
from teleop.sweep.grid import Grid, Sweep

#: The column of a run's part, in a sweep of several parts.
PART = "part"
#: Hex digits of the hash that make a run_id.
RUN_ID_DIGITS = 16


@dataclass(frozen=True)
class PlannedRun:
    """One run of a sweep.

    Attributes:
        index: Its place in the grid's order.
        run_id: The hash of its configuration (see the module docstring).
        params: Grid key (as written) → value text (None where its part does not set it): the
            keys the sweep varies (see :func:`plan`).
        argv: The ``teleop experiment`` flags that rebuild its scenario, seed included.
    """

    index: int
    run_id: str
    params: tuple[tuple[str, str | None], ...]
    argv: tuple[str, ...]


def run_id_of(scenario: Scenario, replicate: int) -> str:
    """The hash of a scenario's resolved configuration, its replicate index and the version."""
    doc = {
        "teleop": __version__,
        "flags": scenario_argv(scenario),
        "waypoints": _file_digest(scenario.waypoints_file),
        "replicate": replicate,
    }
    text = json.dumps(doc, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:RUN_ID_DIGITS]


def seed_of(run_id: str) -> int:
    """The link seed a run_id gives: its first 8 hex digits as a number (< 2³²)."""
    return int(run_id[:8], 16)


def _file_digest(path: Path | None) -> str | None:
    if path is None:
        return None
    try:
        return hashlib.sha256(Path(path).read_bytes()).hexdigest()
    except OSError as exc:
        raise ConfigError("waypoints_file", str(path), f"cannot be read: {exc.strerror}") from None


def plan(base: Scenario, sweep: Sweep) -> list[PlannedRun]:
    """The runs of every part of ``sweep`` on ``base``, in order; identical ones once.

    A run's ``params`` hold every key the sweep varies: with several parts, ``part`` (the part's
    label) first; the axes of any part (a case's keys included); the fixed settings that not
    every part shares (``[part.set]``); each run with its own value, or None where its part
    does not set the key.

    Raises:
        ConfigError: a value that the scenario rejects, naming its key and the grid point.
    """
    resolved = [
        run
        for n, grid in enumerate(sweep.parts)
        for run in _part(base, grid, grid.part or str(n + 1))
    ]
    if len(sweep.parts) > 1:
        resolved = [(i, a, {PART: own[PART], **p}, own) for i, a, p, own in resolved]
    axes = list(dict.fromkeys(k for _, _, point, _ in resolved for k in point))
    fixed = dict.fromkeys(k for _, _, _, f in resolved for k in f)
    shared = {k for k in fixed if len({f.get(k) for _, _, _, f in resolved}) == 1}
    columns = axes + [k for k in fixed if k not in shared and k not in axes]
    runs: list[PlannedRun] = []
    seen: set[str] = set()
    for run_id, argv, point, own in resolved:
        if run_id in seen:
            continue
        seen.add(run_id)
        params = tuple((k, point.get(k, own.get(k))) for k in columns)
        runs.append(PlannedRun(len(runs), run_id, params, argv))
    return runs


Resolved = tuple[str, tuple[str, ...], dict[str, str], dict[str, str]]


def _part(base: Scenario, grid: Grid, label: str) -> list[Resolved]:
    """Each run's run_id, flags, axis values and fixed values (cases expanded) of one part."""
    try:
        fixed = keys.apply(base, dict(grid.fixed))
    except ConfigError as exc:
        raise ConfigError(f"--set {exc.field}", exc.value, exc.requirement) from None
    own = {PART: label, **{k.text: v for k, v in dict(grid.fixed).items()}}
    own.update({k.text: v for k, v in keys.expand(dict(grid.fixed)).items() if k.text not in own})
    runs = []
    for point, replicate in grid.points():
        try:
            scenario = keys.apply(fixed, point)
        except ConfigError as exc:
            where = ", ".join(f"{k.text}={v}" for k, v in point.items())
            raise ConfigError(
                f"--grid {exc.field}", exc.value, f"{exc.requirement} (at {where})"
            ) from None
        axis = next((k for k in point if k.target == keys.REPLICATE), None)
        index = int(point[axis]) if axis is not None else replicate
        run_id = run_id_of(scenario, index)
        settings = keys.expand({**dict(grid.fixed), **point})
        if not any(k.name == "link_seed" for k in settings):  # the sweep does not set it
            scenario = replace(scenario, link_seed=seed_of(run_id))
        params = {k.text: v for k, v in point.items()}
        params.update({k.text: v for k, v in keys.expand(point).items() if k.text not in params})
        if grid.replicates > 1:
            params[keys.REPLICATE] = str(replicate)
        runs.append((run_id, tuple(scenario_argv(scenario)), params, own))
    return runs
