"""The plant's side of the loop: :class:`~teleop.sim.plant.Plant` behind a transport.

:class:`PlantNode` turns the plant's state into JointState and PlantStatus messages, takes
commands, answers ``plant/control`` requests and ``plant/model`` queries. It owns no thread and
reads no clock of its own: its transport and clock are arguments. Two drivers run it:

* lockstep (:meth:`PlantNode.start_lockstep` + :meth:`PlantNode.on_sample`): tick k publishes
  ``JointState(seq=k, t_s=k/rate_hz)``; the ``CommandBatch`` of tick k integrates [t_k, t_k+1)
  with each command applied at its release time; then tick k+1 starts. The in-process run
  (:func:`teleop.loop.lockstep.drive`) and ``teleop plant --clock lockstep`` both call exactly
  this;
* realtime (:func:`run_realtime`): the loop blocks until a command arrives or a state or status
  is due, then integrates the physics up to the present and delivers each command at the instant
  its transport received it (plant time = clock time), so each command acts from when it
  arrives. Its lag is measured under load too: each time a state or status was due, how long
  after its due time the loop got it out, after the commands, physics and queries of that pass
  (``max_lag_s``; passes later than 1 ms are ``physics_overruns``); and how long each state
  took from its sampled instant to its ``put`` (``state_send_delay_s``: the physics left to
  integrate, the encoding and the put; a part of the loop's delay no other process sees).
"""

from __future__ import annotations

import math
from array import array
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from teleop.clock import DEFAULT_RATE_HZ, TIME_TOL_S, Clock, ClockMode
from teleop.errors import ConfigError, DecodeError, TeleopError
from teleop.loop.lockstep import LOCKSTEP_TIMEOUT_S, serve_lockstep, tick_count
from teleop.messages import (
    MODES,
    CommandBatch,
    JointState,
    Keys,
    PlantControl,
    PlantStatus,
    decode,
    encode,
)
from teleop.robot.arm import NQ
from teleop.settings.flags import flag
from teleop.sim.plant import Arrival, Plant
from teleop.stats import MAX_SAMPLES, summary
from teleop.transport.base import Inbox, Queries, Sample, Transport, waiting
from teleop.transport.signals import shielded

#: Most commands taken from the inbox per physics step (the rest wait for the next step).
MAX_DRAIN = 256
#: Capacity of the command inbox.
INBOX_CAPACITY = 1024
#: Longest single wait of a lockstep loop before it serves queries again, in [s].
POLL_S = 0.01
#: Longest hold_reason a PlantStatus carries (SCHEMA.md).
MAX_REASON = 256
#: Realtime: a due state or status sent later than this after its due time counts as an overrun
#: (woken late, or busy with commands, physics or queries), in [s].
OVERRUN_S = 1e-3
#: Realtime: the loop also wakes this long before each due state or status and integrates up to
#: then, so that when it is due only the last physics step or so is left to compute before it
#: goes out, in [s]: the state's true age (sampled, then published) shrinks by the rest.
CATCH_UP_S = 1e-3


#: Fastest physics grid a plant runs, in [Hz]: a 10-µs step, 100 times the default's; beyond
#: it a simulated second costs minutes of integration (a realtime loop falls behind at once).
MAX_PHYSICS_RATE_HZ = 100_000.0
#: Realtime: the physics may use at most this share of the loop's time; the rest decodes
#: commands, answers queries and publishes.
PHYSICS_SHARE = 0.5


