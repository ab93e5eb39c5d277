"""``teleop review``: compare run folders, or summarize a sweep folder."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from teleop.errors import ConfigError
from teleop.recording.ports import DEFAULT_GRPC_PORT, DEFAULT_WEB_PORT
from teleop.review.runs import COMPARE_FILE, DEFAULT_OUT_DIR
from teleop.review.sweep import DEFAULT_TOP, RANK_METRIC


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``teleop review`` to the root parser."""
    p = sub.add_parser(
        "review",
        help="compare run folders (metrics table, figures, compare.rrd) or summarize a sweep",
        description="With run folders (written by `teleop experiment --out` or `teleop demo`): "
        "print their metrics side by side, write comparison figures (D̂ vs D, per-joint errors, "
        f"torques, positions) and {COMPARE_FILE} (every run under /runs/<label>, the arms side "
        "by side in 3D) into --out. With one sweep folder (holding results.parquet): print the "
        f"status counts, the grid, metric quantiles and the best and worst runs by {RANK_METRIC}, "
        "with how to open each one's recording.",
    )
    p.add_argument("paths", nargs="+", type=Path, metavar="PATH",
                   help="run folders, or one sweep folder")  # fmt: skip
    p.add_argument("--out", type=Path, metavar="DIR",
                   help=f"where run-folder outputs go (default: ./{DEFAULT_OUT_DIR})")  # fmt: skip
    p.add_argument("--no-figures", action="store_true", help="skip the comparison PNGs")
    p.add_argument("--no-recording", action="store_true", help=f"skip {COMPARE_FILE}")
    view = p.add_mutually_exclusive_group()
    view.add_argument("--open", action="store_true",
                      help=f"open {COMPARE_FILE} in the native Rerun viewer")  # fmt: skip
    view.add_argument("--serve", action="store_true",
                      help="serve the comparison on the web viewer until Ctrl-C")  # fmt: skip
    p.add_argument("--web-port", type=int, default=DEFAULT_WEB_PORT,
                   help=f"web viewer port for --serve (default: {DEFAULT_WEB_PORT})")  # fmt: skip
    p.add_argument("--grpc-port", type=int, default=DEFAULT_GRPC_PORT,
                   help=f"gRPC port for --serve (default: {DEFAULT_GRPC_PORT})")  # fmt: skip
    p.add_argument("--top", type=int, default=DEFAULT_TOP, metavar="K",
                   help=f"sweeps: the K best and worst runs (default: {DEFAULT_TOP})")  # fmt: skip
    p.set_defaults(func=run_command)


def say(message: str) -> None:
    """A progress or note line, on stderr (stdout holds the tables)."""
    print(message, file=sys.stderr, flush=True)


def run_command(args: argparse.Namespace) -> int:
    """Review the folders; see :func:`register`."""
    from teleop.review.folders import FolderKind, classify

    if args.top < 1:
        raise ConfigError("--top", args.top, "must be at least 1")
    if classify(args.paths) is FolderKind.SWEEP:
        return review_sweep(args)
    return review_runs(args)


def review_sweep(args: argparse.Namespace) -> int:
    """Print a sweep folder's summary; it writes nothing."""
    from teleop.review.sweep import load_sweep, summary

    only_runs = [f for f, on in (("--out", args.out is not None), ("--open", args.open),
                                 ("--serve", args.serve)) if on]  # fmt: skip
    if only_runs:
        raise ConfigError(only_runs[0], True, "applies to run folders; a sweep is only summarized")
    print(summary(load_sweep(args.paths[0]), top=args.top))
    return 0


def review_runs(args: argparse.Namespace) -> int:
    """Print the metrics table of the run folders, write the figures and compare.rrd."""
    from teleop.review import runs as review
    from teleop.review.folders import load_runs

    if args.no_recording and (args.open or args.serve):
        raise ConfigError("--no-recording", True, "leaves nothing to --open or --serve")
    viewer = review.viewer_to_open() if args.open else None
    folders = load_runs(args.paths)
    print(review.table(folders))
    for note in review.notes(folders):
        say(note)
    if args.no_figures and args.no_recording and not args.serve:
        return 0
    from teleop.robot import load_arm

    arm = load_arm()
    out = DEFAULT_OUT_DIR if args.out is None else args.out
    if not args.no_figures:
        written = review.write_figures(folders, out, arm)
        say(f"figures: {', '.join(str(p) for p in written)}")
    if args.no_recording:
        return 0
    from teleop.recording.arm3d import ArmVisual

    visual = ArmVisual(arm)
    path = review.write_recording(folders, out, arm, visual)
    say(f"recording: {path}  (open with: rerun {path})")
    if viewer is not None:
        review.open_in_viewer(viewer, path)
        say(f"opened {path} in the Rerun viewer")
    if args.serve:
        from teleop.transport.signals import install_termination_handlers

        install_termination_handlers()  # SIGTERM stops serving like Ctrl-C
        review.serve(folders, arm, visual, web_port=args.web_port, grpc_port=args.grpc_port,
                     say=say)  # fmt: skip
    return 0
