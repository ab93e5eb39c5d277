"""Identities of the arm's dynamics (no re-typed formulas)."""

import numpy as np
import pinocchio as pin
import pytest

from teleop.robot import ARM_JOINTS


def random_states(arm, n, seed=0):
    rng = np.random.default_rng(seed)
    for _ in range(n):
        q = rng.uniform(arm.lower_limit_rad, arm.upper_limit_rad)
        v = rng.uniform(-1.5, 1.5, 7)
        tau = rng.uniform(-arm.effort_limit_Nm, arm.effort_limit_Nm)
        yield q, v, tau


def test_reduced_model_is_the_right_arm(arm):
    assert arm.model.nq == arm.model.nv == 7
    assert tuple(arm.model.names[1:]) == ARM_JOINTS


def test_urdf_limits_and_damping(arm):
    # The URDF's right-arm limits and damping (docs/numerics.md)
    np.testing.assert_array_equal(arm.effort_limit_Nm, [50, 50, 50, 50, 15, 15, 15])
    np.testing.assert_array_equal(arm.velocity_limit_rad_s, [1.5] * 4 + [4.0] * 3)
    np.testing.assert_allclose(arm.damping_Nms_per_rad, 0.7)
    np.testing.assert_allclose(arm.upper_limit_rad[3], 2.618)
    np.testing.assert_allclose(arm.lower_limit_rad[1], -2.147)


def test_forward_dynamics_matches_solve_with_damping(arm):
    for q, v, tau in random_states(arm, 20):
        expect = np.linalg.solve(arm.mass_matrix(q), tau - arm.nonlinear_effects(q, v))
        np.testing.assert_allclose(arm.acceleration(q, v, tau), expect, rtol=1e-9, atol=1e-9)


def test_damping_is_in_the_plant_and_in_N(arm):
    q, v, tau = next(random_states(arm, 1, seed=3))
    undamped = pin.aba(arm.model, arm.model.createData(), q, v, tau)
    m = arm.mass_matrix(q)
    np.testing.assert_allclose(m @ (undamped - arm.acceleration(q, v, tau)), 0.7 * v, atol=1e-9)
    n0 = pin.nonLinearEffects(arm.model, arm.model.createData(), q, v)
    np.testing.assert_allclose(arm.nonlinear_effects(q, v) - n0, 0.7 * v, atol=1e-12)


def test_rnea_at_rest_is_gravity(arm):
    for q, _, _ in random_states(arm, 10):
        z = np.zeros(7)
        np.testing.assert_allclose(
            pin.rnea(arm.model, arm.data, q, z, z), arm.gravity(q), atol=1e-10
        )
        np.testing.assert_allclose(arm.nonlinear_effects(q, z), arm.gravity(q), atol=1e-10)


def test_mass_matrix_symmetric_positive_definite(arm):
    for q, _, _ in random_states(arm, 50):
        m = arm.mass_matrix(q)
        np.testing.assert_allclose(m, m.T, atol=1e-12)
        assert np.linalg.eigvalsh(m).min() > 0


def test_gravity_exceeds_s1_limit_stretched_out(arm):
    # right_s1 needs ≈ 56 N·m at the neutral pose, over its 50 N·m limit.
    assert abs(arm.gravity(np.zeros(7))[1]) == pytest.approx(56.4, abs=0.2)


def test_acceleration_derivatives_match_finite_differences(arm):
    eps = 1e-6
    for q, v, tau in random_states(arm, 5, seed=7):
        dq, dv, minv = arm.acceleration_derivatives(q, v, tau)
        np.testing.assert_allclose(minv, np.linalg.inv(arm.mass_matrix(q)), atol=1e-8)
        for j in range(7):
            e = np.zeros(7)
            e[j] = eps
            fd_q = (arm.acceleration(q + e, v, tau) - arm.acceleration(q - e, v, tau)) / (2 * eps)
            fd_v = (arm.acceleration(q, v + e, tau) - arm.acceleration(q, v - e, tau)) / (2 * eps)
            np.testing.assert_allclose(dq[:, j], fd_q, rtol=1e-4, atol=1e-4)
            np.testing.assert_allclose(dv[:, j], fd_v, rtol=1e-4, atol=1e-4)


def test_full_configuration_places_the_arm(arm):
    q = np.arange(7) * 0.1
    qf = arm.full_configuration(q)
    assert qf.shape == (arm.full_model.nq,)
    np.testing.assert_array_equal(qf[arm.arm_index_in_full], q)
