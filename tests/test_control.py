"""Predictor (18), replay and sensitivity (21)-(32), update law (33)-(34), κ (92)."""

import numpy as np
import pytest

from teleop.control.controller import ControllerConfig, DelayAdaptiveController, gravity_hold
from teleop.control.estimator import (
    EstimatorConfig,
    normalized_gradient_step,
    project_update,
    replay,
    replay_with_sensitivity,
)
from teleop.control.feedback_linearization import kappa
from teleop.control.history import HeldInputHistory
from teleop.control.predictor import predict
from teleop.errors import ConfigError
from teleop.trajectory import pick_and_place

PERIOD = 0.01


def wavy_history(arm, q0, n=150, seed=0):
    """Commands around the gravity torque at q0, sent every 10 ms from t = 0."""
    rng = np.random.default_rng(seed)
    u0 = arm.gravity(q0)
    h = HeldInputHistory(u0, keep_s=10.0)
    for k in range(n):
        t = k * PERIOD
        h.append(
            t,
            u0
            + np.array([3, 4, 2, 2, 0.3, 0.3, 0.2]) * np.sin(3 * t + np.arange(7))
            + rng.normal(0, 0.2, 7),
        )
    return h


def fine_reference(arm, x, a, b, shift, history, step=2e-5):
    """An independent integration: RK4 on a fine fixed grid, input sampled at each stage time."""
    t = a
    while t < b - 1e-15:
        h = min(step, b - t)

        def f(tt, xx):
            return arm.f0(xx, history.value(tt - shift))

        k1 = f(t, x)
        k2 = f(t + h / 2, x + h / 2 * k1)
        k3 = f(t + h / 2, x + h / 2 * k2)
        k4 = f(t + h, x + h * k3)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        t += h
    return x


@pytest.fixture(scope="module")
def q0():
    return pick_and_place().waypoints_rad[0]


def test_history_segments_shift_and_hold(arm, q0):
    h = HeldInputHistory(np.zeros(7), keep_s=5)
    for k in range(5):
        h.append(k * 0.1, np.full(7, k + 1.0))
    segs = h.segments(0.25, 0.6, 0.13)  # U(s - 0.13): switches at 0.33, 0.43, 0.53
    assert [round(s.start_s, 12) for s in segs] == [0.25, 0.33, 0.43, 0.53]
    assert [s.u[0] for s in segs] == [2.0, 3.0, 4.0, 5.0]
    assert segs[-1].end_s == 0.6
    assert h.segments(0.0, 0.05, 0.1)[0].u[0] == 0.0  # before the first command: initial input


def test_the_array_plan_is_the_segments_plan_bit_for_bit():
    """``HeldInputHistory.plan`` (on arrays) against the plan made from ``segments``: the same
    inputs, step lengths and step counts, bit for bit, over random histories (pruned and
    grown past their buffers), windows (before the first command, across it, shorter than the
    tolerance, ending on a switch), shifts and step limits."""
    from math import ceil

    from teleop.control.history import BREAKPOINT_TOL_S

    def _plan(segments, max_step_s):  # the rule, one segment at a time
        for seg in segments:
            length = seg.end_s - seg.start_s
            n = max(1, ceil(length / max_step_s - 1e-9))
            yield seg.u, length / n, n

    rng = np.random.default_rng(7)
    for trial in range(40):
        h = HeldInputHistory(rng.normal(size=7), keep_s=float(rng.uniform(0.3, 3.0)))
        rate = float(rng.choice([100.0, 200.0, 333.0]))
        t0 = float(rng.uniform(0, 1))
        for k in range(int(rng.integers(0, 900))):
            h.append(t0 + k / rate + float(rng.uniform(0, 1e-4)), rng.normal(size=7))
        last = t0 + len(h) / rate
        for _ in range(25):
            shift = float(rng.choice([0.0, rng.uniform(0, 1.5), 7 / rate]))
            a = float(rng.uniform(t0 - 0.5, last + 0.5))
            b = a + float(rng.choice([0.0, BREAKPOINT_TOL_S / 2, rng.uniform(0, 1.2)]))
            if rng.random() < 0.2 and len(h):  # a window ending on a (shifted) switch
                b = float(h._times()[int(rng.integers(len(h)))]) + shift
                a = min(a, b)
            step = float(rng.choice([0.001, 0.01, 0.0037]))
            want = list(_plan(h.segments(a, b, shift), step))
            us, hs, ns = h.plan(a, b, shift, step)
            assert len(hs) == len(want), (trial, a, b, shift)
            for (u, hh, n), u2, h2, n2 in zip(want, us, hs.tolist(), ns.tolist(), strict=True):
                assert np.array_equal(u, u2) and hh == h2 and n == n2, (trial, a, b, shift)


