"""``teleop viewer`` (also ``python -m teleop_viewer``): record the bus to Rerun, live and to file.

Thin: parse the flags into a :class:`~teleop_viewer.config.ViewerConfig`, open the recording
and the Zenoh session, run :func:`teleop_viewer.loop.run_loop` on the subscription, and on the
way out flush the sink and close the recording (the .rrd gets its footer). Signals are handled
here only: SIGTERM acts as Ctrl-C while recording; once stopping, both are ignored, so that a
second Ctrl-C cannot cut the file short.
"""

from __future__ import annotations

import argparse
import signal
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from teleop.errors import ConfigError, TeleopError
from teleop_viewer.config import CLOCKS, LoopConfig, ViewerConfig

if TYPE_CHECKING:
    from teleop.clock import Clock
    from teleop.messages import Keys
    from teleop.transport.zenoh_io import ZenohConfig

DESCRIPTION = (
    "A pure sink: subscribes to <prefix>/**, logs states, controller and link telemetry, plant "
    "status and link changes to Rerun with the dashboard layout, and always saves an .rrd (open "
    "it with `rerun FILE`). Stops on Ctrl-C, SIGTERM or --duration."
)

#: ViewerConfig / LoopConfig field -> the flag that sets it, so that errors name what was typed.
FIELD_FLAGS = {
    "save_path": "--save",
    "clock": "--clock",
    "arm_rate_hz": "--arm-rate",
    "recording_id": "--recording-id",
    "web_port": "--web-port",
    "grpc_port": "--grpc-port",
    "bind_ip": "--bind",
    "viewer_port": "--viewer-port",
    "duration_s": "--duration",
}


def add_viewer_flags(p: argparse.ArgumentParser) -> None:
    """The viewer's flags, defaults from :class:`ViewerConfig` (Zenoh's are added apart)."""
    d = ViewerConfig()
    p.add_argument(
        "--save",
        type=Path,
        default=d.save_path,
        metavar="FILE",
        help=f"recording to write (default {d.save_path})",
    )
    p.add_argument(
        "--serve",
        action="store_true",
        help="also host a gRPC server and a web viewer (headless hosts); prints the URL",
    )
    p.add_argument(
        "--web-port", type=int, default=d.web_port, help=f"web viewer port (default {d.web_port})"
    )
    p.add_argument(
        "--grpc-port",
        type=int,
        default=d.grpc_port,
        help=f"gRPC server port (default {d.grpc_port})",
    )
    p.add_argument(
        "--bind",
        default=d.bind_ip,
        metavar="IP",
        help=f"address the gRPC server binds (default {d.bind_ip}; 0.0.0.0 to share)",
    )
    p.add_argument(
        "--spawn", action="store_true", help="also stream to a native viewer (needs a display)"
    )
    p.add_argument(
        "--viewer-port",
        type=int,
        default=d.viewer_port,
        help=f"native viewer's gRPC port (default {d.viewer_port})",
    )
    p.add_argument(
        "--clock",
        choices=CLOCKS,
        default=d.clock,
        help="lockstep: sim_time = the plant's t_s; realtime: sim_time = wall_s - offset of "
        f"the operator's clock (learned from its first telemetry). Default {d.clock}",
    )
    p.add_argument(
        "--arm-rate",
        type=float,
        default=d.arm_rate_hz,
        metavar="HZ",
        help=f"3D arm frame rate on sim_time [Hz] (default {d.arm_rate_hz:g}; 0: no 3D arm)",
    )
    p.add_argument("--duration", type=float, metavar="S", help="stop after this many wall seconds")
    p.add_argument("--recording-id", help="Rerun recording id (default: a fresh UUID)")


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``teleop viewer`` to the root parser (the ``teleop.commands`` entry point)."""
    from teleop.transport.zenoh_io import add_zenoh_flags

    p = sub.add_parser(
        "viewer",
        help="stream every message under the prefix to Rerun (file, web viewer, native)",
        description=DESCRIPTION,
    )
    add_viewer_flags(p)
    add_zenoh_flags(p)
    p.set_defaults(func=run_command)


def config_from_args(args: argparse.Namespace) -> ViewerConfig:
    """The ViewerConfig the flags describe.

    Raises:
        ConfigError: naming the flag that holds a bad value.
    """
    try:
        return ViewerConfig(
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
    except ConfigError as exc:
        if exc.field in FIELD_FLAGS:
            raise ConfigError(FIELD_FLAGS[exc.field], exc.value, exc.requirement) from None
        raise


def run_command(args: argparse.Namespace) -> int:
    """Flags -> config -> :func:`run_viewer` on the wall clock, SIGTERM acting as Ctrl-C."""
    from teleop.clock import WallClock
    from teleop.messages import Keys
    from teleop.transport.signals import install_termination_handlers
    from teleop.transport.zenoh_io import zenoh_config_from_args

    config = config_from_args(args)
    install_termination_handlers()
    return run_viewer(zenoh_config_from_args(args), Keys(args.prefix), config, WallClock())


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m teleop_viewer``: the same flags and behaviour as ``teleop viewer``."""
    from teleop.cli import OneLineParser, run_reporting_errors
    from teleop.transport.zenoh_io import add_zenoh_flags

    parser = OneLineParser(prog="python -m teleop_viewer", description=DESCRIPTION)
    add_viewer_flags(parser)
    add_zenoh_flags(parser)
    args = parser.parse_args(argv)
    return run_reporting_errors(parser.prog, run_command, args)


