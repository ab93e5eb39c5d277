"""Starting real teleop processes for integration tests, and always stopping them.

Usage::

    with Procs() as procs:
        plant = procs.start("plant", "--listen", "tcp/127.0.0.1:7701", ...)
        ...
        procs.stop(plant)             # SIGINT, then wait; returns the exit code

Every process is started as ``python -m teleop.cli <args>`` from the venv's interpreter, with its
stdout/stderr captured to files under a temporary folder (``proc.log_text()`` reads them). At
exit every process still running gets SIGINT, then SIGKILL after a timeout, so no test leaves an
orphan behind.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path


class Proc:
    """One started process."""

    def __init__(self, name: str, popen: subprocess.Popen, log: Path) -> None:
        self.name = name
        self.popen = popen
        self.log = log

    def log_text(self) -> str:
        """What the process printed so far (stdout and stderr interleaved)."""
        return self.log.read_text(errors="replace") if self.log.exists() else ""

    def alive(self) -> bool:
        return self.popen.poll() is None


class Procs:
    """A set of processes that are all stopped when the block ends."""

    def __init__(self, env: dict[str, str] | None = None) -> None:
        self.dir = Path(tempfile.mkdtemp(prefix="teleop-procs-"))
        self.procs: list[Proc] = []
        self.env = {**os.environ, "PYTHONUNBUFFERED": "1", **(env or {})}

    def __enter__(self) -> Procs:
        return self

    def __exit__(self, *exc: object) -> None:
        for p in self.procs:
            if p.alive():
                self.stop(p, timeout_s=10.0)

    def start(self, *args: str, name: str | None = None) -> Proc:
        """Start ``teleop <args>``."""
        name = name or f"{args[0]}-{len(self.procs)}"
        log = self.dir / f"{name}.log"
        fh = open(log, "wb")  # noqa: SIM115 - kept open for the child's lifetime
        popen = subprocess.Popen(
            [sys.executable, "-m", "teleop.cli", *args],
            stdout=fh,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            env=self.env,
        )
        proc = Proc(name, popen, log)
        self.procs.append(proc)
        return proc

    def stop(self, proc: Proc, timeout_s: float = 10.0, sig: int = signal.SIGINT) -> int:
        """Send ``sig`` (SIGINT by default), wait; SIGKILL if it does not exit in time."""
        if proc.alive():
            proc.popen.send_signal(sig)
            try:
                proc.popen.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                proc.popen.kill()
                proc.popen.wait()
                msg = f"{proc.name} did not exit in {timeout_s} s of {sig}"
                raise AssertionError(msg) from None
        return proc.popen.returncode

    def kill(self, proc: Proc) -> None:
        """SIGKILL (a crash) and reap."""
        proc.popen.kill()
        proc.popen.wait()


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
