"""The operator's loop (teleop/loop/operator.py) on the in-memory bus, driven by hand.

A test plays the link: it publishes StateBatch messages on ``state/lockstep`` (and PlantStatus on
``status/plant``) and reads what the :class:`OperatorNode` publishes on ``cmd/raw``. The realtime
driver (``run_realtime``) runs on a scripted inbox that advances a simulated clock.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable

import msgpack
import numpy as np
import pytest

from teleop.clock import ClockMode, SimClock
from teleop.control.controller import DelayAdaptiveController
from teleop.errors import ConfigError
from teleop.experiment.reference import run_duration_s
from teleop.host import ThreadUsage, thread_usage
from teleop.loop.operator import OperatorLoopConfig, OperatorNode
from teleop.messages import (
    ControllerTelemetry,
    JointState,
    Keys,
    NoCommand,
    PlantStatus,
    StateBatch,
    TorqueCommand,
    decode,
    encode,
)
from teleop.trajectory import pick_and_place
from teleop.transport.base import Sample
from teleop.transport.memory import MemoryBus

KEYS = Keys("test/operator")
RATE_HZ = 100.0  # the default controller rate
Q0 = pick_and_place().derivative(0.0, 0)


class Bench:
    """An OperatorNode on a MemoryBus, with inboxes for what it publishes."""

    def __init__(self, arm, trajectory, config: OperatorLoopConfig) -> None:
        self.clock = SimClock()
        self.bus = MemoryBus(self.clock)
        self.node = OperatorNode(arm, trajectory, config, KEYS, self.bus, self.clock)
        self.inbox = self.bus.subscribe([KEYS.state_lockstep, KEYS.plant_status])
        self.commands = self.bus.subscribe([KEYS.command_raw])
        self.no_commands: list[NoCommand] = []
        self.telemetry = self.bus.subscribe([KEYS.controller_telemetry])

    def batch(self, k: int, states: tuple[bytes, ...] = (), t_s: float | None = None) -> None:
        """Publish the StateBatch of tick k and let the node handle what its inbox holds."""
        t = k / RATE_HZ if t_s is None else t_s
        self.clock.advance_to(t)
        self.bus.publish(
            KEYS.state_lockstep, encode(StateBatch(seq=k, t_s=t, wall_s=t, states=states))
        )
        self.deliver()

    def status(self, mode: str, reason: str = "") -> None:
        status = PlantStatus(seq=0, t_s=self.clock.now_s(), wall_s=0.0, mode=mode,
                             hold_reason=reason, received=0, applied=0, stale=0, out_of_order=0,
                             invalid=0, held=0, future=0, clamped=0,
                             last_applied_seq=-1)  # fmt: skip
        self.bus.publish(KEYS.plant_status, encode(status))
        self.deliver()

    def deliver(self) -> None:
        while (sample := self.inbox.get_nowait()) is not None:
            self.node.on_sample(sample)

    def new_commands(self) -> list[TorqueCommand]:
        """The TorqueCommands published since the last call (NoCommands counted apart)."""
        out = []
        while (s := self.commands.get_nowait()) is not None:
            msg = decode(s.payload)
            if isinstance(msg, NoCommand):
                self.no_commands.append(msg)
            else:
                out.append(decode(s.payload, expected=TorqueCommand))
        return out

    def new_telemetry(self) -> list[ControllerTelemetry]:
        out = []
        while (s := self.telemetry.get_nowait()) is not None:
            out.append(decode(s.payload, expected=ControllerTelemetry))
        return out


def joint_state(seq: int, q, qd=None, tau=None, mode: str = "ACTIVE") -> bytes:
    qd = np.zeros(7) if qd is None else qd
    tau = np.zeros(7) if tau is None else tau
    return encode(JointState(seq=seq, t_s=seq / RATE_HZ, wall_s=0.0, q=np.asarray(q, float),
                             qd=qd, tau_applied=tau, mode=mode, last_cmd_seq=-1))  # fmt: skip


def with_nan_q(payload: bytes, seq: int) -> bytes:
    """The JointState payload with a newer seq and a NaN in q: on the wire, but invalid."""
    body = msgpack.unpackb(payload, raw=False)
    q = np.frombuffer(body["q"], "<f8").copy()
    q[3] = np.nan
    body.update(seq=seq, q=q.tobytes())
    return msgpack.packb(body, use_bin_type=True)


def small_bench(arm, duration_s: float = 1.0) -> Bench:
    config = OperatorLoopConfig(duration_s=duration_s, clock=ClockMode.LOCKSTEP)
    return Bench(arm, pick_and_place(), config)


# --- (a) replaying a recorded run ---------------------------------------------------------------


@pytest.mark.slow
@pytest.mark.parametrize("name", ["paper-under", "paper-over"])
def test_replayed_states_reproduce_the_in_process_commands_bit_for_bit(arm, paper_run, name):
    """The states an in-process run's operator used, fed back as StateBatches, give its commands.

    The operator's state at each tick is rebuilt from the run's trace (q, qd, tau_applied) and
    the seq the operator's report lists; a state enters the batch of the first tick that used it.
    """
    run = paper_run(name)
    tr, rep = run.trace, run.reports["operator"]
    rate = run.scenario.controller.rate_hz
    assert rate == RATE_HZ
    duration_s = run_duration_s(run.scenario, run.trajectory)  # as the in-process run
    config = OperatorLoopConfig(run.scenario.controller, duration_s, ClockMode.LOCKSTEP)
    bench = Bench(arm, run.trajectory, config)
    k0 = int(round(tr.t_s[0] * rate))  # ticks before the first state got no command
    assert bench.node.n_ticks == k0 + len(tr)
    for k in range(k0):
        bench.batch(k)
    assert bench.new_commands() == [] and bench.node.stats.ticks == 0
    seen: set[int] = set()
    for i, s in enumerate(rep["state_seq"]):
        states = ()
        if s not in seen:
            seen.add(s)
            states = (joint_state(s, tr.q[i], tr.qd[i], tr.tau_applied[i]),)
        bench.batch(k0 + i, states, t_s=float(tr.t_s[i]))
    node = bench.node
    assert node.done and node.end_reason == "duration"
    assert node.stats.ticks == len(tr) and node.stats.invalid_states == 0
    assert node.stats.out_of_order_states == 0

    cmds = bench.new_commands()
    assert len(cmds) == len(tr)
    limit = arm.effort_limit_Nm
    for i, c in enumerate(cmds):
        assert (c.seq, c.state_seq) == (rep["command_seq"][i], rep["state_seq"][i]), i
        assert c.t_s == tr.t_s[i], i
        assert np.array_equal(c.tau, np.clip(tr.tau_cmd[i], -limit, limit)), i
    got = node.recorder.trace()
    for field in ("t_s", "q", "qd", "q_ref", "tau_cmd", "delay_estimate_s"):
        np.testing.assert_array_equal(getattr(got, field), getattr(tr, field), err_msg=field)
    tele = bench.new_telemetry()
    assert len(tele) == len(tr)
    np.testing.assert_array_equal([m.delay_estimate_s for m in tele], tr.delay_estimate_s)
    assert node.report()["state_seq"] == rep["state_seq"]


# --- (b) ticks before and after the first state -------------------------------------------------


def test_no_command_before_the_first_state_then_one_per_batch_from_the_newest_held(arm):
    b = small_bench(arm)
    b.batch(0)
    b.batch(1)
    assert b.new_commands() == [] and b.new_telemetry() == []
    assert b.node.stats.ticks == 0 and b.node.controller is None

    b.batch(2, (joint_state(0, Q0),))
    b.batch(3)  # empty: a delayed or lost state; the node ticks on the one it holds
    b.batch(4)
    q1 = Q0 + 0.01
    b.batch(5, (joint_state(1, Q0 + 0.005), joint_state(2, q1)))  # two arrive: the newest counts
    cmds = b.new_commands()
    assert [c.seq for c in cmds] == [0, 1, 2, 3]
    assert [c.state_seq for c in cmds] == [0, 0, 0, 2]
    assert [c.t_s for c in cmds] == [k / RATE_HZ for k in (2, 3, 4, 5)]  # stamped at the tick
    assert all(np.all(np.isfinite(c.tau)) for c in cmds)
    assert len(b.new_telemetry()) == 4 and b.node.stats.ticks == 4
    np.testing.assert_array_equal(b.node.recorder.trace().q[-1], q1)
    assert b.node.stats.out_of_order_states == 0 and not b.node.done


def test_the_run_ends_at_its_last_tick(arm):
    b = small_bench(arm, duration_s=0.05)  # ticks 0..5
    assert b.node.n_ticks == 6
    b.batch(0, (joint_state(0, Q0),))
    for k in range(1, 5):
        b.batch(k)
    assert not b.node.done
    b.batch(5)
    assert b.node.done and b.node.end_reason == "duration"
    b.batch(6)  # after the end nothing more is answered
    assert len(b.new_commands()) == 6


# --- (c) older and invalid states ---------------------------------------------------------------


def test_older_and_invalid_states_are_counted_and_never_used(arm):
    b = small_bench(arm)
    q5 = Q0 + 0.02
    held = joint_state(5, q5)
    b.batch(0, (held,))
    older = joint_state(3, Q0 - 0.1)  # a late state from before the one held
    same = joint_state(5, Q0 - 0.2)  # a duplicate seq
    invalid = (
        b"\x00\xffnot msgpack",
        joint_state(9, Q0)[:-3],  # truncated
        with_nan_q(joint_state(9, Q0 - 0.3), seq=9),  # newer, but NaN
        encode(TorqueCommand(seq=10, t_s=0.0, wall_s=0.0, tau=np.zeros(7), state_seq=-1)),
    )
    b.batch(1, (older, *invalid, same))
    stats = b.node.stats
    assert (stats.out_of_order_states, stats.invalid_states) == (2, len(invalid))
    assert b.node.state.seq == 5
    cmds = b.new_commands()
    assert [c.state_seq for c in cmds] == [5, 5]
    np.testing.assert_array_equal(b.node.recorder.trace().q, [q5, q5])
    # the next newer valid state is taken again
    b.batch(2, (joint_state(6, Q0),))
    assert b.new_commands()[-1].state_seq == 6
    assert (stats.out_of_order_states, stats.invalid_states) == (2, len(invalid))


def test_invalid_states_before_the_first_valid_one_get_no_command(arm):
    b = small_bench(arm)
    b.batch(0, (b"\x00garbage", with_nan_q(joint_state(0, Q0), seq=0)))
    assert b.new_commands() == [] and b.node.stats.invalid_states == 2 and b.node.state is None


# --- (d) the plant stopping ends the run --------------------------------------------------------


def test_a_stopped_plant_ends_the_run_other_statuses_do_not(arm):
    b = small_bench(arm)
    b.batch(0, (joint_state(0, Q0),))
    b.status("HOLD", "watchdog: no valid command for 0.2 s")
    b.status("ACTIVE")
    b.batch(1)
    assert not b.node.done and len(b.new_commands()) == 2
    b.status("STOPPED", "SIGTERM")
    assert b.node.done and "stopped" in b.node.end_reason and "SIGTERM" in b.node.end_reason
    b.batch(2, (joint_state(1, Q0),))
    assert b.new_commands() == [] and b.node.stats.ticks == 2
    assert b.node.report()["end_reason"] == b.node.end_reason


# --- (e) the plant holding: no commands, D̂ frozen -----------------------------------------------


def wobble(k: int) -> np.ndarray:
    """A measured pose off the model's prediction, so that the adaptive D̂ moves."""
    return Q0 + 0.05 * np.sin(k / 10)


