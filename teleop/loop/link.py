"""The link's side of the loop: two impairment models between operator and plant.

:class:`LinkNode` owns the command-path and the state-path :class:`~teleop.link.LinkModel`,
decodes payloads only to read their ``seq`` (in realtime with
:func:`~teleop.messages.decode_seq`: the framing, type and seq checked, the rest being the
receiver's to check; in lockstep whole, for their time too), forwards the exact bytes, makes
one LinkTelemetry record per message (published in LinkTelemetryBatch messages:
:meth:`LinkNode.flush_telemetry`), publishes one ``link/changes`` record per settings change,
and answers ``link/control``. Its transport and clock are arguments.

**Realtime**: every payload is submitted at its receive time on the link's clock, on the
transport's callback thread of its subscriber (:meth:`LinkNode.arrive`), and published at its
release time. A message due at once (a path with no delay: the state path by default) goes out
from that thread, without waiting for the loop to wake up. The loop (:func:`run_realtime`)
publishes the delayed ones: it sleeps until the next release (or until an arrival moves it
earlier), and spends the last stretch before it polling the clock, because a timed wait
oversleeps: that stretch (:class:`SpinMargin`) is learned from the loop's own waits, and the
loop's timer slack is 1 ns.
One lock makes each arrival, release and control request atomic. ``realized_delay_s`` is
publish time minus receive time on that clock; ``chosen_delay_s`` is the model's.

**Lockstep** (:mod:`teleop.loop.lockstep`, steps 2 and 4): a state is submitted at its ``t_s``
and answered by one StateBatch; a command is submitted at its ``t_s`` and answered by one
CommandBatch. Nothing sleeps; ``realized_delay_s`` is the simulated release time minus the
send time.

**Runtime changes**: a ``set`` applies to every message the link receives after the instant the
request is handled (the link's clock then; in lockstep, the latest simulated time it has seen);
queued messages keep their release times; relative ramps start at that instant.

**Ground truth**: the base delay d(t) each message got, and the delay each delivered one took,
are kept per path by ``seq`` (:meth:`LinkNode.truth`): the trace's ``delay_true_s`` is joined
from them (the command path's base delay, the state path's realized one).
"""

from __future__ import annotations

import math
import os
import threading
import time
from array import array
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from teleop.clock import DEFAULT_RATE_HZ, Clock, ClockMode
from teleop.control.history import BREAKPOINT_TOL_S
from teleop.errors import ConfigError, DecodeError, TeleopError
from teleop.link import LinkConfig, LinkModel
from teleop.link.records import Delivery, Drop
from teleop.loop.lockstep import LOCKSTEP_TIMEOUT_S, serve_lockstep
from teleop.messages import (
    MAX_TELEMETRY_RECORDS,
    CommandBatch,
    JointState,
    Keys,
    LinkControl,
    LinkTelemetry,
    LinkTelemetryBatch,
    NoCommand,
    StateBatch,
    StateRoute,
    TorqueCommand,
    decode,
    decode_seq,
    encode,
)
from teleop.settings.flags import flag
from teleop.settings.link import apply_settings, settings_of, wire_settings
from teleop.stats import MAX_SAMPLES, summary
from teleop.transport.base import Inbox, Queries, Sample, Transport, waiting
from teleop.transport.placement import runs_realtime_policy
from teleop.transport.signals import shielded
from teleop.transport.wakeup import tighten_timer_slack

COMMAND = "command"
STATE = "state"

