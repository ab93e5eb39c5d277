"""What a loop needs from the network: publish, subscribe into one inbox, serve queries.

Every loop takes a :class:`Transport` (and a clock) as arguments. Two implement it: Zenoh
(:class:`teleop.transport.zenoh_io.ZenohTransport`, the processes) and an in-memory bus
(:class:`teleop.transport.memory.MemoryBus`, the in-process run and the tests). A loop cannot tell
them apart, so the in-process run and the lockstep processes execute the same code on the same
bytes.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import Protocol


@dataclass(frozen=True)
class Sample:
    """One received payload.

    Attributes:
        key: The key expression it was published on.
        payload: The bytes as published.
        t_recv_s: When it arrived, on the receiving transport's clock, in [s].
    """

    key: str
    payload: bytes
    t_recv_s: float


class Inbox(Protocol):
    """Samples of one or more keys, in arrival order."""

    def get(self, timeout_s: float | None) -> Sample | None:
        """The next sample, waiting up to ``timeout_s`` [s] (None: forever); None on timeout."""
        ...

    def get_nowait(self) -> Sample | None:
        """The next sample if one is waiting, else None."""
        ...


class Query(Protocol):
    """One request to a queryable; answer it exactly once."""

    @property
    def payload(self) -> bytes | None:
        """The request payload, or None for a bare get."""
        ...

    def reply(self, payload: bytes) -> None:
        """Answer with a payload."""
        ...

    def reply_err(self, message: str) -> None:
        """Answer with a one-line error."""
        ...


class Queries(Protocol):
    """The requests waiting at one queryable."""

    def try_recv(self) -> Query | None:
        """The next request, or None."""
        ...


class Presence:
    """Whether a liveliness token is declared, as the transport's watcher last heard.

    Set from a transport thread, read by a loop: a bool attribute, nothing to lock.

    Attributes:
        alive: A token is declared now.
        losses: How many times it went away (a process that died or closed its session).
    """

    def __init__(self) -> None:
        self.alive = False
        self.losses = 0

    def declared(self) -> None:
        """A token appeared (or is still there)."""
        self.alive = True

    def undeclared(self) -> None:
        """The token went away."""
        if self.alive:
            self.losses += 1
        self.alive = False


class Transport(Protocol):
    """A loop's view of the network."""

    def publish(self, key: str, payload: bytes) -> None:
        """Put ``payload`` on ``key``."""
        ...

    def subscribe(self, keys: Sequence[str], capacity: int = 4096) -> Inbox:
        """One inbox receiving every sample of ``keys``, in arrival order."""
        ...

    def queryable(self, key: str) -> Queries:
        """Serve requests on ``key``."""
        ...

    def subscriber_count(self, key: str) -> int:
        """How many subscribers of ``key`` are known (0 or more; a Zenoh peer sees >= 1)."""
        ...

    def announce(self, key: str) -> None:
        """Declare a liveliness token on ``key`` for the transport's lifetime."""
        ...

    def withdraw(self, key: str) -> None:
        """Undeclare the liveliness token :meth:`announce` declared on ``key``."""
        ...

    def watch(self, key: str) -> Presence:
        """Follow whether a liveliness token on ``key`` is declared, for the transport's
        lifetime."""
        ...


#: Most requests a loop answers in one pass; the rest wait for its next pass, so that a flood of
#: requests delays the answers, not the physics, the releases or the states between them.
MAX_QUERIES_PER_PASS = 16


def waiting(queries: Queries, limit: int = MAX_QUERIES_PER_PASS) -> Iterator[Query]:
    """Up to ``limit`` of the requests waiting at ``queries``, oldest first."""
    for _ in range(limit):
        query = queries.try_recv()
        if query is None:
            return
        yield query