def feed(bench: Bench, k: int, states: tuple[bytes, ...], clock: ClockMode) -> None:
    """Tick k with these states: a StateBatch (lockstep), or by hand as ``run_realtime`` ticks."""
    if clock is ClockMode.LOCKSTEP:
        bench.batch(k, states)
        return
    bench.clock.advance_to(k / RATE_HZ)
    for payload in states:
        bench.node.absorb(payload)
    if bench.node.state is not None:
        bench.node.tick(k / RATE_HZ, sent_at_s=k / RATE_HZ)


@pytest.mark.parametrize("clock", [ClockMode.REALTIME, ClockMode.LOCKSTEP])
@pytest.mark.parametrize("source", ["status", "state"])
def test_while_the_plant_holds_the_delay_estimate_stays(arm, source, clock):
    """The same states to two operators; one learns the plant holds for ticks 20..59 (from a
    PlantStatus, its states delayed; or from the states' mode), then is re-armed (INIT). The
    other never holds: its D̂ moves on. The one that holds sends no command meanwhile (only
    telemetry); in lockstep it answers each tick with a NoCommand (the protocol's one answer per
    tick)."""
    config = OperatorLoopConfig(duration_s=2.0, clock=clock)
    held, twin = Bench(arm, pick_and_place(), config), Bench(arm, pick_and_place(), config)
    hold, rearm, n = 20, 60, 100
    d_held, d_twin = [], []
    for k in range(n):
        mode = "HOLD" if hold <= k < rearm else "ACTIVE"
        feed(twin, k, (joint_state(k, wobble(k)),), clock)
        if source == "status" and k in (hold, rearm):
            held.clock.advance_to(k / RATE_HZ)
            held.status(mode if k == hold else "INIT")
        if source == "state":
            feed(held, k, (joint_state(k, wobble(k), mode=mode),), clock)
        else:  # the states of the hold are late (the status comes straight from the plant)
            feed(held, k, (joint_state(k, wobble(k)),) if mode == "ACTIVE" else (), clock)
        d_held.append(held.node.controller.delay_estimate_s)
        d_twin.append(twin.node.controller.delay_estimate_s)
        if k == hold - 1:
            assert d_held == d_twin  # the same run until the plant holds
            assert len(held.new_commands()) == len(held.new_telemetry()) == hold
    node = held.node
    assert not node.plant_holds and node.stats.hold_ticks == rearm - hold
    assert node.report()["hold_ticks"] == rearm - hold
    assert set(d_held[hold - 1 : rearm]) == {d_held[hold - 1]}  # frozen through the hold
    assert abs(d_twin[rearm - 1] - d_twin[hold - 1]) > 0.1  # ... while the twin's moved on
    assert d_held[-1] != d_held[rearm - 1]  # and it adapts again after the re-arm
    assert len(node.stats.reentry_times_s) == 1
    assert node.stats.least_age_resets_s == [0.0]  # a re-entry keeps the least state age
    cmds, tele = held.new_commands(), held.new_telemetry()
    # no command, no trace row while held; in lockstep a NoCommand answers each of those ticks
    ticked = list(range(rearm, n))
    assert node.stats.ticks == n - (rearm - hold)
    assert all(not m.tau_cmd.any() for m in tele[: rearm - hold])  # nothing commanded
    idle = held.no_commands
    if clock is ClockMode.REALTIME:
        assert idle == []
    else:
        assert [m.seq for m in idle] == list(range(rearm - hold))
        assert [m.t_s for m in idle] == [k / RATE_HZ for k in range(hold, rearm)]
    assert [c.seq for c in cmds] == list(range(hold, hold + len(ticked)))  # no gap in seq
    assert [c.t_s for c in cmds] == [k / RATE_HZ for k in ticked]
    assert len(node.recorder.trace().t_s) == node.stats.ticks
    # telemetry on every tick, its own seq without a gap, D̂ frozen while held
    assert [m.seq for m in tele] == list(range(hold, n))
    assert [m.t_s for m in tele] == [k / RATE_HZ for k in range(hold, n)]
    assert [m.delay_estimate_s for m in tele[: rearm - hold]] == d_held[hold:rearm]
    assert twin.node.stats.hold_ticks == 0 and len(twin.new_commands()) == n