def test_predictor_at_zero_horizon_returns_current_state(arm, q0):
    h = wavy_history(arm, q0)
    x = np.concatenate((q0, np.linspace(-0.2, 0.2, 7)))
    np.testing.assert_array_equal(predict(arm, x, 1.0, 0.0, h, 0.01), x)


@pytest.mark.parametrize("horizon", [0.9, 0.4537, 0.01, 0.0031])
@pytest.mark.parametrize("max_step, tol", [(0.001, 1e-4), (0.01, 2e-3)])
def test_predictor_matches_fine_independent_integration(arm, q0, horizon, max_step, tol):
    """Stated tolerances: 1e-4 with 1-ms RK4 steps; 2e-3 with the default one step per
    10-ms command interval (the light wrist joints' velocities carry most of that error)."""
    h = wavy_history(arm, q0)
    t = 1.234
    x = np.concatenate((q0, np.linspace(-0.1, 0.1, 7)))
    got = predict(arm, x, t, horizon, h, max_step)
    ref = fine_reference(arm, x, t, t + horizon, horizon, h)
    # The fine grid does not stop at the shifted command instants: its own error is ≈ 5e-5.
    np.testing.assert_allclose(got, ref, atol=tol)
    assert np.max(np.abs(got - x)) > 1e-3  # the test would notice a predictor that does nothing


def test_predictor_is_consistent_with_a_plant_under_the_same_delay(arm, q0):
    """With D̂ = D the prediction is the plant's future state (docs/numerics.md)."""
    from teleop.messages import TorqueCommand, encode
    from teleop.sim.plant import Arrival, Plant

    h = wavy_history(arm, q0, n=200)
    d = 0.437
    t = 0.8
    x = np.concatenate((q0, np.zeros(7)))
    pred = predict(arm, x, t, d, h, 0.001)
    plant = Plant(arm, q0, t0_s=t)
    arrivals = [
        Arrival(s.start_s, encode(TorqueCommand(seq=i, t_s=s.start_s - d, wall_s=0.0, tau=s.u,
                                                state_seq=-1)), s.start_s)
        for i, s in enumerate(h.segments(t, t + d, d))
    ]  # fmt: skip
    plant.run_until(t + d, arrivals)
    assert plant.gate.state.counters["applied"] == len(arrivals)
    np.testing.assert_allclose(pred, plant.x, atol=1e-8)


def test_replay_with_true_delay_reproduces_the_measured_state(arm, q0):
    """(24): X_P(1, t, D) = X(t)."""
    h = wavy_history(arm, q0)
    d, t, beta = 0.3, 1.0, 0.1
    x_start = np.concatenate((q0, np.zeros(7)))
    x_true = fine_reference(arm, x_start, t - beta, t, d, h, step=1e-5)
    x_p = replay(arm, x_start, t - beta, t, d, h, 0.001)
    np.testing.assert_allclose(x_p, x_true, atol=1e-4)  # the fine grid's own error is ≈ 3e-5
    wrong = replay(arm, x_start, t - beta, t, d + 0.05, h, 0.001)
    assert np.linalg.norm(wrong - x_true) > 100 * np.linalg.norm(x_p - x_true)


@pytest.mark.parametrize("d_hat", [0.3123, 0.3456, 0.0517])
def test_exact_sensitivity_matches_finite_difference_of_the_replay(arm, q0, d_hat):
    h = wavy_history(arm, q0)
    t, beta = 1.0, 0.1
    x_start = np.concatenate((q0, np.linspace(-0.3, 0.3, 7)))
    cfg = EstimatorConfig(gradient="exact", max_step_s=0.001)
    res = replay_with_sensitivity(arm, x_start, t - beta, t, d_hat, h, cfg, PERIOD)
    eps = 1e-6
    plus = replay(arm, x_start, t - beta, t, d_hat + eps, h, 0.001)
    minus = replay(arm, x_start, t - beta, t, d_hat - eps, h, 0.001)
    fd = (plus - minus) / (2 * eps)
    np.testing.assert_allclose(res.sensitivity, fd, rtol=2e-3, atol=1e-3 * np.abs(fd).max())
    np.testing.assert_allclose(res.x_end, replay(arm, x_start, t - beta, t, d_hat, h, 0.001))
    # Φ0 ≈ I (the paper's choice) is an approximation: the position part is missing entirely.
    ident = replay_with_sensitivity(
        arm, x_start, t - beta, t, d_hat, h, EstimatorConfig(max_step_s=0.001), PERIOD
    )
    assert np.all(ident.sensitivity[:7] == 0) and np.abs(fd[:7]).max() > 1e-3
    # ... but for β = 0.1 s it points the same way as the exact gradient.
    assert ident.sensitivity @ fd > 0


