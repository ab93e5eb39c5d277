"""The reference trajectory a scenario tracks: default or user waypoints, repeated, with lead-in.

One function, used by ``teleop experiment``, the operator and the plant server (for the initial
pose), so that every process of a run derives the same q_R(t) from the same flags.
"""

from __future__ import annotations

import numpy as np

from teleop.experiment.scenario import Scenario
from teleop.experiment.waypoints import load_waypoints
from teleop.trajectory import JointTrajectory, pick_and_place


def repeated(trajectory: JointTrajectory, times: int) -> JointTrajectory:
    """The motion done ``times`` times back to back (it must end where it starts)."""
    if times == 1:
        return trajectory
    w, d = trajectory.waypoints_rad, trajectory.durations_s
    if not np.allclose(w[0], w[-1], atol=1e-9):
        from teleop.errors import TrajectoryError

        raise TrajectoryError("--repeat needs a trajectory that ends at its first waypoint")
    waypoints = np.vstack([w[:1]] + [w[1:]] * times)
    return JointTrajectory(waypoints, np.tile(d, times), trajectory.lead_in_s)


def reference_for(scenario: Scenario) -> JointTrajectory:
    """q_R for a scenario: waypoints (file or default), repeated, lead-in = D̂0 (§VII)."""
    base = load_waypoints(scenario.waypoints_file) if scenario.waypoints_file else pick_and_place()
    return repeated(base, scenario.repeat).with_lead_in(scenario.controller.initial_estimate_s)


def run_duration_s(scenario: Scenario, trajectory: JointTrajectory) -> float:
    """How long a run lasts: ``--duration`` if given, else the trajectory's lead-in + motion."""
    return scenario.duration_s if scenario.duration_s is not None else trajectory.duration_s
