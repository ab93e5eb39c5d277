"""The link process's bookkeeping around its two models, without any I/O of its own.

:class:`LinkRelay` owns the command-path and state-path :class:`~teleop.link.LinkModel` s, decodes
payloads only to read their ``seq``, builds the LinkTelemetry, CommandBatch and LinkControl
messages and hands them, encoded, to an injected :class:`Outlet` (Zenoh publishers in
:mod:`teleop.link.process`, lists in the tests). It is single-threaded: one loop calls it. The
semantics (realtime, lockstep, when a change takes effect) are in :mod:`teleop.link.process`.
"""

from __future__ import annotations

import math
import statistics
from array import array
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from teleop.clock import Clock, wall_time_s
from teleop.errors import ConfigError, DecodeError, TeleopError
from teleop.link.config import LinkConfig
from teleop.link.model import LinkModel
from teleop.link.records import Delivery, Drop
from teleop.link.ticks import release_for_tick
from teleop.messages import (
    CommandBatch,
    JointState,
    Keys,
    LinkControl,
    LinkTelemetry,
    TorqueCommand,
    decode,
    encode,
)

COMMAND = "command"
STATE = "state"

MAX_TIMING_SAMPLES = 1 << 20
"""Release-error samples kept per channel for the report's percentiles (8 MiB, ~3 h at 100 Hz)."""

ClockMode = Literal["realtime", "lockstep"]


@dataclass(frozen=True)
class LinkProcessConfig:
    """Everything the link process needs, built from flags in ``main()``.

    Attributes:
        keys: Key expressions of the arm.
        clock: ``"realtime"`` (wall clock, sleeps) or ``"lockstep"`` (the plant's ticks).
        rate_hz: Lockstep tick rate in [Hz]: tick k ends at ``(k + 1) / rate_hz``.
        command: Impairment of the command path at start.
        state: Impairment of the state path (realtime only; default: none).
        seed: Seed of the command-path model; the state path uses a seed derived from it.
        lockstep_timeout_s: Lockstep: longest wait [s] (wall) for the next state or command once
            the run has started; longer is a one-line error.
        report_path: Where to write the JSON report at exit, or None.
    """

    keys: Keys = field(default_factory=Keys)
    clock: ClockMode = "realtime"
    rate_hz: float = 100.0
    command: LinkConfig = field(default_factory=LinkConfig)
    state: LinkConfig = field(default_factory=LinkConfig)
    seed: int = 0
    lockstep_timeout_s: float = 10.0
    report_path: str | None = None

    def __post_init__(self) -> None:
        if self.clock not in ("realtime", "lockstep"):
            raise ConfigError("--clock", self.clock, "must be realtime or lockstep")
        if not (math.isfinite(self.rate_hz) and self.rate_hz > 0):
            raise ConfigError("--rate", self.rate_hz, "must be a finite rate > 0 [Hz]")
        if not (math.isfinite(self.lockstep_timeout_s) and self.lockstep_timeout_s > 0):
            raise ConfigError("--lockstep-timeout", self.lockstep_timeout_s, "must be > 0 [s]")
        if self.clock == "lockstep" and self.state != LinkConfig():
            raise ConfigError("--state-set", "given", "the state path is not impaired in lockstep")

    @property
    def state_seed(self) -> int:
        """Seed of the state-path model, independent of the command path's."""
        return int(np.random.SeedSequence(self.seed, spawn_key=(1,)).generate_state(1)[0])


class ChannelStats:
    """What the process measures on one path, beyond the model's own counters."""

    def __init__(self) -> None:
        self.undecodable = 0
        self.delivered = 0
        self.sum_configured_s = 0.0
        self.sum_realized_s = 0.0
        self.max_realized_s: float | None = None
        self.release_error_s = array("d")  # forward time - scheduled release, every copy

    def forwarded(self, d: Delivery, realized_s: float, release_error_s: float) -> None:
        """Record one forwarded copy: delay stats for originals, timing error for all."""
        if len(self.release_error_s) < MAX_TIMING_SAMPLES:
            self.release_error_s.append(release_error_s)
        if d.fate != "delivered":
            return
        self.delivered += 1
        self.sum_configured_s += d.realized_delay_s
        self.sum_realized_s += realized_s
        if self.max_realized_s is None or realized_s > self.max_realized_s:
            self.max_realized_s = realized_s

    def summary(self) -> dict[str, object]:
        """Means, max and release-error percentiles, as plain JSON values."""
        n = self.delivered
        errs = sorted(self.release_error_s)
        return {
            "undecodable": self.undecodable,
            "mean_configured_delay_s": self.sum_configured_s / n if n else None,
            "mean_realized_delay_s": self.sum_realized_s / n if n else None,
            "max_realized_delay_s": self.max_realized_s,
            "release_error_s": {
                "n": len(errs),
                "median": statistics.median(errs) if errs else None,
                "p99": errs[min(len(errs) - 1, int(0.99 * len(errs)))] if errs else None,
                "max": errs[-1] if errs else None,
            },
        }


