"""The plant's command gate and mode machine: what happens to every command that reaches it.

For every payload, in this order: refuse it unread if longer than a TorqueCommand can be
(:attr:`TorqueCommand.MAX_BYTES`, 256 bytes), decode and validate (float64 stamps only) →
drop if stale (older than ``max_age_s``, or stamped before the plant started or was last
re-armed: :meth:`CommandGate.begin`) → refuse if stamped more than ``max_future_s`` ahead
(``future``) → drop if out of order or duplicate (``seq`` ≤ the last applied) → refuse if
``seq`` jumps more than ``max_seq_jump`` past the last applied (``future``) → drop if the plant
is in HOLD → clamp to the effort limits → apply (zero-order hold until the next one). Every
payload gets exactly one fate and a counter:
``received = applied + stale + out_of_order + invalid + held + future``; ``clamped`` counts
the applied ones that needed clamping. ``teleop/messages/SCHEMA.md`` states these rules for
clients ("The plant's command gate"), the ``seq`` rule among them: the jump cap bounds what one
forged packet does; only authentication (``--secure``) keeps other peers off ``cmd``.

Modes:
    INIT    holding the arm (see :mod:`teleop.sim.plant`) until the first valid command;
    ACTIVE  applying commands;
    HOLD    latched by the watchdog (no valid command for ``max_gap_s`` once commands started)
            or by request; holds the pose latched at that instant. Only an explicit re-arm
            leaves it (to INIT, with the sequence tracking reset so that a restarted operator
            whose ``seq`` starts again at 0 is accepted); late packets never do.

Pure: time is an argument; no I/O.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from teleop.errors import ConfigError, DecodeError
from teleop.messages import TorqueCommand, decode
from teleop.settings.flags import flag

Fate = Literal["applied", "clamped", "stale", "out_of_order", "invalid", "held", "future"]
COUNTERS: tuple[str, ...] = ("received", "applied", "stale", "out_of_order", "invalid", "held",
                             "future", "clamped")  # fmt: skip

SAFETY_LIMIT_S = 60.0
"""Largest ``max_age_s``, ``max_gap_s`` and ``max_future_s``, in [s]: beyond it the check they
set is as good as off (a watchdog that waits a minute, a stale check that takes minute-old
commands), so such values are refused rather than silently disabling the safety function."""


@dataclass(frozen=True)
class GateConfig:
    """Command acceptance and watchdog settings.

    Attributes:
        max_age_s: Commands older than this are dropped as stale, in [s]; it must exceed the
            largest delay the link injects (checked where both are known).
        max_gap_s: The watchdog latches HOLD after this long without a valid command, once
            commands have started, in [s] (default: 20 periods at 100 Hz, as the Baxter SDK's
            and ros2_control's timeouts).
        max_future_s: Commands stamped more than this ahead of the plant's clock are refused
            (``future``), in [s]: room for clock skew between hosts, not more; without it a
            command stamped far ahead would pass the staleness check forever.
        max_seq_jump: Largest accepted step from the last applied ``seq``; a larger one is
            refused (``future``). An operator at rate r steps by about ``max_gap_s * r``
            at most while the plant is ACTIVE (a longer silence latches HOLD, whose re-arm
            resets the tracking), 21 at the defaults.
        stamp: Which command stamp ages are measured from: ``"t_s"`` (simulated time: in-process
            and lockstep) or ``"wall_s"`` (realtime; processes on hosts with synchronized
            clocks).
    """

    max_age_s: float = flag(
        2.0, name="--max-age", help="drop commands older than this; must exceed the link delay [s]"
    )
    max_gap_s: float = flag(
        0.2, name="--max-gap", help="watchdog: HOLD after this long without a valid command [s]"
    )
    max_future_s: float = flag(
        0.05,
        name="--max-future",
        help="refuse commands stamped more than this ahead of the plant's clock (clock skew) [s]",
    )
    max_seq_jump: int = flag(
        1000,
        name="--max-seq-jump",
        help="refuse a command whose seq is more than this past the last applied one",
    )
    stamp: str = "t_s"

    def __post_init__(self) -> None:
        for name in ("max_age_s", "max_gap_s", "max_future_s"):
            v = getattr(self, name)
            zero_ok = name == "max_future_s"
            if not (np.isfinite(v) and (v >= 0 if zero_ok else v > 0)):
                raise ConfigError(name, v, f"must be finite and {'>=' if zero_ok else '>'} 0")
            if v > SAFETY_LIMIT_S:
                msg = f"must be <= {SAFETY_LIMIT_S:g} s: a longer one disables the check"
                raise ConfigError(name, v, msg)
        j = self.max_seq_jump
        if not (isinstance(j, int | np.integer) and not isinstance(j, bool) and j >= 1):
            raise ConfigError("max_seq_jump", j, "must be an integer >= 1")
        if self.stamp not in ("t_s", "wall_s"):
            raise ConfigError("stamp", self.stamp, "must be t_s or wall_s")


@dataclass
class GateState:
    """The gate's mutable state (owned by one :class:`CommandGate`)."""

    mode: str = "INIT"
    hold_reason: str = ""
    last_applied_seq: int = -1
    last_valid_s: float | None = None
    not_before_s: float = -np.inf  # on the stamp clock: commands stamped earlier are stale
    counters: dict[str, int] = field(default_factory=lambda: dict.fromkeys(COUNTERS, 0))


class CommandGate:
    """Decides each command's fate and tracks the plant's mode.

    Args:
        config: Gate settings.
        effort_limit_Nm: The actuator limits used for clamping, (7,), in [N·m].
    """

    def __init__(self, config: GateConfig, effort_limit_Nm: np.ndarray) -> None:
        self.config = config
        self.limit = np.asarray(effort_limit_Nm, dtype=float)
        self.state = GateState()

    @property
    def mode(self) -> str:
        """INIT, ACTIVE or HOLD."""
        return self.state.mode

    def offer(
        self, payload: bytes, now_s: float, at_s: float | None = None
    ) -> tuple[Fate, TorqueCommand | None, np.ndarray | None]:
        """Pass one payload through the gate at time ``now_s`` (same clock as ``stamp``).

        Args:
            payload: The TorqueCommand bytes as received.
            now_s: The time ages are measured at, on the clock of the ``stamp`` field, in [s].
            at_s: The arrival time on the clock :meth:`watchdog` is called with (the plant
                clock), in [s]; defaults to ``now_s``. They differ in realtime, where ages are
                measured on the wall clock (``wall_s``) and the watchdog runs on plant time.

        Returns:
            (fate, the decoded command or None, the torque to apply from now on or None).
        """
        c = self.state.counters
        c["received"] += 1
        try:
            cmd = decode(payload, expected=TorqueCommand)
        except DecodeError:
            c["invalid"] += 1
            return "invalid", None, None
        cfg, last = self.config, self.state.last_applied_seq
        stamp = getattr(cmd, cfg.stamp)
        age = now_s - stamp
        if not (age <= cfg.max_age_s) or stamp < self.state.not_before_s - cfg.max_future_s:
            c["stale"] += 1
            return "stale", cmd, None
        if age < -cfg.max_future_s:
            c["future"] += 1
            return "future", cmd, None
        if cmd.seq <= last:
            c["out_of_order"] += 1
            return "out_of_order", cmd, None
        if last >= 0 and cmd.seq - last > cfg.max_seq_jump:
            c["future"] += 1
            return "future", cmd, None
        if self.state.mode == "HOLD":
            c["held"] += 1
            return "held", cmd, None
        tau = np.clip(cmd.tau, -self.limit, self.limit)
        clamped = bool(np.any(tau != cmd.tau))
        c["applied"] += 1
        if clamped:
            c["clamped"] += 1
        self.state.last_applied_seq = cmd.seq
        self.state.last_valid_s = now_s if at_s is None else at_s
        self.state.mode = "ACTIVE"
        self.state.hold_reason = ""
        return ("clamped" if clamped else "applied"), cmd, tau

    def watchdog(self, now_s: float) -> bool:
        """Latch HOLD if ACTIVE and no valid command came for ``max_gap_s``; True if it fired."""
        s = self.state
        if s.mode == "ACTIVE" and s.last_valid_s is not None:
            gap = now_s - s.last_valid_s
            if gap > self.config.max_gap_s:
                self.hold(f"watchdog: no valid command for {gap:.3f} s > max_gap "
                          f"{self.config.max_gap_s:g} s")  # fmt: skip
                return True
        return False

    def begin(self, now_s: float) -> None:
        """From now on, refuse as stale every command stamped before ``now_s`` (on the stamp
        clock; less ``max_future_s``, the room for clock skew): it was computed from a state of
        an earlier plant (one that crashed and was restarted), or from one before the last
        re-arm, so it is not meant for the arm as it is now. Called when the loop starts."""
        self.state.not_before_s = float(now_s)

    def hold(self, reason: str) -> None:
        """Latch HOLD now."""
        self.state.mode = "HOLD"
        self.state.hold_reason = reason

    def rearm(self, now_s: float | None = None) -> bool:
        """Leave HOLD for INIT (holding until the next command); False if not in HOLD.
        ``now_s`` (the stamp clock's time, if known) starts anew as :meth:`begin` does."""
        if self.state.mode != "HOLD":
            return False
        if now_s is not None:
            self.begin(now_s)
        self.state.mode = "INIT"
        self.state.hold_reason = ""
        self.state.last_applied_seq = -1
        self.state.last_valid_s = None
        return True
