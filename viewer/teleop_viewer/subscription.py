"""The viewer's side of Zenoh: its subscription as an :class:`~teleop.transport.base.Inbox`.

A ring channel (not :class:`teleop.transport.zenoh_io.ZenohTransport`'s blocking queue): when
the viewer falls behind, the oldest samples are dropped rather than making Zenoh wait, so a slow
viewer never slows the plant or the operator; no Python callback runs on Zenoh's threads, and
each sample keeps the key it was published on (the subscription is a ``<prefix>/**`` wildcard).
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from contextlib import contextmanager
from typing import TYPE_CHECKING

import zenoh

from teleop.transport.base import Sample

if TYPE_CHECKING:
    from teleop.clock import Clock

_NAP_S = 0.005  # polling step while a get() waits [s]: the viewer flushes every 0.1 s anyway


class RingInbox:
    """A Zenoh subscriber with a ring channel, seen as an :class:`~teleop.transport.base.Inbox`.

    Args:
        subscriber: A subscriber declared with ``zenoh.handlers.RingChannel``.
        clock: Stamps each sample as it is taken (``Sample.t_recv_s``).
    """

    def __init__(self, subscriber: zenoh.Subscriber, clock: Clock) -> None:
        self._sub = subscriber
        self._clock = clock
        self._delete = zenoh.SampleKind.DELETE

    def get_nowait(self) -> Sample | None:
        """The next put sample, or None (deletions are skipped)."""
        while (s := self._sub.try_recv()) is not None:
            if s.kind != self._delete:
                return Sample(str(s.key_expr), s.payload.to_bytes(), self._clock.now_s())
        return None

    def get(self, timeout_s: float | None) -> Sample | None:
        """The next sample, polling for up to ``timeout_s`` [s] (None: forever); None if none."""
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        while (sample := self.get_nowait()) is None:
            left = _NAP_S if deadline is None else min(_NAP_S, deadline - time.monotonic())
            if left <= 0:
                return None
            time.sleep(left)
        return sample


@contextmanager
def ring_subscription(
    session: zenoh.Session, key: str, capacity: int, clock: Clock
) -> Iterator[RingInbox]:
    """Subscribe to ``key`` into a ring of ``capacity`` samples; undeclared on exit."""
    sub = session.declare_subscriber(key, zenoh.handlers.RingChannel(capacity))
    try:
        yield RingInbox(sub, clock)
    finally:
        sub.undeclare()


@contextmanager
def liveliness_token(session: zenoh.Session, key: str) -> Iterator[None]:
    """Hold a liveliness token on ``key`` for the block."""
    token = session.liveliness().declare_token(key)
    try:
        yield
    finally:
        token.undeclare()