SPIN_S = 4e-4
"""Longest stretch before a release [s] spent polling the clock instead of in a timed wait, and
the stretch until the loop has measured its waits (:class:`SpinMargin`): on the 2-vCPU test VM
a timed wait oversleeps by 0.02-0.25 ms at the median (p90 0.06-0.35 ms), by the VM's spell,
its timer slack and whether idle CPUs halt (docs/performance.md)."""
SPIN_MIN_S = 5e-5
"""Shortest such stretch [s]."""
SPIN_SAFETY_S = 2e-5
"""Added to the measured oversleep [s]."""
SPIN_WINDOW = 256
"""Timed waits the stretch is measured over (the latest)."""
SPIN_QUANTILE = 0.5
"""The share of those waits the stretch covers: their median. Covering nine in ten (0.9) kept
the loop polling 0.17-0.19 ms before each release in the demo, 1.3 % of a core at 100 Hz more
than the median does, for about 30 µs less lateness on average (docs/performance.md)."""
YIELD_ABOVE_S = 1e-4
"""While polling, yield (the GIL and the CPU) only when more than this is left [s]."""
IDLE_WAIT_S = 0.05
"""Longest single wait [s] when nothing is queued: control requests are served this often."""
TELEMETRY_BATCH = 32
"""Records that make the link publish its telemetry batch at once."""
TELEMETRY_MAX_AGE_S = 0.05
"""How long a record waits for its batch [s] on the link's clock (``now_s``; in-process lockstep:
simulated time); in realtime up to :data:`TELEMETRY_RIDE_S` more (:func:`loop_wait_s`)."""
TELEMETRY_RIDE_S = 0.02
"""Realtime: a batch due no more than this [s] before the loop wakes for a release goes out
then, rather than waking the loop on its own: with commands coming faster than 50 Hz a release
comes within it, so the loop wakes for the releases only (a wake-up costs more than the batch's
put here: docs/performance.md)."""


@dataclass(frozen=True)
class LinkLoopConfig:
    """How the link's loop runs.

    Attributes:
        clock: realtime or lockstep.
        rate_hz: Lockstep tick rate in [Hz]: tick k ends at ``(k + 1) / rate_hz``.
        command: Impairment of the command path at start.
        state: Impairment of the state path at start (default: none).
        seed: Seed of the command-path model; the state path's seed derives from it.
        lockstep_timeout_s: Lockstep: longest wall wait for the next message once started, [s].
    """

    clock: ClockMode = flag(
        ClockMode.REALTIME,
        help="realtime: wall clock, messages released at their release time; lockstep: one "
        "StateBatch and one CommandBatch per plant tick, nothing sleeps",
    )
    rate_hz: float = flag(DEFAULT_RATE_HZ, name="--rate", help="lockstep tick rate [Hz]")
    command: LinkConfig = field(default_factory=LinkConfig)
    state: LinkConfig = field(default_factory=LinkConfig)
    seed: int = flag(0, help="seed of the impairment model")
    lockstep_timeout_s: float = flag(
        LOCKSTEP_TIMEOUT_S,
        name="--lockstep-timeout",
        help="lockstep: longest wait for the next state or command once started [s]",
    )

    def __post_init__(self) -> None:
        object.__setattr__(self, "clock", ClockMode(self.clock))
        if not (math.isfinite(self.rate_hz) and self.rate_hz > 0):
            raise ConfigError("rate_hz", self.rate_hz, "must be a finite rate > 0 [Hz]")
        if not (math.isfinite(self.lockstep_timeout_s) and self.lockstep_timeout_s > 0):
            raise ConfigError("lockstep_timeout_s", self.lockstep_timeout_s, "must be > 0 [s]")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ConfigError("seed", self.seed, "must be an integer >= 0")

    @property
    def state_seed(self) -> int:
        """Seed of the state-path model, independent of the command path's."""
        return int(np.random.SeedSequence(self.seed, spawn_key=(1,)).generate_state(1)[0])


def check_state_route(
    route: StateRoute, clock: ClockMode, state: LinkConfig, impairment_flag: str
) -> None:
    """Refuse states sent directly (:attr:`StateRoute.DIRECT`) in lockstep, where the link
    is the protocol's hub, or with a state-path impairment, which only the link applies.

    Raises:
        ConfigError: naming ``--states`` (``impairment_flag``: the flag that set ``state``).
    """
    if route is StateRoute.DIRECT:
        if clock is not ClockMode.REALTIME:
            raise ConfigError("--states", "direct", "is for the realtime clock")
        if state != LinkConfig():
            raise ConfigError(
                "--states", "direct", f"leaves the states alone: no {impairment_flag} with it"
            )


