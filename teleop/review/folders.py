"""What a reviewed path is, and loading a run folder.

A *run folder* (``teleop experiment --out DIR`` → ``DIR/<scenario>/``, ``teleop demo``) holds
``metrics.json`` and ``timeseries.csv`` (and usually ``recording.rrd`` and PNG figures); a
*sweep folder* holds ``results.parquet`` (a file or a dataset folder).
"""

from __future__ import annotations

import enum
import json
import re
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from teleop.errors import ConfigError
from teleop.trace import RunTrace

METRICS_FILE = "metrics.json"
TIMESERIES_FILE = "timeseries.csv"
RECORDING_FILE = "recording.rrd"
RESULTS_FILE = "results.parquet"

_NOT_IN_LABEL = re.compile(r"[^A-Za-z0-9._-]")


class FolderKind(enum.Enum):
    """The two kinds of folder ``teleop review`` reads."""

    RUN = "run"
    SWEEP = "sweep"


def folder_kind(path: Path) -> FolderKind:
    """Whether ``path`` is a run folder or a sweep folder.

    Raises:
        ConfigError: if ``path`` does not exist, is not a folder, or is neither kind.
    """
    if not path.exists():
        raise ConfigError("path", str(path), "does not exist")
    if not path.is_dir():
        raise ConfigError("path", str(path), "is not a folder (pass a run or a sweep folder)")
    if (path / RESULTS_FILE).exists():
        return FolderKind.SWEEP
    if (path / METRICS_FILE).exists() or (path / TIMESERIES_FILE).exists():
        return FolderKind.RUN
    runs = sorted(str(p) for p in path.iterdir() if (p / METRICS_FILE).is_file())
    more = " ..." if len(runs) > 3 else ""
    hint = f"; it holds run folders, pass those: {' '.join(runs[:3])}{more}" if runs else ""
    raise ConfigError(
        "path",
        str(path),
        f"is neither a run folder ({METRICS_FILE}) nor a sweep folder ({RESULTS_FILE}){hint}",
    )


def classify(paths: Sequence[Path]) -> FolderKind:
    """The kind of every path of one ``teleop review`` call: run folders, or one sweep folder.

    Raises:
        ConfigError: if ``paths`` is empty, a path is bad (see :func:`folder_kind`), or a sweep
            folder comes with other folders.
    """
    if not paths:
        raise ConfigError("paths", [], "pass at least one run folder or one sweep folder")
    kinds = [folder_kind(p) for p in paths]
    if FolderKind.SWEEP in kinds and len(paths) > 1:
        sweeps = [str(p) for p, k in zip(paths, kinds, strict=True) if k is FolderKind.SWEEP]
        raise ConfigError(
            "paths", [str(p) for p in paths],
            f"a sweep folder ({', '.join(sweeps)}) is reviewed alone, not with other folders",
        )  # fmt: skip
    return kinds[0]


def _label(name: str) -> str:
    return _NOT_IN_LABEL.sub("_", name) or "run"


def unique_labels(paths: Sequence[Path]) -> list[str]:
    """One label per run folder: its name, made unique and safe as an entity-path part.

    Characters other than ``[A-Za-z0-9._-]`` become ``_``; folders of the same name get their
    parent's name in front (``a-paper-under``, ``b-paper-under``), then ``-2``, ``-3``... if
    that still repeats.
    """
    resolved = [p.resolve() for p in paths]
    labels = [_label(p.name) for p in resolved]
    counts = Counter(labels)
    labels = [
        _label(f"{p.parent.name}-{p.name}") if counts[lab] > 1 else lab
        for p, lab in zip(resolved, labels, strict=True)
    ]
    seen: Counter[str] = Counter()
    out = []
    for lab in labels:
        seen[lab] += 1
        candidate = lab if seen[lab] == 1 else f"{lab}-{seen[lab]}"
        while candidate in out:  # e.g. "x-2" was itself a folder name
            seen[lab] += 1
            candidate = f"{lab}-{seen[lab]}"
        out.append(candidate)
    return out


@dataclass(frozen=True, eq=False)
class RunFolder:
    """One loaded run folder.

    Attributes:
        path: The folder.
        label: Its unique label (see :func:`unique_labels`).
        metrics: ``metrics.json``, as read.
        trace: ``timeseries.csv``.
        has_recording: Whether ``recording.rrd`` is there.
    """

    path: Path
    label: str
    metrics: dict[str, Any]
    trace: RunTrace
    has_recording: bool


def read_metrics(path: Path) -> dict[str, Any]:
    """``path``/metrics.json as a dict.

    Raises:
        ConfigError: if it is missing, unreadable, not JSON, or not a JSON object.
    """
    file = path / METRICS_FILE
    try:
        metrics = json.loads(file.read_text())
    except FileNotFoundError:
        raise ConfigError("run folder", str(path), f"has no {METRICS_FILE}") from None
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise ConfigError(METRICS_FILE, str(file), f"cannot be read ({exc})") from None
    if not isinstance(metrics, dict):
        raise ConfigError(METRICS_FILE, str(file), "must hold a JSON object")
    return metrics


def read_trace(path: Path) -> RunTrace:
    """``path``/timeseries.csv.

    Raises:
        ConfigError: if it is missing or not a trace (columns or rows malformed).
    """
    file = path / TIMESERIES_FILE
    if not file.is_file():
        raise ConfigError(
            "run folder", str(path), f"has no {TIMESERIES_FILE} (every run folder needs it)"
        )
    try:
        return RunTrace.read_csv(file)
    except (OSError, UnicodeDecodeError, ValueError, KeyError, IndexError) as exc:
        raise ConfigError(
            TIMESERIES_FILE, str(file), f"is not a run's time series ({exc})"
        ) from None


def load_runs(paths: Sequence[Path]) -> list[RunFolder]:
    """Load every run folder of ``paths``, labelled by :func:`unique_labels`.

    Raises:
        ConfigError: if a folder lacks ``metrics.json`` or ``timeseries.csv`` or either is
            unreadable.
    """
    return [
        RunFolder(
            path=p,
            label=label,
            metrics=read_metrics(p),
            trace=read_trace(p),
            has_recording=(p / RECORDING_FILE).is_file(),
        )
        for p, label in zip(paths, unique_labels(paths), strict=True)
    ]
