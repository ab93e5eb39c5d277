"""Process termination: SIGTERM behaves like Ctrl-C, so every ``with`` block unwinds."""

from __future__ import annotations

import signal
from types import FrameType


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
