"""An in-memory bus: the :class:`~teleop.transport.base.Transport` of the in-process run.

Single-threaded and deterministic: :meth:`MemoryBus.publish` appends the payload to the inbox of
every subscriber of its key (exact key match, no wildcards), stamped with the bus's clock; nothing
is delivered until the receiving loop asks for it. Whoever drives the run calls each loop's
handler on what its inbox holds (see :func:`teleop.loop.lockstep.drive`).
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field

from teleop.clock import Clock
from teleop.transport.base import Presence, Sample


class MemoryInbox:
    """A FIFO of samples; never blocks (an empty inbox answers None at once)."""

    def __init__(self) -> None:
        self._items: deque[Sample] = deque()

    def put(self, sample: Sample) -> None:
        """Append a sample."""
        self._items.append(sample)

    def get(self, timeout_s: float | None = None) -> Sample | None:
        """The next sample or None (the timeout is ignored: nothing else could fill it)."""
        return self._items.popleft() if self._items else None

    def get_nowait(self) -> Sample | None:
        """The next sample or None."""
        return self._items.popleft() if self._items else None

    def __len__(self) -> int:
        return len(self._items)


@dataclass
class MemoryQuery:
    """A request on the bus; its answer is kept for the asker."""

    payload: bytes | None
    ok: bytes | None = None
    error: str | None = None

    def reply(self, payload: bytes) -> None:
        """Answer with a payload."""
        self.ok = payload

    def reply_err(self, message: str) -> None:
        """Answer with an error line."""
        self.error = message


@dataclass
class MemoryQueries:
    """Requests waiting at one key."""

    waiting: deque[MemoryQuery] = field(default_factory=deque)

    def try_recv(self) -> MemoryQuery | None:
        """The next request, or None."""
        return self.waiting.popleft() if self.waiting else None


class MemoryBus:
    """Routes payloads between the loops of one process.

    Args:
        clock: Stamps each delivery (``Sample.t_recv_s``).
    """

    def __init__(self, clock: Clock) -> None:
        self.clock = clock
        self._routes: dict[str, list[MemoryInbox]] = {}
        self._queryables: dict[str, MemoryQueries] = {}
        self.published: dict[str, int] = {}
        self.tokens: set[str] = set()
        self._presences: dict[str, Presence] = {}

    # -- Transport --------------------------------------------------------------------------------

    def publish(self, key: str, payload: bytes) -> None:
        """Deliver ``payload`` to every inbox subscribed to ``key``; count it."""
        self.published[key] = self.published.get(key, 0) + 1
        inboxes = self._routes.get(key)
        if inboxes:
            sample = Sample(key, payload, self.clock.now_s())
            for inbox in inboxes:
                inbox.put(sample)

    def subscribe(self, keys: Sequence[str], capacity: int = 4096) -> MemoryInbox:
        """One inbox for ``keys`` (capacity is not enforced: the run is synchronous)."""
        inbox = MemoryInbox()
        for key in keys:
            self._routes.setdefault(key, []).append(inbox)
        return inbox

    def queryable(self, key: str) -> MemoryQueries:
        """Requests sent with :meth:`query` to ``key`` wait here."""
        return self._queryables.setdefault(key, MemoryQueries())

    def subscriber_count(self, key: str) -> int:
        """Inboxes subscribed to exactly ``key``."""
        return len(self._routes.get(key, ()))

    def announce(self, key: str) -> None:
        """Record a liveliness token (one per key)."""
        if key not in self.tokens and key in self._presences:
            self._presences[key].declared()
        self.tokens.add(key)

    def watch(self, key: str) -> Presence:
        """Whether a token on exactly ``key`` is announced (and not withdrawn)."""
        presence = self._presences.get(key)
        if presence is None:
            presence = self._presences[key] = Presence()
            if key in self.tokens:
                presence.declared()
        return presence

    def withdraw(self, key: str) -> None:
        """Take a liveliness token away (a process that died)."""
        if key in self.tokens and key in self._presences:
            self._presences[key].undeclared()
        self.tokens.discard(key)

    # -- for drivers and tests -------------------------------------------------------------------

    def query(self, key: str, payload: bytes | None) -> MemoryQuery:
        """Queue a request at ``key``'s queryable; its loop answers it when it serves queries."""
        q = MemoryQuery(payload)
        self.queryable(key).waiting.append(q)
        return q
