"""Starting ``teleop`` subcommands as child processes and always stopping them.

One supervisor for ``teleop demo`` and for the integration tests: every child runs as
``python -m teleop.cli <args>`` (the same interpreter), its output goes to a log file, and
:meth:`Supervisor.stop_all` (also on an exception, through ``with``) stops each child that is
still running with SIGINT, then SIGKILL after a timeout, so nothing is left behind.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path


@dataclass
class Child:
    """One started process.

    Attributes:
        name: Its name (log file ``<name>.log``).
        popen: The process.
        log: Where its stdout and stderr go.
    """

    name: str
    popen: subprocess.Popen
    log: Path
    cpu_s: float = 0.0  # the CPU time it had used when last sampled (:meth:`sample_cpu`)

    def alive(self) -> bool:
        """True while it runs."""
        return self.popen.poll() is None

    def sample_cpu(self) -> float:
        """Read the CPU time (user + system) it has used so far, in [s], from ``/proc``; keep
        the last reading once it has exited (so sample it shortly before stopping it)."""
        try:
            fields = Path(f"/proc/{self.popen.pid}/stat").read_text().rsplit(")", 1)[1].split()
            self.cpu_s = (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
        except (OSError, ValueError, IndexError):  # gone, or not Linux
            pass
        return self.cpu_s

    def log_text(self) -> str:
        """What it printed so far (stdout and stderr interleaved)."""
        return self.log.read_text(errors="replace") if self.log.exists() else ""

    def log_tail(self, lines: int = 3) -> str:
        """Its last lines of output, joined by `` | ``."""
        return " | ".join(self.log_text().strip().splitlines()[-lines:])


class StopTimeoutError(Exception):
    """A child ignored SIGINT for the whole timeout (it was killed)."""


class Supervisor:
    """The started children; stopping them all is idempotent and never leaves orphans.

    Args:
        log_dir: Folder of the children's log files (created).
        env: Extra environment variables for every child.
        new_session: Start each child in its own session, so a Ctrl-C reaches the supervisor
            only and it stops the children in order.
    """

    def __init__(
        self, log_dir: Path, env: dict[str, str] | None = None, new_session: bool = False
    ) -> None:
        self.log_dir = Path(log_dir)
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.env = {**os.environ, "PYTHONUNBUFFERED": "1", **(env or {})}
        self.new_session = new_session
        self.children: dict[str, Child] = {}
        self._logs: list = []

    def __enter__(self) -> Supervisor:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop_all()

    def start(self, name: str, args: list[str] | tuple[str, ...], niceness: int = 0) -> Child:
        """Start ``teleop <args>`` as ``name``."""
        log = self.log_dir / f"{name}.log"
        fh = open(log, "wb")  # noqa: SIM115 - kept open for the child's lifetime
        self._logs.append(fh)
        popen = subprocess.Popen(
            [sys.executable, "-m", "teleop.cli", *args],
            stdout=fh,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            env=self.env,
            start_new_session=self.new_session,
            preexec_fn=(lambda: os.nice(niceness)) if niceness else None,
        )
        child = Child(name, popen, log)
        self.children[name] = child
        return child

    def stop(self, name: str, timeout_s: float = 15.0, sig: int = signal.SIGINT) -> int | None:
        """Send ``sig``, wait; SIGKILL after ``timeout_s``. Returns the exit code.

        Raises:
            StopTimeoutError: it had to be killed.
        """
        child = self.children.get(name)
        if child is None:
            return None
        if child.alive():
            child.popen.send_signal(sig)
            try:
                child.popen.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                child.popen.kill()
                child.popen.wait()
                raise StopTimeoutError(f"{name} did not exit in {timeout_s:g} s of {sig}") from None
        return child.popen.returncode

    def kill(self, name: str) -> None:
        """SIGKILL (a crash) and reap."""
        child = self.children[name]
        child.popen.kill()
        child.popen.wait()

    def stop_all(self, timeout_s: float = 15.0) -> None:
        """Stop every child still running, newest first; close the logs."""
        for name in reversed(list(self.children)):
            with contextlib.suppress(StopTimeoutError):  # killed: nothing is left behind
                self.stop(name, timeout_s)
        for fh in self._logs:
            fh.close()
        self._logs.clear()
