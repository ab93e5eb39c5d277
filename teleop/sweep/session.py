"""A sweep from plan to table: skip what is done, run the rest, keep chosen runs' folders.

The output folder holds ``sweep.json`` (what was swept), ``results.parquet`` (see
:mod:`teleop.sweep.table`) and ``runs/<run_id>/`` for the runs kept. Running the same sweep
into the same folder again runs only the runs missing from the table.
"""

from __future__ import annotations

import hashlib
import json
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from teleop import __version__
from teleop.errors import ConfigError
from teleop.sweep.execute import Runner
from teleop.sweep.grid import Sweep
from teleop.sweep.plan import PlannedRun
from teleop.sweep.table import build_table, read_rows, write_table
from teleop.sweep.worker import DIVERGED, ERROR, OK, Job

RESULTS = "results.parquet"
SPEC = "sweep.json"
RUNS = "runs"
#: The metric by which --keep-runs worst:N / best:N rank runs.
RANK_METRIC = "rms_error_last3s_rad"
#: Least time between two rewrites of the table while runs finish, in [s].
SAVE_EVERY_S = 1.0

Progress = Callable[[int, int], None]


@dataclass(frozen=True)
class Keep:
    """Which runs keep their folder (metrics, time series, recording, figures).

    Attributes:
        rule: ``none``, ``all``, ``worst``, ``best``, ``diverged`` or ``errors``... see
            :func:`parse_keep`.
        count: N of ``worst:N`` / ``best:N``.
        ids: Explicit run_ids.
    """

    rule: str = "none"
    count: int = 0
    ids: tuple[str, ...] = ()


def parse_keep(text: str) -> Keep:
    """``none`` | ``all`` | ``diverged`` | ``worst:N`` | ``best:N`` | ``ID,ID,...``.

    worst/best rank by the RMS error of the last 3 s (diverged runs are the worst).

    Raises:
        ConfigError: a bad N.
    """
    t = text.strip()
    if t in ("none", "all", "diverged"):
        return Keep(t)
    rule, sep, n = t.partition(":")
    if sep and rule in ("worst", "best"):
        if not n.isdigit() or int(n) < 1:
            raise ConfigError("--keep-runs", text, f"{rule}:N needs an integer N >= 1")
        return Keep(rule, int(n))
    ids = tuple(i.strip() for i in t.split(",") if i.strip())
    if not ids or not all(len(i) == 16 and all(c in "0123456789abcdef" for c in i) for i in ids):
        raise ConfigError(
            "--keep-runs", text, "must be none, all, diverged, worst:N, best:N or run_ids"
        )
    return Keep("ids", ids=ids)


def chosen(keep: Keep, rows: list[dict[str, Any]]) -> list[str]:
    """The run_ids ``keep`` selects among finished rows (error rows only by id)."""
    if keep.rule == "none":
        return []
    if keep.rule == "ids":
        known = {r["run_id"] for r in rows}
        return [i for i in keep.ids if i in known]
    done = [r for r in rows if r["status"] != ERROR]
    if keep.rule == "all":
        return [r["run_id"] for r in done]
    if keep.rule == "diverged":
        return [r["run_id"] for r in done if r["status"] == DIVERGED]

    def badness(r: dict[str, Any]) -> tuple[int, float]:
        value = r.get(RANK_METRIC)
        return (r["status"] == DIVERGED, float("inf") if value is None else value)

    ranked = sorted(done, key=badness, reverse=keep.rule == "worst")
    return [r["run_id"] for r in ranked[: keep.count]]


@dataclass
class Outcome:
    """What a sweep did.

    Attributes:
        total: Runs in the plan.
        skipped: Runs already in the table, not run again.
        counts: Status → rows in the final table.
        kept: Run folders written.
        wall_s: Time taken, in [s].
        first_error: The first error row's message, if any.
    """

    total: int
    skipped: int
    counts: dict[str, int] = field(default_factory=dict)
    kept: list[Path] = field(default_factory=list)
    wall_s: float = 0.0
    first_error: str | None = None


