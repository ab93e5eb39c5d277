"""Starting real teleop processes for integration tests, and always stopping them.

Usage::

    with Procs() as procs:
        plant = procs.start("plant", "--listen", f"tcp/127.0.0.1:{free_port()}", ...)
        ...
        procs.stop(plant)             # SIGINT, then wait; returns the exit code

A thin layer over :class:`teleop.supervisor.Supervisor`, the one ``teleop demo`` uses: every
process is ``python -m teleop.cli <args>`` with its output in a log file under a temporary
folder, and every process still running at the end of the block gets SIGINT, then SIGKILL.
"""

from __future__ import annotations

import signal
import tempfile
import time
from pathlib import Path

from teleop.supervisor import Child, StopTimeoutError, Supervisor

Proc = Child


class Procs:
    """A set of processes that are all stopped when the block ends."""

    def __init__(self, env: dict[str, str] | None = None) -> None:
        self.dir = Path(tempfile.mkdtemp(prefix="teleop-procs-"))
        self.sup = Supervisor(self.dir, env=env)

    def __enter__(self) -> Procs:
        return self

    def __exit__(self, *exc: object) -> None:
        self.sup.stop_all(timeout_s=10.0)

    def start(self, *args: str, name: str | None = None) -> Proc:
        """Start ``teleop <args>``."""
        name = name or f"{args[0]}-{len(self.sup.children)}"
        return self.sup.start(name, args)

    def stop(self, proc: Proc, timeout_s: float = 10.0, sig: int = signal.SIGINT) -> int:
        """Send ``sig`` (SIGINT by default), wait; AssertionError if it had to be killed."""
        try:
            return self.sup.stop(proc.name, timeout_s, sig)
        except StopTimeoutError as exc:
            raise AssertionError(str(exc)) from None

    def kill(self, proc: Proc) -> None:
        """SIGKILL (a crash) and reap."""
        self.sup.kill(proc.name)


def wait_until(predicate, timeout_s: float, poll_s: float = 0.02, what: str = "condition"):
    """Poll ``predicate()`` until it returns a truthy value; AssertionError on timeout."""
    deadline = time.monotonic() + timeout_s
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
        time.sleep(poll_s)
