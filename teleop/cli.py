"""The ``teleop`` console script: one entry point, a subcommand per job.

Every user-facing error is one line on stderr and a non-zero exit (2 for bad input); no
traceback reaches the user for an expected failure.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Callable, MutableMapping, Sequence

from teleop.errors import TeleopError


class OneLineParser(argparse.ArgumentParser):
    """An ArgumentParser whose usage errors are a single line on stderr (exit 2)."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")


#: The entry-point group through which process packages add their subcommands.
COMMANDS_GROUP = "teleop.commands"


class SubcommandLoadError(TeleopError):
    """A subcommand's package is installed but cannot be imported (a broken install)."""


#: The library's own subcommands: name -> the module whose ``register`` adds it.
LIBRARY_COMMANDS = {
    "experiment": "teleop.commands.experiment",
    "review": "teleop.commands.review",
    "certs": "teleop.commands.certs",
    "sweep": "teleop.commands.sweep",
    "demo": "teleop.commands.demo",
}


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The root parser: the library's commands, then every registered process subcommand.

    The process packages (plant, link, operator, viewer) are found through the
    ``teleop.commands`` entry points, so the library never imports them.

    Args:
        only: Register this subcommand alone, if it is one (a process then imports only what
            its own command needs); None or an unknown name: all of them.

    Raises:
        SubcommandLoadError: a registered subcommand does not import.
    """
    import importlib
    from importlib.metadata import entry_points

    parser = OneLineParser(
        prog="teleop",
        description="Networked teleoperation testbed: delay-adaptive predictor control of a "
        "7-DOF Baxter arm.",
    )
    sub = parser.add_subparsers(dest="command", required=True, parser_class=OneLineParser)
    processes = {ep.name: ep for ep in entry_points(group=COMMANDS_GROUP)}
    names = [*LIBRARY_COMMANDS][:3] + sorted(processes) + [*LIBRARY_COMMANDS][3:]  # help order
    if only in LIBRARY_COMMANDS or only in processes:
        names = [only]
    for name in names:
        if name in LIBRARY_COMMANDS:
            importlib.import_module(LIBRARY_COMMANDS[name]).register(sub)
            continue
        ep = processes[name]
        try:
            register = ep.load()
        except ImportError as exc:
            msg = f"subcommand {ep.name!r} ({ep.value}) does not load: {exc}"
            raise SubcommandLoadError(msg) from None
        register(sub)
    return parser


def run_reporting_errors(prog: str, func: Callable[[argparse.Namespace], object],
                         args: argparse.Namespace) -> int:  # fmt: skip
    """Run a command; expected failures become one line on stderr and an exit status.

    Returns:
        The command's status (0 if it returned None); 2 for a TeleopError (bad input or a
        failed run), 1 for an OSError, 130 for an interrupt.
    """
    try:
        return int(func(args) or 0)
    except TeleopError as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"{prog}: interrupted", file=sys.stderr)
        return 130


#: Threads OpenBLAS may start, unless the environment says otherwise. The arm's matrices are
#: 7 × 7: BLAS threads never split that work, yet the pool costs ~0.1 s of CPU at every start-up
#: (docs/numerics.md, "Threads").
BLAS_THREADS = "1"


def single_threaded_blas(environ: MutableMapping[str, str] = os.environ) -> None:
    """Default OPENBLAS_NUM_THREADS to :data:`BLAS_THREADS`; it must run before NumPy is
    imported (OpenBLAS reads it once, at load), and children started later inherit it."""
    environ.setdefault("OPENBLAS_NUM_THREADS", BLAS_THREADS)


def main(argv: Sequence[str] | None = None) -> int:
    """Run the ``teleop`` command line; returns the exit status."""
    single_threaded_blas()
    argv = sys.argv[1:] if argv is None else list(argv)
    try:
        parser = build_parser(argv[0] if argv else None)
    except SubcommandLoadError as exc:
        print(f"teleop: error: {exc}", file=sys.stderr)
        return 1
    args = parser.parse_args(argv)
    return run_reporting_errors(f"teleop {args.command}", args.func, args)


if __name__ == "__main__":
    sys.exit(main())
