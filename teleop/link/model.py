"""The link's impairment model: a queue that delays, drops, duplicates and releases messages.

Pure: no threads, no clock, no I/O. Times are arguments (simulated or wall-clock seconds, the
caller's choice) and all randomness comes from one ``numpy.random.Generator`` the model creates
from its seed. A process sleeps until :meth:`LinkModel.next_release_s` and calls
:meth:`LinkModel.pop_due`.

Semantics:
    Per message, in submission order: the loss model decides (and the Gilbert–Elliott chain
    advances); a kept message gets the chosen delay ``max(0, d(t_send) + J)``; with
    probability ``dup_p`` a kept message gets one duplicate with the same payload and seq and
    its own, independent jitter draw. A dropped message is never duplicated. Every message
    consumes the same five uniform variates whatever the configuration, so a seeded run keeps
    its random pattern when a setting changes.

    FIFO (``reorder=False``, the default): a message is never released before anything
    submitted earlier: ``release_i = max(t_send_i + delay_i, release_{i−1})``, where
    ``release_{i−1}`` is the latest release scheduled so far (a duplicate counts as submitted
    right after its original). With ``reorder=True``: ``release_i = t_send_i + delay_i`` and
    messages may overtake; switching back to FIFO makes new messages wait for all queued ones.

    Runtime changes never reschedule queued messages. After a delay DECREASE, queued messages
    keep their release times and, under FIFO, newer messages may not overtake them: they bunch
    up and are released together at the last queued release, until the new, shorter delay
    catches up. After an INCREASE, queued messages keep their release times and newer ones are
    released later, leaving a gap in the output.

    When a change takes effect: ``change(config, at_s)`` requires ``at_s`` >= the latest send
    time already submitted (history is not rewritten) and >= the instant of the previous
    change. The new configuration applies to every message submitted after the call whose
    ``t_send_s >= at_s``; a message with an earlier send time (only possible when ``at_s`` lies
    ahead) still gets the configuration in force before.

    The model takes typed :class:`LinkConfig` values only; the ``KEY=VALUE`` text form is
    parsed at the edges (:mod:`teleop.settings.link`).
"""

from __future__ import annotations

import heapq
import math
from typing import Literal

import numpy as np

from teleop.link.config import LinkConfig
from teleop.link.loss import loss_step
from teleop.link.records import ChangeRecord, Delivery, Drop, LinkCounters

# Uniform variates per message: loss, Gilbert–Elliott transition, jitter, duplication,
# duplicate's jitter.
_DRAWS_PER_MESSAGE = 5


