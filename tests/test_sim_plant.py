"""Plant (teleop.sim.plant) and its gate: every command's fate, the watchdog, re-arm, HOLD.

Pure and fast: simulated time, payloads built by hand (tests/raw_commands.py).
"""

from __future__ import annotations

import numpy as np
import pytest
from raw_commands import broken, command, tau_with

from teleop.control.integrate import rk4_step
from teleop.sim.gate import COUNTERS, GateConfig
from teleop.sim.plant import Arrival, Plant
from teleop.trajectory import pick_and_place

Q0 = pick_and_place().derivative(0.0, 0)
WALL0 = 1.7e9  # a Unix time, for the realtime (wall_s) stamp


def fates_of(core: Plant) -> list[tuple[str, int | None]]:
    return [(fate, seq) for _, fate, seq in core.fates]


def make_core(arm, **gate) -> Plant:
    core = Plant(arm, Q0, gate=GateConfig(**gate))
    core.record_fates = True
    return core


def at(t_s: float, payload: bytes) -> Arrival:
    """An arrival at plant time ``t_s``, aged on the same clock (simulated modes)."""
    return Arrival(t_s, payload, t_s)


def offer(core: Plant, *payloads: bytes) -> None:
    """Deliver payloads now (plant time = aging time)."""
    core.run_until(core.t_s, [Arrival(core.t_s, p, core.t_s) for p in payloads])


def assert_accounting(core: Plant) -> None:
    c = core.gate.state.counters
    fates = ("applied", "stale", "out_of_order", "invalid", "held", "future")
    assert c["received"] == sum(c[name] for name in fates)


# --- fates -------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", list(broken(0.0)))
def test_every_broken_payload_is_invalid_and_changes_nothing(arm, name):
    core = make_core(arm)
    offer(core, command(0, 0.0, tau_with(0, 1.0)))
    offer(core, broken(0.0)[name])
    assert fates_of(core)[-1] == ("invalid", None)
    assert core.gate.state.counters["invalid"] == 1
    assert core.gate.state.last_applied_seq == 0
    np.testing.assert_array_equal(core.command_tau, tau_with(0, 1.0))  # the last valid one
    assert_accounting(core)


def test_duplicates_are_out_of_order(arm):
    core = make_core(arm)
    offer(core, command(0, 0.0), command(0, 0.0), command(1, 0.0), command(1, 0.0))
    assert fates_of(core) == [
        ("applied", 0), ("out_of_order", 0), ("applied", 1), ("out_of_order", 1)
    ]  # fmt: skip


def test_reordered_1_4_2_3_applies_only_1_and_4(arm):
    """libfranka's test: ids 1, 4, 2, 3 arrive; only 1 and 4 are applied."""
    core = make_core(arm)
    taus = {s: tau_with(1, float(s)) for s in (1, 2, 3, 4)}
    offer(core, *(command(s, 0.0, taus[s]) for s in (1, 4, 2, 3)))
    assert fates_of(core) == [
        ("applied", 1), ("applied", 4), ("out_of_order", 2), ("out_of_order", 3)
    ]  # fmt: skip
    np.testing.assert_array_equal(core.command_tau, taus[4])
    assert core.gate.state.last_applied_seq == 4


@pytest.mark.parametrize("stamp", ["t_s", "wall_s"])
def test_stale_by_age(arm, stamp):
    core = make_core(arm, max_age_s=0.5, stamp=stamp)
    base = WALL0 if stamp == "wall_s" else 0.0
    core.run_until(1.0)
    now = base + 1.0
    old = dict(t_s=0.4, wall_s=WALL0 + 0.4) if stamp == "wall_s" else dict(t_s=0.4)
    edge = dict(t_s=0.5, wall_s=WALL0 + 0.5) if stamp == "wall_s" else dict(t_s=0.5)
    core.run_until(
        1.0, [Arrival(1.0, command(0, **old), now), Arrival(1.0, command(1, **edge), now)]
    )
    assert fates_of(core) == [("stale", 0), ("applied", 1)]  # age 0.6 > 0.5; age 0.5 is not


def test_held_in_hold(arm):
    core = make_core(arm)
    offer(core, command(0, 0.0))
    core.request_hold("test")
    offer(core, command(1, 0.0), command(2, 0.0))
    assert fates_of(core) == [("applied", 0), ("held", 1), ("held", 2)]
    assert core.gate.mode == "HOLD"
    assert_accounting(core)