def test_a_late_state_from_before_a_rearm_does_not_bring_the_hold_back(arm):
    b = small_bench(arm)
    b.batch(0, (joint_state(0, Q0),))
    b.clock.advance_to(0.05)
    b.status("HOLD", "hold requested on plant/control")
    b.batch(5)
    assert b.node.plant_holds and b.node.stats.hold_ticks == 1
    b.clock.advance_to(0.08)
    b.status("INIT")
    b.batch(8, (joint_state(7, Q0, mode="HOLD"),))  # stamped 0.07 s, before the re-arm
    assert not b.node.plant_holds and b.node.stats.hold_ticks == 1
    assert [c.state_seq for c in b.new_commands()] == [0, 7]
    assert [m.t_s for m in b.no_commands] == [0.05]  # lockstep answers tick 5, with no command


def test_compute_without_adapting_keeps_the_estimate_and_the_default_is_the_paper_law(arm):
    from teleop.control.controller import ControllerConfig, DelayAdaptiveController, gravity_hold

    def controller() -> DelayAdaptiveController:
        return DelayAdaptiveController(
            arm, pick_and_place(), ControllerConfig(), gravity_hold(arm, Q0)
        )

    a, b, c = controller(), controller(), controller()
    d_frozen = c.delay_estimate_s
    for k in range(60):
        t, x = k / RATE_HZ, np.concatenate((wobble(k), np.zeros(7)))
        out_a = a.step(t, x)
        out_b = b.compute(t, x, adapt=True)
        b.commit(t, out_b.tau_sent)
        frozen = k >= 30
        out_c = c.compute(t, x, adapt=not frozen)
        c.commit(t, out_c.tau_sent)
        assert np.array_equal(out_a.tau_sent, out_b.tau_sent)  # adapt=True is step's compute
        assert a.delay_estimate_s == b.delay_estimate_s
        if frozen:
            assert out_c.prediction_error == 0.0 and c.delay_estimate_s == d_frozen
            assert out_c.delay_estimate_s == d_frozen  # the horizon it predicted over
        else:
            d_frozen = c.delay_estimate_s
    assert a.delay_estimate_s != d_frozen