def say(text: str) -> None:
    """One status line on stderr (stdout stays free for data)."""
    print(f"teleop viewer: {text}", file=sys.stderr, flush=True)


def web_url(config: ViewerConfig) -> str:
    """The address to open in a browser when serving."""
    import socket

    from teleop.recording.streams import grpc_url

    host = socket.gethostname() if config.bind_ip == "0.0.0.0" else config.bind_ip
    return f"http://{host}:{config.web_port}/?url={grpc_url(config.grpc_port, host)}"


def run_viewer(zenoh_config: ZenohConfig, keys: Keys, config: ViewerConfig, clock: Clock) -> int:
    """Record until SIGINT/SIGTERM (KeyboardInterrupt) or ``config.loop.duration_s``; returns 0.

    Opens the recording (the dashboard blueprint as its default), logs the static styles and
    meshes, then joins Zenoh, subscribes and announces ``alive/viewer``, so that the token
    means "recording". Whatever ends the loop, the buffers are flushed and the recording closed
    before returning.

    Raises:
        TeleopError: if ``spawn`` is asked for without a display (checked before anything
            slow), the Baxter meshes are missing, or Zenoh cannot open.
        OSError: if the recording's folder cannot be created.
    """
    import os

    from teleop.recording.arm3d import ArmVisual
    from teleop.recording.blueprint import dashboard
    from teleop.recording.streams import DEFAULT_APP_ID, close_stream, has_display, open_stream
    from teleop.robot import ARM_JOINTS, load_arm
    from teleop.transport.zenoh_io import open_session
    from teleop_viewer.loop import run_loop
    from teleop_viewer.sink import ViewerSink
    from teleop_viewer.subscription import liveliness_token, ring_subscription
    from teleop_viewer.timelines import TimeMapper

    if config.spawn and not has_display(os.environ):
        raise TeleopError(
            "--spawn needs a display (no DISPLAY or WAYLAND_DISPLAY); use --serve and open "
            "the printed URL in a browser, or open the saved file later with `rerun FILE`"
        )
    visual = ArmVisual(load_arm()) if config.arm_rate_hz > 0 else None  # 2-3 s: COLLADA meshes
    save_path = Path(config.save_path)
    save_path.parent.mkdir(parents=True, exist_ok=True)
    rec = open_stream(
        DEFAULT_APP_ID,
        config.recording_id,
        save_path=save_path,
        serve=config.serve,
        web_port=config.web_port,
        grpc_port=config.grpc_port,
        bind_ip=config.bind_ip,
        spawn=config.spawn,
        viewer_port=config.viewer_port,
        blueprint=dashboard(ARM_JOINTS, with_3d=visual is not None, with_link=True),
    )
    sink: ViewerSink | None = None
    interrupted = False
    try:
        times = TimeMapper(config.clock, clock.wall_s())
        sink = ViewerSink(
            rec, keys, times, joint_names=ARM_JOINTS, visual=visual, arm_rate_hz=config.arm_rate_hz
        )
        sink.log_static()
        if config.serve:
            say(f"serving: open {web_url(config)}")
        try:
            with (
                open_session(zenoh_config) as session,
                ring_subscription(session, keys.all, config.loop.queue_capacity, clock) as inbox,
                liveliness_token(session, keys.viewer_alive),
            ):
                say(f"recording {keys.all} ({config.clock} clock) to {save_path}")
                run_loop(inbox, sink, config.loop, clock)
        except KeyboardInterrupt:
            interrupted = True
    finally:
        ignore_termination()  # the shutdown is short; a second Ctrl-C must not cut the .rrd
        if sink is not None:
            sink.flush(clock.wall_s())
        close_stream(rec)
    total = sum(sink.received.values())
    bad = sum(sink.undecodable.values())
    why = "interrupted" if interrupted else "done"
    say(f"{why}: {total} samples, {bad} undecodable, {sink.duplicates} not re-logged")
    say(f"recording saved to {save_path}; open it with: rerun {save_path}")
    return 0


def ignore_termination() -> None:
    """Ignore SIGINT and SIGTERM from now on (main thread only): the shutdown is short."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
