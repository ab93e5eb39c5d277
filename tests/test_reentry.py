"""Re-entry after a re-arm (teleop/control/reentry.py, teleop/loop/operator.py).

(a) the re-entry reference: the held pose before the blend, the reference after it, C5 at both
joins, its derivatives consistent, its speed within the bound its length is chosen for;
(b) the operator on a realtime clock, driven by hand: HOLD → INIT builds a new controller of the
run's class from the held pose with the frozen D̂;
(c) closed loop, in process (lockstep): paper-under held at mid-motion and re-armed 1 s later
stays within 1.2 × the nominal run's largest torque and the URDF speed limits after the re-arm,
and returns onto the reference; without re-entry the same run breaks both bounds.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from teleop.clock import ClockMode, SimClock
from teleop.control.controller import DelayAdaptiveController, gravity_hold
from teleop.control.reentry import (
    SMOOTHSTEP_MAX_SLOPE,
    SPEED_SHARE,
    ReentryReference,
    blend_duration_s,
    reentry_reference,
    smoothstep,
    waypoint_span_rad,
)
from teleop.errors import ConfigError
from teleop.experiment.in_process import run
from teleop.experiment.scenario import preset
from teleop.loop.operator import OperatorLoopConfig, OperatorNode
from teleop.loop.plant import PlantNode
from teleop.messages import (
    JointState,
    Keys,
    PlantControl,
    PlantStatus,
    TorqueCommand,
    decode,
    encode,
)
from teleop.trajectory import SMOOTHNESS, pick_and_place
from teleop.transport.memory import MemoryBus

RATE_HZ = 100.0
COMPASS = f"{Path(__file__).resolve().parents[1] / 'docs/examples/compass_search.py'}:CompassSearch"


def some_reentry(arm, q_h=None, start_s: float = 2.0) -> ReentryReference:
    ref = pick_and_place()
    q_h = ref.derivative(1.7, 0) + 0.05 if q_h is None else q_h
    return reentry_reference(ref, q_h, start_s - 0.9, 0.9, arm.velocity_limit_rad_s, 1.5)


# --- (a) the re-entry reference -----------------------------------------------------------------


def test_smoothstep_is_the_trajectory_segment_polynomial():
    assert smoothstep(0.0, 0) == 0.0 and smoothstep(1.0, 0) == 1.0
    assert all(smoothstep(0.0, k) == 0.0 == smoothstep(1.0, k) for k in range(1, SMOOTHNESS + 1))
    assert pytest.approx(2772 / 1024) == SMOOTHSTEP_MAX_SLOPE  # 11!/(5!)² · 2⁻¹⁰
    taus = np.linspace(0, 1, 1001)
    assert np.max([smoothstep(t, 1) for t in taus]) == pytest.approx(SMOOTHSTEP_MAX_SLOPE)


def test_held_pose_before_the_blend_and_the_reference_after_it(arm):
    r = some_reentry(arm)
    ref = r.reference
    for t in (-1.0, 0.5, r.blend_start_s - 1e-9):
        np.testing.assert_array_equal(r.derivative(t, 0), r.q_hold_rad)
        for n in range(1, SMOOTHNESS + 3):
            np.testing.assert_array_equal(r.derivative(t, n), np.zeros(7))
    for t in (r.blend_end_s, r.blend_end_s + 0.37, 10.0):
        for n in range(SMOOTHNESS + 3):
            np.testing.assert_array_equal(r.derivative(t, n), ref.derivative(t, n))
    q, qd, qdd = r.sample(r.blend_end_s + 0.1)
    np.testing.assert_array_equal(q, ref.derivative(r.blend_end_s + 0.1, 0))
    assert r.duration_s == max(r.blend_end_s, ref.duration_s)
    with pytest.raises(ValueError, match="order"):
        r.derivative(3.0, SMOOTHNESS + 3)


def test_c5_at_both_joins_and_the_derivatives_are_consistent(arm):
    r = some_reentry(arm)
    t_b, t_e = r.blend_start_s, r.blend_end_s
    # at the start the blend's first five derivatives and its offset vanish exactly (S⁽ᵏ⁾(0) = 0)
    np.testing.assert_array_equal(r.derivative(t_b, 0), r.q_hold_rad)
    for n in range(1, SMOOTHNESS + 1):
        np.testing.assert_array_equal(r.derivative(t_b, n), np.zeros(7))
    assert np.max(np.abs(r.derivative(t_b, SMOOTHNESS + 1))) > 1e-3  # C5, not C6: a real join
    # from the left of the end, the n-th derivative tends to the reference's as ε^(6 − n)
    for n in range(SMOOTHNESS + 1):
        gaps = [np.max(np.abs(r.derivative(t_e - eps, n) - r.derivative(t_e, n)))
                for eps in (1e-3, 1e-4)]  # fmt: skip
        assert gaps[1] <= max(1.5 * 10.0 ** (n - 6) * gaps[0], 1e-12), (n, gaps)
    # the Leibniz derivatives are the time derivatives of the lower ones (central differences)
    h = 1e-5
    for t in np.linspace(t_b + 0.05, t_e - 0.05, 7):
        for n in range(SMOOTHNESS + 1):
            fd = (r.derivative(t + h, n) - r.derivative(t - h, n)) / (2 * h)
            scale = 1.0 + np.max(np.abs(r.derivative(t, n + 1)))
            np.testing.assert_allclose(fd, r.derivative(t, n + 1), atol=1e-5 * scale)


def test_the_blend_speed_stays_within_its_share_of_the_velocity_limit(arm):
    ref, v = pick_and_place(), arm.velocity_limit_rad_s
    q_far = ref.waypoints_rad[0] + np.array([1.2, -0.8, 1.0, 0.9, 2.0, -1.2, 2.5])
    floor = 0.5
    ts = np.arange(0.0, ref.duration_s, 2e-3)
    ref_speed = np.max(np.abs([ref.derivative(t, 1) for t in ts]), axis=0)
    for start in (0.5, 3.0, ref.duration_s):  # over the moving reference, and onto its rest
        T = blend_duration_s(ref, q_far, start, v, floor)
        span = waypoint_span_rad(ref, q_far, start, start + T)
        assert floor < T == pytest.approx(np.max(SMOOTHSTEP_MAX_SLOPE * span / (SPEED_SHARE * v)))
        r = reentry_reference(ref, q_far, start, 0.0, v, floor)
        assert r.blend_s == T
        blend = np.arange(start, r.blend_end_s, 5e-3)
        err = np.max(np.abs([ref.derivative(t, 0) - q_far for t in blend]), axis=0)
        assert np.all(err <= span + 1e-12)  # the span bounds the distance it blends over
        speed = np.max(np.abs([r.derivative(t, 1) for t in blend]), axis=0)
        assert np.all(speed <= SPEED_SHARE * v + ref_speed + 1e-9), speed / v
    # onto the rest pose the bound is tight for the joint that sets T: T is not longer than needed
    assert np.max(speed / (SPEED_SHARE * v)) == pytest.approx(1.0, abs=1e-3)
    # from a pose on the path only what is left of the path counts: the floor is enough
    assert blend_duration_s(ref, ref.waypoints_rad[-1], ref.duration_s - 0.2, v, 3.0) == 3.0
    assert blend_duration_s(ref, ref.waypoints_rad[0], 0.0, v, 3.0) > 3.0  # the whole motion


def test_bad_arguments_are_config_errors(arm):
    ref, v = pick_and_place(), arm.velocity_limit_rad_s
    q = ref.waypoints_rad[0]
    with pytest.raises(ConfigError, match="floor_s"):
        blend_duration_s(ref, q, 0.0, v, 0.0)
    with pytest.raises(ConfigError, match="velocity_limit"):
        blend_duration_s(ref, q, 0.0, np.zeros(7), 1.0)
    with pytest.raises(ConfigError, match="share"):
        blend_duration_s(ref, q, 0.0, v, 1.0, share=0.0)
    with pytest.raises(ConfigError, match="lead_in_s"):
        reentry_reference(ref, q, 0.0, -0.1, v, 1.0)
    with pytest.raises(ConfigError, match="q_hold_rad"):
        ReentryReference(ref, np.full(7, np.nan), 0.0, 1.0)
    with pytest.raises(ConfigError, match="blend_s"):
        ReentryReference(ref, q, 0.0, 0.0)
    with pytest.raises(ConfigError, match="reenter"):
        OperatorLoopConfig(reenter=1)


# --- (b) the operator on a realtime clock -------------------------------------------------------


KEYS = Keys("test/reentry")


def state(seq: int, q: np.ndarray, mode: str) -> bytes:
    return encode(JointState(seq=seq, t_s=seq / RATE_HZ, wall_s=0.0, q=q, qd=np.zeros(7),
                             tau_applied=np.zeros(7), mode=mode, last_cmd_seq=-1))  # fmt: skip


def drain(inbox) -> list[TorqueCommand]:
    out = []
    while (sample := inbox.get_nowait()) is not None:
        out.append(decode(sample.payload, expected=TorqueCommand))
    return out


def status(k: int, mode: str) -> bytes:
    return encode(PlantStatus(seq=k, t_s=k / RATE_HZ, wall_s=0.0, mode=mode, hold_reason="",
                              received=0, applied=0, stale=0, out_of_order=0, invalid=0,
                              held=0, future=0, clamped=0, last_applied_seq=-1))  # fmt: skip


@pytest.mark.parametrize("controller", ["adaptive", COMPASS])
def test_a_rearm_seen_in_realtime_restarts_the_controller_from_the_held_pose(arm, controller):
    """Ticks by hand as ``run_realtime`` makes them; the plant holds for ticks 30..59 (a status,
    then states saying HOLD), then a status says INIT: that tick builds a new controller of the
    run's class with D̂0 = the frozen D̂ and the input G(q_h), on a re-entry from q_h."""
    clock = SimClock()
    bus = MemoryBus(clock)
    traj = pick_and_place()
    config = OperatorLoopConfig(duration_s=3.0, clock=ClockMode.REALTIME)
    config = dataclasses.replace(
        config, controller=dataclasses.replace(config.controller, mode=controller)
    )
    node = OperatorNode(arm, traj, config, KEYS, bus, clock)
    commands = bus.subscribe([KEYS.command_raw])
    hold, rearm = 30, 60

    def tick(k: int, q: np.ndarray, mode: str) -> None:
        clock.advance_to(k / RATE_HZ)
        if k in (hold, rearm):
            node.on_status(status(k, "HOLD" if k == hold else "INIT"))
        node.absorb(state(k, q, mode))
        node.tick(k / RATE_HZ, sent_at_s=k / RATE_HZ)

    for k in range(hold):
        tick(k, traj.derivative(k / RATE_HZ, 0) + 0.03 * np.sin(k / 10), "ACTIVE")
    first = node.controller
    d_frozen = first.delay_estimate_s
    assert d_frozen > 0.01  # it adapted away from D̂0 = 0, so the test can tell the two apart
    q_h = traj.derivative(0.31, 0) + 0.02
    for k in range(hold, rearm):
        tick(k, q_h, "HOLD")
    assert node.controller is first and first.delay_estimate_s == d_frozen
    assert node.stats.reentry_times_s == [] and len(drain(commands)) == hold
    tick(rearm, q_h, "HOLD")  # the state of the re-arm's instant still says HOLD: the status wins
    new = node.controller
    assert new is not first and type(new) is type(first)
    assert isinstance(new, DelayAdaptiveController) == (controller == "adaptive")
    assert new.config.initial_estimate_s == d_frozen
    assert new.config.mode == config.controller.mode
    np.testing.assert_array_equal(new.history.initial_u, gravity_hold(arm, q_h))
    ref = node.reference
    assert isinstance(ref, ReentryReference) and new.trajectory is ref
    np.testing.assert_array_equal(ref.q_hold_rad, q_h)
    assert ref.blend_start_s == rearm / RATE_HZ + d_frozen and ref.reference is traj
    assert node.stats.reentry_times_s == [rearm / RATE_HZ]
    rep = node.report()
    assert rep["reentries"] == 1 and rep["reentry_times_s"] == [rearm / RATE_HZ]
    assert rep["hold_ticks"] == rearm - hold
    (cmd,) = drain(commands)
    assert cmd.seq == hold  # no gap: the skipped ticks sent nothing
    # the reference's own lead-in: the first command holds the pose the prediction finds
    np.testing.assert_allclose(cmd.tau, gravity_hold(arm, q_h), atol=1e-6)
    np.testing.assert_array_equal(node.recorder.trace().q_ref[-1], q_h)
    for k in range(rearm + 1, rearm + 5):  # later ticks keep the new controller
        tick(k, q_h, "ACTIVE")
    assert node.controller is new and node.stats.reentry_times_s == [rearm / RATE_HZ]


