"""Process termination: SIGTERM behaves like Ctrl-C, so every ``with`` block unwinds.

A loop's handling of one message (taken from its inbox, counted, passed on) runs
:func:`shielded`: a signal that arrives meanwhile takes effect when the block ends, so no
message is taken but not counted, or sent but not counted, when a process is stopped.
"""

from __future__ import annotations

import contextlib
import signal
from collections.abc import Callable, Iterator
from types import FrameType

from teleop.errors import TeleopError


class Terminated(KeyboardInterrupt):
    """Raised in the main thread when the process receives SIGTERM."""


_shield = {"depth": 0, "pending": 0}  # open shielded() blocks; a signal deferred (0: none)


def _throw(signum: int) -> None:
    if signum == signal.SIGTERM:
        raise Terminated(f"signal {signum}")
    raise KeyboardInterrupt


def _raise(signum: int, frame: FrameType | None) -> None:
    if _shield["depth"]:
        _shield["pending"] = _shield["pending"] or signum
        return
    _throw(signum)


@contextlib.contextmanager
def shielded() -> Iterator[None]:
    """Defer SIGINT and SIGTERM (once :func:`install_termination_handlers` ran) to the end of
    the block; the main thread's, as Python runs signal handlers there."""
    _shield["depth"] += 1
    try:
        yield
    finally:
        _shield["depth"] -= 1
        if not _shield["depth"] and (signum := _shield["pending"]):
            _shield["pending"] = 0
            _throw(signum)


def install_termination_handlers() -> None:
    """Make SIGTERM raise :class:`Terminated` (a KeyboardInterrupt) and SIGINT the usual one.

    Call once from a process's ``main()``; loops catch KeyboardInterrupt, hold or flush, and
    leave their ``with`` blocks, which closes the Zenoh session (no hang at exit).
    """
    signal.signal(signal.SIGTERM, _raise)
    signal.signal(signal.SIGINT, _raise)


def run_to_stop(loop: Callable[[], object]) -> tuple[str | None, TeleopError | None]:
    """Run a process's loop; how it stopped, for its report.

    Returns:
        (None, None) when the loop returned; ("SIGTERM" or "SIGINT", None) when a signal
        stopped it; (``"error: <message>"``, the error) when it failed, for the caller to raise
        once its report is written.
    """
    try:
        loop()
    except Terminated:
        return "SIGTERM", None
    except KeyboardInterrupt:
        return "SIGINT", None
    except TeleopError as exc:
        return f"error: {exc}", exc
    return None, None
