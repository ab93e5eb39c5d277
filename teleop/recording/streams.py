"""Opening recording streams (file, web viewer, native viewer) and writing a run's .rrd.

Every function takes or returns an explicit ``rr.RecordingStream``; the global recording is
never touched, so several recordings can coexist in one process.
"""

from __future__ import annotations

import os
import sys
import uuid
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from teleop.errors import ConfigError, TeleopError
from teleop.recording.arm3d import ArmVisual
from teleop.recording.blueprint import dashboard
from teleop.recording.ports import DEFAULT_GRPC_PORT, DEFAULT_WEB_PORT
from teleop.recording.styles import log_styles
from teleop.recording.traces import send_trace
from teleop.robot.arm import ArmModel
from teleop.trace import RunTrace

DEFAULT_APP_ID = "teleop"


def grpc_url(port: int, host: str = "127.0.0.1") -> str:
    """The gRPC proxy URL a viewer or SDK connects to, e.g. ``rerun+http://127.0.0.1:9876/proxy``."""
    return f"rerun+http://{host}:{port}/proxy"


def has_display(env: Mapping[str, str]) -> bool:
    """Whether a native viewer could open a window given the environment ``env``."""
    if not sys.platform.startswith("linux"):
        return True
    return bool(env.get("DISPLAY") or env.get("WAYLAND_DISPLAY"))


def open_stream(
    app_id: str,
    recording_id: str | None = None,
    *,
    save_path: str | Path | None = None,
    serve: bool = False,
    web_port: int = DEFAULT_WEB_PORT,
    grpc_port: int = DEFAULT_GRPC_PORT,
    bind_ip: str = "127.0.0.1",
    spawn: bool = False,
    viewer_port: int = DEFAULT_GRPC_PORT,
    connect_url: str | None = None,
    blueprint: rrb.Blueprint | None = None,
    env: Mapping[str, str] | None = None,
) -> rr.RecordingStream:
    """Open a recording stream with the chosen sinks, all fed at once (a tee).

    Args:
        app_id: Rerun application id.
        recording_id: Recording id; a fresh UUID if None.
        save_path: Write an .rrd there (with a footer once the stream is closed).
        serve: Host a gRPC server on ``grpc_port`` and a web viewer on ``web_port``
            (open ``http://<host>:<web_port>/?url=<grpc url>``).
        web_port: HTTP port of the web viewer.
        grpc_port: Port of the hosted gRPC server.
        bind_ip: Address the gRPC server binds; loopback by default, ``0.0.0.0`` to share.
        spawn: Spawn (or reuse) a native viewer on ``viewer_port`` and stream to it.
        viewer_port: gRPC port of the native viewer.
        connect_url: Stream to an already running viewer or proxy at this gRPC URL.
        blueprint: Default blueprint sent with every sink.
        env: Environment to look for a display in; ``os.environ`` if None.

    Returns:
        The stream; close it with :func:`close_stream` (or use :func:`recording_session`).

    Raises:
        ConfigError: if no sink is chosen, or ``serve`` and ``spawn`` share a port.
        TeleopError: if ``spawn`` is asked for with no display (the viewer would die and the
            SDK would block about 11 s, then drop all data).
    """
    if save_path is None and not serve and not spawn and connect_url is None:
        raise ConfigError("sinks", None, "choose save_path, serve, spawn or connect_url")
    if serve and spawn and grpc_port == viewer_port:
        raise ConfigError("viewer_port", viewer_port, f"must differ from grpc_port={grpc_port}")
    if spawn and not has_display(os.environ if env is None else env):
        raise TeleopError(
            "cannot spawn a Rerun viewer: no DISPLAY or WAYLAND_DISPLAY is set; "
            "use save_path or serve=True instead"
        )
    rec = rr.RecordingStream(app_id, recording_id=recording_id or uuid.uuid4().hex)
    sinks: list[rr.FileSink | rr.GrpcServerSink | rr.GrpcSink] = []
    if save_path is not None:
        sinks.append(rr.FileSink(str(save_path)))
    if serve:
        sinks.append(rr.GrpcServerSink(bind_ip, grpc_port))
    if spawn:
        rr.spawn(port=viewer_port, connect=False, hide_welcome_screen=True)
        sinks.append(rr.GrpcSink(grpc_url(viewer_port)))
    if connect_url is not None:
        sinks.append(rr.GrpcSink(connect_url))
    rec.set_sinks(*sinks, default_blueprint=blueprint)
    if serve:
        rr.serve_web_viewer(web_port=web_port, open_browser=False, connect_to=grpc_url(grpc_port))
    return rec


def close_stream(rec: rr.RecordingStream) -> None:
    """Flush ``rec`` and close its sinks; a file sink then writes its footer."""
    rec.flush()
    rec.disconnect()


