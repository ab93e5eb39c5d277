"""Rerun visualisation of teleop runs: entity paths, styles, dashboard, 3D arm, recordings.

The viewer is a pure sink: nothing here feeds back into the simulation. See
:mod:`teleop.viz.paths` for the entity-path convention.
"""

from teleop.viz.arm3d import ArmVisual
from teleop.viz.blueprint import dashboard
from teleop.viz.live import (
    TickBuffer,
    log_controller,
    log_link,
    log_plant_counters,
    log_plant_mode,
    log_tick,
    set_tick_time,
)
from teleop.viz.readback import entity_paths, has_blueprint, scalar_series
from teleop.viz.recording import (
    close_stream,
    open_stream,
    recording_session,
    write_run_recording,
)
from teleop.viz.styles import log_styles
from teleop.viz.traces import send_series, send_trace, trace_series

__all__ = [
    "ArmVisual",
    "TickBuffer",
    "close_stream",
    "dashboard",
    "entity_paths",
    "has_blueprint",
    "log_controller",
    "log_link",
    "log_plant_counters",
    "log_plant_mode",
    "log_styles",
    "log_tick",
    "open_stream",
    "recording_session",
    "scalar_series",
    "send_series",
    "send_trace",
    "set_tick_time",
    "trace_series",
    "write_run_recording",
]
