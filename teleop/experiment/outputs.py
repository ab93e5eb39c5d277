"""Writing one run's folder: metrics.json, timeseries.csv, recording.rrd and PNG figures."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from teleop.experiment.in_process import RunResult
from teleop.robot.arm import ArmModel


def write_run(
    out_dir: Path,
    result: RunResult,
    metrics: dict[str, Any],
    arm: ArmModel,
    *,
    recording: bool = True,
    figures: bool = True,
) -> list[Path]:
    """Write a run's artifacts into ``out_dir`` (created); returns the paths written."""
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    p = out_dir / "metrics.json"
    p.write_text(json.dumps(metrics, indent=2) + "\n")
    written.append(p)
    p = out_dir / "timeseries.csv"
    result.trace.write_csv(p)
    written.append(p)
    if recording:
        from teleop.recording.streams import write_run_recording

        p = out_dir / "recording.rrd"
        write_run_recording(
            p,
            result.trace,
            arm,
            recording_id=f"{result.scenario.name}",
            properties={k: v for k, v in metrics.items() if not isinstance(v, list)},
        )
        written.append(p)
    if figures:
        from teleop.experiment.figures import write_run_figures

        written += write_run_figures(
            result.trace, out_dir, effort_limit_Nm=arm.effort_limit_Nm, title=_title(result)
        )
    return written


_MODE_TITLES = {"adaptive": "adaptive", "fixed": "fixed D̂", "none": "no predictor"}


def _title(result: RunResult) -> str:
    c = result.scenario.controller
    mode = _MODE_TITLES.get(c.label, c.label)  # a user's class: its MODULE:CLASS
    return (
        f"{result.scenario.name}: D = {result.scenario.nominal_delay_s:g} s, "
        f"D̂0 = {c.initial_estimate_s:g} s, {mode}, {c.rate_hz:g} Hz"
    )
