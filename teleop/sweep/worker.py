"""One batch of sweep runs, as a Dask worker (or the sweep's own process) runs it.

A run that raises becomes an error row with its message: one bad run never ends a sweep. The
arm model is loaded once per process.
"""

from __future__ import annotations

import socket
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from teleop.robot.arm import ArmModel

#: Row status values.
OK, DIVERGED, ERROR = "ok", "diverged", "error"

_ARM: ArmModel | None = None


@dataclass(frozen=True)
class Job:
    """What a worker needs to do one run.

    Attributes:
        run_id: The run's id (also its folder's name).
        argv: The ``teleop experiment`` flags of its scenario.
        out_dir: Where to write its folder (metrics, time series, recording, figures), or
            None to keep only its row.
    """

    run_id: str
    argv: tuple[str, ...]
    out_dir: str | None = None


def _arm() -> ArmModel:
    global _ARM
    if _ARM is None:
        from teleop.robot import load_arm

        _ARM = load_arm()
    return _ARM


def run_job(job: Job) -> dict[str, Any]:
    """Run one job; its row: run_id, status, error, the metrics, host."""
    from teleop.experiment.flags import scenario_from_argv
    from teleop.experiment.in_process import run
    from teleop.experiment.metrics import scenario_metrics
    from teleop.experiment.reference import reference_for
    from teleop.experiment.waypoints import check_feasible

    start = time.perf_counter()
    row: dict[str, Any] = {"run_id": job.run_id, "host": socket.gethostname()}
    try:
        arm = _arm()
        scenario = scenario_from_argv(job.argv, name=job.run_id)
        traj = reference_for(scenario)
        check_feasible(arm, traj)
        result = run(arm, scenario, traj)
        metrics = scenario_metrics(
            result.trace,
            scenario,
            arm.effort_limit_Nm,
            result.wall_time_s,
            stopped_early=result.end_reason != "duration",
            reports=result.reports,
        )
        if job.out_dir is not None:
            from teleop.experiment.outputs import write_run

            write_run(Path(job.out_dir), result, metrics, arm)
    except Exception as exc:  # a run that raises is an error row, never the end of the sweep
        message = f"{type(exc).__name__}: {exc}".splitlines()[0][:500]
        return {
            **row,
            "status": ERROR,
            "error": message,
            "wall_time_s": time.perf_counter() - start,
        }
    status = DIVERGED if metrics["diverged"] else OK
    return {**row, "status": status, "error": None, **metrics}


def run_batch(jobs: list[Job]) -> list[dict[str, Any]]:
    """Run jobs one after another; one row each, in order."""
    return [run_job(job) for job in jobs]