class PathStats:
    """What the loop measures on one path, beyond the model's own counters."""

    def __init__(self) -> None:
        self.undecodable = 0  # realtime: not framed as the path's type, or no valid seq
        self.delivered = 0
        self.sum_chosen_s = 0.0
        self.sum_realized_s = 0.0
        self.max_realized_s: float | None = None
        self.release_error_s = array("d")  # forward time - scheduled release, every copy
        self.truth_seq = array("q")  # seq -> base delay d(t_send) of every submitted message
        self.truth_base_s = array("d")
        self.truth_realized_s = array("d")  # ... and the delay its original took (NaN: none)
        self._pending: dict[int, int] = {}  # seq -> its row, submitted and not yet delivered

    def submitted(self, seq: int, base_s: float) -> None:
        """Record the base delay a message got (ground truth for the trace)."""
        if seq >= 0 and len(self.truth_seq) < MAX_SAMPLES:
            self._pending[seq] = len(self.truth_seq)  # a reused seq (a new plant): the newest
            self.truth_seq.append(seq)
            self.truth_base_s.append(base_s)
            self.truth_realized_s.append(math.nan)

    def dropped(self, seq: int) -> None:
        """A submitted message will not be delivered: it took no delay."""
        self._pending.pop(seq, None)

    def forwarded(self, d: Delivery, realized_s: float, release_error_s: float) -> None:
        """Record one forwarded copy: delay stats for originals, timing error for all."""
        if len(self.release_error_s) < MAX_SAMPLES:
            self.release_error_s.append(release_error_s)
        if d.fate != "delivered":
            return
        row = self._pending.pop(d.seq, None) if d.seq >= 0 else None
        if row is not None:
            self.truth_realized_s[row] = realized_s
        self.delivered += 1
        self.sum_chosen_s += d.chosen_delay_s
        self.sum_realized_s += realized_s
        if self.max_realized_s is None or realized_s > self.max_realized_s:
            self.max_realized_s = realized_s

    def summary(self) -> dict[str, object]:
        """Means, max and release-error figures, as plain JSON values."""
        n = self.delivered
        return {
            "undecodable": self.undecodable,
            "mean_chosen_delay_s": self.sum_chosen_s / n if n else None,
            "mean_realized_delay_s": self.sum_realized_s / n if n else None,
            "max_realized_delay_s": self.max_realized_s,
            "release_error_s": summary(self.release_error_s),
        }


class ControlRejectedError(TeleopError):
    """A control request the link refuses; the message is the one-line reason."""