def check_physics_rate(physics_rate_hz: float, step_cost_s: float | None = None) -> None:
    """Refuse a physics rate the plant cannot run.

    Args:
        physics_rate_hz: The physics rate asked for, in [Hz].
        step_cost_s: Realtime: the measured wall time of one physics step on this machine
            (:func:`step_cost_s`), in [s]; None to check the fixed bound only.

    Raises:
        ConfigError: naming ``--physics-rate``: above MAX_PHYSICS_RATE_HZ, or, in realtime,
            needing more than PHYSICS_SHARE of the machine's time.
    """
    if not physics_rate_hz <= MAX_PHYSICS_RATE_HZ:
        step_us = 1e6 / MAX_PHYSICS_RATE_HZ
        msg = f"must be <= {MAX_PHYSICS_RATE_HZ:g} Hz (a {step_us:g}-µs step)"
        raise ConfigError("--physics-rate", physics_rate_hz, msg)
    if step_cost_s is not None and physics_rate_hz * step_cost_s > PHYSICS_SHARE:
        most = PHYSICS_SHARE / step_cost_s
        raise ConfigError(
            "--physics-rate",
            physics_rate_hz,
            f"this machine takes {step_cost_s * 1e6:.0f} µs per physics step, so realtime runs "
            f"at most {most:.0f} Hz (half its time)",
        )


def step_cost_s(
    plant: Plant, stopwatch: Callable[[], float], steps: int = 20, batches: int = 6
) -> float:
    """The wall time of one physics step of ``plant``, in [s]: the fastest of ``batches``
    batches of ``steps`` steps, after one warm-up batch, so that a moment of load on a busy
    machine (another process preempting this one) does not count as the step's cost. Pass a
    throwaway plant. ``stopwatch`` is e.g. ``time.perf_counter``."""
    dt_s, best = plant.dynamics.config.dt_s, float("inf")
    for i in range(batches + 1):
        t0_s, w0 = plant.t_s, stopwatch()
        plant.run_until(t0_s + steps * dt_s)
        cost = (stopwatch() - w0) / steps
        if i > 0:  # the first batch warms the caches up
            best = min(best, cost)
    return best


class LockstepTimeoutError(TeleopError):
    """No usable CommandBatch (or no state subscriber) within the lockstep timeout."""


