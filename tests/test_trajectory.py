"""The C5 reference: continuity at joins, derivatives, feasibility, waypoint files."""

import json

import numpy as np
import pytest

from teleop.errors import TrajectoryError
from teleop.experiment.waypoints import check_feasible, load_waypoints
from teleop.trajectory import JointTrajectory, pick_and_place


def test_derivatives_0_to_5_continuous_at_joins():
    traj = pick_and_place(lead_in_s=0.4)
    joins = traj.segment_starts_s  # lead-in end, interior joins, final end
    grid = np.linspace(0, traj.duration_s, 6001)
    for order in range(6):
        # Mean-value bound: a continuous derivative changes by at most 2 eps max|next| across
        # [t - eps, t + eps]; a jump would stay O(1) as eps shrinks.
        lipschitz = max(np.max(np.abs(traj.derivative(t, order + 1))) for t in grid)
        for t in joins:
            for eps in (1e-5, 1e-7):
                left = traj.derivative(t - eps, order)
                right = traj.derivative(t + eps, order)
                assert np.max(np.abs(right - left)) <= 2.5 * eps * lipschitz + 1e-12, (t, order)


def test_sixth_derivative_jumps_so_the_check_can_fail():
    traj = pick_and_place()
    t = traj.segment_starts_s[1]
    jump = traj.derivative(t + 1e-9, 6) - traj.derivative(t - 1e-9, 6)
    assert np.max(np.abs(jump)) > 1.0


@pytest.mark.parametrize("order", range(5))
def test_analytic_derivatives_match_finite_differences(order):
    traj = pick_and_place()
    h = 1e-5
    for t in np.linspace(0.05, traj.duration_s - 0.05, 37):
        fd = (traj.derivative(t + h, order) - traj.derivative(t - h, order)) / (2 * h)
        scale = 1 + np.max(np.abs(traj.derivative(t, order + 1)))
        np.testing.assert_allclose(traj.derivative(t, order + 1), fd, atol=1e-4 * scale)


def test_stationary_lead_in_and_final_hold():
    traj = pick_and_place(lead_in_s=0.9)
    w = traj.waypoints_rad
    for t in (-1.0, 0.0, 0.5, 0.9):
        np.testing.assert_array_equal(traj.derivative(t, 0), w[0])
        np.testing.assert_array_equal(traj.derivative(t, 1), 0)
    assert traj.duration_s == pytest.approx(6.9)
    np.testing.assert_array_equal(traj.derivative(10.0, 0), w[-1])


def test_default_pick_and_place_is_feasible_with_margin(arm):
    traj = pick_and_place()
    check_feasible(arm, traj)
    ts = np.arange(0, traj.duration_s, 0.002)
    tau, vel = [], []
    for t in ts:
        q, qd, qdd = traj.sample(t)
        tau.append(arm.mass_matrix(q) @ qdd + arm.nonlinear_effects(q, qd))
        vel.append(qd)
    # Comfortably under the limits: at most 70 % of the effort and 80 % of the speed limit
    assert np.all(np.max(np.abs(tau), axis=0) <= 0.7 * arm.effort_limit_Nm)
    assert np.all(np.max(np.abs(vel), axis=0) <= 0.8 * arm.velocity_limit_rad_s)
    assert traj.duration_s == pytest.approx(6.0)
    np.testing.assert_array_equal(traj.waypoints_rad[0], traj.waypoints_rad[-1])


def test_waypoint_file_round_trip(tmp_path):
    w = pick_and_place().waypoints_rad
    p = tmp_path / "w.toml"
    rows = ",\n".join("[" + ", ".join(repr(float(x)) for x in r) + "]" for r in w)
    p.write_text(f"waypoints = [\n{rows}\n]\ndurations_s = 1.2\n")
    traj = load_waypoints(p)
    np.testing.assert_array_equal(traj.waypoints_rad, w)
    np.testing.assert_array_equal(traj.durations_s, np.full(5, 1.2))
    pj = tmp_path / "w.json"
    pj.write_text(json.dumps({"waypoints": w.tolist(), "durations_s": [1.2] * 5}))
    np.testing.assert_array_equal(load_waypoints(pj).waypoints_rad, w)


@pytest.mark.parametrize(
    "doc, message",
    [
        ({"waypoints": [[0.0] * 6, [0.0] * 6]}, "has 6 joint values, need 7"),
        ({"waypoints": [[0.0] * 7]}, "at least two waypoints"),
        ({"waypoints": [[0.0] * 7, [0.0] * 7], "durations_s": [0.0]}, "durations"),
        ({"waypoints": [[0.0] * 7, [0.0] * 7], "speed": 2}, "unknown keys"),
        ({"waypoints": [[0.0] * 7, ["a"] + [0.0] * 6]}, "non-numbers"),
        ({"points": []}, "needs a 'waypoints' list"),
    ],
)
def test_bad_waypoint_files(tmp_path, doc, message):
    p = tmp_path / "bad.json"
    p.write_text(json.dumps(doc))
    with pytest.raises(TrajectoryError, match=message):
        load_waypoints(p)


def test_infeasible_trajectories_are_rejected(arm):
    home = pick_and_place().waypoints_rad[0]
    outside = home.copy()
    outside[3] = 3.0  # right_e1 upper limit is 2.618
    with pytest.raises(TrajectoryError, match="outside its limits"):
        check_feasible(arm, JointTrajectory(np.array([home, outside]), [2.0]))
    stretched = np.zeros(7)  # the neutral pose needs ≈ 56 N·m at right_s1
    with pytest.raises(TrajectoryError, match="effort limit"):
        check_feasible(arm, JointTrajectory(np.array([home, stretched]), [3.0]))
    far = home.copy()
    far[5] += 1.5  # the wrist pitch w1: light, so its speed limit binds before its torque
    with pytest.raises(TrajectoryError, match="speed"):
        check_feasible(arm, JointTrajectory(np.array([home, far]), [0.5]))
