"""The operator's side of the loop: one controller step per tick, a command and telemetry out.

:class:`OperatorNode` holds the newest valid state it has received (an older or invalid one is
counted and ignored: the operator never computes from an invalid state nor goes back in time)
and ticks the controller on it (the paper's
:class:`~teleop.control.controller.DelayAdaptiveController`, or the user's class that
``--controller MODULE:CLASS`` names: :mod:`teleop.control.interface`):

* lockstep (:meth:`OperatorNode.on_sample`): each StateBatch of tick k brings the states released
  by t_k; once it holds a state the node ticks at t = t_k (the state may be older when the state
  path delays it) and the command leaves at t_k;
* realtime (:func:`run_realtime`): on each arrival it takes the newest state queued (the ones it
  supersedes are counted as ``skipped_states``) and ticks at t = its clock − the clock at the
  first state, and with no state 1.5 periods after its last tick it ticks on the state it
  holds, for up to 20 periods after the last state (:data:`COAST_PERIODS`,
  :data:`COAST_LIMIT_PERIODS`: ``--coast-after``, ``--coast-limit``); the command
  is committed at its true send time, after the compute time, so the held-input history holds
  true send times. With the states direct from the plant (``--states direct``) it ticks only
  while the link's liveliness token is there.

Measurement instants: the plant stamps each state with its own clock, so the operator knows a
state's age at a tick (the tick time minus the stamp) up to the offset between the two clocks.
``OperatorNode._measurement_instant`` takes the least age seen since the run started or the
plant restarted (a re-entry keeps it: it is the path's, not the controller's) as the loop's
constant part (it is in D̂, as the paper's model has it),
and places a state older than that at t_m = t − its excess age (t itself within float
rounding); a state more than :data:`~teleop.control.controller.MAX_MEASUREMENT_LAG_S` older
makes its age the least (a clock that jumped). The built-in controller gets t_m
(``compute(..., measured_at_s=t_m)``) and predicts and replays from it
(:mod:`teleop.control.controller`); the tick's trace row and telemetry then carry q_R at t_m,
the reference the measured state answers to. Without a state-path impairment every age
in lockstep is the least one: t_m = t and the run is the paper's, bit for bit. A user's class
whose ``compute`` does not take ``measured_at_s`` gets the state as measured at the tick.

Each tick's :class:`~teleop.control.interface.ControlOutput` is checked before it is sent (a
user's class that returns a wrong shape or a non-finite command is a one-line error, not a
garbled message). A tick misses its deadline when its compute time exceeds the command period.
A PlantStatus with mode STOPPED ends the run. The stopwatch measuring compute time is injected
like the clock.

While the plant holds (HOLD: its mode as the newest, by plant time, of the states and
PlantStatus messages received says; at equal plant times a PlantStatus wins, the plant publishing
it after the state of that instant), the controller is not called: D̂ stays where it was when the
plant began to hold. Such a tick is counted in ``hold_ticks``. In realtime it sends no command
(the gate would only count it ``held``) and records no trace row; its ControllerTelemetry shows
D̂ as last published and a zero ``tau_cmd``. In lockstep the protocol needs one answer per tick
(:mod:`teleop.loop.lockstep`, step 3): the tick is answered with a NoCommand, which the link
passes on as no command, so nothing reaches the gate during a hold in either clock; after a
re-arm the plant holds in INIT until the first command of the re-entry arrives, as the re-entry
assumes.

Re-entry: on the first tick on which the plant no longer holds after the operator saw it hold
(HOLD → INIT or ACTIVE), the controller restarts from the arm's current state the way a run
starts: a new instance of its class (the built-in one or the user's), with D̂0 = the frozen D̂
(clamped into [D_min, D_max]) and the input in force before its first command = G(q_h), the
torque the plant holds q_h with in INIT (q_h the measured pose). It tracks a re-entry reference
(:mod:`teleop.control.reentry`): q_h for a lead-in of the frozen D̂ (so that its first commands,
which reach the arm D̂ later, find it where the prediction says), then a C5 blend onto the run's
reference, long enough that the blend's own speed stays under a quarter of each joint's URDF
velocity limit and never shorter than ``go_to_start_s``; then the reference itself. The tick
time runs on (no time shift): the part of the reference missed meanwhile is not replayed. The
trace's and the telemetry's ``q_ref`` is the reference tracked (the re-entry one while it lasts),
at the state's measurement instant (above).
``reentries`` counts the re-entries and ``reentry_times_s`` lists their tick times. A plant
restarted under a running operator (its states start again at ``seq`` 0, in INIT:
:func:`plant_restarted`) is followed the same way: its states are taken, ``plant_restarts``
counts it, and the operator re-enters from the new plant's pose. A plant
that holds before the operator's first command tick is not a re-entry: the run then starts
when it is re-armed, as usual. Lockstep and realtime run the same code, so the in-process run
and a lockstep demo still agree bit for bit. ``OperatorLoopConfig(reenter=False)`` resumes the
old controller on the reference where it is instead (for comparison: its first commands after
a re-arm were computed for an arm that has not moved, or were in flight during the hold); the
built-in controller then keeps running through the hold without adapting
(``compute(..., adapt=False)``: in realtime to keep its state history, in lockstep answering
each tick as usual).
"""

