"""The viewer's side of Zenoh: its subscription as an :class:`~teleop.transport.base.Inbox`.

A ring channel polled by a :class:`~teleop.transport.zenoh_io.PollingInbox` (not
:class:`teleop.transport.zenoh_io.ZenohTransport`'s blocking queue): when the viewer falls
behind, the oldest samples are dropped rather than making Zenoh wait, so a slow viewer never slows
the plant or the operator; no Python callback runs on Zenoh's threads, and each sample keeps the
key it was published on (with ``--monitor-all`` the subscription is a ``<prefix>/**`` wildcard).
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from typing import TYPE_CHECKING

import zenoh

from teleop.transport.zenoh_io import PollingInbox

if TYPE_CHECKING:
    from teleop.clock import Clock


@contextmanager
def ring_subscription(
    session: zenoh.Session, keys: Sequence[str], capacity: int, clock: Clock, nap_s: float
) -> Iterator[PollingInbox]:
    """Subscribe to each of ``keys`` into a ring of ``capacity`` samples, polled in that order
    (the first key first at every take: ``state/raw`` before the telemetry that pairs with
    it) every ``nap_s`` [s] while the loop waits; undeclared on exit."""
    subs = [session.declare_subscriber(k, zenoh.handlers.RingChannel(capacity)) for k in keys]
    try:
        yield PollingInbox(subs, clock, nap_s)
    finally:
        for sub in subs:
            sub.undeclare()


@contextmanager
def liveliness_token(session: zenoh.Session, key: str) -> Iterator[None]:
    """Hold a liveliness token on ``key`` for the block."""
    token = session.liveliness().declare_token(key)
    try:
        yield
    finally:
        token.undeclare()
