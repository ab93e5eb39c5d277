"""The lockstep protocol: the plant's ticks drive every loop; the same handlers everywhere.

Tick k (t_k = k / rate):

1. the plant publishes ``JointState(seq=k, t_s=t_k)`` on ``state/raw``;
2. the link submits it to the state path at t_k and publishes ``StateBatch(seq=k, t_s=t_k)``
   on ``state/lockstep`` with every state released by t_k (with no impairment: this one);
3. the operator, once it holds a state, answers with one TorqueCommand stamped t_k on
   ``cmd/raw``, computed from the newest state it holds, or, while the plant holds, with a
   NoCommand stamped t_k (before its first state it does not answer, and the link goes on at
   once);
4. the link submits the command (not a NoCommand) at t_k and publishes ``CommandBatch(seq=k)`` on
   ``cmd/lockstep`` with every command released in [t_k, t_k+1), each with its release time;
5. the plant integrates [t_k, t_k+1) applying each command at its release time; tick k+1.

Each loop is a handler of the samples it receives (``on_sample``). Over Zenoh each process calls
its handler from :func:`serve_lockstep`; in one process :func:`drive` calls all three handlers on
an in-memory bus. Only the transport differs, so the in-process run and the lockstep processes
produce the same bytes.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

from teleop.clock import Clock
from teleop.errors import TeleopError
from teleop.transport.base import Inbox, Sample

Handler = Callable[[Sample], None]

LOCKSTEP_TIMEOUT_S = 10.0
"""Longest wall-clock wait, once a lockstep run has started, for the next message, in [s]."""
POLL_S = 0.01
"""Longest single wait of a lockstep loop before it serves queries again, in [s]."""


def tick_count(duration_s: float, rate_hz: float) -> int:
    """Ticks k = 0 .. n−1 at t_k = k / rate that a run of ``duration_s`` takes (both ends)."""
    return int(round(duration_s * rate_hz)) + 1


def serve_lockstep(
    handle: Handler,
    done: Callable[[], bool],
    inbox: Inbox,
    clock: Clock,
    timeout_s: float,
    *,
    serve: Callable[[], None] | None = None,
    stalled: Callable[[], TeleopError] | None = None,
    started: bool = False,
) -> None:
    """Call ``handle`` on every sample of ``inbox`` until ``done()``.

    Args:
        handle: The loop's handler.
        done: True once the loop has finished its run.
        inbox: Its samples.
        clock: Measures the timeout (wall time).
        timeout_s: Once started (the first sample, or at once with ``started``), a wait longer
            than this for the next sample raises, in [s].
        serve: Called between samples and while waiting (answers control requests).
        stalled: Builds the error raised on timeout.
        started: Start the timeout at once instead of at the first sample.

    Raises:
        TeleopError: the timeout passed.
    """
    last = clock.now_s()
    while not done():
        sample = inbox.get(POLL_S)
        if sample is not None:
            handle(sample)
            started = True
            last = clock.now_s()
        if serve is not None:
            serve()
        if sample is None and started and clock.now_s() - last > timeout_s:
            if stalled is not None:
                raise stalled()
            raise TeleopError(f"lockstep: no message for {timeout_s:g} s (--lockstep-timeout)")


def drive(loops: Sequence[tuple[Inbox, Handler]], done: Callable[[], bool]) -> None:
    """Run lockstep handlers on an in-memory bus until ``done()``: each drains its inbox in turn.

    Raises:
        TeleopError: every inbox is empty before ``done()`` (a protocol bug: it would hang).
    """
    while not done():
        handled = False
        for inbox, handle in loops:
            while (sample := inbox.get_nowait()) is not None:
                handle(sample)
                handled = True
        if not handled:
            raise TeleopError("lockstep: no message in flight and the run is not done")