class LinkNode:
    """The link's bookkeeping around its two models.

    In realtime, arrivals come on the transport's threads (:meth:`arrive`) while the loop
    releases: both hold :attr:`lock` while they touch the node. In lockstep one thread does all.

    Args:
        config: How the loop runs.
        keys: The key expressions.
        transport: Where forwarded payloads, batches, telemetry and change records go.
        clock: Realtime: receive, release and forward times. Both: the ``wall_s`` stamps.
    """

    def __init__(
        self, config: LinkLoopConfig, keys: Keys, transport: Transport, clock: Clock
    ) -> None:
        self.config = config
        self.keys = keys
        self.transport = transport
        self.clock = clock
        self.models = {
            COMMAND: LinkModel(config.command, seed=config.seed),
            STATE: LinkModel(config.state, seed=config.state_seed),
        }
        self.stats = {COMMAND: PathStats(), STATE: PathStats()}
        self.changes: list[dict[str, object]] = []
        self.sim_time_s = 0.0  # lockstep: the latest simulated time seen
        self._telemetry_seq = 0
        self._batch_seq = 0
        self._records: list[bytes] = []  # encoded LinkTelemetry records not yet published
        self._records_since_s = 0.0  # clock time of the oldest of them
        self._change_seq = 0
        self._reply_seq = 0
        self._operator_started = False  # lockstep: a state has reached the operator
        self._awaiting: tuple[int, float] | None = None  # lockstep: (tick, t_k) of the command
        self.no_command_ticks = 0  # lockstep: ticks the operator answered with a NoCommand
        self.lock = threading.Lock()  # realtime: arrivals (transport threads) and the loop
        self.wake = threading.Event()  # realtime: set when an arrival moves the next release
        self.stopped = False  # realtime: arrivals after stop() are not taken
        self.failure: BaseException | None = None  # realtime: what an arrival raised

    # -- realtime --------------------------------------------------------------------------------

    def receive(self, channel: str, payload: bytes, t_s: float) -> None:
        """Submit a payload received at ``t_s`` [s]; drops are reported at once."""
        seq = self._seq_of(channel, payload)
        self._submit(channel, payload, t_s, -1 if seq is None else seq)

    def arrive(self, channel: str, payload: bytes) -> None:
        """Realtime, on a subscriber's callback thread: submit ``payload`` now, publish at once
        whatever is due (a message of a path with no delay), and set :attr:`wake` if the next
        release moved earlier than the one the loop waits for, or a new telemetry batch was
        started. Nothing is taken once :meth:`stop` has run; an exception is kept in
        :attr:`failure` for the loop to raise, never lost in a thread.
        """
        try:
            with self.lock:
                if self.stopped:
                    return
                before, held = self.next_release_s(), bool(self._records)
                self.receive(channel, payload, self.clock.now_s())  # stamped in order, locked
                nxt = self.next_release_s()
                if nxt is not None and nxt <= self.clock.now_s():
                    self.release_due()
                    nxt = self.next_release_s()
                self.flush_telemetry()
                new_batch = not held and bool(self._records)  # the loop must flush it in time
            if new_batch or (nxt is not None and (before is None or nxt < before)):
                self.wake.set()
        except Exception as exc:  # noqa: BLE001 - handed to the loop, which raises it
            self.failure = self.failure or exc
            self.wake.set()

    def stop(self) -> None:
        """Take no more arrivals (realtime: the counters then stay put for the report) and
        publish the telemetry records still held."""
        with self.lock:
            self.stopped = True
            self.flush_telemetry(force=True)

    def telemetry_due_s(self) -> float:
        """When the records held are due to go out, on the clock [s] (inf: none held); in realtime
        they may wait up to TELEMETRY_RIDE_S more for a release (:func:`loop_wait_s`)."""
        return self._records_since_s + TELEMETRY_MAX_AGE_S if self._records else math.inf

    def flush_telemetry(self, force: bool = False) -> None:
        """Publish the records held as one LinkTelemetryBatch if there are TELEMETRY_BATCH of
        them, the oldest has waited TELEMETRY_MAX_AGE_S, or ``force``."""
        if not self._records or not (
            force
            or len(self._records) >= TELEMETRY_BATCH
            or self.clock.now_s() >= self.telemetry_due_s()
        ):
            return
        batch = LinkTelemetryBatch(
            seq=self._batch_seq,
            t_s=max(0.0, self.now_s()),
            wall_s=self.clock.wall_s(),
            records=self._records,
        )
        self._records = []
        self._batch_seq += 1
        self.transport.publish(self.keys.link_telemetry, encode(batch))

    def next_release_s(self) -> float | None:
        """The earliest scheduled release over both paths [s], or None."""
        times = [t for m in self.models.values() if (t := m.next_release_s()) is not None]
        return min(times) if times else None

    def release_due(self) -> None:
        """Publish everything due now, payloads first, then their telemetry."""
        sent: list[tuple[str, Delivery, float]] = []
        for channel, model in self.models.items():
            key = self.keys.command if channel == COMMAND else self.keys.state
            for d in model.pop_due(self.clock.now_s()):
                t_fwd = self.clock.now_s()
                self.transport.publish(key, d.payload)
                sent.append((channel, d, t_fwd))
        for channel, d, t_fwd in sent:
            realized = max(0.0, t_fwd - d.t_send_s)
            self.stats[channel].forwarded(d, realized, t_fwd - d.release_s)
            if d.seq >= 0:
                self._telemetry(channel, d.seq, d.fate, d.chosen_delay_s, realized, t_fwd)

    # -- lockstep --------------------------------------------------------------------------------

    @property
    def done(self) -> bool:
        """A link never ends by itself; its process stops it."""
        return False

    def on_sample(self, sample: Sample) -> None:
        """Lockstep: a state (step 2) or a command (step 4) of the current tick.

        Raises:
            TeleopError: a payload does not decode or comes out of turn: lockstep cannot go on.
        """
        if sample.key == self.keys.state_raw:
            self._lockstep_state(sample.payload)
        elif sample.key == self.keys.command_raw:
            self._lockstep_command(sample.payload)
        self.flush_telemetry()

    def _lockstep_state(self, payload: bytes) -> None:
        try:
            state = decode(payload, expected=JointState)
        except DecodeError as e:
            self.stats[STATE].undecodable += 1
            raise TeleopError(f"lockstep: undecodable state on state/raw ({e})") from None
        if self._awaiting is not None:
            raise TeleopError(
                f"lockstep: state seq={state.seq} while the command of tick "
                f"{self._awaiting[0]} is awaited"
            )
        k, t_k = state.seq, state.t_s
        self.sim_time_s = max(self.sim_time_s, t_k)
        self._submit(STATE, payload, t_k, state.seq)
        released = self.models[STATE].pop_due(t_k + BREAKPOINT_TOL_S)
        batch = StateBatch(
            seq=k, t_s=t_k, wall_s=self.clock.wall_s(), states=[d.payload for d in released]
        )
        self.transport.publish(self.keys.state_lockstep, encode(batch))
        for d in released:
            self.stats[STATE].forwarded(d, d.latency_s, 0.0)
            if d.seq >= 0:
                self._operator_started = True
                self._telemetry(STATE, d.seq, d.fate, d.chosen_delay_s, d.latency_s, t_k)
        if self._operator_started:
            self._awaiting = (k, t_k)
        else:
            self._command_batch(k, t_k)

    def _lockstep_command(self, payload: bytes) -> None:
        try:
            cmd = decode(payload)
            if not isinstance(cmd, TorqueCommand | NoCommand):
                raise DecodeError(f"a {cmd.TYPE}, not a torque_command or no_command")
        except DecodeError as e:
            self.stats[COMMAND].undecodable += 1
            raise TeleopError(f"lockstep: undecodable command on cmd/raw ({e})") from None
        if self._awaiting is None:
            raise TeleopError(f"lockstep: command seq={cmd.seq} arrived when none was awaited")
        k, t_k = self._awaiting
        if abs(cmd.t_s - t_k) > 1e-9:
            raise TeleopError(f"lockstep: command seq={cmd.seq} stamped {cmd.t_s}, tick {t_k}")
        self._awaiting = None
        if isinstance(cmd, NoCommand):  # the operator sends nothing this tick (the plant holds)
            self.no_command_ticks += 1
            self._command_batch(k, t_k)
            return
        try:
            self._submit(COMMAND, payload, cmd.t_s, cmd.seq)
        except ValueError as e:
            raise TeleopError(f"lockstep: command seq={cmd.seq}: {e}") from None
        self._command_batch(k, t_k)

    def _command_batch(self, k: int, t_k: float) -> None:
        up_to_s = float(k + 1) / self.config.rate_hz
        # A release within 1e-12 s of the tick's end belongs to the next tick, whose first
        # instant it is.
        released = self.models[COMMAND].pop_due(up_to_s - BREAKPOINT_TOL_S)
        batch = CommandBatch(
            seq=k,
            t_s=t_k,
            wall_s=self.clock.wall_s(),
            up_to_s=up_to_s,
            release_s=[d.release_s for d in released],
            commands=[d.payload for d in released],
        )
        self.transport.publish(self.keys.command_lockstep, encode(batch))
        for d in released:
            self.stats[COMMAND].forwarded(d, d.latency_s, 0.0)
            self._telemetry(COMMAND, d.seq, d.fate, d.chosen_delay_s, d.latency_s, t_k)

    # -- both ------------------------------------------------------------------------------------

    def _submit(self, channel: str, payload: bytes, t_s: float, seq: int) -> None:
        for record in self.models[channel].submit(payload, t_s, seq):
            if record.fate != "duplicate":
                self.stats[channel].submitted(seq, record.base_delay_s)
            if isinstance(record, Drop) and seq >= 0:
                self.stats[channel].dropped(seq)
                self._telemetry(channel, seq, "dropped", record.base_delay_s, None, t_s)

    def _seq_of(self, channel: str, payload: bytes) -> int | None:
        expected = TorqueCommand if channel == COMMAND else JointState
        try:
            return decode_seq(payload, expected)  # the content is the receiver's to check
        except DecodeError:
            self.stats[channel].undecodable += 1
            return None

    def _telemetry(
        self,
        channel: str,
        msg_seq: int,
        fate: str,
        chosen_s: float,
        realized_s: float | None,
        t_s: float,
    ) -> None:
        msg = LinkTelemetry(
            seq=self._telemetry_seq,
            t_s=max(0.0, t_s),
            wall_s=self.clock.wall_s(),
            channel=channel,
            msg_seq=msg_seq,
            fate=fate,
            chosen_delay_s=chosen_s,
            realized_delay_s=realized_s,
        )
        self._telemetry_seq += 1
        if not self._records:
            self._records_since_s = self.clock.now_s()
        self._records.append(encode(msg))
        if len(self._records) >= MAX_TELEMETRY_RECORDS:
            self.flush_telemetry(force=True)

    def truth(self, channel: str, realized: bool = False) -> dict[int, float]:
        """seq -> the base delay d(t_send) [s] the path gave each message (the ground truth);
        ``realized``: the delay each delivered message took (its original: jitter and a
        FIFO wait included, in lockstep exactly), for the state path's truth."""
        st = self.stats[channel]
        values = st.truth_realized_s if realized else st.truth_base_s
        return {s: v for s, v in zip(st.truth_seq, values, strict=True) if not math.isnan(v)}

    # -- control ---------------------------------------------------------------------------------

    def now_s(self) -> float:
        """The link's notion of now [s]: its clock, or the latest simulated time in lockstep."""
        if self.config.clock is ClockMode.LOCKSTEP:
            return self.sim_time_s
        return self.clock.now_s()

    def serve(self, queries: Queries) -> None:
        """Answer the waiting ``link/control`` requests, up to MAX_QUERIES_PER_PASS of them (the
        rest on the next pass)."""
        for query in waiting(queries):
            try:
                query.reply(self.control(query.payload))
            except ControlRejectedError as e:
                query.reply_err(str(e))

    def control(self, payload: bytes | None) -> bytes:
        """Answer one ``link/control`` request; a ``set`` takes effect now (module docstring).

        Args:
            payload: The encoded LinkControl; None (a bare get) reads the settings.

        Returns:
            The encoded reply, ``LinkControl(op="get")`` with the settings now in force and
            ``t_s`` = the change instant (``set``) or now (``get``).

        Raises:
            ControlRejectedError: the request does not decode or a setting is invalid (one line).
        """
        try:
            request = None if payload is None else decode(payload, expected=LinkControl)
        except DecodeError as e:
            raise ControlRejectedError(f"link/control: {e}") from None
        model = self.models[COMMAND]
        at_s = self.now_s()
        if request is not None and request.op == "set":
            try:
                new = apply_settings(model.config, dict(request.settings), at_s)
                record = model.change(new, at_s)
            except (ConfigError, ValueError) as e:
                raise ControlRejectedError(one_line(str(e))) from None
            old_text, new_text = settings_of(record.old), settings_of(record.new)
            self.changes.append(
                {
                    "effective_s": record.effective_s,
                    "requested": dict(request.settings),
                    "old": old_text,
                    "new": new_text,
                    "changed": {
                        k: [old_text.get(k), new_text.get(k)]
                        for k in {**old_text, **new_text}
                        if old_text.get(k) != new_text.get(k)
                    },
                }
            )
            change = LinkControl(
                seq=self._change_seq,
                t_s=record.effective_s,
                wall_s=self.clock.wall_s(),
                op="set",
                settings=wire_settings(new_text),
            )
            self._change_seq += 1
            self.transport.publish(self.keys.link_changes, encode(change))
        reply = LinkControl(
            seq=self._reply_seq,
            t_s=at_s,
            wall_s=self.clock.wall_s(),
            op="get",
            settings=wire_settings(settings_of(model.config)),
        )
        self._reply_seq += 1
        return encode(reply)

    # -- report ----------------------------------------------------------------------------------

    def report(self) -> dict[str, object]:
        """The exit report: per path the model counters, the measured delays and timing, and
        the ground truth (``truth``: ``seq``, ``base_delay_s`` and ``realized_delay_s`` lists,
        the last None for a message never delivered)."""
        channels = {}
        for name, model in self.models.items():
            c = model.counters()
            st = self.stats[name]
            channels[name] = {
                "submitted": c.submitted,
                "delivered": c.delivered,
                "dropped": c.dropped,
                "duplicated": c.duplicated,
                "queued": c.queued,
                **st.summary(),
                "model_counters": c.as_dict(),
                "truth": {
                    "seq": list(st.truth_seq),
                    "base_delay_s": list(st.truth_base_s),
                    "realized_delay_s": [
                        None if math.isnan(v) else v for v in st.truth_realized_s
                    ],  # fmt: skip
                },
            }
        return {
            "clock": self.config.clock.value,
            "rate_hz": self.config.rate_hz,
            "seed": self.config.seed,
            "settings": settings_of(self.models[COMMAND].config),
            "state_settings": settings_of(self.models[STATE].config),
            "changes": self.changes,
            "no_command_ticks": self.no_command_ticks,
            "channels": channels,
        }


