"""Comparing run folders: the metrics table, the overlaid figures and ``compare.rrd``.

``compare.rrd`` is built from each run's ``timeseries.csv`` (a run's own ``recording.rrd`` is
derived from the same trace), so a run without a recording is still compared.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from teleop.errors import TeleopError
from teleop.review.folders import RECORDING_FILE, RunFolder
from teleop.review.table import flatten, metrics_table
from teleop.robot.arm import ArmModel

if TYPE_CHECKING:
    from teleop.recording.arm3d import ArmVisual
    from teleop.recording.compare import ComparedRun

#: Where ``teleop review`` writes the figures and ``compare.rrd`` of run folders by default
#: (relative to the working directory).
DEFAULT_OUT_DIR = Path("review")
COMPARE_FILE = "compare.rrd"
#: At most this many labels go into the figures' title; more are counted.
TITLE_MAX_LABELS = 4


def table(runs: Sequence[RunFolder]) -> str:
    """The side-by-side metrics table, one column per run (see :func:`metrics_table`)."""
    return metrics_table([r.label for r in runs], [r.metrics for r in runs])


def notes(runs: Sequence[RunFolder]) -> list[str]:
    """What the user should know about the inputs (a run without ``recording.rrd``)."""
    return [
        f"{r.label}: no {RECORDING_FILE} in {r.path}; its part of {COMPARE_FILE} is built "
        "from timeseries.csv"
        for r in runs
        if not r.has_recording
    ]


def title(runs: Sequence[RunFolder]) -> str:
    """The figures' title: the labels, or their count when there are many."""
    if len(runs) <= TITLE_MAX_LABELS:
        return "review: " + " vs ".join(r.label for r in runs)
    return f"review: {len(runs)} runs"


def properties(run: RunFolder) -> dict[str, object]:
    """The run's scalar metrics (nested ones dotted), shown by the viewer with the run."""
    return {
        k: v for k, v in flatten(run.metrics).items() if isinstance(v, bool | int | float | str)
    }


def compared_runs(runs: Sequence[RunFolder]) -> list[ComparedRun]:
    """The runs as :class:`teleop.recording.compare.ComparedRun`, in the figures' colours."""
    from teleop.recording.compare import ComparedRun
    from teleop.review.figures import run_colors

    colors = run_colors(len(runs))
    return [
        ComparedRun(label=r.label, trace=r.trace, color=c, properties=properties(r))
        for r, c in zip(runs, colors, strict=True)
    ]


def write_figures(runs: Sequence[RunFolder], out_dir: Path, arm: ArmModel) -> list[Path]:
    """The comparison PNGs (``compare_*.png``) in ``out_dir``."""
    from teleop.experiment.figures import write_comparison_figures

    return write_comparison_figures(
        [(r.label, r.trace) for r in runs],
        out_dir,
        effort_limit_Nm=arm.effort_limit_Nm,
        title=title(runs),
    )


def write_recording(
    runs: Sequence[RunFolder], out_dir: Path, arm: ArmModel, visual: ArmVisual | None = None
) -> Path:
    """``out_dir``/compare.rrd: every run under ``/runs/<label>``, the comparison layout."""
    from teleop.recording.compare import write_comparison_recording

    out_dir.mkdir(parents=True, exist_ok=True)
    return write_comparison_recording(
        out_dir / COMPARE_FILE, compared_runs(runs), arm, visual=visual
    )


def viewer_executable() -> str:
    """The ``rerun`` viewer next to this Python, else on PATH.

    Raises:
        TeleopError: if there is none.
    """
    beside = Path(sys.executable).with_name("rerun")
    if beside.is_file():
        return str(beside)
    found = shutil.which("rerun")
    if found is None:
        raise TeleopError("no `rerun` viewer found (pip install rerun-sdk)")
    return found


def viewer_to_open() -> str:
    """The viewer executable ``--open`` will start; checked before any slow work.

    Raises:
        TeleopError: if there is no display or no viewer executable.
    """
    from teleop.recording.streams import has_display

    if not has_display(os.environ):
        raise TeleopError(
            "--open needs a display (no DISPLAY or WAYLAND_DISPLAY); use --serve, or open "
            f"{COMPARE_FILE} on a machine with one: `rerun {COMPARE_FILE}`"
        )
    return viewer_executable()


def open_in_viewer(viewer: str, path: Path) -> None:
    """Start the native Rerun ``viewer`` on ``path`` in the background (it outlives us)."""
    subprocess.Popen(
        [viewer, str(path)],
        stdin=subprocess.DEVNULL,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )


def serve(
    runs: Sequence[RunFolder],
    arm: ArmModel,
    visual: ArmVisual,
    *,
    web_port: int,
    grpc_port: int,
    say: Callable[[str], None],
    poll_s: float = 0.5,
) -> None:
    """Serve the comparison on the web viewer until Ctrl-C.

    The runs are logged again into a stream with a gRPC server sink (what ``teleop demo
    --serve``'s viewer does live), with the same blueprint as ``compare.rrd``.
    """
    from teleop.recording.blueprint import comparison
    from teleop.recording.compare import comparison_eye, log_comparison
    from teleop.recording.streams import DEFAULT_APP_ID, close_stream, grpc_url, open_stream

    labels = [r.label for r in runs]
    blueprint = comparison(labels, arm.joint_names, eye=comparison_eye(len(runs)))
    rec = open_stream(
        DEFAULT_APP_ID, serve=True, web_port=web_port, grpc_port=grpc_port, blueprint=blueprint
    )
    try:
        log_comparison(rec, compared_runs(runs), arm, visual)
        rec.flush()
        say(f"serving: open http://127.0.0.1:{web_port}/?url={grpc_url(grpc_port)}  (Ctrl-C stops)")
        try:
            while True:
                time.sleep(poll_s)
        except KeyboardInterrupt:
            say("stopped serving")
    finally:
        close_stream(rec)