def test_an_overloaded_realtime_loop_freezes_the_delay_estimate(arm):
    """Realtime: a tick more than OVERLOAD_PERIODS after the last (a stall) does not adapt D̂,
    (counted); the next tick adapts again. A tick that only computed past its deadline does not
    freeze it. The twin keeps adapting."""
    from teleop.loop.operator import OVERLOAD_PERIODS

    config = OperatorLoopConfig(duration_s=3.0, clock=ClockMode.REALTIME)
    busy, twin = Bench(arm, pick_and_place(), config), Bench(arm, pick_and_place(), config)
    slow = iter([0.0, 0.02])  # busy's stopwatch: a 20-ms compute on its 61st tick, else 0 s
    busy.node.stopwatch = lambda: next(slow, 0.0) if busy.node.stats.ticks == 60 else 0.0
    gap = int(OVERLOAD_PERIODS) + 1  # ticks 41..43 skipped: the loop stalled for 3 periods
    d_busy, d_twin = {}, {}
    for k in range(120):
        state = (joint_state(k, wobble(k)),)
        feed(twin, k, state, ClockMode.REALTIME)
        d_twin[k] = twin.node.controller.delay_estimate_s
        if 40 < k <= 40 + gap:
            continue
        feed(busy, k, state, ClockMode.REALTIME)
        d_busy[k] = busy.node.controller.delay_estimate_s
    late = 40 + gap + 1  # the tick after the stall
    assert d_busy[late] == d_busy[40]  # frozen on the late tick
    assert len({d_busy[k] for k in range(late, late + 4)}) > 1  # adapting again after it
    after_slow = late + (60 - 41) + 1  # the tick after the 61st, the one that missed
    # a deadline miss alone does not freeze D̂ (a step can be 0 on some tick: look at four)
    assert len({d_busy[k] for k in range(after_slow - 1, after_slow + 3)}) > 1
    stats = busy.node.stats
    assert stats.overload_ticks == 1 and stats.deadline_misses == 1
    assert twin.node.stats.overload_ticks == 0
    assert busy.node.report()["overload_ticks"] == stats.overload_ticks


def two_reads_per_tick(values: list) -> Callable[[], object]:
    """A meter read as each tick starts and ends: ``values[i]`` = (at the start, at the end)."""
    it = iter(v for pair in values for v in pair)
    return lambda: next(it)


def test_a_missed_deadline_is_told_off_the_cpu_when_the_thread_did_not_compute_that_long(arm):
    """With the thread's usage measured, a tick over its 10-ms period counts as a miss either
    way; as off the CPU only if its own CPU time did not exceed the period, and as switched out
    too if it was preempted or blocked meanwhile. Every tick's CPU time is kept. Without the
    meter the split is not reported (None), the misses still are."""
    config = OperatorLoopConfig(duration_s=3.0, clock=ClockMode.REALTIME)
    walls = [0.001, 0.020, 0.020, 0.020, 0.020, 0.010, 0.0105]  # [s]: the last two at, just over
    owns = [0.001, 0.019, 0.002, 0.003, 0.004, 0.010, 0.0100]  # a period
    preempted = [0, 2, 0, 1, 0, 0, 0]  # involuntary context switches in each tick
    blocked = [3, 0, 0, 0, 2, 0, 0]  # voluntary ones
    measured, plain = Bench(arm, pick_and_place(), config), Bench(arm, pick_and_place(), config)
    wall_reads = [(0.0, w) for w in walls]  # from 0 each time: the spans exactly as given
    measured.node.stopwatch = two_reads_per_tick(wall_reads)
    measured.node.thread_meter = two_reads_per_tick(
        [(ThreadUsage(0.0, 7 * i, 5 * i), ThreadUsage(c, 7 * i + p, 5 * i + b))
         for i, (c, p, b) in enumerate(zip(owns, preempted, blocked, strict=True))]
    )  # fmt: skip
    plain.node.stopwatch = two_reads_per_tick(wall_reads)
    for k in range(len(walls)):
        for bench in (measured, plain):
            feed(bench, k, (joint_state(k, wobble(k)),), ClockMode.REALTIME)
    stats = measured.node.stats
    assert stats.deadline_misses == 5  # 20, 20, 20, 20 and 10.5 ms
    assert stats.deadline_misses_off_cpu == 4  # all but the one that computed 19 ms
    assert stats.deadline_misses_switched == 2  # preempted (3 ms), blocked (4 ms); not 19 ms
    assert stats.cpu_times_s == pytest.approx(owns)
    report = measured.node.report()
    assert report["deadline_misses_off_cpu"] == 4 and report["deadline_misses_switched"] == 2
    assert report["cpu_time_p50_ms"] == pytest.approx(4.0)
    assert plain.node.stats.deadline_misses == 5 and plain.node.stats.cpu_times_s == []
    assert plain.node.report()["deadline_misses_off_cpu"] is None
    assert plain.node.report()["deadline_misses_switched"] is None
    assert plain.node.report()["cpu_time_p50_ms"] is None


def test_the_thread_meter_reads_this_thread():
    """teleop.host.thread_usage: CPU time grows with work done here, not with a sleep, which is
    a voluntary switch."""
    assert thread_usage is not None  # Linux
    a = thread_usage()
    time.sleep(0.05)
    b = thread_usage()
    sum(i * i for i in range(1_000_000))
    c = thread_usage()
    assert b.since(a).cpu_s < 0.02 < c.since(b).cpu_s
    assert b.since(a).waits >= 1  # the sleep blocked
    assert 0 <= a.preemptions <= b.preemptions <= c.preemptions


