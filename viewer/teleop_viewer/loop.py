"""The viewer's loop: drain the ``<prefix>/**`` subscriber into a :class:`ViewerSink`.

Single-threaded: the subscriber is a FIFO channel polled by this loop (no Python-callback
subscriber, api_notes §1.9), the sink's buffers are flushed every ``flush_interval_s``, and the
loop ends on ``duration_s`` or on KeyboardInterrupt (SIGINT, or SIGTERM through
:func:`teleop.transport.signals.install_termination_handlers`), which the caller handles.
"""

from __future__ import annotations

import math
import os
import signal
import socket
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import zenoh

from teleop.errors import ConfigError, TeleopError
from teleop.messages import Keys
from teleop.robot import ARM_JOINTS, load_arm
from teleop.transport.signals import install_termination_handlers
from teleop.transport.zenoh_io import ZenohConfig, open_session
from teleop.viewer.sink import ViewerSink
from teleop.viewer.timelines import CLOCKS, TimeMapper
from teleop.viz.arm3d import ArmVisual
from teleop.viz.blueprint import dashboard
from teleop.viz.recording import DEFAULT_APP_ID, close_stream, grpc_url, has_display, open_stream


@dataclass(frozen=True)
class LoopConfig:
    """How the viewer's loop runs.

    Attributes:
        duration_s: Stop after this long (wall seconds from the subscription), None = never.
        flush_interval_s: Send the buffered rows at least this often [s] (the live lag).
        counters_interval_s: Log ``/viewer/received/*`` this often [s].
        poll_interval_s: Sleep when the channel is empty [s].
        max_drain: Samples handled before the loop checks its timers again.
        queue_capacity: Samples the ring channel holds. When the viewer falls that far behind
            the oldest samples are dropped rather than making Zenoh wait, so a slow viewer never
            slows the plant or the operator; the sink counts what it missed from ``seq`` gaps
            (``/viewer/missed/<key>``).
    """

    duration_s: float | None = None
    flush_interval_s: float = 0.1
    counters_interval_s: float = 1.0
    poll_interval_s: float = 0.005
    max_drain: int = 2000
    queue_capacity: int = 65536

    def __post_init__(self) -> None:
        if self.duration_s is not None and not (self.duration_s > 0):
            raise ConfigError("--duration", self.duration_s, "must be a positive time in [s]")
        for name in ("flush_interval_s", "counters_interval_s", "poll_interval_s"):
            if not (getattr(self, name) > 0):
                raise ConfigError(name, getattr(self, name), "must be positive [s]")
        if not (self.max_drain >= 1 and self.queue_capacity >= 1):
            raise ConfigError("queue_capacity", self.queue_capacity, "must be >= 1")


def run_loop(
    session: zenoh.Session,
    keys: Keys,
    sink: ViewerSink,
    config: LoopConfig,
    *,
    monotonic: Callable[[], float] = time.monotonic,
    wall: Callable[[], float] = time.time,
    sleep: Callable[[float], None] = time.sleep,
    on_ready: Callable[[], None] | None = None,
) -> None:
    """Subscribe to ``keys.all``, announce ``alive/viewer`` and feed every sample to ``sink``.

    Returns when ``config.duration_s`` has passed; KeyboardInterrupt propagates. Either way the
    subscriber and the token are undeclared, and the caller flushes the sink and closes the
    recording.

    Args:
        session: An open Zenoh session.
        keys: The key layout.
        sink: Where the samples go.
        config: Timers and sizes.
        monotonic: Clock for the timers [s].
        wall: Unix time [s], to stamp the viewer's own counters.
        sleep: How to wait when idle.
        on_ready: Called once subscribed and announced (e.g. to print a line).
    """
    sub = session.declare_subscriber(keys.all, zenoh.handlers.RingChannel(config.queue_capacity))
    token = session.liveliness().declare_token(keys.viewer_alive)
    delete = zenoh.SampleKind.DELETE
    try:
        if on_ready is not None:
            on_ready()
        start = monotonic()
        next_flush = start + config.flush_interval_s
        next_counters = start + config.counters_interval_s
        while True:
            handled = 0
            while handled < config.max_drain:
                sample = sub.try_recv()
                if sample is None:
                    break
                handled += 1
                if sample.kind == delete:
                    continue
                sink.on_sample(str(sample.key_expr), sample.payload.to_bytes())
            now = monotonic()
            if now >= next_flush:
                counters = now >= next_counters
                sink.flush(wall(), counters=counters)
                next_flush = now + config.flush_interval_s
                if counters:
                    next_counters = now + config.counters_interval_s
            if config.duration_s is not None and now - start >= config.duration_s:
                return
            if handled == 0:
                sleep(config.poll_interval_s)
    finally:
        token.undeclare()
        sub.undeclare()


