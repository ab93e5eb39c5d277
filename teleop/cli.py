"""The ``teleop`` console script: one entry point, a subcommand per job.

Every user-facing error is one line on stderr and a non-zero exit (2 for bad input); no
traceback reaches the user for an expected failure.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from teleop.errors import TeleopError


class OneLineParser(argparse.ArgumentParser):
    """An ArgumentParser whose usage errors are a single line on stderr (exit 2)."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")


def build_parser() -> argparse.ArgumentParser:
    """The root parser with every subcommand registered."""
    from teleop.commands import experiment

    parser = OneLineParser(
        prog="teleop",
        description="Networked teleoperation testbed: delay-adaptive predictor control of a "
        "7-DOF Baxter arm.",
    )
    sub = parser.add_subparsers(dest="command", required=True, parser_class=OneLineParser)
    experiment.register(sub)
    for name in ("plant", "link", "operate", "viewer", "demo"):
        try:
            module = __import__(f"teleop.commands.{name}", fromlist=["register"])
        except ModuleNotFoundError:
            continue
        module.register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the ``teleop`` command line; returns the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except TeleopError as exc:
        print(f"teleop {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"teleop {args.command}: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"teleop {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