class ScriptedInbox:
    """States arriving at given times: ``get`` advances the clock to the next arrival, or by
    its timeout if that comes first (as a blocking wait would), ``get_nowait`` hands over only
    what has arrived by now."""

    def __init__(self, clock: SimClock, arrivals: list[tuple]) -> None:
        """``arrivals``: (t, payload) of states, or (t, payload, key) of another key's."""
        self.clock, self.arrivals = clock, list(reversed(arrivals))

    def get(self, timeout_s: float | None) -> Sample | None:
        now = self.clock.now_s()
        if not self.arrivals or (timeout_s is not None and self.arrivals[-1][0] > now + timeout_s):
            if timeout_s is not None:
                self.clock.advance_to(now + timeout_s)
            return None
        t, payload, *key = self.arrivals.pop()
        self.clock.advance_to(max(t, now))
        return Sample(key[0] if key else KEYS.state, payload, t)

    def get_nowait(self) -> Sample | None:
        if self.arrivals and self.arrivals[-1][0] <= self.clock.now_s():
            t, payload, *key = self.arrivals.pop()
            return Sample(key[0] if key else KEYS.state, payload, t)
        return None


def realtime_bench(arm, duration_s: float) -> Bench:
    bench = Bench(
        arm, pick_and_place(), OperatorLoopConfig(duration_s=duration_s, clock=ClockMode.REALTIME)
    )
    bench.node.stopwatch = lambda: 0.0
    return bench


def test_the_realtime_loop_ticks_on_each_state_until_its_duration(arm):
    """Jittered 100-Hz states: one tick (and command) per state, each from that state, until
    the run's 1 s ends by the operator's clock (t = 0 at the first state); states queued together
    are counted skipped and the newest is used; the 20-ms gap before them gets one coast tick
    on the state held (COAST_PERIODS)."""
    from teleop.loop.operator import run_realtime

    bench = realtime_bench(arm, 1.0)
    rng = np.random.default_rng(5)
    arrivals = [(k / RATE_HZ + (rng.uniform(-0.002, 0.002) if k else 0.0), joint_state(k, Q0))
                for k in range(120)]  # fmt: skip
    arrivals[50] = (arrivals[51][0], arrivals[50][1])  # 50 and 51 arrive together
    run_realtime(bench.node, ScriptedInbox(bench.clock, arrivals))
    stats = bench.node.stats
    assert bench.node.end_reason == "duration"
    last = max(k for k, (t, _) in enumerate(arrivals) if t - arrivals[0][0] <= 1.0)
    assert stats.ticks == last + 1 and stats.skipped_states == 1  # 0..last but 50, and 49 again
    assert stats.coast_ticks == 1
    sent = bench.new_commands()
    assert [c.state_seq for c in sent] == [*range(50), 49, *range(51, last + 1)]


def test_the_realtime_loop_coasts_on_the_state_held_while_none_comes(arm):
    """The states stop for 100 ms: the loop ticks on the state held every 1.5 periods (a
    command each, D̂ not moving: no new measurement), then on each state again. When they stop
    for good it coasts for COAST_LIMIT_PERIODS only, then waits; with nothing at all for
    ``state_timeout_s`` but the plant's statuses, it stops with one line."""
    from teleop.errors import TeleopError
    from teleop.loop.operator import COAST_LIMIT_PERIODS, COAST_PERIODS, run_realtime

    bench = realtime_bench(arm, 1.0)
    arrivals = [(k / RATE_HZ, joint_state(k, wobble(k))) for k in range(120) if not 40 < k < 51]
    d_hat = []
    original = bench.node.tick

    def tick(t_s, sent_at_s):
        original(t_s, sent_at_s)
        d_hat.append((t_s, bench.node.controller.delay_estimate_s))

    bench.node.tick = tick
    run_realtime(bench.node, ScriptedInbox(bench.clock, arrivals))
    stats = bench.node.stats
    gap = [(t, d) for t, d in d_hat if 0.40 < t < 0.51]
    assert len(gap) == stats.coast_ticks == 7  # 0.415, 0.43, ..., 0.505; state 51 at 0.51
    np.testing.assert_allclose(np.diff([t for t, _ in gap]), COAST_PERIODS / RATE_HZ, atol=1e-9)
    assert len({d for _, d in gap}) == 1  # the state of tick 40, not a new measurement
    assert [c.state_seq for c in bench.new_commands()].count(40) == 8
    bench = realtime_bench(arm, 5.0)
    bench.node.config = OperatorLoopConfig(duration_s=5.0, clock=ClockMode.REALTIME,
                                           state_timeout_s=0.5)  # fmt: skip
    status = encode(PlantStatus(seq=0, t_s=0.0, wall_s=0.0, mode="ACTIVE", hold_reason="",
                                received=0, applied=0, stale=0, out_of_order=0, invalid=0,
                                held=0, future=0, clamped=0, last_applied_seq=-1))  # fmt: skip
    statuses = [(0.3 + 0.05 * i, status, KEYS.plant_status) for i in range(8)]  # to 0.65 s
    with pytest.raises(TeleopError, match="no joint state received for 0.5 s"):
        run_realtime(bench.node, ScriptedInbox(bench.clock, arrivals[:30] + statuses))
    # from the last state (0.29 s): the statuses (to 0.65 s) do not hold the timeout off
    assert bench.clock.now_s() == pytest.approx(0.29 + 0.5, abs=1e-6)
    limit = COAST_LIMIT_PERIODS / COAST_PERIODS  # coasts after the last state, at most
    assert limit - 1 <= bench.node.stats.coast_ticks <= limit + 1