@dataclass(frozen=True)
class PlantLoopConfig:
    """How the plant's loop runs.

    Attributes:
        clock: realtime or lockstep.
        rate_hz: JointState rate, and the lockstep tick rate, in [Hz].
        status_rate_hz: PlantStatus rate (plant time), plus one at every mode change, in [Hz].
        duration_s: Stop after this much plant time; None runs until interrupted, in [s].
            Lockstep runs ticks 0 .. round(duration_s * rate_hz) inclusive.
        lockstep_timeout_s: Longest wall-clock wait for a lockstep batch, in [s].
    """

    clock: ClockMode = flag(
        ClockMode.REALTIME,
        help="realtime: physics paced by the wall clock, commands aged by wall_s; lockstep: one "
        "tick per CommandBatch on cmd/lockstep, no sleeping",
    )
    rate_hz: float = flag(
        DEFAULT_RATE_HZ, name="--rate", help="JointState and lockstep tick rate [Hz]"
    )
    status_rate_hz: float = flag(
        10.0, name="--status-rate", help="PlantStatus rate [Hz of plant time], plus mode changes"
    )
    duration_s: float | None = flag(
        None,
        name="--duration",
        help="stop after this much plant time [s]; lockstep runs ticks 0..round(duration*rate)",
        show_default="until SIGINT/SIGTERM",
    )
    lockstep_timeout_s: float = flag(
        LOCKSTEP_TIMEOUT_S,
        name="--lockstep-timeout",
        help="longest wall-clock wait for a lockstep batch or the --wait-for peers [s]",
    )

    def __post_init__(self) -> None:
        object.__setattr__(self, "clock", ClockMode(self.clock))
        for name in ("rate_hz", "status_rate_hz", "lockstep_timeout_s"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise ConfigError(name, v, "must be finite and > 0")
        d = self.duration_s
        if d is not None and not (math.isfinite(d) and d > 0):
            raise ConfigError("duration_s", d, "must be finite and > 0")

    @property
    def lockstep_ticks(self) -> int | None:
        """How many ticks a lockstep run has (None: until interrupted)."""
        return None if self.duration_s is None else tick_count(self.duration_s, self.rate_hz)


class Schedule:
    """Fires once per ``1/rate_hz`` of plant time; late firings are skipped, not bunched."""

    def __init__(self, rate_hz: float) -> None:
        self.rate_hz = rate_hz
        self.next_s = 0.0

    def due(self, t_s: float) -> bool:
        """True (and schedule the next one) if ``t_s`` reached the next firing time."""
        if t_s < self.next_s - TIME_TOL_S:
            return False
        self.next_s = (math.floor(t_s * self.rate_hz + 1e-6) + 1) / self.rate_hz
        return True


class PlantNode:
    """A :class:`Plant` with its messages: states and statuses out, commands and requests in.

    Args:
        plant: The simulated arm behind its gate.
        config: How the loop runs.
        keys: The key expressions.
        transport: Where states and statuses go.
        clock: Stamps ``wall_s``; in realtime also the time the plant follows.
    """

    def __init__(
        self,
        plant: Plant,
        config: PlantLoopConfig,
        keys: Keys,
        transport: Transport,
        clock: Clock,
    ) -> None:
        self.plant = plant
        self.config = config
        self.keys = keys
        self.transport = transport
        self.clock = clock
        self.stopped = False
        self.end_reason: str | None = None
        self.state_seq = 0
        self.status_seq = 0
        self.published_mode: str | None = None
        self.physics_overruns = 0
        self.max_lag_s = 0.0
        self.state_send_delay_s = array("d")  # realtime: sampled instant -> put, per state
        self.batches_other_seq = 0
        self.batches_invalid = 0
        self.queries = 0
        self.tick = 0
        self.statuses = Schedule(config.status_rate_hz)
        self.states_by_mode = dict.fromkeys(MODES, 0)  # published states, by their mode
        self._first_command: tuple[int, int] | None = None  # (HOLD states, states) then
        self._last_command: tuple[int, int] | None = None

    @property
    def mode(self) -> str:
        """INIT, ACTIVE, HOLD, or STOPPED once :meth:`stop` ran."""
        return "STOPPED" if self.stopped else self.plant.gate.mode

    @property
    def done(self) -> bool:
        """True once the run has ended (its duration, or a state that is not finite)."""
        return self.end_reason is not None

    # --- outgoing --------------------------------------------------------------------------

    def status(self) -> PlantStatus:
        """The current mode and counters."""
        g = self.plant.gate.state
        return PlantStatus(
            seq=self.status_seq,
            t_s=max(self.plant.t_s, 0.0),
            wall_s=self.clock.wall_s(),
            mode=self.mode,
            hold_reason=g.hold_reason[:MAX_REASON],
            last_applied_seq=g.last_applied_seq,
            **g.counters,
        )

    def publish_status(self) -> None:
        """Put a PlantStatus on ``status/plant``."""
        self.transport.publish(self.keys.plant_status, encode(self.status()))
        self.status_seq += 1
        self.published_mode = self.mode

    def publish_status_if_mode_changed(self) -> None:
        """Put a PlantStatus at once when the mode differs from the last one published."""
        if self.mode != self.published_mode:
            self.publish_status()

    def publish_state(self, t_s: float) -> bool:
        """Put the JointState stamped ``t_s`` (plant time); False (nothing sent) if not finite."""
        p = self.plant
        if not np.all(np.isfinite(p.x)):
            self.end_reason = f"diverged: the state is not finite at t = {p.t_s:.3f} s"
            return False
        msg = JointState(
            seq=self.state_seq,
            t_s=t_s,
            wall_s=self.clock.wall_s(),
            q=p.x[:NQ],
            qd=p.x[NQ:],
            tau_applied=p.tau_applied,
            mode=self.mode,
            last_cmd_seq=p.gate.state.last_applied_seq,
        )
        self.transport.publish(self.keys.state_raw, encode(msg))
        self.state_seq += 1
        self.states_by_mode[msg.mode] += 1
        return True

    def note_commands(self) -> None:
        """Commands reached the plant now (whatever their fate): the first and the last such
        instants bound the window in which HOLD time counts (:meth:`hold_figures`)."""
        mark = (self.states_by_mode["HOLD"], self.state_seq)
        if self._first_command is None:
            self._first_command = mark
        self._last_command = mark

    def hold_figures(self) -> dict[str, float | None]:
        """How long the plant held while commands were coming, measured on its states.

        ``hold_time_s``: plant time in HOLD between the first and the last command received
        (the HOLD that follows the operator's last command, until the plant is stopped, is not
        counted); ``hold_share``: that time over the whole window (None before any command).
        Resolution: one state period.
        """
        first, last = self._first_command, self._last_command
        if first is None or last is None:
            return {"hold_time_s": 0.0, "hold_share": None}
        held, window = last[0] - first[0], last[1] - first[1]
        return {
            "hold_time_s": held / self.config.rate_hz,
            "hold_share": held / window if window > 0 else 0.0,
        }

    # --- lockstep --------------------------------------------------------------------------

    def start_lockstep(self) -> None:
        """Publish the first status and tick 0's state."""
        self.publish_status()
        self._begin_tick()

    def _begin_tick(self) -> None:
        n = self.config.lockstep_ticks
        if n is not None and self.tick >= n:
            self.end_reason = "duration"
            return
        t_k = float(self.tick) / self.config.rate_hz  # the floats of np.arange(n) / rate
        if not self.publish_state(t_k):
            return
        if self.statuses.due(t_k):
            self.publish_status()

    def on_sample(self, sample: Sample) -> None:
        """Lockstep: a CommandBatch for the current tick integrates it and starts the next.

        Batches with another ``seq`` and invalid payloads (including batches whose times do not
        match the tick) are counted and ignored.
        """
        if self.done:
            return
        batch = self._check_batch(sample.payload)
        if batch is None:
            return
        t_next = float(self.tick + 1) / self.config.rate_hz
        arrivals = [Arrival(r, p, r) for r, p in zip(batch.release_s, batch.commands, strict=True)]
        if arrivals:
            self.note_commands()
        self.plant.run_until(t_next, arrivals)
        self.publish_status_if_mode_changed()
        self.tick += 1
        self._begin_tick()

    def _check_batch(self, payload: bytes) -> CommandBatch | None:
        try:
            batch = decode(payload, expected=CommandBatch)
        except DecodeError:
            self.batches_invalid += 1
            return None
        if batch.seq != self.tick:
            self.batches_other_seq += 1
            return None
        rate = self.config.rate_hz
        t_k, t_next = float(self.tick) / rate, float(self.tick + 1) / rate
        if abs(batch.t_s - t_k) > TIME_TOL_S or any(r >= t_next for r in batch.release_s):
            self.batches_invalid += 1
            return None
        return batch

    def lockstep_stall(self) -> str:
        """What the lockstep loop was waiting for, for its timeout message."""
        t_k = self.tick / self.config.rate_hz
        return (
            f"lockstep: no command batch for tick {self.tick} (t = {t_k:.3f} s) (ignored so far: "
            f"{self.batches_other_seq} with another seq, {self.batches_invalid} invalid)"
        )

    # --- realtime --------------------------------------------------------------------------

    def arrivals(self, inbox: Inbox, first: Sample | None, t_s: float) -> list[Arrival]:
        """``first`` and every command waiting (up to MAX_DRAIN), aged by the clock's wall time.

        Each arrives at the plant time its transport received it (``Sample.t_recv_s``, stamped
        by the subscriber's callback thread with the same clock), not when this loop woke up to
        take it: the loop's wake-up is the simulator's latency, not the arm's. The times are kept
        in queue order and within [the plant's time, ``t_s``] (a sample stamped before the plant's
        clock was reset, or while the last pass integrated past it, arrives at once).
        """
        out: list[Arrival] = []
        t = self.plant.t_s
        s = first
        while s is not None:
            t = min(max(t, s.t_recv_s), t_s)
            out.append(Arrival(t, s.payload, self.clock.wall_s()))
            s = inbox.get_nowait() if len(out) < MAX_DRAIN else None
        if out:
            self.note_commands()
        return out

    def note_sent(self, delay_s: float) -> None:
        """Realtime: a state went out ``delay_s`` after its sampled instant, in [s]."""
        if len(self.state_send_delay_s) < MAX_SAMPLES:
            self.state_send_delay_s.append(delay_s)

    def note_lag(self, lag_s: float) -> None:
        """Realtime: a due state or status went out ``lag_s`` after its due time, in [s]."""
        self.max_lag_s = max(self.max_lag_s, lag_s)
        if lag_s > OVERRUN_S:
            self.physics_overruns += 1

    # --- control ---------------------------------------------------------------------------

    def serve(self, queries: Queries) -> None:
        """Answer the waiting ``plant/control`` requests, up to MAX_QUERIES_PER_PASS of them (the
        rest on the next pass)."""
        for query in waiting(queries):
            self.queries += 1
            reply = self.control(query.payload)
            if isinstance(reply, str):
                query.reply_err(reply)
            else:
                query.reply(reply)
            self.publish_status_if_mode_changed()

    def control(self, payload: bytes | None) -> bytes | str:
        """Apply one PlantControl; the encoded PlantStatus after it, or a one-line error."""
        if payload is None:
            return "plant/control: the query needs a plant_control payload"
        try:
            req = decode(payload, expected=PlantControl)
        except DecodeError as exc:
            return " ".join(f"plant/control: {exc}".split())[:MAX_REASON]
        if req.op == "model":
            return f"plant/control: ask {self.keys.plant_model} for the model"
        if req.op == "rearm":
            self.plant.rearm(self.stamp_now_s())
        elif req.op == "hold" and self.plant.gate.mode != "HOLD":
            self.plant.request_hold("hold requested on plant/control")
        return encode(self.status())

    def stamp_now_s(self) -> float:
        """Now on the clock the gate ages commands against: Unix time in realtime (``wall_s``
        stamps), plant time in lockstep (``t_s``)."""
        return self.clock.wall_s() if self.plant.gate.config.stamp == "wall_s" else self.plant.t_s

    # --- model -----------------------------------------------------------------------------

    def serve_model(self, queries: Queries) -> None:
        """Answer the waiting ``plant/model`` queries (up to MAX_QUERIES_PER_PASS a pass) with
        the encoded PlantModel, or a one-line error. The query is a bare get or carries a
        PlantControl with op "model"; nothing changes (under ``--secure`` every role may ask)."""
        for query in waiting(queries):
            self.queries += 1
            try:
                if query.payload and decode(query.payload, PlantControl).op != "model":
                    raise DecodeError("op must be 'model' (or send no payload)")
                t_s, wall_s = max(self.plant.t_s, 0.0), self.clock.wall_s()
                reply = encode(self.plant.model(self.config.rate_hz, t_s, wall_s))
            except TeleopError as exc:
                query.reply_err(" ".join(f"plant/model: {exc}".split())[:MAX_REASON])
            else:
                query.reply(reply)

    # --- stopping --------------------------------------------------------------------------

    def stop(self, reason: str) -> None:
        """Hold the arm where it is and publish the final PlantStatus (mode STOPPED)."""
        self.plant.request_hold(f"stopped: {reason}")
        self.stopped = True
        self.publish_status()

    def report(self, exit_reason: str, wall_s: float, cpu_s: float) -> dict[str, object]:
        """The final status fields plus the loop's own counters, for ``--report``."""
        st = self.status()
        out: dict[str, object] = {"mode": st.mode, "hold_reason": st.hold_reason}
        out.update({name: getattr(st, name) for name in PlantStatus.COUNTERS})
        out.update(
            last_applied_seq=st.last_applied_seq,
            t_s=float(self.plant.t_s),
            **self.hold_figures(),
            states_by_mode=dict(self.states_by_mode),
            physics_overruns=self.physics_overruns,
            max_lag_s=float(self.max_lag_s),
            state_send_delay_s=summary(self.state_send_delay_s),
            states_published=self.state_seq,
            statuses_published=self.status_seq,
            queries=self.queries,
            batches_other_seq=self.batches_other_seq,
            batches_invalid=self.batches_invalid,
            exit_reason=exit_reason,
            wall_time_s=wall_s,
            cpu_time_s=cpu_s,
        )
        return out


def run_realtime(node: PlantNode, inbox: Inbox, queries: Queries) -> None:
    """Follow ``node.clock`` with the physics until the duration ends (or forever).

    Event-driven: the loop blocks until the next command arrives or the next state or status is
    due, then integrates the physics (on its fixed grid) up to the present and delivers the
    command at its arrival instant. It also wakes :data:`CATCH_UP_S` before each due state or
    status to integrate up to then. The clock's t = 0 is plant time 0: start it just before
    calling.
    """
    plant, clock, cfg = node.plant, node.clock, node.config
    models = node.transport.queryable(node.keys.plant_model)
    end = math.inf if cfg.duration_s is None else cfg.duration_s
    states = Schedule(cfg.rate_hz)
    states.due(plant.t_s)
    plant.gate.begin(node.stamp_now_s())  # a command made for an earlier plant is stale
    node.publish_state(plant.t_s)
    while plant.t_s < end - TIME_TOL_S and not node.done:
        due = min(states.next_s, node.statuses.next_s, end)
        catch_up = due - CATCH_UP_S
        wake = catch_up if plant.t_s < catch_up - TIME_TOL_S else due
        first = inbox.get(max(wake - clock.now_s(), 0.0))
        with shielded():  # every command taken meets the gate before a stop takes effect
            now = min(clock.now_s(), end)
            plant.run_until(now, node.arrivals(inbox, first, now))
            node.serve(queries)
            node.serve_model(models)
            node.publish_status_if_mode_changed()
            if states.due(plant.t_s) and node.publish_state(plant.t_s):
                node.note_sent(clock.now_s() - plant.t_s)
            if node.statuses.due(plant.t_s):
                node.publish_status()
            if now >= due - TIME_TOL_S:  # something was due: how late, after all this work?
                node.note_lag(clock.now_s() - due)
    if node.end_reason is None:
        node.end_reason = "duration"


def run_lockstep(node: PlantNode, inbox: Inbox, queries: Queries) -> None:
    """Lockstep over a real transport: wait for a state subscriber, then tick on each batch.

    Raises:
        LockstepTimeoutError: no subscriber of ``state/raw``, or no batch for a tick, in time.
    """
    clock, timeout_s = node.clock, node.config.lockstep_timeout_s
    models = node.transport.queryable(node.keys.plant_model)

    def serve() -> None:
        node.serve(queries)
        node.serve_model(models)

    deadline = clock.now_s() + timeout_s
    # The first state must not be lost: it is the only message that starts the lockstep chain.
    while node.transport.subscriber_count(node.keys.state_raw) == 0:
        serve()
        if clock.now_s() > deadline:
            raise LockstepTimeoutError(
                f"lockstep: nobody subscribed to {node.keys.state_raw} within {timeout_s:g} s"
            )
        clock.sleep_until(clock.now_s() + POLL_S)
    node.start_lockstep()
    serve_lockstep(
        node.on_sample,
        lambda: node.done,
        inbox,
        clock,
        timeout_s,
        serve=serve,
        stalled=lambda: LockstepTimeoutError(node.lockstep_stall()),
        started=True,
    )


__all__ = [
    "MAX_PHYSICS_RATE_HZ",
    "LockstepTimeoutError",
    "PlantLoopConfig",
    "PlantNode",
    "Schedule",
    "check_physics_rate",
    "run_lockstep",
    "run_realtime",
    "step_cost_s",
]