@pytest.mark.parametrize("d_hat", [0.3, 0.05])
def test_exact_sensitivity_is_the_right_derivative_on_the_command_grid(arm, q0, d_hat):
    """D̂ and β multiples of the period: a command instant sits on the window's start."""
    h = wavy_history(arm, q0)
    t, beta = 1.0, 0.1
    x_start = np.concatenate((q0, np.linspace(-0.3, 0.3, 7)))
    cfg = EstimatorConfig(gradient="exact", max_step_s=0.001)
    res = replay_with_sensitivity(arm, x_start, t - beta, t, d_hat, h, cfg, PERIOD)
    eps = 1e-7
    base = replay(arm, x_start, t - beta, t, d_hat, h, 0.001)
    right = (replay(arm, x_start, t - beta, t, d_hat + eps, h, 0.001) - base) / eps
    left = (base - replay(arm, x_start, t - beta, t, d_hat - eps, h, 0.001)) / eps
    scale = np.abs(right).max()
    np.testing.assert_allclose(res.sensitivity, right, atol=2e-3 * scale)
    assert np.abs(left - right).max() > 0.1 * scale  # the kink is real: left would not match


@pytest.mark.parametrize("gradient", ["identity", "finite-difference", "exact"])
def test_update_points_toward_the_true_delay_on_recorded_histories(arm, paper_run, gradient):
    """Lemma 1, (35): D̃ ρ ≥ 0 near the truth, from above and from below."""
    rec = paper_run("paper-fixed", 0)  # D = D̂ = 0.9 s, the arm moving from t ≈ 0.9 s
    tr = rec.trace
    hist = HeldInputHistory(gravity_hold(arm, tr.q[0]), keep_s=100)
    for t, u in zip(
        tr.t_s, np.clip(tr.tau_cmd, -arm.effort_limit_Nm, arm.effort_limit_Nm), strict=True
    ):
        hist.append(t, u)
    x = np.hstack((tr.q, tr.qd))
    cfg = EstimatorConfig(gradient=gradient)
    signs = []
    for k in range(180, 560, 20):  # t = 1.8 .. 5.6 s
        for d_hat in (0.86, 0.94):
            res = replay_with_sensitivity(
                arm, x[k - 10], tr.t_s[k - 10], tr.t_s[k], d_hat, hist, cfg, PERIOD
            )
            rho = normalized_gradient_step(res.x_end, x[k], res.sensitivity)
            signs.append(np.sign(rho) == np.sign(0.9 - d_hat) or rho == 0.0)
    assert np.mean(signs) >= 0.9
    # And iterating the law at one instant walks D̂ to the truth from both sides.
    k = 400
    for start in (0.8, 1.0):
        d_hat = start
        for _ in range(300):
            res = replay_with_sensitivity(
                arm, x[k - 10], tr.t_s[k - 10], tr.t_s[k], d_hat, hist, cfg, PERIOD
            )
            rho = normalized_gradient_step(res.x_end, x[k], res.sensitivity)
            d_hat = project_update(d_hat, rho, 40.0, PERIOD, 0.0, 2.0)
        assert abs(d_hat - 0.9) < abs(start - 0.9) / 4, (start, d_hat)


def test_projection_keeps_the_estimate_in_bounds():
    assert project_update(0.0, -5.0, 40, 0.01, 0.0, 2.0) == 0.0
    assert project_update(2.0, 5.0, 40, 0.01, 0.0, 2.0) == 2.0
    assert project_update(1.0, 0.5, 40, 0.01, 0.0, 2.0) == pytest.approx(1.2)
    assert project_update(0.05, -1.0, 40, 0.01, 0.0, 2.0) == 0.0


