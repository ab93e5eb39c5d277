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
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from ports import free_port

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


def link_with(procs: Procs, flags: list[str], why_not: str | None, refusal: str) -> Proc | None:
    """A real ``teleop link <flags>`` listening on a free port, started and up; or, where
    ``why_not`` says this user may not do what ``flags`` ask, the check that the same command
    fails at once in one line naming ``refusal`` (then None: nothing left to look at)."""
    args = ["link", *flags, "--listen", f"tcp/127.0.0.1:{free_port()}"]
    if why_not is not None:
        r = subprocess.run([sys.executable, "-m", "teleop.cli", *args], capture_output=True,
                           text=True, timeout=60)  # fmt: skip
        lines = r.stderr.strip().splitlines()
        assert r.returncode != 0 and len(lines) == 1 and refusal in lines[0], r.stderr
        return None
    link = procs.start(*args)
    wait_until(lambda: "listening on" in link.log_text(), 60, what="the link to start")
    return link
