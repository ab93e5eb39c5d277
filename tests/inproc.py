"""``teleop ARGS`` run in this process, for the tests of what a command says about bad input.

The same ``teleop.cli.main`` a subprocess runs, without the ~1 s of interpreter and import
start-up each: its exit status and what it printed, as a ``subprocess.CompletedProcess``. An
exception that ``main`` lets escape (a traceback, in a process) fails the test. Tests of what
happens at process level (signals, start-up, imports) keep starting real processes.
"""

from __future__ import annotations

import contextlib
import io
import subprocess

from teleop.cli import main


def teleop(*args: str) -> subprocess.CompletedProcess:
    """Run ``teleop *args`` here; returncode, stdout and stderr as a process would give them."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = main(list(args))
        except SystemExit as exc:  # argparse's usage errors and --help
            code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 2)
    return subprocess.CompletedProcess(["teleop", *args], code, out.getvalue(), err.getvalue())
