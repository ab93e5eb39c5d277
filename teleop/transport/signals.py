"""Process termination: SIGTERM behaves like Ctrl-C, so every ``with`` block unwinds."""

from __future__ import annotations

import signal
from collections.abc import Callable
from types import FrameType

from teleop.errors import TeleopError


class Terminated(KeyboardInterrupt):
    """Raised in the main thread when the process receives SIGTERM."""


def _raise(signum: int, frame: FrameType | None) -> None:
    raise Terminated(f"signal {signum}")


def install_termination_handlers() -> None:
    """Make SIGTERM raise :class:`Terminated` (a KeyboardInterrupt) and SIGINT the usual one.

    Call once from a process's ``main()``; loops catch KeyboardInterrupt, hold or flush, and
    leave their ``with`` blocks, which closes the Zenoh session (no hang at exit).
    """
    signal.signal(signal.SIGTERM, _raise)
    signal.signal(signal.SIGINT, signal.default_int_handler)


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
