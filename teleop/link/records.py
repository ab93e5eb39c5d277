"""What the link model reports: per-message fates, runtime changes, and counters.

All are immutable values. The delay the model gives a message is its *chosen* delay
(``chosen_delay_s``); the delay a process measures around the model is not the model's concern.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Literal

from teleop.link.config import LinkConfig


@dataclass(frozen=True)
class Delivery:
    """A message (or its duplicate) scheduled for release.

    Attributes:
        seq: The sequence number given at submission.
        payload: The payload, unchanged (a duplicate carries the same object).
        t_send_s: Submission time in [s].
        base_delay_s: The profile's delay d(t_send) in [s].
        jitter_s: The jitter draw in [s] (may be negative for uniform/normal).
        chosen_delay_s: The delay the model chose, max(0, base_delay_s + jitter_s) in [s].
        release_s: When the message leaves the link in [s]: t_send_s + chosen_delay_s with
            ``reorder``; under FIFO, max of that and the release of the message submitted before.
        fate: "delivered" for the original, "duplicate" for the copy.
    """

    seq: int
    payload: object
    t_send_s: float
    base_delay_s: float
    jitter_s: float
    chosen_delay_s: float
    release_s: float
    fate: Literal["delivered", "duplicate"]

    @property
    def latency_s(self) -> float:
        """Time from submission to release in [s] (chosen delay plus any FIFO hold)."""
        return self.release_s - self.t_send_s

    @property
    def hold_s(self) -> float:
        """Time in [s] the message waits behind earlier ones under FIFO (0 with reorder)."""
        return self.release_s - (self.t_send_s + self.chosen_delay_s)


@dataclass(frozen=True)
class Drop:
    """A message the loss model discarded.

    Attributes:
        seq: The sequence number given at submission.
        t_send_s: Submission time in [s].
        base_delay_s: The profile's delay d(t_send) in [s].
        fate: Always "dropped".
    """

    seq: int
    t_send_s: float
    base_delay_s: float
    fate: Literal["dropped"] = "dropped"


@dataclass(frozen=True)
class ChangeRecord:
    """A runtime change of the configuration, for the caller to publish.

    Attributes:
        effective_s: The change instant in [s]: the new configuration applies to every message
            submitted after the change whose send time is >= effective_s.
        old: The latest configuration before the change.
        new: The configuration in force from ``effective_s``.
    """

    effective_s: float
    old: LinkConfig
    new: LinkConfig


@dataclass(frozen=True)
class LinkCounters:
    """Counts since construction or :meth:`LinkModel.reset`.

    Invariants: submitted == delivered + dropped + queued, and
    duplicated == duplicates_delivered + queued_duplicates.

    Attributes:
        submitted: Messages submitted.
        delivered: Originals released by ``pop_due``.
        dropped: Messages lost.
        duplicated: Duplicate copies created.
        duplicates_delivered: Duplicate copies released.
        queued: Originals waiting in the link.
        queued_duplicates: Duplicate copies waiting in the link.
        mean_chosen_delay_s: Mean chosen delay of the delivered originals in [s], None before
            the first delivery.
        mean_latency_s: Mean release − send time of the delivered originals in [s] (includes
            FIFO hold), None before the first delivery.
        max_latency_s: Largest release − send time of a delivered original in [s], or None.
    """

    submitted: int = 0
    delivered: int = 0
    dropped: int = 0
    duplicated: int = 0
    duplicates_delivered: int = 0
    queued: int = 0
    queued_duplicates: int = 0
    mean_chosen_delay_s: float | None = None
    mean_latency_s: float | None = None
    max_latency_s: float | None = None

    def as_dict(self) -> dict[str, object]:
        """The counters as a plain dict."""
        return asdict(self)