@contextmanager
def recording_session(
    app_id: str, recording_id: str | None = None, **sinks: object
) -> Iterator[rr.RecordingStream]:
    """:func:`open_stream` as a context manager that closes the stream on exit.

    Args:
        app_id: Rerun application id.
        recording_id: Recording id; a fresh UUID if None.
        **sinks: Keyword arguments of :func:`open_stream`.

    Yields:
        The open stream.
    """
    rec = open_stream(app_id, recording_id, **sinks)  # type: ignore[arg-type]
    try:
        yield rec
    finally:
        close_stream(rec)


def decimate(t_s: np.ndarray, rate_hz: float) -> np.ndarray:
    """Indices of the first sample at or after each multiple of 1/``rate_hz`` from t_s[0].

    Args:
        t_s: Sample times, shape (N,), non-decreasing, in [s].
        rate_hz: Output rate in [Hz].

    Returns:
        Sorted unique indices into ``t_s``.

    Raises:
        ConfigError: if ``rate_hz`` is not a positive finite number.
    """
    if not (np.isfinite(rate_hz) and rate_hz > 0):
        raise ConfigError("arm_rate_hz", rate_hz, "must be a positive finite rate in [Hz]")
    if len(t_s) == 0:
        return np.zeros(0, dtype=int)
    grid = np.arange(t_s[0], t_s[-1] + 0.5 / rate_hz, 1.0 / rate_hz)
    idx = np.searchsorted(t_s, grid - 1e-12, side="left")
    return np.unique(idx[idx < len(t_s)])


def write_run_recording(
    path: str | Path,
    trace: RunTrace,
    arm: ArmModel,
    *,
    application_id: str = DEFAULT_APP_ID,
    recording_id: str | None = None,
    arm_rate_hz: float = 20.0,
    properties: Mapping[str, object] | None = None,
    visual: ArmVisual | None = None,
) -> Path:
    """Write one run as a self-contained .rrd: dashboard, styles, traces and the 3D arm.

    Args:
        path: Output file (overwritten).
        trace: The run.
        arm: The arm model (joint names; its URDF for the geometry).
        application_id: Rerun application id.
        recording_id: Recording id; a fresh UUID if None.
        arm_rate_hz: Rate of the 3D arm poses in [Hz] (the trace is decimated to it).
        properties: Recording properties (e.g. the run's configuration), shown by the viewer
            and stored under the ``teleop`` property.
        visual: A loaded :class:`ArmVisual` to reuse (the first load on a
            machine parses the meshes, about 2 s; later ones read them from the cache).

    Returns:
        ``path``, closed and with its footer (``RrdReader(path).store()`` works).

    Raises:
        ConfigError: if ``arm_rate_hz`` is not positive.
        TeleopError: if the Baxter meshes are not installed.
    """
    path = Path(path)
    frames = decimate(trace.t_s, arm_rate_hz)
    visual = ArmVisual(arm) if visual is None else visual
    rec = rr.RecordingStream(application_id, recording_id=recording_id or uuid.uuid4().hex)
    rec.save(path, default_blueprint=dashboard(arm.joint_names, with_3d=True))
    try:
        if properties:
            rec.send_property("teleop", rr.AnyValues(**dict(properties)))
        log_run(rec, trace, arm, visual, frames)
    finally:
        close_stream(rec)
    return path


def log_run(
    rec: rr.RecordingStream,
    trace: RunTrace,
    arm: ArmModel,
    visual: ArmVisual,
    frames: np.ndarray,
    *,
    prefix: str = "",
    run_label: str | None = None,
    run_color: tuple[int, int, int] | None = None,
) -> None:
    """Log one run's styles, traces and 3D arm to ``rec``, every entity under ``prefix``.

    Args:
        rec: The recording.
        trace: The run.
        arm: The arm model (joint names).
        visual: The loaded visual geometry.
        frames: Indices of the trace rows to pose the 3D arm at (see :func:`decimate`).
        prefix: Entity-path prefix (``""``: the single-run layout; ``/runs/<label>`` in a
            comparison).
        run_label: With ``run_color``, the run's name and colour in views that overlay runs
            (see :func:`teleop.recording.styles.series_styles`).
        run_color: The run's colour (RGB, 0-255).
    """
    log_styles(rec, arm.joint_names, prefix=prefix, run_label=run_label, run_color=run_color)
    send_trace(rec, trace, arm.joint_names, prefix=prefix)
    visual.log_static(rec, trace.q[0] if len(trace) else None, prefix=prefix)
    if len(frames):
        visual.send_poses(rec, trace.t_s[frames], trace.q[frames], prefix=prefix)