@pytest.mark.parametrize(
    ("after", "limit", "coasts"),
    [(1.9, 20.0, 5), (1.5, 5.0, 3), (1.5, 4.0, 2), (1.5, 1.0, 0), (1.5, 0.0, 0)],
)
def test_the_coast_settings_set_when_and_how_long_the_loop_coasts(arm, after, limit, coasts):
    """The same 100-ms gap in the states as above (after state 40 at 0.40 s; state 51 at
    0.51 s): with ``coast_after_periods=1.9`` the loop coasts every 19 ms (0.419 ... 0.495 s),
    with ``coast_limit_periods`` 5, 4 or 1 only at coast ticks within 50, 40 or 10 ms of the
    last state (0.415, 0.43, 0.445 s; 0.415, 0.43 s; none), and with 0 never; each coast tick a
    command on state 40, none of them a stall."""
    from teleop.loop.operator import run_realtime

    bench = realtime_bench(arm, 1.0)
    bench.node.config = dataclasses.replace(bench.node.config, coast_after_periods=after,
                                            coast_limit_periods=limit)  # fmt: skip
    arrivals = [(k / RATE_HZ, joint_state(k, wobble(k))) for k in range(120) if not 40 < k < 51]
    run_realtime(bench.node, ScriptedInbox(bench.clock, arrivals))
    assert bench.node.stats.coast_ticks == coasts
    assert [c.state_seq for c in bench.new_commands()].count(40) == 1 + coasts
    assert bench.node.stats.overload_ticks <= 1  # the first tick after the gap, at most
    for bad in ({"coast_after_periods": 1.0}, {"coast_after_periods": 2.0},
                {"coast_limit_periods": -1.0}, {"coast_limit_periods": True},
                {"coast_after_periods": float("nan")}):  # fmt: skip
        with pytest.raises(ConfigError, match=next(iter(bad))):
            OperatorLoopConfig(**bad)


@pytest.mark.parametrize("drift", [50e-6, -50e-6])
def test_a_drifting_plant_clock_is_taken_as_lag_or_as_fresher_states(arm, drift):
    """Two hosts' clocks at rates 50 ppm apart (docs/numerics.md, "Measurement instants"): a
    plant clock slower than the operator's makes every state look older by the drift so far,
    so each is taken as measured that much earlier (its lag); a faster one keeps lowering the
    least age, so each state is fresher than any before by the drift of one period, said as
    such (lag 0). 60 s of 100-Hz states: at most 3 ms either way, no reset of the least age."""
    bench = realtime_bench(arm, 1.0)
    node = bench.node
    period, n = 0.01, 6001
    lags, fresher = [], []
    for k in range(n):
        t = k * period  # the tick, on the operator's clock
        state = JointState(seq=k, t_s=t * (1.0 - drift), wall_s=0.0, q=Q0, qd=np.zeros(7),
                           tau_applied=np.zeros(7), mode="ACTIVE", last_cmd_seq=-1)  # fmt: skip
        t_m, fresher_by = node._measurement_instant(t, state)
        lags.append(t - t_m)
        fresher.append(fresher_by)
    ages = np.arange(n) * period * drift
    if drift > 0:  # slower plant: lag = drift accumulated since the first state
        np.testing.assert_allclose(lags[1:], ages[1:], rtol=1e-6)
        assert max(fresher) == 0.0
    else:  # faster plant: every state the freshest yet, by drift × period
        assert max(lags) == 0.0
        np.testing.assert_allclose(fresher[1:], abs(drift) * period, rtol=1e-6)
    assert max(lags) <= 0.0031 and node.stats.least_age_resets_s == [0.0]


class ScriptedPresence:
    """A link's liveliness token, away over the given [start, end) intervals of the clock."""

    def __init__(self, clock: SimClock, away: list[tuple[float, float]]) -> None:
        self.clock, self.away = clock, away

    @property
    def alive(self) -> bool:
        now = self.clock.now_s()
        return not any(a <= now < b for a, b in self.away)

    @property
    def losses(self) -> int:
        return sum(a <= self.clock.now_s() for a, _ in self.away)


def test_with_the_states_direct_the_loop_ticks_only_while_the_link_is_there(arm):
    """States straight from the plant (``--states direct``) keep coming while the link is away;
    the loop takes them but sends nothing (its commands would reach no one), and does not
    coast; once the link is back it ticks again, D̂ not adapting on the first tick (the loop
    had stopped). Away from the start, the run starts when the link comes. Away for
    ``state_timeout_s``: one line. A state forwarded by the link as well: one line."""
    from teleop.errors import TeleopError
    from teleop.loop.operator import run_realtime

    bench = realtime_bench(arm, 1.0)
    arrivals = [(k / RATE_HZ, joint_state(k, wobble(k)), KEYS.state_raw) for k in range(120)]
    link = ScriptedPresence(bench.clock, [(0.0, 0.055), (0.295, 0.445)])
    run_realtime(bench.node, ScriptedInbox(bench.clock, arrivals), link, direct=True)
    stats = bench.node.stats
    sent = [c.state_seq for c in bench.new_commands()]
    assert sent[0] == 6 and not set(sent) & set(range(30, 45)), sent
    assert sent == [*range(6, 30), *range(45, 45 + len(sent) - 24)]  # no coasting meanwhile
    assert stats.link_wait_states == 6 + 15 and stats.link_losses == 2
    assert stats.coast_ticks == 0 and stats.overload_ticks == 1
    assert bench.node.report()["link_wait_states"] == 21

    bench = realtime_bench(arm, 5.0)
    bench.node.config = OperatorLoopConfig(duration_s=5.0, clock=ClockMode.REALTIME,
                                           state_timeout_s=0.3)  # fmt: skip
    link = ScriptedPresence(bench.clock, [(0.5, 10.0)])
    with pytest.raises(TeleopError, match="no link: its liveliness token away for 0.3 s"):
        run_realtime(bench.node, ScriptedInbox(bench.clock, arrivals), link, direct=True)
    # seen last with state 49 at 0.49 s; the states kept coming: the link's absence ended it
    assert bench.clock.now_s() == pytest.approx(0.49 + 0.3)
    # a link that forwards the states as well (on ``state``) would bypass its own state path
    bench = realtime_bench(arm, 1.0)
    forwarded = [*arrivals[:10], (0.1, joint_state(10, wobble(10)), KEYS.state)]
    with pytest.raises(TeleopError, match="the link forwards the states"):
        run_realtime(bench.node, ScriptedInbox(bench.clock, forwarded),
                     ScriptedPresence(bench.clock, []), direct=True)  # fmt: skip
    assert bench.node.stats.ticks == 10