def test_clamped_to_effort_limits_and_counted_as_applied(arm):
    core = make_core(arm)
    tau = np.array([100.0, -80.0, 10.0, 0.0, 20.0, -999.0, 1.0])
    offer(core, command(0, 0.0, tau))
    assert fates_of(core) == [("clamped", 0)]
    c = core.gate.state.counters
    assert (c["applied"], c["clamped"]) == (1, 1)
    np.testing.assert_array_equal(core.command_tau, [50.0, -50.0, 10.0, 0.0, 15.0, -15.0, 1.0])
    core.run_until(0.001)
    np.testing.assert_array_equal(core.tau_applied, core.command_tau)


def test_accounting_invariant_over_a_seeded_mix(arm):
    rng = np.random.default_rng(7)
    core = make_core(arm, max_age_s=0.05, max_gap_s=0.03)
    bad = list(broken(0.0).values())
    seq = 0
    for k in range(400):
        t = k * 0.002
        payloads = []
        for _ in range(rng.integers(0, 4)):
            r = rng.random()
            if r < 0.2:
                payloads.append(bad[rng.integers(len(bad))])
            elif r < 0.35:
                payloads.append(command(int(rng.integers(0, seq + 1)), t))  # duplicate / old
            elif r < 0.5:
                payloads.append(command(seq + 1, max(t - 0.1, 0.0)))  # stale
                seq += 1
            elif r < 0.55:
                payloads.append(command(seq + 1, t + 0.1))  # stamped ahead
                seq += 1
            elif r < 0.6:
                payloads.append(command(seq + 5000, t))  # a seq jump past max_seq_jump
            else:
                seq += 1
                payloads.append(command(seq, t, rng.normal(scale=60.0, size=7)))
        r = rng.random()
        if r < 0.03:
            core.request_hold("test")
        elif r < 0.06:
            core.rearm()
        core.run_until(t + 0.002, [Arrival(t, p, t) for p in payloads])
        assert_accounting(core)
    c = core.gate.state.counters
    assert all(c[name] > 0 for name in COUNTERS), c  # the mix exercised every fate
    assert len(core.fates) == c["received"]


# --- watchdog and re-arm -----------------------------------------------------------------------


@pytest.mark.parametrize("stamp", ["t_s", "wall_s"])
def test_watchdog_latches_after_max_gap_and_not_before(arm, stamp):
    """On the plant clock, also when commands are aged by wall time (realtime)."""
    core = make_core(arm, max_gap_s=0.2, stamp=stamp)
    base = WALL0 if stamp == "wall_s" else 0.0
    core.run_until(0.2)
    assert core.gate.mode == "INIT"  # no command yet: the watchdog is not armed
    core.run_until(0.5, [Arrival(0.3, command(0, 0.3, wall_s=base + 0.3), base + 0.3)])
    assert core.gate.mode == "ACTIVE"
    assert core.gate.state.last_valid_s == 0.3  # on the plant clock, not the wall clock
    core.run_until(0.5005)  # a gap of exactly max_gap (at 0.5) was allowed; 0.2005 s is not
    assert core.gate.mode == "HOLD"
    assert core.gate.state.hold_reason.startswith("watchdog")
    np.testing.assert_array_equal(core.latched_q, core.x[:7])  # latched at that instant


def test_late_packets_never_leave_hold_and_rearm_goes_to_init(arm):
    core = make_core(arm)
    offer(core, command(0, 0.0), command(1, 0.0))
    core.run_until(0.5)
    assert core.gate.mode == "HOLD"
    core.run_until(0.6, [Arrival(0.55, command(2, 0.55), 0.55)])  # newer seq, but held
    assert core.gate.mode == "HOLD"
    assert fates_of(core)[-1] == ("held", 2)
    assert core.rearm() is True
    assert core.gate.mode == "INIT"
    assert core.gate.state.last_applied_seq == -1
    assert core.rearm() is False  # not in HOLD any more
    # a restarted sender counts from 0 again
    core.run_until(0.7, [Arrival(0.65, command(0, 0.65, tau_with(3, 2.0)), 0.65)])
    assert core.gate.mode == "ACTIVE"
    assert fates_of(core)[-1] == ("applied", 0)
    np.testing.assert_array_equal(core.command_tau, tau_with(3, 2.0))


