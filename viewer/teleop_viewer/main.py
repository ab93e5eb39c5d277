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

from teleop.errors import TeleopError
from teleop.settings.flags import add_flags, build
from teleop_viewer.config import ViewerConfig

if TYPE_CHECKING:
    from teleop.clock import Clock
    from teleop.messages import Keys
    from teleop.transport.zenoh_io import ZenohConfig

DESCRIPTION = (
    "A pure sink: subscribes to the keys it logs (states, controller and link telemetry, plant "
    "status and link changes; <prefix>/** with --monitor-all), logs them to Rerun with the "
    "dashboard layout, and always saves an .rrd (open it with `rerun FILE`). Stops on Ctrl-C, "
    "SIGTERM or --duration."
)


def add_viewer_flags(p: argparse.ArgumentParser) -> None:
    """The viewer's flags, from :class:`ViewerConfig` (Zenoh's are added apart)."""
    add_flags(p, ViewerConfig)


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``teleop viewer`` to the root parser (the ``teleop.commands`` entry point)."""
    from teleop.transport.zenoh_io import add_zenoh_flags

    p = sub.add_parser(
        "viewer",
        help="stream every message under the prefix to Rerun (file, web viewer, native)",
        description=DESCRIPTION,
    )
    add_viewer_flags(p)
    add_zenoh_flags(p, process="viewer")
    p.set_defaults(func=run_command)


def config_from_args(args: argparse.Namespace) -> ViewerConfig:
    """The ViewerConfig the flags describe.

    Raises:
        ConfigError: naming the flag that holds a bad value.
    """
    return build(ViewerConfig, args)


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
    add_zenoh_flags(parser, process="viewer")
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
    from teleop.transport.zenoh_io import open_session, start_line
    from teleop_viewer.loop import run_loop
    from teleop_viewer.sink import ViewerSink, subscribed_keys
    from teleop_viewer.subscription import liveliness_token, ring_subscription
    from teleop_viewer.timelines import TimeMapper

    if config.spawn and not has_display(os.environ):
        raise TeleopError(
            "--spawn needs a display (no DISPLAY or WAYLAND_DISPLAY); use --serve and open "
            "the printed URL in a browser, or open the saved file later with `rerun FILE`"
        )
    # the meshes: parsed once per machine (2 s), then read from the cache
    visual = ArmVisual(load_arm()) if config.arm_rate_hz > 0 else None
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
    subscribed = subscribed_keys(keys, config.monitor_all)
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
                ring_subscription(
                    session,
                    subscribed,
                    config.loop.queue_capacity,
                    clock,
                    config.loop.poll_interval_s,
                ) as inbox,
                liveliness_token(session, keys.viewer_alive),
            ):
                print(start_line("teleop viewer", zenoh_config, keys.prefix), file=sys.stderr,
                      flush=True)  # fmt: skip
                say(f"recording {', '.join(subscribed)} ({config.clock} clock) to {save_path}")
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