def test_no_state_through_the_link_says_whether_a_link_is_up(arm):
    """States through the link and none taken: the one line tells a link that is up but
    forwards none (a link started with --states direct, or no plant) from no link at all, and
    counts the states refused meanwhile, which do not hold the timeout off."""
    from teleop.errors import TeleopError
    from teleop.loop.operator import no_state_line, run_realtime

    assert no_state_line(0.5, 0, None) == "no joint state received for 0.5 s"
    for away, said in (([], "the link is up but forwarded none"), ([(0.0, 9.0)], "no link is up")):
        bench = realtime_bench(arm, 5.0)
        bench.node.config = OperatorLoopConfig(duration_s=5.0, clock=ClockMode.REALTIME,
                                               state_timeout_s=0.5)  # fmt: skip
        with pytest.raises(TeleopError, match=said) as info:
            run_realtime(bench.node, ScriptedInbox(bench.clock, []),
                         ScriptedPresence(bench.clock, away))  # fmt: skip
        assert str(info.value).startswith("no joint state received for 0.5 s: ")
        assert "\n" not in str(info.value) and bench.node.stats.ticks == 0
    # a state taken at 0.1 s, then only refused ones (garbage, the same seq again) to 0.5 s
    bench = realtime_bench(arm, 5.0)
    bench.node.config = OperatorLoopConfig(duration_s=5.0, clock=ClockMode.REALTIME,
                                           state_timeout_s=0.5)  # fmt: skip
    refused = [(0.1 + 0.05 * i, b"\x00" if i % 2 else joint_state(1, Q0)) for i in range(1, 9)]
    with pytest.raises(TeleopError, match=r"for 0.5 s \(8 refused: invalid or older"):
        run_realtime(bench.node, ScriptedInbox(bench.clock, [(0.1, joint_state(1, Q0))] + refused))
    assert bench.clock.now_s() == pytest.approx(0.1 + 0.5, abs=1e-6)
    with pytest.raises(ValueError, match="liveliness"):
        run_realtime(bench.node, ScriptedInbox(bench.clock, []), direct=True)


def test_a_realtime_run_waits_through_a_hold_before_its_first_tick(arm):
    """The plant holds before the first command (a restarted operator meets a held plant): each
    held state is a hold tick, and the run starts with the first state that is not held."""
    from teleop.loop.operator import run_realtime

    bench = realtime_bench(arm, 0.5)
    arrivals = [(k / RATE_HZ, joint_state(k, Q0, mode="HOLD" if k < 20 else "ACTIVE"))
                for k in range(90)]  # fmt: skip
    run_realtime(bench.node, ScriptedInbox(bench.clock, arrivals))
    stats = bench.node.stats
    assert stats.hold_ticks == 20
    assert abs(stats.ticks - 0.5 * RATE_HZ) <= 1  # its 0.5 s from the first state not held
    assert bench.new_commands()[0].state_seq == 20


@pytest.mark.parametrize("clock", [ClockMode.REALTIME, ClockMode.LOCKSTEP])
def test_a_held_up_state_is_taken_at_its_measurement_instant(arm, clock):
    """The state path stalls for 30 ms at tick 40, then runs 30 ms late until tick 50: ticks
    40..42 get no new state, 43..49 the state of 3 ticks before, 50 on their own again. Each
    state is taken as measured at its stamp (its age beyond the least: 10, 20, 30 ms, ..., 0),
    in either clock: a tick records q_R at the measurement, and a tick without a new state takes
    no step of D̂. Until tick 40 the run is its twin's, whose states are never late."""
    config = OperatorLoopConfig(duration_s=3.0, clock=clock)
    held, twin = Bench(arm, pick_and_place(), config), Bench(arm, pick_and_place(), config)
    for k in range(70):
        feed(twin, k, (joint_state(k, wobble(k)),), clock)
        j = k if k < 40 or k >= 50 else k - 3  # the newest state that reached tick k
        states = () if 40 <= k < 43 else (joint_state(j, wobble(j)),)
        before = held.node.controller.delay_estimate_s if held.node.controller else None
        feed(held, k, states, clock)
        d_hat = held.node.controller.delay_estimate_s
        assert held.node._delay_estimate_s == d_hat, k  # the tick's telemetry: D̂
        if 40 <= k < 43:
            assert d_hat == before, k  # the same measurement: no step
        if k < 40:
            assert d_hat == twin.node.controller.delay_estimate_s
    assert len({twin.node.controller.delay_estimate_s, config.controller.initial_estimate_s}) > 1
    # each row's q_R is the reference at its state's measurement instant
    trace, ref = held.node.recorder.trace(), held.node.reference
    for k, lag in ((30, 0), (41, 2), (45, 3), (60, 0)):
        row = int(np.argmin(np.abs(trace.t_s - k / RATE_HZ)))
        np.testing.assert_array_equal(trace.q_ref[row], ref.derivative((k - lag) / RATE_HZ, 0))


class _Recording:
    """A user's controller (not the built-in class): holds gravity, records what it is given."""

    delay_estimate_s = 0.0

    def __init__(self, arm) -> None:
        self.arm, self.calls = arm, []

    def compute(self, t_s, x, *, measured_at_s=None):
        from teleop.control.interface import ControlOutput

        self.calls.append((t_s, measured_at_s))
        tau = self.arm.gravity(np.asarray(x[:7]))
        return ControlOutput(tau, tau, 0.0, 0.0, np.asarray(x, float))

    def commit(self, sent_at_s, tau_sent) -> None:
        pass