def test_normalized_step_is_bounded_by_half_the_replay_error():
    rng = np.random.default_rng(1)
    for _ in range(100):
        e, s = rng.normal(size=14), rng.normal(size=14) * rng.uniform(0, 100)
        assert abs(normalized_gradient_step(e, np.zeros(14), s)) <= 0.5 * np.linalg.norm(e) + 1e-12


def test_kappa_linearizes_the_arm(arm, q0):
    """Applied to the true state, κ makes z̈ + (k1+k2) ż + k1 k2 z = 0 hold exactly."""
    traj = pick_and_place()
    for t in (0.5, 1.7, 3.3):
        q_r, qd_r, qdd_r = traj.sample(t)
        x = np.concatenate((q_r + 0.05, qd_r - 0.1))
        u = kappa(arm, x, q_r, qd_r, qdd_r, 5.0, 5.0)
        qdd = arm.acceleration(x[:7], x[7:], u)
        z, zd = x[:7] - q_r, x[7:] - qd_r
        np.testing.assert_allclose(qdd - qdd_r, -25 * z - 10 * zd, atol=1e-9)


def test_controller_at_rest_commands_the_holding_torque(arm, q0):
    traj = pick_and_place(lead_in_s=2.0)
    ctrl = DelayAdaptiveController(
        arm, traj, ControllerConfig(initial_estimate_s=0.5), gravity_hold(arm, q0)
    )
    x = np.concatenate((q0, np.zeros(7)))
    for k in range(100):  # t < 1.0: D̂ + t stays inside the lead-in
        out = ctrl.step(k * PERIOD, x)
        np.testing.assert_allclose(out.tau_sent, arm.gravity(q0), atol=1e-9)
    assert ctrl.delay_estimate_s == 0.5  # no motion, no information, no change


def test_controller_config_validation():
    with pytest.raises(ConfigError, match="initial_estimate_s"):
        ControllerConfig(initial_estimate_s=2.5)
    with pytest.raises(ConfigError, match="rate_hz"):
        ControllerConfig(rate_hz=float("nan"))
    with pytest.raises(ConfigError, match="gradient"):
        EstimatorConfig(gradient="newton")
    with pytest.raises(ConfigError, match="d_max_s"):
        EstimatorConfig(d_min_s=1.0, d_max_s=0.5)


def _estimates(arm, q0, lags, gradient="identity"):
    """D̂ after each of len(lags) ticks of an adaptive controller fed a wobbling arm, each tick's
    state measured ``lags[k]`` before it (None: no instant passed); the commands; the
    controller."""
    cfg = ControllerConfig(rate_hz=1 / PERIOD, initial_estimate_s=0.3,
                           estimator=EstimatorConfig(gradient=gradient))  # fmt: skip
    ctrl = DelayAdaptiveController(arm, pick_and_place(), cfg, gravity_hold(arm, q0))
    d_hat, sent = [], []
    for k, age in enumerate(lags):
        q = q0 + 0.05 * np.sin(k / 7 + np.arange(7))
        x = np.concatenate((q, 0.35 * np.cos(k / 7 + np.arange(7))))
        t = k * PERIOD
        out = ctrl.compute(t, x) if age is None else ctrl.compute(t, x, measured_at_s=t - age)
        ctrl.commit(k * PERIOD, out.tau_sent)
        d_hat.append(ctrl.delay_estimate_s)
        sent.append(out.tau_sent)
    return np.array(d_hat), np.array(sent), ctrl


@pytest.mark.parametrize("gradient", ["identity", "exact"])
def test_states_measured_at_their_ticks_are_the_paper_law_bit_for_bit(arm, q0, gradient):
    """measured_at_s = t_s on every tick is the law without it, bit for bit."""
    plain, sent, _ = _estimates(arm, q0, [None] * 60, gradient)
    assert len(set(plain)) > 20  # D̂ moves on this arm
    same, same_sent, _ = _estimates(arm, q0, [0.0] * 60, gradient)
    assert np.array_equal(same, plain) and np.array_equal(same_sent, sent)