def one_line(text: str) -> str:
    """``text`` with line breaks folded, for error replies and stderr."""
    return " ".join(text.split())


# -- loops -----------------------------------------------------------------------------------------


class SpinMargin:
    """How long before a release the loop stops sleeping and polls the clock, in [s].

    The :data:`SPIN_QUANTILE` quantile (the median) of the oversleep of the loop's last
    :data:`SPIN_WINDOW` timed waits, plus :data:`SPIN_SAFETY_S`, within [:data:`SPIN_MIN_S`,
    :data:`SPIN_S`]; :data:`SPIN_S` until 32 waits are measured. So a release is late only when
    its wait oversleeps more than half of the recent ones did, and then by the excess only; the
    polling, paid at every release, stays short.
    (The waits' tail is the machine's: on the test VM their 99th percentile was about 1.2 ms,
    past any spin worth paying for; the release error's 99th percentile is that tail either
    way.)

    Attributes:
        s: The stretch now in force [s].
    """

    def __init__(self) -> None:
        self._over = np.zeros(SPIN_WINDOW)
        self._n = 0
        self.s = SPIN_S

    def observe(self, oversleep_s: float) -> None:
        """A timed wait ended ``oversleep_s`` [s] after it was due (negative: early)."""
        self._over[self._n % SPIN_WINDOW] = max(0.0, oversleep_s)
        self._n += 1
        if self._n >= 32 and self._n % 16 == 0:
            q = float(np.quantile(self._over[: min(self._n, SPIN_WINDOW)], SPIN_QUANTILE))
            self.s = min(SPIN_S, max(SPIN_MIN_S, q + SPIN_SAFETY_S))