class _Plain(_Recording):
    def compute(self, t_s, x):
        return super().compute(t_s, x, measured_at_s="not given")


def test_a_users_class_gets_the_measurement_instant_if_it_asks(arm):
    """A class whose ``compute`` takes ``measured_at_s`` gets the state's instant (the tick's
    for a fresh state, earlier for a held-up one); one without it is called with (t, x)."""
    config = OperatorLoopConfig(duration_s=3.0, clock=ClockMode.LOCKSTEP)
    for cls in (_Recording, _Plain):
        bench = Bench(arm, pick_and_place(), config)
        bench.node.controller = ctrl = cls(arm)
        for k in range(12):
            j = k if k < 5 else k - 2  # from tick 5 on, the state of 2 ticks before
            bench.batch(k, (joint_state(j, wobble(j)),) if k not in (5, 6) else ())
        assert bench.node.report()["measured_at"] is (cls is _Recording)  # for the truth
        if cls is _Plain:
            assert {m for _, m in ctrl.calls} == {"not given"}
            continue
        t, m = np.array(ctrl.calls, dtype=float).T
        np.testing.assert_allclose(m[:5], t[:5])
        lags = [1, 2, 2, 2, 2, 2, 2]  # ticks 5, 6 hold state 4; then 2 ticks late
        np.testing.assert_allclose(t[5:] - m[5:], np.array(lags) / RATE_HZ, atol=1e-12)


def test_the_truth_of_a_controller_that_takes_measurement_instants(arm):
    """join_truth: the command path's d(t) plus the state path's; for a controller that takes
    the states' measurement instants (``measured_at``), the state path's least d(t) so far,
    restarting where the operator's least age did (``least_age_resets_s``: the start, a plant
    restart; not a re-entry); a state the link never saw is NaN and leaves the least as it
    is. Against a direct computation."""
    from teleop.loop.recorder import join_truth
    from teleop.trace import RunTrace

    n = 8
    t = np.arange(n) / RATE_HZ
    trace = RunTrace(t_s=t, q=np.zeros((n, 7)), qd=np.zeros((n, 7)), q_ref=np.zeros((n, 7)),
                     tau_cmd=np.zeros((n, 7)), tau_applied=np.zeros((n, 7)),
                     delay_estimate_s=np.zeros(n), delay_true_s=np.full(n, np.nan),
                     compute_time_s=np.zeros(n))  # fmt: skip
    command = {k: 0.5 for k in range(n)}
    state = {0: 0.1, 1: 0.3, 2: 0.05, 3: 0.2, 5: 0.4, 6: 0.3, 7: 0.35}  # no 4
    report = {"command_seq": list(range(n)), "state_seq": list(range(n))}
    full = join_truth(trace, report, command, state).delay_true_s
    np.testing.assert_array_equal(full[[0, 1, 2, 3, 5]], [0.6, 0.8, 0.55, 0.7, 0.9])
    assert np.isnan(full[4])
    least = join_truth(trace, {**report, "measured_at": True, "least_age_resets_s": [t[0], t[6]],
                               "reentry_times_s": [t[3]]},
                       command, state).delay_true_s  # fmt: skip
    want = 0.5 + np.array([0.1, 0.1, 0.05, 0.05, np.nan, 0.05, 0.3, 0.3])
    np.testing.assert_array_equal(least, want)
    clock = SimClock()
    node = OperatorNode(arm, pick_and_place(), OperatorLoopConfig(), KEYS, MemoryBus(clock), clock)
    assert node.report()["measured_at"] is True  # the built-in controller takes them
    with pytest.raises(ValueError, match="8 ticks, 7 command seqs"):
        join_truth(trace, {**report, "command_seq": list(range(7))}, command, state)
    direct = join_truth(trace, {**report, "states": "direct"}, command, {}).delay_true_s
    np.testing.assert_array_equal(direct, np.full(n, 0.5))  # no link on the state path


class _NoInstants(DelayAdaptiveController):
    """The built-in law, taking every state as measured at its tick."""

    def compute(self, t_s, x, *, adapt=True):
        return super().compute(t_s, x, adapt=adapt)


def test_a_constant_state_delay_is_the_law_without_instants_bit_for_bit(arm):
    """Every state 5 ticks old (a constant state-path delay, the ages differing only by float
    rounding): each is taken at its tick, so the run is the one of a controller that ignores
    measurement instants, bit for bit; a restarted plant (its clock from 0 again) restarts the
    least age instead of leaving every later state 2 s late."""
    from teleop.control.controller import ControllerConfig, gravity_hold

    config = OperatorLoopConfig(duration_s=3.0, clock=ClockMode.LOCKSTEP)
    mine, twin = Bench(arm, pick_and_place(), config), Bench(arm, pick_and_place(), config)
    cfg = ControllerConfig()
    twin.node.controller = _NoInstants(arm, twin.node.reference, cfg, gravity_hold(arm, wobble(0)))
    for k in range(5, 90):
        j = k - 5
        for bench in (mine, twin):
            bench.batch(k, (joint_state(j, wobble(j)),))
        assert mine.node.controller.delay_estimate_s == twin.node.controller.delay_estimate_s, k
    got, want = mine.new_commands(), twin.new_commands()
    assert [c.tau.tobytes() for c in got] == [c.tau.tobytes() for c in want]
    assert len({c.tau.tobytes() for c in got}) > 10 and mine.node.report()["measured_at"]
    assert twin.node.report()["measured_at"] is False
    # a new plant: stamps from 0 again; its states are then as fresh as they can be
    restart = encode(JointState(seq=0, t_s=0.0, wall_s=0.0, q=wobble(0), qd=np.zeros(7),
                                tau_applied=np.zeros(7), mode="INIT", last_cmd_seq=-1))  # fmt: skip
    mine.node.absorb(restart)
    assert mine.node.stats.plant_restarts == 1
    assert mine.node._measurement_instant(1.0, decode(restart, expected=JointState)) == (1.0, 0.0)