# --- (c) closed loop: paper-under held at mid-motion, re-armed 1 s later -------------------------

HOLD_TICK, REARM_TICK = 150, 250  # t = 1.5 s (mid-segment, moving) and 2.5 s
RUN_S = 10.0  # the re-entry ends at 2.5 s + D̂ + T (T ≈ 6.1 s here, s0 being 0.85 rad from the
#: farthest waypoint left): the run sees its end; the run without re-entry breaks a bound soon
#: after the re-arm and is cut short
RUN_OFF_S = 5.0
TORQUE_MARGIN = 1.2


def hold_and_rearm(node: PlantNode) -> None:
    """As ``teleop plant hold`` and ``rearm`` would, served between the plant's ticks."""
    op = {HOLD_TICK: "hold", REARM_TICK: "rearm"}.get(node.tick)
    if op is not None:
        node.control(encode(PlantControl(seq=node.tick, t_s=0.0, wall_s=0.0, op=op)))
        node.publish_status_if_mode_changed()


def peaks_after_rearm(arm, result) -> tuple[float, float]:
    """max |τ_applied| and max_i |q̇_i| / v_i from the re-arm on."""
    tr = result.trace
    after = tr.t_s >= REARM_TICK / RATE_HZ
    tau = float(np.max(np.abs(tr.tau_applied[after])))
    speed = float(np.max(np.abs(tr.qd[after]) / arm.velocity_limit_rad_s))
    return tau, speed