def test_a_held_up_state_is_taken_at_its_measurement_instant(arm, q0):
    """A state measured 30 ms before its tick (but after the last one): the step of D̂ is taken
    on it, the prediction runs from its instant to t + D̂ under U(s − D̂), and the tick reports
    D̂; the same state again on the next tick takes no step. An instant after the tick, or too
    long before it, is refused."""
    from teleop.control.controller import MAX_MEASUREMENT_LAG_S

    cfg = ControllerConfig(rate_hz=1 / PERIOD, initial_estimate_s=0.3)
    ctrl = DelayAdaptiveController(arm, pick_and_place(), cfg, gravity_hold(arm, q0))
    xs = [np.concatenate((q0 + 0.05 * np.sin(k / 7 + np.arange(7)),
                          0.35 * np.cos(k / 7 + np.arange(7)))) for k in range(60)]  # fmt: skip
    for k in range(46):  # fresh states up to tick 45
        ctrl.commit(k * PERIOD, ctrl.compute(k * PERIOD, xs[k]).tau_sent)
    t_m = 48 * PERIOD
    for k in (51, 52):  # the state measured at tick 48 reaches ticks 51 and 52
        t, d_hat = k * PERIOD, ctrl.delay_estimate_s
        out = ctrl.compute(t, xs[48], measured_at_s=t_m)
        expect = predict(arm, xs[48], t_m, out.delay_estimate_s + t - t_m, ctrl.history, 0.01,
                         shift_s=out.delay_estimate_s)  # fmt: skip
        np.testing.assert_array_equal(out.x_pred, expect)
        assert out.delay_estimate_s == ctrl.delay_estimate_s
        if k == 51:
            assert ctrl.delay_estimate_s != d_hat and out.prediction_error > 0  # a step on it
        else:
            assert ctrl.delay_estimate_s == d_hat and out.prediction_error == 0  # not again
        ctrl.commit(t, out.tau_sent)
    for bad in (0.54, 0.53 - MAX_MEASUREMENT_LAG_S - 0.01, float("nan")):
        with pytest.raises(ValueError, match="measurement time"):
            ctrl.compute(0.53, xs[50], measured_at_s=bad)


def test_fresher_states_move_the_stored_measurements_and_an_adaptive_estimate(arm, q0):
    """``fresher_states(δ)``: the stored measurements move δ earlier, so the next replay starts
    from the same state at its new instant; an adaptive D̂ moves δ down (projected at D_min), a
    fixed one stays. A δ that is not > 0 is refused."""
    from teleop.control.controller import ControllerMode

    xs = [np.concatenate((q0 + 0.05 * np.sin(k / 7 + np.arange(7)),
                          0.35 * np.cos(k / 7 + np.arange(7)))) for k in range(40)]  # fmt: skip

    def after(mode: ControllerMode, d0: float, delta: float) -> DelayAdaptiveController:
        cfg = ControllerConfig(rate_hz=1 / PERIOD, initial_estimate_s=d0, mode=mode)
        ctrl = DelayAdaptiveController(arm, pick_and_place(), cfg, gravity_hold(arm, q0))
        for k in range(30):
            ctrl.commit(k * PERIOD, ctrl.compute(k * PERIOD, xs[k]).tau_sent)
        times, d_hat = list(ctrl._state_t), ctrl.delay_estimate_s
        ctrl.fresher_states(delta)
        np.testing.assert_allclose(ctrl._state_t, np.array(times) - delta, rtol=0, atol=1e-15)
        assert ctrl._last_m == pytest.approx(29 * PERIOD - delta, abs=1e-15)
        return ctrl, d_hat

    ctrl, d_hat = after(ControllerMode.ADAPTIVE, 0.3, 0.05)
    assert ctrl.delay_estimate_s == pytest.approx(d_hat - 0.05, abs=1e-15)
    ctrl, _ = after(ControllerMode.ADAPTIVE, 0.3, 5.0)
    assert ctrl.delay_estimate_s == ctrl.config.estimator.d_min_s  # projected
    ctrl, d_hat = after(ControllerMode.FIXED, 0.3, 0.05)
    assert ctrl.delay_estimate_s == d_hat == 0.3
    for bad in (0.0, -0.01, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="delta_s"):
            ctrl.fresher_states(bad)


def test_predicting_from_an_earlier_measurement_matches_the_plant(arm, q0):
    """(18) from a state measured ``lag`` before t: X(t + D) from X(t − lag) under U(s − D)
    equals the arm integrated with the commands delayed by D."""
    h = wavy_history(arm, q0)
    d, t, lag = 0.437, 0.8, 0.035
    x = np.concatenate((q0, np.zeros(7)))
    pred = predict(arm, x, t - lag, d + lag, h, 0.001, shift_s=d)
    np.testing.assert_allclose(pred, fine_reference(arm, x, t - lag, t + d, d, h), atol=1e-4)
    assert np.linalg.norm(pred - predict(arm, x, t - lag, d + lag, h, 0.001)) > 1e-3
