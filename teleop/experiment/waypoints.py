"""User waypoint files: TOML or JSON, checked against the arm's limits.

Format (TOML shown; JSON takes the same keys)::

    # joint order: right_s0, right_s1, right_e0, right_e1, right_w0, right_w1, right_w2 [rad]
    waypoints = [
        [0.00, 0.35, 0.00, 1.20, 0.00, 0.40, 0.00],
        [-0.45, 0.50, 0.20, 1.40, 0.00, 0.30, 0.00],
        [0.00, 0.35, 0.00, 1.20, 0.00, 0.40, 0.00],
    ]
    durations_s = [1.5, 1.5]      # one per segment; or a single number for all segments

The trajectory blends consecutive waypoints with C5 rest-to-rest segments
(:mod:`teleop.trajectory`).
"""

from __future__ import annotations

import json
import tomllib
from pathlib import Path

import numpy as np

from teleop.errors import TrajectoryError
from teleop.robot.arm import NQ, ArmModel
from teleop.trajectory import JointTrajectory

FEASIBILITY_STEP_S = 0.002


def load_waypoints(path: str | Path) -> JointTrajectory:
    """Read a waypoint file (``.toml`` or ``.json``) into a trajectory (no lead-in).

    Raises:
        TrajectoryError: unreadable file, unknown format, wrong shapes or values.
    """
    p = Path(path)
    try:
        text = p.read_text()
    except OSError as exc:
        raise TrajectoryError(f"cannot read waypoint file {str(p)!r}: {exc.strerror}") from None
    try:
        if p.suffix.lower() == ".json":
            doc = json.loads(text)
        elif p.suffix.lower() == ".toml":
            doc = tomllib.loads(text)
        else:
            raise TrajectoryError(f"waypoint file {p.name!r}: use a .toml or .json file")
    except (json.JSONDecodeError, tomllib.TOMLDecodeError) as exc:
        raise TrajectoryError(f"waypoint file {p.name!r} does not parse: {exc}") from None
    if not isinstance(doc, dict) or "waypoints" not in doc:
        raise TrajectoryError(f"waypoint file {p.name!r} needs a 'waypoints' list")
    unknown = set(doc) - {"waypoints", "durations_s"}
    if unknown:
        raise TrajectoryError(f"waypoint file {p.name!r}: unknown keys {sorted(unknown)}")
    rows = doc["waypoints"]
    if not isinstance(rows, list) or not all(isinstance(r, list) for r in rows):
        raise TrajectoryError(f"waypoint file {p.name!r}: 'waypoints' must be a list of lists")
    for i, r in enumerate(rows):
        if len(r) != NQ:
            raise TrajectoryError(
                f"waypoint file {p.name!r}: waypoint {i} has {len(r)} joint values, need {NQ}"
            )
        if not all(isinstance(v, int | float) and not isinstance(v, bool) for v in r):
            raise TrajectoryError(f"waypoint file {p.name!r}: waypoint {i} has non-numbers")
    w = np.array(rows, dtype=float).reshape(-1, NQ)
    d = doc.get("durations_s", 1.5)
    if isinstance(d, int | float) and not isinstance(d, bool):
        d = [float(d)] * max(len(rows) - 1, 0)
    if not isinstance(d, list) or not all(
        isinstance(v, int | float) and not isinstance(v, bool) for v in d
    ):
        raise TrajectoryError(f"waypoint file {p.name!r}: 'durations_s' must be numbers")
    return JointTrajectory(w, np.array(d, dtype=float))


def check_feasible(arm: ArmModel, trajectory: JointTrajectory) -> None:
    """Check that the arm can follow the trajectory without delay, on a 2-ms grid.

    Positions inside the URDF limits, speeds under the velocity limits, and the feedforward
    torque κ(0, X_R) = M(q_R) q̈_R + N(q_R, q̇_R) under the effort limits.

    Raises:
        TrajectoryError: naming the first violated limit, the joint and the time.
    """
    names = arm.joint_names
    for i, w in enumerate(trajectory.waypoints_rad):
        bad = np.nonzero((w < arm.lower_limit_rad) | (w > arm.upper_limit_rad))[0]
        if bad.size:
            j = int(bad[0])
            raise TrajectoryError(
                f"waypoint {i}: {names[j]}={w[j]:.4g} rad is outside its limits "
                f"[{arm.lower_limit_rad[j]:.4g}, {arm.upper_limit_rad[j]:.4g}] rad"
            )
    for t in np.arange(0.0, trajectory.duration_s + FEASIBILITY_STEP_S, FEASIBILITY_STEP_S):
        q, qd, qdd = trajectory.sample(float(t))
        over_v = np.nonzero(np.abs(qd) > arm.velocity_limit_rad_s)[0]
        if over_v.size:
            j = int(over_v[0])
            raise TrajectoryError(
                f"trajectory needs {names[j]} speed {abs(qd[j]):.3g} rad/s at t={t:.3f} s, "
                f"over its limit {arm.velocity_limit_rad_s[j]:.3g} rad/s"
            )
        tau = arm.mass_matrix(q) @ qdd + arm.nonlinear_effects(q, qd)
        over_t = np.nonzero(np.abs(tau) > arm.effort_limit_Nm)[0]
        if over_t.size:
            j = int(over_t[0])
            raise TrajectoryError(
                f"trajectory needs {abs(tau[j]):.3g} N·m at {names[j]} at t={t:.3f} s, "
                f"over its effort limit {arm.effort_limit_Nm[j]:.3g} N·m"
            )