def spin_pause() -> Callable[[], None]:
    """What the calling thread does between two polls of a spin to let others run.

    Under a real-time policy (the demo's ``--priority``): ``sched_yield``, which hands the CPU
    to a runnable thread of the same priority; ``time.sleep(0)`` would keep it, and the link's
    callback threads would wait for the whole spin. Under the normal policy: ``time.sleep(0)``,
    which lets the GIL go but keeps the CPU (there a ``sched_yield`` can hand the CPU to a busy
    task, the operator's tick for one, for a whole time slice). Both release the GIL.
    """
    return os.sched_yield if runs_realtime_policy() else _sleep0


def _sleep0() -> None:
    time.sleep(0)


def wait_until(clock: Clock, t_s: float, pause: Callable[[], None] = _sleep0) -> None:
    """Poll ``clock`` until ``t_s`` [s], calling ``pause`` (:func:`spin_pause`) while more than
    YIELD_ABOVE_S is left."""
    while (remaining := t_s - clock.now_s()) > 0:
        if remaining > YIELD_ABOVE_S:
            pause()


def loop_wait_s(now_s: float, release_s: float | None, spin_s: float, flush_s: float) -> float:
    """How long the realtime loop waits [s], at ``now_s``, with the next release at
    ``release_s`` (None: none queued) polled for over its last ``spin_s``, and the telemetry
    batch due at ``flush_s`` (inf: nothing held): until the release's spin starts, or the
    batch's due time if that comes more than :data:`TELEMETRY_RIDE_S` earlier, and never more
    than :data:`IDLE_WAIT_S` (control requests are served after each wait). May be <= 0: do
    not wait."""
    wait = min(IDLE_WAIT_S, flush_s - now_s)
    if release_s is None:
        return wait
    wake = release_s - spin_s - now_s
    if wake <= flush_s - now_s + TELEMETRY_RIDE_S:  # the batch rides on the release's wake-up
        return min(IDLE_WAIT_S, wake)
    return min(wait, wake)