from __future__ import annotations

import functools
import inspect
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from teleop.clock import TIME_TOL_S, Clock, ClockMode
from teleop.control.controller import (
    MAX_MEASUREMENT_LAG_S,
    ControllerConfig,
    DelayAdaptiveController,
    controller_class,
    gravity_hold,
)
from teleop.control.interface import Controller, ControlOutput, check_output
from teleop.control.reentry import ReentryReference, reentry_reference
from teleop.errors import ConfigError, DecodeError, TeleopError
from teleop.host import ThreadUsage
from teleop.link.validate import finite, nonnegative
from teleop.loop.lockstep import serve_lockstep, tick_count
from teleop.loop.recorder import TraceRecorder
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
from teleop.robot.arm import NQ, ArmModel
from teleop.stats import summary
from teleop.trajectory import JointTrajectory
from teleop.transport.base import Inbox, Presence, Sample, Transport
from teleop.transport.signals import shielded

START_TOLERANCE_RAD = 0.01
"""Realtime: a first pose farther than this from the reference's start gets a move to it."""

COAST_PERIODS = 1.5
"""Realtime, the default of :attr:`OperatorLoopConfig.coast_after_periods` (``teleop operator
--coast-after``): with no state this many command periods after the last tick, the loop ticks on
the state it holds (a coast tick, counted in ``coast_ticks``), so that the commands keep their
rate while states come late or in bursts (a jittery or stalled state path). The held state is
taken at its measurement instant, so the prediction covers the longer time, and D̂ takes no
step on it (no new measurement: :mod:`teleop.control.controller`). Before, with 40-ms state
jitter, fewer than half of a realtime run's ticks ran."""

COAST_LIMIT_PERIODS = 20.0
"""Realtime, the default of :attr:`OperatorLoopConfig.coast_limit_periods` (``teleop operator
--coast-limit``; 0: no coasting): the loop coasts for at most this many command periods after
the last state came (0.2 s at 100 Hz); then it waits for one. Commanding on an ever older
state is open-loop control: once the states stop (a dead link or plant), the plant's watchdog
is to hold the arm, not the operator to keep driving it."""

OVERLOAD_PERIODS = 2.0
"""Realtime: a tick that comes more than this many periods after the previous one (the loop
stalled) is overloaded: D̂ does not adapt on it (the replay would fit the delays of a loop that
was not keeping its period). Only that tick: freezing for the replay window after it as well
slowed D̂'s convergence under load enough to make a paper-under demo exceed its error bound.
A tick that merely computed longer than its period is not: its command's true send time is in
the input history, so the replay models it exactly. Measured on the operator's own clock, so
another host's clock skew does not enter."""


