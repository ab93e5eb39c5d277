"""Bulk logging of a whole run: one column per entity with ``send_columns``.

Every scalar goes to its own entity (see :mod:`teleop.recording.paths`), so one view per joint can
show q against q_R. A 7-s run at 1 kHz (38 entities x 7000 rows) sends in about 13 ms.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
import rerun as rr

from teleop.recording import paths
from teleop.robot.arm import ARM_JOINTS
from teleop.trace import RunTrace


def tick_series(
    joint_names: Sequence[str],
    q: np.ndarray,
    q_ref: np.ndarray,
    tau_cmd: np.ndarray,
    tau_applied: np.ndarray,
    delay_estimate_s: np.ndarray | float,
    delay_true_s: np.ndarray | float,
    *,
    prefix: str = "",
) -> dict[str, np.ndarray]:
    """Map the per-tick signals to their entities, one value (or column) per entity.

    Works for one tick (vectors of shape (7,), scalar delays) and for N ticks ((N, 7), (N,)).

    Args:
        joint_names: Arm joint names, in order (7).
        q: Measured positions, shape (..., 7), in [rad].
        q_ref: Reference positions q_R, shape (..., 7), in [rad].
        tau_cmd: Commanded torques, shape (..., 7), in [N·m].
        tau_applied: Applied torques, shape (..., 7), in [N·m].
        delay_estimate_s: D̂, shape (...), in [s].
        delay_true_s: True delay, shape (...), in [s].
        prefix: Prepended to every entity path (see :func:`teleop.recording.paths.under`), e.g.
            ``/runs/<label>`` to hold several runs in one recording.

    Returns:
        Entity path -> values of shape (...): q, q_R, error, commanded and applied torque per
        joint, then D̂ and the true delay.
    """
    q, q_ref = np.asarray(q, dtype=float), np.asarray(q_ref, dtype=float)
    err = q - q_ref
    series: dict[str, np.ndarray] = {}
    for values, path_of in (
        (q, paths.joint_q),
        (q_ref, paths.joint_q_ref),
        (err, paths.error),
        (np.asarray(tau_cmd, dtype=float), paths.torque_commanded),
        (np.asarray(tau_applied, dtype=float), paths.torque_applied),
    ):
        for i, joint in enumerate(joint_names):
            series[paths.under(prefix, path_of(joint))] = values[..., i]
    series[paths.under(prefix, paths.DELAY_ESTIMATE)] = np.asarray(delay_estimate_s, dtype=float)
    series[paths.under(prefix, paths.DELAY_TRUE)] = np.asarray(delay_true_s, dtype=float)
    return series


def trace_series(
    trace: RunTrace, joint_names: Sequence[str] = ARM_JOINTS, *, prefix: str = ""
) -> dict[str, np.ndarray]:
    """Every scalar column :func:`send_trace` logs, keyed by entity path.

    Args:
        trace: The run.
        joint_names: Arm joint names, in the order of the trace's columns.
        prefix: Prepended to every entity path (``""``: the single-run convention).

    Returns:
        Entity path -> values, shape (N,); compute time is converted to [ms].
    """
    series = tick_series(
        joint_names,
        trace.q,
        trace.q_ref,
        trace.tau_cmd,
        trace.tau_applied,
        trace.delay_estimate_s,
        trace.delay_true_s,
        prefix=prefix,
    )
    series[paths.under(prefix, paths.CONTROLLER_COMPUTE_TIME_MS)] = trace.compute_time_s * 1e3
    return series


def send_series(
    rec: rr.RecordingStream,
    t_s: np.ndarray,
    series: Mapping[str, np.ndarray],
    *,
    wall_time_s: np.ndarray | None = None,
) -> None:
    """Send several scalar series that share their time stamps, one ``send_columns`` each.

    Args:
        rec: The recording to log to.
        t_s: Simulated time of each row, shape (N,), in [s].
        series: Entity path -> values, each of shape (N,).
        wall_time_s: Optional wall-clock time of each row, shape (N,), Unix [s].

    Raises:
        ValueError: if a series does not have N rows.
    """
    n = len(t_s)
    indexes = [rr.TimeColumn(paths.SIM_TIME, duration=paths.sim_time_ns(t_s))]
    if wall_time_s is not None:
        indexes.append(rr.TimeColumn(paths.WALL_TIME, timestamp=np.asarray(wall_time_s)))
    for entity, values in series.items():
        values = np.asarray(values, dtype=float)
        if values.shape != (n,):
            raise ValueError(f"series {entity} has shape {values.shape}, want ({n},)")
        rec.send_columns(entity, indexes=indexes, columns=rr.Scalars.columns(scalars=values))


def send_trace(
    rec: rr.RecordingStream,
    trace: RunTrace,
    joint_names: Sequence[str] = ARM_JOINTS,
    *,
    prefix: str = "",
) -> None:
    """Log a whole run on the ``sim_time`` timeline with ``send_columns``.

    Logs the entities of :func:`trace_series`: per-joint q, q_R, error, commanded and applied
    torque, D̂ and the true delay, and the controller compute time in [ms].

    Args:
        rec: The recording to log to.
        trace: The run.
        joint_names: Arm joint names, in the order of the trace's columns.
        prefix: Prepended to every entity path (``""``: the single-run convention).
    """
    send_series(rec, trace.t_s, trace_series(trace, joint_names, prefix=prefix))