@dataclass(frozen=True)
class ViewerOptions:
    """What ``teleop viewer`` was asked to do (built from the flags in ``main()``).

    Attributes:
        save_path: The .rrd to write (its folder is created).
        clock: ``"realtime"`` or ``"lockstep"`` (see :mod:`teleop.viewer.timelines`).
        arm_rate_hz: 3D arm frame rate [Hz]; 0 logs no 3D arm (and skips loading meshes).
        recording_id: Rerun recording id; a fresh UUID if None.
        serve: Also host a gRPC server and a web viewer.
        web_port: Web viewer HTTP port.
        grpc_port: Hosted gRPC server port.
        bind_ip: Address the gRPC server binds.
        spawn: Also stream to a native viewer (needs a display).
        viewer_port: The native viewer's gRPC port.
        loop: The loop's timers and sizes.
    """

    save_path: Path = Path("recordings/live.rrd")
    clock: str = "realtime"
    arm_rate_hz: float = 20.0
    recording_id: str | None = None
    serve: bool = False
    web_port: int = 9090
    grpc_port: int = 9876
    bind_ip: str = "127.0.0.1"
    spawn: bool = False
    viewer_port: int = 9876
    loop: LoopConfig = field(default_factory=LoopConfig)

    def __post_init__(self) -> None:
        if self.clock not in CLOCKS:
            raise ConfigError("--clock", self.clock, f"must be one of {', '.join(CLOCKS)}")
        if not (math.isfinite(self.arm_rate_hz) and self.arm_rate_hz >= 0):
            raise ConfigError("--arm-rate", self.arm_rate_hz, "must be >= 0 [Hz] (0: no 3D)")
        for name in ("web_port", "grpc_port", "viewer_port"):
            if not (0 < getattr(self, name) < 65536):
                raise ConfigError(f"--{name.replace('_', '-')}", getattr(self, name), "bad port")

    def web_url(self) -> str:
        """The address to open in a browser when serving."""
        host = socket.gethostname() if self.bind_ip == "0.0.0.0" else self.bind_ip
        return f"http://{host}:{self.web_port}/?url={grpc_url(self.grpc_port, host)}"


def ignore_termination() -> None:
    """Ignore SIGINT and SIGTERM from now on (main thread only): the shutdown is short."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)


def say(text: str) -> None:
    """One status line on stderr (stdout stays free for data)."""
    print(f"teleop viewer: {text}", file=sys.stderr, flush=True)


def run_viewer(zenoh_config: ZenohConfig, keys: Keys, options: ViewerOptions) -> int:
    """Run the viewer until SIGINT/SIGTERM or ``options.loop.duration_s``; returns 0.

    Opens the recording (the dashboard blueprint as its default), logs the static styles and
    meshes, then joins Zenoh, so that ``alive/viewer`` means "recording". On the way out the
    buffers are flushed and the recording closed (the .rrd gets its footer) before returning.

    Raises:
        TeleopError: if ``spawn`` is asked for without a display (checked before anything
            slow), the Baxter meshes are missing, or Zenoh cannot open.
        ConfigError: for inconsistent sinks (``spawn`` and ``serve`` on one port).
        OSError: if the recording's folder cannot be created.
    """
    if options.spawn and not has_display(os.environ):
        raise TeleopError(
            "--spawn needs a display (no DISPLAY or WAYLAND_DISPLAY); use --serve and open "
            "the printed URL in a browser, or open the saved file later with `rerun FILE`"
        )
    install_termination_handlers()
    visual = None
    if options.arm_rate_hz > 0:
        visual = ArmVisual(load_arm())  # about 2-3 s: parses the COLLADA meshes
    save_path = Path(options.save_path)
    save_path.parent.mkdir(parents=True, exist_ok=True)
    rec = open_stream(
        DEFAULT_APP_ID,
        options.recording_id,
        save_path=save_path,
        serve=options.serve,
        web_port=options.web_port,
        grpc_port=options.grpc_port,
        bind_ip=options.bind_ip,
        spawn=options.spawn,
        viewer_port=options.viewer_port,
        blueprint=dashboard(ARM_JOINTS, with_3d=visual is not None, with_link=True),
    )
    sink: ViewerSink | None = None
    interrupted = False
    try:
        times = TimeMapper(options.clock, time.time())
        sink = ViewerSink(
            rec, keys, times, joint_names=ARM_JOINTS, visual=visual, arm_rate_hz=options.arm_rate_hz
        )
        sink.log_static()
        if options.serve:
            say(f"serving: open {options.web_url()}")
        try:
            with open_session(zenoh_config) as session:
                run_loop(
                    session,
                    keys,
                    sink,
                    options.loop,
                    on_ready=lambda: say(
                        f"recording {keys.all} ({options.clock} clock) to {save_path}"
                    ),
                )
        except KeyboardInterrupt:
            interrupted = True
    finally:
        ignore_termination()  # the shutdown is short; a second Ctrl-C must not cut the .rrd
        if sink is not None:
            sink.flush(time.time())
        close_stream(rec)
    total = sum(sink.received.values())
    bad = sum(sink.undecodable.values())
    why = "interrupted" if interrupted else "done"
    say(f"{why}: {total} samples, {bad} undecodable, {sink.duplicates} not re-logged")
    say(f"recording saved to {save_path}; open it with: rerun {save_path}")
    return 0