@dataclass(frozen=True)
class OperatorLoopConfig:
    """What the operator runs and how.

    Attributes:
        controller: The controller's settings.
        duration_s: How long the run lasts, in [s]; None: the trajectory's lead-in + motion
            (in realtime including the move to the start).
        clock: realtime (t = the operator's clock since the first state) or lockstep (t = the
            tick time of each StateBatch, the plant's simulated time).
        state_timeout_s: Realtime: exit with an error if no state arrives for this long, or the
            link is away that long (``run_realtime``'s ``link``), in [s].
        go_to_start_s: Realtime: if the first measured pose is more than 0.01 rad from the
            reference's start, a C5 segment of this length is prepended to get there, in [s].
            Also the shortest blend of a re-entry.
        reenter: After a re-arm, restart the controller from the arm's current state on a
            re-entry reference (the module's text); False: resume the old controller on the
            reference where it is (the behaviour before re-entries, kept for comparison).
        coast_after_periods: Realtime: tick on the state held when none came this many
            command periods after the last tick (:data:`COAST_PERIODS`), in (1,
            OVERLOAD_PERIODS): a coast tick is not a stall.
        coast_limit_periods: Realtime: coast ticks come at most this many command periods after
            the last state came (:data:`COAST_LIMIT_PERIODS`), >= 0; 0: never coast (a gap in
            the states longer than OVERLOAD_PERIODS then freezes D̂ on the next tick, as a
            stall does).
    """

    controller: ControllerConfig = field(default_factory=ControllerConfig)
    duration_s: float | None = None
    clock: ClockMode = ClockMode.REALTIME
    state_timeout_s: float = 10.0
    go_to_start_s: float = 3.0
    reenter: bool = True
    coast_after_periods: float = COAST_PERIODS
    coast_limit_periods: float = COAST_LIMIT_PERIODS

    def __post_init__(self) -> None:
        object.__setattr__(self, "clock", ClockMode(self.clock))
        if not isinstance(self.reenter, bool):
            raise ConfigError("reenter", self.reenter, "must be True or False")
        if self.duration_s is not None and not (
            np.isfinite(self.duration_s) and self.duration_s > 0
        ):
            raise ConfigError("duration_s", self.duration_s, "must be finite and > 0")
        for name in ("state_timeout_s", "go_to_start_s"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ConfigError(name, v, "must be finite and > 0")
        after = finite("coast_after_periods", self.coast_after_periods)
        if not 1 < after < OVERLOAD_PERIODS:
            why = f"must be > 1 and < {OVERLOAD_PERIODS:g} [periods] (a coast tick is no stall)"
            raise ConfigError("coast_after_periods", after, why)
        nonnegative("coast_limit_periods", self.coast_limit_periods)


@dataclass
class OperatorStats:
    """Counters of one run.

    ``hold_ticks``: ticks while the plant held, D̂ frozen; skipped (nothing sent, not in
    ``ticks``; in lockstep answered with a NoCommand).
    ``overload_ticks``: realtime ticks on which D̂ did not adapt because the loop had stalled
    (:data:`OVERLOAD_PERIODS`); in ``ticks``.
    ``coast_ticks``: realtime ticks on the state held, none having come for
    ``coast_after_periods`` periods; in ``ticks`` (or ``hold_ticks``).
    ``state_ages_s``: realtime, the age of the state as each tick starts (plant → link →
    operator, and the wait for the tick), on the shared wall clock.
    ``reentry_times_s``: the tick time of each re-entry after a re-arm.
    ``least_age_resets_s``: the tick times at which the least state age started again: the
    first tick, the first after a plant restart or a clock jump (the truth's least restarts
    there: :func:`teleop.loop.recorder.join_truth`).
    ``link_wait_states``: realtime with the states direct from the plant, states taken while
    the link's liveliness token was away and not ticked on (no command would have reached the
    plant); ``link_losses``: how many times it went away.
    ``deadline_misses``: ticks whose compute time (wall) exceeded the period. With the control
    thread's usage measured (``OperatorNode(thread_meter=...)``, realtime), ``cpu_times_s``
    holds its CPU time in each tick, ``deadline_misses_off_cpu`` counts the misses whose CPU
    time did not exceed the period (the thread was off its CPU for the rest, not computing),
    and ``deadline_misses_switched`` those of them in which it was switched out: preempted by
    another thread, or blocked (a lock, the GIL, a page). An off-CPU miss with neither lost its
    time where this system's scheduler does not see it, consistent with a hypervisor running
    something else on the virtual CPU (its steal time) or, where the kernel accounts
    interrupts apart, with interrupts (:mod:`teleop.host`).
    """

    ticks: int = 0
    invalid_states: int = 0
    skipped_states: int = 0
    out_of_order_states: int = 0
    deadline_misses: int = 0
    deadline_misses_off_cpu: int = 0
    deadline_misses_switched: int = 0
    hold_ticks: int = 0
    overload_ticks: int = 0
    coast_ticks: int = 0
    plant_restarts: int = 0
    link_wait_states: int = 0
    link_losses: int = 0
    reentry_times_s: list[float] = field(default_factory=list)
    least_age_resets_s: list[float] = field(default_factory=list)
    compute_times_s: list[float] = field(default_factory=list)
    cpu_times_s: list[float] = field(default_factory=list)  # with a thread_meter only
    state_ages_s: list[float] = field(default_factory=list)  # realtime: wall age at each tick

    def summary(self) -> dict[str, object]:
        """The counters and the compute-time figures (ms), as plain JSON values."""
        cpu = summary(self.compute_times_s, scale=1e3)
        own = summary(self.cpu_times_s, scale=1e3)
        age = summary(self.state_ages_s, scale=1e3)
        return {
            "ticks": self.ticks,
            "invalid_states": self.invalid_states,
            "skipped_states": self.skipped_states,
            "out_of_order_states": self.out_of_order_states,
            "deadline_misses": self.deadline_misses,
            "deadline_misses_off_cpu": self.deadline_misses_off_cpu if own["n"] else None,
            "deadline_misses_switched": self.deadline_misses_switched if own["n"] else None,
            "hold_ticks": self.hold_ticks,
            "overload_ticks": self.overload_ticks,
            "coast_ticks": self.coast_ticks,
            "plant_restarts": self.plant_restarts,
            "link_wait_states": self.link_wait_states,
            "link_losses": self.link_losses,
            "reentries": len(self.reentry_times_s),
            "reentry_times_s": list(self.reentry_times_s),
            "least_age_resets_s": list(self.least_age_resets_s),
            "compute_time_p50_ms": cpu["median"],
            "compute_time_p99_ms": cpu["p99"],
            "compute_time_max_ms": cpu["max"],
            "cpu_time_p50_ms": own["median"],
            "cpu_time_p99_ms": own["p99"],
            "state_age_p50_ms": age["median"],
            "state_age_p99_ms": age["p99"],
        }


def with_go_to_start(
    trajectory: JointTrajectory, q_now: np.ndarray, duration_s: float
) -> JointTrajectory:
    """Prepend a C5 move from ``q_now`` to the trajectory's start, if it is not already there."""
    w0 = trajectory.waypoints_rad[0]
    if np.max(np.abs(q_now - w0)) <= START_TOLERANCE_RAD:
        return trajectory
    waypoints = np.vstack((q_now, trajectory.waypoints_rad))
    durations = np.concatenate(([duration_s], trajectory.durations_s))
    return JointTrajectory(waypoints, durations, trajectory.lead_in_s)


class OperatorNode:
    """The controller behind a transport.

    Args:
        arm: The arm model.
        trajectory: The reference (its lead-in is D̂0, :func:`teleop.experiment.reference`).
        config: What to run.
        keys: The key expressions.
        transport: Where commands and telemetry go.
        clock: Realtime: the operator's time. Both: the ``wall_s`` stamps.
        stopwatch: Measures compute time, in [s] (``time.perf_counter``).
        thread_meter: The calling thread's usage so far (:data:`teleop.host.thread_usage`),
            to tell a tick that computed past its deadline from one that was off its CPU
            (:class:`OperatorStats`); None: not measured.
    """

    def __init__(
        self,
        arm: ArmModel,
        trajectory: JointTrajectory,
        config: OperatorLoopConfig,
        keys: Keys,
        transport: Transport,
        clock: Clock,
        stopwatch: Callable[[], float] = time.perf_counter,
        thread_meter: Callable[[], ThreadUsage] | None = None,
    ) -> None:
        self.arm = arm
        self.trajectory = trajectory
        self.config = config
        self.keys = keys
        self.transport = transport
        self.clock = clock
        self.stopwatch = stopwatch
        self.thread_meter = thread_meter
        self.stats = OperatorStats()
        self.recorder = TraceRecorder()
        self.controller: Controller | None = None
        self.reference: JointTrajectory | ReentryReference = trajectory  # the one tracked
        self.state: JointState | None = None
        self.end_reason: str | None = None
        self.plant_mode: str | None = None
        self._mode_t_s = -np.inf  # plant time of the message plant_mode comes from
        self._mode_from_status = False  # whether that message was a PlantStatus
        self._hold_seen = False  # a HOLD noted since the controller last (re)started
        self.duration_s = self._duration_s()
        self.n_ticks = tick_count(self.duration_s, config.controller.rate_hz)
        self._seq = 0  # of the next command
        self._no_command_seq = 0  # of the next NoCommand (lockstep hold ticks)
        self._last_tick_s: float | None = None  # realtime: the time of the last tick
        self._telemetry_seq = 0  # of the next ControllerTelemetry
        self._delay_estimate_s = float(config.controller.initial_estimate_s)  # the last published
        self._least_age_s = np.inf  # the least state age since the start or a plant restart

    @property
    def plant_holds(self) -> bool:
        """True while the newest plant mode received (state or PlantStatus) is HOLD."""
        return self.plant_mode == "HOLD"

    def note_mode(self, t_s: float, mode: str, *, from_status: bool = False) -> None:
        """Take the plant's ``mode`` at plant time ``t_s`` unless a later one is known.

        At an equal plant time a state does not override a PlantStatus: the plant publishes a
        status after the state of the same instant (in lockstep a hold or re-arm served between
        ticks follows the state of the next tick), never before it with another mode.
        """
        if t_s > self._mode_t_s or (
            t_s == self._mode_t_s and (from_status or not self._mode_from_status)
        ):
            self.plant_mode, self._mode_t_s, self._mode_from_status = mode, t_s, from_status
            if mode == "HOLD":
                self._hold_seen = True

    @property
    def done(self) -> bool:
        """True once the run has ended (its last tick, or the plant stopped)."""
        return self.end_reason is not None

    def _duration_s(self) -> float:
        return self.config.duration_s or self.trajectory.duration_s

    def go_to_start(self) -> None:
        """Realtime: prepend a move from the pose held to the reference's start, if needed."""
        assert self.state is not None
        self.trajectory = with_go_to_start(self.trajectory, self.state.q, self.config.go_to_start_s)
        if self.controller is None:
            self.reference = self.trajectory
        self.duration_s = self._duration_s()

    # -- states ----------------------------------------------------------------------------------

    def absorb(self, payload: bytes) -> bool:
        """Take a JointState payload if it is valid and newer than the one held; True if taken."""
        try:
            state = decode(payload, expected=JointState)
        except DecodeError:
            self.stats.invalid_states += 1
            return False
        if self.state is not None and state.seq <= self.state.seq:
            if not plant_restarted(self.state, state):
                self.stats.out_of_order_states += 1
                return False
            # A new plant: its clock and seq start again, it holds its pose in INIT. Forget the
            # old one's mode and re-enter from the new pose as after a re-arm.
            self.stats.plant_restarts += 1
            self._mode_t_s, self._mode_from_status = -np.inf, False
            self._hold_seen = True
            self._least_age_s = np.inf  # its clock starts again
        self.state = state
        self.note_mode(state.t_s, state.mode)
        return True

    def on_sample(self, sample: Sample) -> None:
        """Lockstep: a StateBatch is a tick; a STOPPED PlantStatus ends the run."""
        if self.done:
            return
        if sample.key == self.keys.plant_status:
            self.on_status(sample.payload)
            return
        batch = decode(sample.payload, expected=StateBatch)
        for payload in batch.states:
            self.absorb(payload)
        if self.state is not None:
            self.tick(batch.t_s, sent_at_s=batch.t_s)
        if batch.seq >= self.n_ticks - 1:
            self.end_reason = "duration"

    def on_status(self, payload: bytes) -> None:
        """A PlantStatus: its mode is noted; STOPPED ends the run."""
        try:
            status = decode(payload, expected=PlantStatus)
        except DecodeError:
            return
        self.note_mode(status.t_s, status.mode, from_status=True)
        if status.mode == "STOPPED":
            self.end_reason = f"the plant stopped ({status.hold_reason})"

    # -- ticks -----------------------------------------------------------------------------------

    def tick(self, t_s: float, sent_at_s: Callable[[], float] | float) -> None:
        """One controller step at ``t_s`` on the state held; publish the command, telemetry.

        Args:
            t_s: The tick time, in [s].
            sent_at_s: When the command leaves, in [s]: a number, or a callable read after the
                compute (realtime: the true send time).
        """
        state = self.state
        assert state is not None
        holds, reenter = self.plant_holds, self.config.reenter
        if holds:
            self.stats.hold_ticks += 1
            if self.config.clock is ClockMode.REALTIME:
                self._skip_hold_tick(t_s, state)
                return
            if reenter:  # lockstep: the tick is answered, with no command
                sent_at = sent_at_s() if callable(sent_at_s) else sent_at_s
                idle = NoCommand(seq=self._no_command_seq, t_s=sent_at, wall_s=self.clock.wall_s())
                self.transport.publish(self.keys.command_raw, encode(idle))
                self._no_command_seq += 1
                self._skip_hold_tick(t_s, state)
                return
        elif reenter and self._hold_seen:
            self._reenter(t_s, state)
        adapt = not holds
        if self.config.clock is ClockMode.REALTIME:
            # how old the state is as the tick starts (one host's clock: a statistic only)
            self.stats.state_ages_s.append(self.clock.wall_s() - state.wall_s)
            period, last = self.config.controller.period_s, self._last_tick_s
            late = last is not None and t_s - last > OVERLOAD_PERIODS * period
            if adapt and late:
                adapt = False
                self.stats.overload_ticks += 1
        cfg = self.config.controller
        if self.controller is None:
            cls = controller_class(cfg)
            self.controller = cls(self.arm, self.reference, cfg, gravity_hold(self.arm, state.q))
            self._hold_seen = False
            self._least_age_s = np.inf
        x = np.concatenate((state.q, state.qd))
        meter = self.thread_meter
        u0 = meter() if meter is not None else None  # read outside the compute time, as the second
        c0 = self.stopwatch()
        out, ref_t = self._compute(t_s, x, adapt, state)
        cpu = self.stopwatch() - c0
        own = None if u0 is None else meter().since(u0)  # u0: only with a meter
        self._last_tick_s = t_s
        check_output(out, cfg.label)
        sent_at = self._send(t_s, state, out, cpu, sent_at_s, ref_t, own)
        self.controller.commit(sent_at, out.tau_sent)

    def _measurement_instant(self, t_s: float, state: JointState) -> tuple[float, float]:
        """When ``state`` was measured, on the tick clock: ``t_s`` minus its age beyond the least
        age seen since the run started or the plant restarted (the module's text);
        ``t_s`` itself within TIME_TOL_S. And by how much it lowered the least age, [s] (0 for
        the first state and for a state no fresher than the least). Updates the least age: a
        state more than MAX_MEASUREMENT_LAG_S older than it makes its age the least (a clock
        that jumped)."""
        age = t_s - state.t_s
        least = self._least_age_s
        if not np.isfinite(least) or age - least > MAX_MEASUREMENT_LAG_S:
            least = self._least_age_s = age  # a new baseline: the truth's least restarts too
            self.stats.least_age_resets_s.append(float(t_s))
        fresher_by = least - age if age < least else 0.0
        self._least_age_s = min(least, age)
        lag = age - self._least_age_s
        return (t_s if lag <= TIME_TOL_S else t_s - lag), fresher_by

    def _send(self, t_s: float, state: JointState, out: ControlOutput, cpu: float,
              sent_at_s: Callable[[], float] | float, ref_t_s: float,
              own: ThreadUsage | None) -> float:  # fmt: skip
        """Publish the tick's command and telemetry, record its row (q_R at ``ref_t_s``, the
        instant the controller took the state as measured at) and its compute time ``cpu``
        (and ``own``, the thread's usage in it, if measured); returns the send time."""
        sent_at = sent_at_s() if callable(sent_at_s) else sent_at_s
        wall_s = self.clock.wall_s()
        seq = self._seq
        self.transport.publish(
            self.keys.command_raw,
            encode(TorqueCommand(seq=seq, t_s=sent_at, wall_s=wall_s, tau=out.tau_sent,
                                 state_seq=state.seq)),
        )  # fmt: skip
        stats = self.stats
        period = self.config.controller.period_s
        if cpu > period:
            stats.deadline_misses += 1
            if own is not None and own.cpu_s <= period:
                stats.deadline_misses_off_cpu += 1
                stats.deadline_misses_switched += own.preemptions + own.waits > 0
        if own is not None:
            stats.cpu_times_s.append(own.cpu_s)
        q_ref = self.reference.derivative(ref_t_s, 0)
        tau_cmd = np.nan_to_num(out.tau_cmd, nan=0.0, posinf=0.0, neginf=0.0)
        self._telemetry(t_s, wall_s, out.delay_estimate_s, out.prediction_error, cpu, q_ref,
                        tau_cmd, state.seq)  # fmt: skip
        self.recorder.add(t_s, state, q_ref, out.tau_cmd, out.delay_estimate_s, cpu, seq)
        stats.compute_times_s.append(cpu)
        stats.ticks += 1
        self._seq += 1
        return sent_at

    def _reenter(self, t_s: float, state: JointState) -> None:
        """The plant left HOLD: a new controller from the measured pose, on a re-entry reference
        (the module's text). Before any controller ran, the run simply starts here."""
        self._hold_seen = False
        if self.controller is None:
            return
        cfg = self.config.controller
        est = cfg.estimator
        d_hat = float(getattr(self.controller, "delay_estimate_s", self._delay_estimate_s))
        if not np.isfinite(d_hat):
            d_hat = float(cfg.initial_estimate_s)
        d_hat = min(max(d_hat, est.d_min_s), est.d_max_s)
        q_h = np.array(state.q, dtype=float)
        self.reference = reentry_reference(self.trajectory, q_h, t_s, d_hat,
                                           self.arm.velocity_limit_rad_s,
                                           self.config.go_to_start_s)  # fmt: skip
        restart = replace(cfg, initial_estimate_s=d_hat)
        cls = controller_class(restart)
        self.controller = cls(self.arm, self.reference, restart, gravity_hold(self.arm, q_h))
        self.stats.reentry_times_s.append(float(t_s))

    def _compute(self, t_s: float, x: np.ndarray, adapt: bool,
                 state: JointState) -> tuple[ControlOutput, float]:  # fmt: skip
        """The controller's output, and the instant it took the state as measured at: a class
        whose ``compute`` takes ``measured_at_s`` gets :meth:`_measurement_instant`, the built-in
        controller (or a subclass taking it) ``adapt``; a class without ``measured_at_s`` takes
        the state as measured at ``t_s``."""
        ctrl = self.controller
        assert ctrl is not None
        takes = _compute_keywords(type(ctrl))
        if not takes:
            return ctrl.compute(t_s, x), t_s
        t_m, kwargs = t_s, dict[str, object]()
        if "measured_at_s" in takes:
            t_m, fresher_by = self._measurement_instant(t_s, state)
            if fresher_by > TIME_TOL_S and hasattr(ctrl, "fresher_states"):
                ctrl.fresher_states(fresher_by)
            kwargs["measured_at_s"] = t_m
        if not adapt and "adapt" in takes:
            kwargs["adapt"] = False
        return ctrl.compute(t_s, x, **kwargs), t_m

    def _telemetry(self, t_s: float, wall_s: float, delay_estimate_s: float, error: float,
                   cpu_s: float, q_ref: np.ndarray, tau_cmd: np.ndarray,
                   state_seq: int) -> None:  # fmt: skip
        """Publish one ControllerTelemetry (its own seq: the command's until a skipped tick)."""
        self.transport.publish(
            self.keys.controller_telemetry,
            encode(
                ControllerTelemetry(
                    seq=self._telemetry_seq, t_s=t_s, wall_s=wall_s,
                    delay_estimate_s=delay_estimate_s, prediction_error=error,
                    compute_time_s=cpu_s, deadline_misses=self.stats.deadline_misses,
                    q_ref=q_ref, tau_cmd=tau_cmd, state_seq=state_seq,
                )
            ),
        )  # fmt: skip
        self._delay_estimate_s = delay_estimate_s
        self._telemetry_seq += 1

    def _skip_hold_tick(self, t_s: float, state: JointState) -> None:
        """The plant holding: no command; telemetry with D̂ as it stands and a zero ``tau_cmd``
        (nothing commanded), so that a viewer sees the operator waiting; no trace row. (With
        ``reenter=False`` the built-in controller sees the state without adapting.)"""
        c0 = self.stopwatch()
        d_hat = self._delay_estimate_s
        ctrl = self.controller
        ref_t = t_s
        if not self.config.reenter and ctrl is not None and _takes_adapt(ctrl):
            out, ref_t = self._compute(t_s, np.concatenate((state.q, state.qd)), False, state)
            d_hat = out.delay_estimate_s
        cpu = self.stopwatch() - c0
        q_ref = self.reference.derivative(ref_t, 0)
        self._telemetry(t_s, self.clock.wall_s(), d_hat, 0.0, cpu, q_ref, np.zeros(NQ), state.seq)

    def report(self) -> dict[str, object]:
        """The stats, the end reason, the per-tick sequence numbers and whether the controller
        took the states' measurement instants (``measured_at``: to join the truth,
        :func:`teleop.loop.recorder.join_truth`)."""
        ctrl = self.controller
        cls = type(ctrl) if ctrl is not None else controller_class(self.config.controller)
        return {
            **self.stats.summary(),
            "end_reason": self.end_reason,
            "measured_at": "measured_at_s" in _compute_keywords(cls),
            "command_seq": list(self.recorder.command_seq),
            "state_seq": list(self.recorder.state_seq),
        }

    def write_trace(self, path: Path) -> None:
        """Write the ticks so far as ``timeseries.csv`` (``delay_true_s`` NaN: see the recorder)."""
        path.parent.mkdir(parents=True, exist_ok=True)
        self.recorder.trace().write_csv(path)


def plant_restarted(held: JointState, new: JointState) -> bool:
    """Whether ``new``, not newer than ``held`` by ``seq``, comes from a plant started anew: it
    is in INIT with no command applied yet and earlier on the plant clock. (A late state of the
    same plant is either later on its clock or has applied commands; only the plant may publish
    states under ``--secure``.)"""
    return new.mode == "INIT" and new.last_cmd_seq < 0 and new.t_s < held.t_s


def _takes_adapt(controller: Controller) -> bool:
    """Whether it is the built-in controller (or a subclass) whose ``compute`` takes ``adapt``
    (a subclass may override it without)."""
    return "adapt" in _compute_keywords(type(controller))


@functools.cache
def _compute_keywords(cls: type) -> frozenset[str]:
    """Which keywords the loop passes to the class's ``compute``: ``measured_at_s`` if it takes
    it, ``adapt`` if it also is the built-in controller or a subclass and takes it. Per class,
    so that a tick does not inspect a signature."""
    try:
        params = inspect.signature(cls.compute).parameters
    except (AttributeError, TypeError, ValueError):
        return frozenset()
    takes = {"measured_at_s"} & set(params)
    if issubclass(cls, DelayAdaptiveController) and "adapt" in params:
        takes.add("adapt")
    return frozenset(takes)


def no_state_line(timeout_s: float, refused: int, via_link: Presence | None) -> str:
    """Why the loop stops when it took no state for ``timeout_s`` [s], in one line: how many it
    refused meanwhile (``refused``: invalid or older than the one held), and, with the states
    through the link (``via_link``: its liveliness), whether a link is there at all."""
    line = f"no joint state received for {timeout_s:g} s"
    if refused:
        line += f" ({refused} refused: invalid or older than the one held)"
    if via_link is None:
        return line
    if via_link.alive:
        return (
            f"{line}: the link is up but forwarded none (no plant publishing, or a link started "
            "with --states direct: start it without, or this operator with --states direct too)"
        )
    return f"{line}: no link is up (the states come through it)"


def _refused(stats: OperatorStats) -> int:
    return stats.invalid_states + stats.out_of_order_states


def run_realtime(
    node: OperatorNode, inbox: Inbox, link: Presence | None = None, *, direct: bool = False
) -> None:
    """Tick on each arrival of states, on the newest, until the scenario's duration; with no
    state ``coast_after_periods`` periods after the last tick, tick on the state held, for up to
    ``coast_limit_periods`` after the last state was taken (a PlantStatus does not count).

    Args:
        node: The operator.
        inbox: Its states and PlantStatus messages.
        link: The link's liveliness (None: not watched). With the states through the link, it
            only tells, when none comes, whether a link is up (:func:`no_state_line`).
        direct: The states come from the plant directly (``--states direct``; ``link`` must
            be watched): while the link's token is away the loop takes states but does not
            tick (its commands would reach no one; counted in ``link_wait_states``), and a
            state the link forwards (on ``state``, where the inbox listens too) ends the run:
            that link carries the state path, which would be bypassed. Otherwise a link that
            is away stops the states as well.

    Raises:
        TeleopError: no state taken for ``state_timeout_s`` (a PlantStatus, or a state refused,
            does not count), the link away that long (``direct``), or (``direct``) a state
            forwarded by the link.
        ValueError: ``direct`` without ``link``.
    """
    if direct and link is None:
        raise ValueError("direct states need the link's liveliness watched")
    via_link, link = (None, link) if direct else (link, None)
    cfg, clock = node.config, node.clock
    period = cfg.controller.period_s
    origin_s = 0.0  # the operator clock at the first state is t = 0
    state_s = clock.now_s()  # when the last state was taken (the state timeout counts from it)
    refused_before = _refused(node.stats)  # states refused before that
    link_s = state_s  # when the link was last known to be there
    last_tick_s: float | None = None  # the operator clock at the last tick
    status_key = node.keys.plant_status
    forwarded_key = node.keys.state if link is not None else None  # refused with direct states
    while not node.done:
        wait = cfg.state_timeout_s - (clock.now_s() - state_s)
        link_up = link is None or link.alive
        coast_s = None if last_tick_s is None else last_tick_s + cfg.coast_after_periods * period
        # the coming coast tick itself within the limit after the last state
        coasting = (
            link_up
            and coast_s is not None
            and coast_s - state_s <= cfg.coast_limit_periods * period + TIME_TOL_S
        )
        if coasting:
            wait = min(wait, coast_s - clock.now_s())
        sample = inbox.get(max(wait, 0.0))
        coast = sample is None
        taken = coast and coasting  # the state held, again
        while sample is not None:
            if sample.key == status_key:
                node.on_status(sample.payload)
            elif sample.key == forwarded_key:
                raise TeleopError(
                    f"the link forwards the states (on {forwarded_key}): its state path is in "
                    "use; start it with --states direct too, or this operator without it"
                )
            else:
                if taken:
                    node.stats.skipped_states += 1
                if node.absorb(sample.payload):
                    taken, state_s = True, clock.now_s()
                    refused_before = _refused(node.stats)
            sample = inbox.get_nowait()
        # The plant's statuses keep coming while its states do not reach this operator (a
        # link away, or one that does not forward them): they do not hold the timeout off,
        # nor do states it refuses. (TIME_TOL_S: the waits are in floats.)
        if not node.done and clock.now_s() - state_s >= cfg.state_timeout_s - TIME_TOL_S:
            refused = _refused(node.stats) - refused_before
            raise TeleopError(no_state_line(cfg.state_timeout_s, refused, via_link))
        if link is not None:
            node.stats.link_losses = link.losses
            if link.alive:
                link_s = clock.now_s()
            else:
                if clock.now_s() - link_s >= cfg.state_timeout_s - TIME_TOL_S:
                    raise TeleopError(
                        f"no link: its liveliness token away for {cfg.state_timeout_s:g} s"
                    )
                node.stats.link_wait_states += taken and not coast
                continue
        if node.done or not taken:
            continue
        if node.controller is None:
            origin_s = clock.now_s()
            node.go_to_start()
        t = clock.now_s() - origin_s
        if t > node.duration_s:
            node.end_reason = "duration"
            break
        with shielded():  # a command published is counted before a stop takes effect
            node.tick(t, sent_at_s=lambda t=t, o=origin_s: max(clock.now_s() - o, t + 1e-9))
            node.stats.coast_ticks += coast
        last_tick_s = clock.now_s()


def run_lockstep(node: OperatorNode, inbox: Inbox) -> None:
    """Lockstep over a real transport: tick on each StateBatch until the last tick.

    Raises:
        TeleopError: no batch for ``state_timeout_s`` once started.
    """
    serve_lockstep(
        node.on_sample, lambda: node.done, inbox, node.clock, node.config.state_timeout_s
    )


__all__ = [
    "OperatorLoopConfig",
    "OperatorNode",
    "OperatorStats",
    "no_state_line",
    "plant_restarted",
    "run_lockstep",
    "run_realtime",
    "with_go_to_start",
]