def test_init_holds_the_initial_pose_at_rest(arm):
    core = make_core(arm)
    core.run_until(1.0)
    np.testing.assert_allclose(core.x[:7], Q0, atol=1e-9)
    np.testing.assert_allclose(core.x[7:], 0.0, atol=1e-9)


def _track_then_stop(arm, last_cmd_s: float, after_s: float = 1.5):
    """Computed-torque tracking of the pick-and-place at 100 Hz; the last command at last_cmd.

    Returns (time of latching, speed at latching [rad/s], max |q - q_l| after latching [rad],
    final speed [rad/s]).
    """
    traj = pick_and_place()
    core = make_core(arm)
    rate, k = 100.0, 0
    t_latch = speed = None
    dev = 0.0
    k_last = round(last_cmd_s * rate)
    while k / rate < last_cmd_s + after_s:
        t = k / rate
        arrivals = []
        if k <= k_last:
            q, v = core.x[:7], core.x[7:]
            qr, vr, ar = (traj.derivative(t, i) for i in range(3))
            tau = arm.mass_matrix(q) @ (ar + 100.0 * (qr - q) + 20.0 * (vr - v))
            tau = tau + arm.nonlinear_effects(q, v)
            arrivals = [Arrival(t, command(k, t, tau), t)]
        core.run_until((k + 1) / rate, arrivals)
        if core.gate.mode == "HOLD":
            if t_latch is None:
                t_latch, speed = core.t_s, float(np.abs(core.x[7:]).max())
            dev = max(dev, float(np.abs(core.x[:7] - core.latched_q).max()))
        k += 1
    return t_latch, speed, dev, float(np.abs(core.x[7:]).max())


@pytest.mark.parametrize("last_cmd_s", [2.9, 4.1])  # the worst deviation, the fastest latch
def test_hold_stops_the_arm_within_5_centiradians_of_the_latched_pose(arm, last_cmd_s):
    """Acceptance: commands stop mid-motion → HOLD within max_gap → |q − q_l| ≤ 0.05 rad.

    With the last command every 0.1 s over the whole trajectory the worst case is 0.032 rad
    (last command at 2.9 s, 1.03 rad/s at latching); after 4.1 s the arm latches at the highest
    speed, 1.26 rad/s (the held last command keeps accelerating it during the gap).
    """
    t_latch, speed, dev, final_speed = _track_then_stop(arm, last_cmd_s)
    assert last_cmd_s + 0.2 - 1e-9 <= t_latch <= last_cmd_s + 0.2 + 0.01  # max_gap (+ a tick)
    assert speed > 1.0  # it really was moving
    assert dev < 0.05
    assert final_speed < 1e-3  # and it came to rest


# --- timing of arrivals ------------------------------------------------------------------------


def test_arrivals_apply_at_their_exact_instant(arm):
    """The zero-order hold of a command starts at its arrival: the step is split there."""
    tau1, tau2 = tau_with(1, 5.0), tau_with(0, -8.0)
    core = make_core(arm)
    core.run_until(0.02, [at(0.0, command(0, 0.0, tau1)), at(0.0123, command(1, 0.0123, tau2))])

    f, x = core.dynamics, np.concatenate((Q0, np.zeros(7)))
    for _ in range(12):  # [0, 0.012) under tau1 on the 1-ms grid
        x = rk4_step(f, x, tau1, 0.001)
    x = rk4_step(f, x, tau1, 0.0123 - 0.012)
    x = rk4_step(f, x, tau2, 0.013 - 0.0123)
    for i in range(13, 20):
        x = rk4_step(f, x, tau2, (i + 1) / 1000 - i / 1000)
    np.testing.assert_allclose(core.x, x, rtol=0, atol=1e-15)

    late = make_core(arm)  # the same command one grid point later gives another state
    late.run_until(0.02, [at(0.0, command(0, 0.0, tau1)), at(0.013, command(1, 0.013, tau2))])
    assert np.abs(late.x - core.x).max() > 1e-9


def test_delivering_in_one_call_or_at_the_instant_is_the_same(arm):
    a, b = make_core(arm), make_core(arm)
    arrivals = [at(0.0, command(0, 0.0, tau_with(2, 3.0))), at(0.0047, command(1, 0.0047))]
    a.run_until(0.01, arrivals)
    b.run_until(0.0047, arrivals[:1])
    b.run_until(0.01, arrivals[1:])
    np.testing.assert_array_equal(a.x, b.x)
