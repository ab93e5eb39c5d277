"""``teleop viewer``: record everything under the prefix to Rerun, live and to a file."""

from __future__ import annotations

import argparse
from pathlib import Path

from teleop.transport.zenoh_io import add_zenoh_flags

DEFAULT_SAVE = Path("recordings/live.rrd")


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``teleop viewer`` to the root parser."""
    p = sub.add_parser(
        "viewer",
        help="stream every message under the prefix to Rerun (file, web viewer, native)",
        description="A pure sink: subscribes to <prefix>/**, logs states, controller and link "
        "telemetry, plant status and link changes to Rerun with the dashboard layout, and "
        "always saves an .rrd (open it with `rerun FILE`). Stops on Ctrl-C, SIGTERM or "
        "--duration.",
    )
    p.add_argument(
        "--save",
        type=Path,
        default=DEFAULT_SAVE,
        metavar="FILE",
        help=f"recording to write (default {DEFAULT_SAVE})",
    )
    p.add_argument(
        "--serve",
        action="store_true",
        help="also host a gRPC server and a web viewer (headless hosts); prints the URL",
    )
    p.add_argument("--web-port", type=int, default=9090, help="web viewer port (default 9090)")
    p.add_argument("--grpc-port", type=int, default=9876, help="gRPC server port (default 9876)")
    p.add_argument(
        "--bind",
        default="127.0.0.1",
        metavar="IP",
        help="address the gRPC server binds (default 127.0.0.1; 0.0.0.0 to share)",
    )
    p.add_argument(
        "--spawn", action="store_true", help="also stream to a native viewer (needs a display)"
    )
    p.add_argument(
        "--viewer-port", type=int, default=9876, help="native viewer's gRPC port (default 9876)"
    )
    p.add_argument(
        "--clock",
        choices=("realtime", "lockstep"),
        default="realtime",
        help="lockstep: sim_time = the plant's t_s; realtime: sim_time = wall_s - offset of "
        "the operator's clock (learned from its first telemetry). Default realtime",
    )
    p.add_argument(
        "--arm-rate",
        type=float,
        default=20.0,
        metavar="HZ",
        help="3D arm frame rate on sim_time [Hz] (default 20; 0: no 3D arm)",
    )
    p.add_argument("--duration", type=float, metavar="S", help="stop after this many wall seconds")
    p.add_argument("--recording-id", help="Rerun recording id (default: a fresh UUID)")
    add_zenoh_flags(p)
    p.set_defaults(func=run_command)


def run_command(args: argparse.Namespace) -> int:
    """Build the options from the flags and run the viewer."""
    from teleop.messages import Keys
    from teleop.transport.zenoh_io import zenoh_config_from_args
    from teleop.viewer.process import LoopConfig, ViewerOptions, run_viewer

    options = ViewerOptions(
        save_path=args.save,
        clock=args.clock,
        arm_rate_hz=args.arm_rate,
        recording_id=args.recording_id,
        serve=args.serve,
        web_port=args.web_port,
        grpc_port=args.grpc_port,
        bind_ip=args.bind,
        spawn=args.spawn,
        viewer_port=args.viewer_port,
        loop=LoopConfig(duration_s=args.duration),
    )
    return run_viewer(zenoh_config_from_args(args), Keys(args.prefix), options)
