"""The viewer's loop: drain a subscription into a :class:`~teleop_viewer.sink.ViewerSink`.

Single-threaded, and its collaborators are arguments: the subscription (an
:class:`~teleop.transport.base.Inbox` of ``<prefix>/**``; over Zenoh, a ring channel polled by
this loop, see :mod:`teleop_viewer.subscription`), the sink, the timers and the clock. The sink's
buffers are flushed every ``flush_interval_s``; the loop ends after ``duration_s`` or on
KeyboardInterrupt, which propagates (the caller flushes the sink and closes the recording).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from teleop_viewer.config import LoopConfig

if TYPE_CHECKING:
    from teleop.clock import Clock
    from teleop.transport.base import Inbox
    from teleop_viewer.sink import ViewerSink


def run_loop(inbox: Inbox, sink: ViewerSink, config: LoopConfig, clock: Clock) -> int:
    """Feed every sample of ``inbox`` to ``sink`` until ``config.duration_s`` has passed.

    Flushes the sink every ``flush_interval_s`` of ``clock`` (with the counters every
    ``counters_interval_s``); when the inbox is empty, waits up to ``poll_interval_s`` for the
    next sample. Runs forever if ``duration_s`` is None: KeyboardInterrupt ends it then.

    Args:
        inbox: The subscription; ``get(timeout_s)`` may block up to ``timeout_s`` [s].
        sink: Where the samples go.
        config: Timers and sizes.
        clock: ``now_s()`` for the timers and the duration, ``wall_s()`` to stamp the flushes
            (``sleep_until`` is not used: the inbox waits).

    Returns:
        The number of samples handled.
    """
    start = clock.now_s()
    next_flush = start + config.flush_interval_s
    next_counters = start + config.counters_interval_s
    total = 0
    while True:
        handled = 0
        while handled < config.max_drain and (sample := inbox.get_nowait()) is not None:
            sink.on_sample(sample.key, sample.payload)
            handled += 1
        now = clock.now_s()
        if now >= next_flush:
            counters = now >= next_counters
            sink.flush(clock.wall_s(), counters=counters)
            next_flush = now + config.flush_interval_s
            if counters:
                next_counters = now + config.counters_interval_s
        total += handled
        if config.duration_s is not None and now - start >= config.duration_s:
            return total
        if handled == 0 and (sample := inbox.get(config.poll_interval_s)) is not None:
            sink.on_sample(sample.key, sample.payload)
            total += 1