def run_realtime(node: LinkNode, queries: Queries) -> None:
    """Publish the delayed releases on time and answer control requests, until interrupted
    (or :meth:`LinkNode.stop`).

    The arrivals come through :meth:`LinkNode.arrive` on the transport's threads; the loop
    sleeps until the next release is :class:`SpinMargin` away (or an arrival wakes it), polls
    the clock for the rest, and publishes. Its thread's timer slack is set to 1 ns first
    (:func:`teleop.transport.wakeup.tighten_timer_slack`).

    Raises:
        BaseException: what an arrival raised (:attr:`LinkNode.failure`).
    """
    clock = node.clock
    spin, pause = SpinMargin(), spin_pause()
    tighten_timer_slack()
    while not node.stopped:
        node.wake.clear()
        with node.lock:
            nxt = node.next_release_s()
            flush_s = node.telemetry_due_s()
        now = clock.now_s()
        wait_s = loop_wait_s(now, nxt, spin.s, flush_s)
        if wait_s > 0 and not node.wake.wait(wait_s):  # timed out: how late did it wake?
            spin.observe(clock.now_s() - (now + wait_s))
        if node.failure is not None:
            raise node.failure
        with shielded():  # a release published is counted before a stop takes effect
            with node.lock:
                nxt = node.next_release_s()
            if nxt is not None and nxt - clock.now_s() <= spin.s:
                wait_until(clock, nxt, pause)  # not holding the lock: arrivals go on meanwhile
                with node.lock:
                    node.release_due()
            with node.lock:
                node.serve(queries)
                node.flush_telemetry()


def run_lockstep(node: LinkNode, inbox: Inbox, queries: Queries) -> None:
    """Lockstep over a real transport, until interrupted.

    Raises:
        TeleopError: no message for ``lockstep_timeout_s`` once started, or a protocol error.
    """
    serve_lockstep(
        node.on_sample,
        lambda: node.done,
        inbox,
        node.clock,
        node.config.lockstep_timeout_s,
        serve=lambda: node.serve(queries),
    )


__all__ = [
    "COMMAND",
    "STATE",
    "ControlRejectedError",
    "LinkLoopConfig",
    "LinkNode",
    "SpinMargin",
    "check_state_route",
    "loop_wait_s",
    "one_line",
    "run_lockstep",
    "run_realtime",
]