def test_a_rearm_mid_motion_stays_within_the_nominal_torque_and_the_speed_limits(arm, paper_run):
    nominal = paper_run("paper-under")
    bound = TORQUE_MARGIN * float(np.max(np.abs(nominal.trace.tau_applied)))
    paper = preset("paper-under")[0]
    runs = {
        reenter: run(arm, dataclasses.replace(paper, duration_s=RUN_S if reenter else RUN_OFF_S),
                     pick_and_place(), between_ticks=hold_and_rearm, reenter=reenter)
        for reenter in (True, False)
    }  # fmt: skip
    peaks = {reenter: peaks_after_rearm(arm, r) for reenter, r in runs.items()}
    for reenter, (tau, speed) in peaks.items():
        print(f"\nre-entry {'on ' if reenter else 'off'}: after the re-arm max|τ| = {tau:.1f} "
              f"N·m (bound {bound:.1f} = {TORQUE_MARGIN} × nominal), max |q̇_i|/v_i = "
              f"{speed:.3f}")  # fmt: skip
    good = runs[True]
    ops, plant = good.reports["operator"], good.reports["plant"]
    assert plant["mode"] == "ACTIVE" and plant["held"] > 0  # it held, and was re-armed
    assert ops["hold_ticks"] == REARM_TICK - HOLD_TICK
    assert ops["reentries"] == 1 and ops["reentry_times_s"] == [REARM_TICK / RATE_HZ]
    tau, speed = peaks[True]
    assert tau <= bound and speed <= 1.0
    # ... and back on the reference: after the blend the trace's q_ref is the run's reference
    tr, ref = good.trace, good.trajectory
    i = int(np.searchsorted(tr.t_s, REARM_TICK / RATE_HZ))
    t_b = tr.t_s[i] + tr.delay_estimate_s[i]  # the lead-in: the frozen D̂
    T = blend_duration_s(ref, tr.q[i], t_b, arm.velocity_limit_rad_s,
                         OperatorLoopConfig().go_to_start_s)  # fmt: skip
    np.testing.assert_array_equal(tr.q_ref[i : i + 5], [tr.q[i]] * 5)  # the lead-in holds q_h
    late = tr.t_s >= t_b + T
    assert late.sum() > 20
    np.testing.assert_array_equal(tr.q_ref[late], [ref.derivative(t, 0) for t in tr.t_s[late]])
    assert np.max(np.abs(tr.q[-1] - ref.derivative(tr.t_s[-1], 0))) < 0.01
    # without re-entry the same run breaks a bound (the test can fail)
    tau_off, speed_off = peaks[False]
    assert tau_off > bound or speed_off > 1.0
    assert runs[False].reports["operator"]["reentries"] == 0


def test_a_restarted_plant_is_told_from_a_late_or_replayed_state():
    from teleop.loop.operator import plant_restarted
    from teleop.messages import JointState

    def st(seq, t, mode, last):
        z = np.zeros(7)
        return JointState(seq=seq, t_s=t, wall_s=0.0, q=z, qd=z, tau_applied=z, mode=mode,
                          last_cmd_seq=last)  # fmt: skip

    held = st(900, 9.0, "ACTIVE", 850)
    assert plant_restarted(held, st(0, 0.0, "INIT", -1))  # a new plant
    assert not plant_restarted(held, st(899, 8.99, "ACTIVE", 849))  # a late state
    assert not plant_restarted(held, st(5, 9.5, "INIT", -1))  # later on the same clock
    assert not plant_restarted(held, st(2, 0.02, "HOLD", -1))  # not INIT