class LinkModel:
    """One direction of an impaired link.

    Args:
        config: The configuration in force from the start.
        seed: Seed of the model's random generator.

    Raises:
        TypeError: ``config`` is not a :class:`LinkConfig`.
        ValueError: ``seed`` is not an int.
    """

    def __init__(self, config: LinkConfig, seed: int) -> None:
        _check_config(config)
        if isinstance(seed, bool) or not isinstance(seed, int | np.integer):
            raise ValueError(f"seed={seed!r}: must be an int")
        self._initial_config = config
        self._initial_seed = int(seed)
        self.reset()

    # -- state -----------------------------------------------------------------------------------

    def reset(self) -> None:
        """Return to the state right after construction: initial configuration and seed, empty."""
        self._seed = self._initial_seed
        self._rng = np.random.default_rng(self._seed)
        self._config = self._initial_config  # in force for the next submission
        self._pending: list[tuple[float, LinkConfig]] = []  # (effective_s, config), in order
        self._last_change_s = -math.inf
        self._bad = False  # Gilbert–Elliott chain state
        self._heap: list[tuple[float, int, Delivery]] = []
        self._order = 0  # tie-break: release order is stable in submission order
        self._last_send_s = -math.inf
        self._last_release_s = -math.inf
        self._submitted = 0
        self._delivered = 0
        self._dropped = 0
        self._duplicated = 0
        self._duplicates_delivered = 0
        self._queued_duplicates = 0
        self._sum_delay_s = 0.0
        self._sum_latency_s = 0.0
        self._max_latency_s: float | None = None

    def reseed(self, seed: int) -> None:
        """Replace the random generator by a fresh one from ``seed``; the queue is kept.

        Raises:
            ValueError: ``seed`` is not an int.
        """
        if isinstance(seed, bool) or not isinstance(seed, int | np.integer):
            raise ValueError(f"seed={seed!r}: must be an int")
        self._seed = int(seed)
        self._rng = np.random.default_rng(self._seed)

    @property
    def seed(self) -> int:
        """The seed of the current generator."""
        return self._seed

    @property
    def config(self) -> LinkConfig:
        """The latest configuration: that of the last change (in force from its instant on)."""
        return self._pending[-1][1] if self._pending else self._config

    @property
    def pending_changes(self) -> tuple[tuple[float, LinkConfig], ...]:
        """(effective_s [s], config) of each change no submission has reached yet, in order."""
        return tuple(self._pending)

    def __len__(self) -> int:
        """Messages (originals and duplicates) waiting in the link."""
        return len(self._heap)

    # -- messages --------------------------------------------------------------------------------

    def submit(self, payload: object, t_send_s: float, seq: int) -> list[Delivery | Drop]:
        """Hand a message to the link.

        Args:
            payload: Anything; released unchanged.
            t_send_s: Submission time in [s], finite and >= the previous submission's.
            seq: The message's sequence number, copied into its records.

        Returns:
            ``[Drop]`` if lost, else ``[Delivery]`` or ``[Delivery, duplicate Delivery]``.

        Raises:
            ValueError: ``t_send_s`` is not finite or goes back in time.
        """
        t = float(t_send_s)
        if not (math.isfinite(t) and t >= self._last_send_s):
            raise ValueError(
                f"t_send_s={t_send_s!r}: must be finite and >= the previous send time "
                f"{self._last_send_s} s"
            )
        self._last_send_s = t
        while self._pending and self._pending[0][0] <= t:
            self._config = self._pending.pop(0)[1]
        cfg = self._config
        u = self._rng.random(_DRAWS_PER_MESSAGE).tolist()  # Python floats in records
        u_loss, u_transition, u_jitter, u_dup, u_dup_jitter = u
        self._submitted += 1
        base_s = cfg.profile.delay_at(t)
        lost, self._bad = loss_step(cfg.loss, self._bad, u_loss, u_transition)
        if lost:
            self._dropped += 1
            return [Drop(seq=seq, t_send_s=t, base_delay_s=base_s)]
        out: list[Delivery | Drop] = [
            self._schedule(payload, seq, t, base_s, cfg.jitter.sample(u_jitter), cfg, "delivered")
        ]
        if u_dup < cfg.dup_p:
            self._duplicated += 1
            self._queued_duplicates += 1
            jitter_s = cfg.jitter.sample(u_dup_jitter)
            out.append(self._schedule(payload, seq, t, base_s, jitter_s, cfg, "duplicate"))
        return out

    def _schedule(
        self,
        payload: object,
        seq: int,
        t_s: float,
        base_s: float,
        jitter_s: float,
        cfg: LinkConfig,
        fate: Literal["delivered", "duplicate"],
    ) -> Delivery:
        delay_s = max(0.0, base_s + jitter_s)
        release_s = t_s + delay_s
        if not cfg.reorder:
            release_s = max(release_s, self._last_release_s)
        self._last_release_s = max(self._last_release_s, release_s)
        d = Delivery(seq, payload, t_s, base_s, jitter_s, delay_s, release_s, fate)
        heapq.heappush(self._heap, (release_s, self._order, d))
        self._order += 1
        return d

    def pop_due(self, now_s: float) -> list[Delivery]:
        """Release every message due at ``now_s``.

        Args:
            now_s: Current time in [s]; ``math.inf`` drains the link.

        Returns:
            Deliveries with ``release_s <= now_s``, in release order; ties in submission order.

        Raises:
            ValueError: ``now_s`` is NaN.
        """
        if math.isnan(now_s):
            raise ValueError(f"now_s={now_s!r}: must not be NaN")
        out = []
        while self._heap and self._heap[0][0] <= now_s:
            d = heapq.heappop(self._heap)[2]
            if d.fate == "duplicate":
                self._duplicates_delivered += 1
                self._queued_duplicates -= 1
            else:
                self._delivered += 1
                self._sum_delay_s += d.chosen_delay_s
                self._sum_latency_s += d.latency_s
                if self._max_latency_s is None or d.latency_s > self._max_latency_s:
                    self._max_latency_s = d.latency_s
            out.append(d)
        return out

    def next_release_s(self) -> float | None:
        """The release time in [s] of the next queued message, None when the link is empty."""
        return self._heap[0][0] if self._heap else None

    # -- configuration ---------------------------------------------------------------------------

    def change(self, config: LinkConfig, at_s: float) -> ChangeRecord:
        """Change the configuration while running.

        Args:
            config: The configuration in force from ``at_s``, whole.
            at_s: The change instant in [s]; see the module docstring for exactly which
                messages it affects.

        Returns:
            The change, with the latest configuration before it and the new one.

        Raises:
            TypeError: ``config`` is not a :class:`LinkConfig`.
            ValueError: ``at_s`` is not finite or precedes a submitted send time or the
                previous change; nothing changes.
        """
        _check_config(config)
        at = float(at_s)
        floor_s = max(self._last_send_s, self._last_change_s)
        if not (math.isfinite(at) and at >= floor_s):
            raise ValueError(
                f"at_s={at_s!r}: must be finite and >= {floor_s} s (the latest send time or "
                "change instant)"
            )
        old = self.config
        self._pending.append((at, config))
        self._last_change_s = at
        return ChangeRecord(effective_s=at, old=old, new=config)

    def counters(self) -> LinkCounters:
        """A snapshot of the counters and delay statistics."""
        n = self._delivered
        return LinkCounters(
            submitted=self._submitted,
            delivered=n,
            dropped=self._dropped,
            duplicated=self._duplicated,
            duplicates_delivered=self._duplicates_delivered,
            queued=len(self._heap) - self._queued_duplicates,
            queued_duplicates=self._queued_duplicates,
            mean_chosen_delay_s=self._sum_delay_s / n if n else None,
            mean_latency_s=self._sum_latency_s / n if n else None,
            max_latency_s=self._max_latency_s,
        )


def _check_config(config: object) -> None:
    if not isinstance(config, LinkConfig):
        raise TypeError(f"config={config!r}: must be a LinkConfig")