@dataclass(frozen=True)
class Outlet:
    """Where the relay's output goes: one callable per key (the transport, injected).

    Attributes:
        command: Forwarded command payloads (``cmd`` in realtime, ``cmd/lockstep`` batches).
        state: Forwarded state payloads (``state``).
        telemetry: Encoded LinkTelemetry (``telemetry/link``).
        changes: Encoded LinkControl op=set (``link/changes``).
    """

    command: Callable[[bytes], None]
    state: Callable[[bytes], None]
    telemetry: Callable[[bytes], None]
    changes: Callable[[bytes], None]


class ControlRejectedError(TeleopError):
    """A control request the link refuses; the message is the one-line reason."""


class LinkRelay:
    """The link's bookkeeping around its two models; single-threaded, no I/O of its own.

    Args:
        config: The process configuration.
        outlet: Where forwarded payloads, telemetry and change records go.
        clock: Realtime: the link's clock (receive, release and forward times). Lockstep: None.
    """

    def __init__(self, config: LinkProcessConfig, outlet: Outlet, clock: Clock | None) -> None:
        self.config = config
        self.out = outlet
        self.clock = clock
        self.models = {
            COMMAND: LinkModel(config.command, seed=config.seed),
            STATE: LinkModel(config.state, seed=config.state_seed),
        }
        self.stats = {COMMAND: ChannelStats(), STATE: ChannelStats()}
        self.changes: list[dict[str, object]] = []
        self.sim_time_s = 0.0  # lockstep: the latest simulated time seen
        self._telemetry_seq = 0
        self._change_seq = 0
        self._reply_seq = 0
        self._batch_seq_seen = -1

    # -- messages --------------------------------------------------------------------------------

    def receive(self, channel: str, payload: bytes, t_s: float) -> None:
        """Submit a payload received at ``t_s`` [s] (realtime); drops are reported at once."""
        seq = self._seq_of(channel, payload)
        for record in self.models[channel].submit(payload, t_s, -1 if seq is None else seq):
            if isinstance(record, Drop) and seq is not None:
                self._telemetry(channel, seq, "dropped", record.base_delay_s, None, t_s)

    def next_release_s(self) -> float | None:
        """The earliest scheduled release over both paths [s], or None."""
        times = [t for m in self.models.values() if (t := m.next_release_s()) is not None]
        return min(times) if times else None

    def release_due(self) -> None:
        """Realtime: publish everything due now, payloads first, then their telemetry."""
        assert self.clock is not None
        sent: list[tuple[str, Delivery, float]] = []
        for channel, model in self.models.items():
            publish = self.out.command if channel == COMMAND else self.out.state
            for d in model.pop_due(self.clock.now_s()):
                t_fwd = self.clock.now_s()
                publish(d.payload)
                sent.append((channel, d, t_fwd))
        for channel, d, t_fwd in sent:
            realized = max(0.0, t_fwd - d.t_send_s)
            self.stats[channel].forwarded(d, realized, t_fwd - d.release_s)
            if d.seq >= 0:
                self._telemetry(channel, d.seq, d.fate, d.realized_delay_s, realized, t_fwd)

    def lockstep_state(self, payload: bytes) -> None:
        """Lockstep step 2: forward the state's bytes at once."""
        self.out.state(payload)
        model = self.models[STATE]
        try:
            state = decode(payload, expected=JointState)
        except DecodeError:
            state = None
            self.stats[STATE].undecodable += 1
        t = self.sim_time_s if state is None else max(state.t_s, self.sim_time_s)
        self.sim_time_s = t
        model.submit(payload, t, -1 if state is None else state.seq)
        for d in model.pop_due(t):
            self.stats[STATE].forwarded(d, 0.0, 0.0)
            if d.seq >= 0:
                self._telemetry(STATE, d.seq, d.fate, d.realized_delay_s, 0.0, t)

    def lockstep_command(self, payload: bytes) -> None:
        """Lockstep step 4: submit at ``cmd.t_s``, publish the tick's one CommandBatch.

        Raises:
            TeleopError: the command does not decode, has no ``state_seq``, goes back in time or
                its batch is invalid: lockstep cannot go on without a tick index.
        """
        try:
            cmd = decode(payload, expected=TorqueCommand)
        except DecodeError as e:
            self.stats[COMMAND].undecodable += 1
            raise TeleopError(f"lockstep: undecodable command on cmd/raw ({e})") from None
        if cmd.state_seq < 0:
            raise TeleopError(f"lockstep: command seq={cmd.seq} has state_seq=-1 (no tick)")
        model = self.models[COMMAND]
        up_to_s = float(cmd.state_seq + 1) / self.config.rate_hz
        try:
            records = model.submit(payload, cmd.t_s, cmd.seq)
            deliveries = release_for_tick(model, up_to_s=up_to_s)
            batch = CommandBatch(
                seq=cmd.state_seq,
                t_s=cmd.t_s,
                wall_s=wall_time_s(),
                up_to_s=up_to_s,
                release_s=[d.release_s for d in deliveries],
                commands=[d.payload for d in deliveries],
            )
        except (ValueError, DecodeError) as e:
            raise TeleopError(f"lockstep: command seq={cmd.seq}: {e}") from None
        self.sim_time_s = max(self.sim_time_s, cmd.t_s)
        self.out.command(encode(batch))
        for r in records:
            if isinstance(r, Drop):
                self._telemetry(COMMAND, r.seq, "dropped", r.base_delay_s, None, cmd.t_s)
        for d in deliveries:
            self.stats[COMMAND].forwarded(d, d.latency_s, 0.0)
            self._telemetry(COMMAND, d.seq, d.fate, d.realized_delay_s, d.latency_s, cmd.t_s)

    def _seq_of(self, channel: str, payload: bytes) -> int | None:
        expected = TorqueCommand if channel == COMMAND else JointState
        try:
            return decode(payload, expected=expected).seq
        except DecodeError:
            self.stats[channel].undecodable += 1
            return None

    def _telemetry(
        self,
        channel: str,
        msg_seq: int,
        fate: str,
        configured_s: float,
        realized_s: float | None,
        t_s: float,
    ) -> None:
        msg = LinkTelemetry(
            seq=self._telemetry_seq,
            t_s=max(0.0, t_s),
            wall_s=wall_time_s(),
            channel=channel,
            msg_seq=msg_seq,
            fate=fate,
            configured_delay_s=configured_s,
            realized_delay_s=realized_s,
        )
        self._telemetry_seq += 1
        self.out.telemetry(encode(msg))

    # -- control ---------------------------------------------------------------------------------

    def now_s(self) -> float:
        """The link's notion of now [s]: its clock, or the latest simulated time in lockstep."""
        return self.clock.now_s() if self.clock is not None else self.sim_time_s

    def control(self, payload: bytes | None) -> bytes:
        """Answer one ``link/control`` query; a ``set`` takes effect now (module docstring).

        Args:
            payload: The encoded LinkControl; None (a bare ``z_get``) reads the settings.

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
                record = model.apply(dict(request.settings), at_s=at_s)
            except (ConfigError, ValueError) as e:
                raise ControlRejectedError(one_line(str(e))) from None
            self.changes.append(record.as_dict())
            change = LinkControl(
                seq=self._change_seq,
                t_s=record.effective_s,
                wall_s=wall_time_s(),
                op="set",
                settings=wire_settings(record.new),
            )
            self._change_seq += 1
            self.out.changes(encode(change))
        reply = LinkControl(
            seq=self._reply_seq,
            t_s=at_s,
            wall_s=wall_time_s(),
            op="get",
            settings=wire_settings(model.settings()),
        )
        self._reply_seq += 1
        return encode(reply)

    # -- report ----------------------------------------------------------------------------------

    def report(self) -> dict[str, object]:
        """The exit report: per path the model counters, undecodable, delay and timing stats.

        ``model_counters.mean_realized_delay_s`` is the model's mean *chosen* delay (its own
        naming); ``mean_realized_delay_s`` beside it is what this process measured.
        """
        channels = {}
        for name, model in self.models.items():
            c = model.counters()
            channels[name] = {
                "submitted": c.submitted,
                "delivered": c.delivered,
                "dropped": c.dropped,
                "duplicated": c.duplicated,
                "queued": c.queued,
                **self.stats[name].summary(),
                "model_counters": c.as_dict(),
            }
        return {
            "clock": self.config.clock,
            "rate_hz": self.config.rate_hz,
            "seed": self.config.seed,
            "settings": self.models[COMMAND].settings(),
            "state_settings": self.models[STATE].settings(),
            "changes": self.changes,
            "channels": channels,
        }


def wire_settings(settings: Mapping[str, object]) -> dict[str, object]:
    """Settings in the form LinkControl carries: steps as ``"t:d,t:d"`` (no nested arrays)."""
    out = dict(settings)
    if isinstance(out.get("steps"), list | tuple):
        out["steps"] = ",".join(f"{t!r}:{d!r}" for t, d in out["steps"])
    return out


def one_line(text: str) -> str:
    """``text`` with line breaks folded, for error replies and stderr."""
    return " ".join(text.split())