def spec_doc(sweep: Sweep, base_argv: list[str], runs: list[PlannedRun]) -> dict[str, Any]:
    """The content of ``sweep.json``: the grids, the base flags and a digest of the run_ids.

    ``grid`` holds every axis's values over all parts (in order of appearance); ``parts``
    each part's axes, fixed settings and replicates.
    """
    digest = hashlib.sha256(",".join(r.run_id for r in runs).encode()).hexdigest()[:16]
    merged: dict[str, list[str]] = {}
    for g in sweep.parts:
        for k, values in g.axes:
            merged.setdefault(k.text, [])
            merged[k.text] += [v for v in values if v not in merged[k.text]]
    parts = [
        {"name": g.part, "grid": {k.text: list(v) for k, v in g.axes},
         "set": {k.text: v for k, v in g.fixed}, "replicates": g.replicates}
        for g in sweep.parts
    ]  # fmt: skip
    return {
        "name": sweep.name,
        "teleop": __version__,
        "grid": merged,
        "parts": parts,
        "argv": base_argv,
        "runs": len(runs),
        "plan_digest": digest,
    }


def check_same_sweep(out: Path, doc: dict[str, Any]) -> None:
    path = out / SPEC
    if not path.exists():
        return
    try:
        old = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise ConfigError("--out", str(out), f"holds an unreadable {SPEC}: {exc}") from None
    if old.get("plan_digest") != doc["plan_digest"]:
        raise ConfigError(
            "--out",
            str(out),
            f"holds another sweep ({old.get('name')!r}, {old.get('runs')} runs); "
            "choose another folder, or delete it to start over",
        )


def pending(out: Path, runs: list[PlannedRun], retry_errors: bool = False) -> int:
    """How many of ``runs`` are not (or, with ``retry_errors``, not successfully) in the table."""
    done = {
        r["run_id"] for r in read_rows(out / RESULTS) if not (retry_errors and r["status"] == ERROR)
    }
    return sum(r.run_id not in done for r in runs)


def run_sweep(
    runs: list[PlannedRun],
    doc: dict[str, Any],
    out: Path,
    runner: Runner,
    *,
    keep: Keep = Keep(),
    retry_errors: bool = False,
    batch: int | None = None,
    progress: Progress | None = None,
) -> Outcome:
    """Run the runs missing from ``out``'s table, save the table, keep the chosen folders.

    Raises:
        ConfigError: ``out`` holds another sweep, or its table is unreadable.
    """
    start = time.monotonic()
    check_same_sweep(out, doc)
    out.mkdir(parents=True, exist_ok=True)
    (out / SPEC).write_text(json.dumps(doc, indent=2) + "\n")
    table_path = out / RESULTS
    ids = {r.run_id for r in runs}
    rows = {r["run_id"]: r for r in read_rows(table_path) if r["run_id"] in ids}
    if retry_errors:
        rows = {i: r for i, r in rows.items() if r["status"] != ERROR}
    keys = list(dict.fromkeys(k for r in runs for k, _ in r.params))
    params = {r.run_id: dict(r.params) for r in runs}
    argv = {r.run_id: r.argv for r in runs}
    order = [r.run_id for r in runs]
    outcome = Outcome(total=len(runs), skipped=len(rows))

    def save() -> None:
        write_table(table_path, build_table(rows.values(), params, argv, order, keys))

    last_save = [0.0]

    def on_rows(batch_rows: list[dict[str, Any]]) -> None:
        for row in batch_rows:
            rows[row["run_id"]] = row
        if time.monotonic() - last_save[0] >= SAVE_EVERY_S or len(rows) == len(runs):
            save()
            last_save[0] = time.monotonic()
        if progress is not None:
            progress(len(rows) - outcome.skipped, len(runs) - outcome.skipped)

    keep_all = keep.rule == "all"

    def job(r: PlannedRun) -> Job:
        return Job(r.run_id, r.argv, str(out / RUNS / r.run_id) if keep_all else None)

    todo = [job(r) for r in runs if r.run_id not in rows]
    if progress is not None:
        progress(0, len(todo))
    try:
        if todo:
            runner.run(todo, batch, on_rows)
    finally:
        save()
    wanted = chosen(keep, list(rows.values()))
    missing = [i for i in wanted if not (out / RUNS / i / "metrics.json").exists()]
    if missing:
        runner.run([Job(i, argv[i], str(out / RUNS / i)) for i in missing], 1, lambda _: None)
    outcome.kept = [out / RUNS / i for i in wanted if (out / RUNS / i).exists()]
    statuses = [r["status"] for r in rows.values()]
    outcome.counts = {s: statuses.count(s) for s in (OK, DIVERGED, ERROR)}
    errors = [rows[i]["error"] for i in order if i in rows and rows[i]["status"] == ERROR]
    outcome.first_error = errors[0] if errors else None
    outcome.wall_s = time.monotonic() - start
    return outcome
