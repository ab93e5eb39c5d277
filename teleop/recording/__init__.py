"""The Rerun recordings of teleop runs: entity paths, styles, layout, 3D arm, writing, reading.

Used by ``teleop experiment`` (one .rrd per run, written in bulk) and by the viewer process
(live, from the bus). Recording is a pure sink: nothing here feeds back into the simulation.
See :mod:`teleop.recording.paths` for the entity-path convention.

* :mod:`~teleop.recording.paths`: entity paths and timelines.
* :mod:`~teleop.recording.styles`, :mod:`~teleop.recording.blueprint`: series styles and the
  dashboard layout.
* :mod:`~teleop.recording.arm3d`: the Baxter's visual geometry, posed by the arm.
* :mod:`~teleop.recording.traces`: a whole run with ``send_columns``.
* :mod:`~teleop.recording.live`: the timelines and the events logged one at a time.
* :mod:`~teleop.recording.arrow_log`: ready Arrow arrays for the fast paths.
* :mod:`~teleop.recording.streams`: opening and closing streams; a run's .rrd.
* :mod:`~teleop.recording.compare`: several runs in one .rrd, each under ``/runs/<label>``.
* :mod:`~teleop.recording.readback`: reading a saved .rrd back.
"""

from teleop.recording.arm3d import ArmVisual
from teleop.recording.blueprint import dashboard
from teleop.recording.live import log_plant_counters, log_plant_mode, set_timelines
from teleop.recording.readback import entity_paths, has_blueprint, scalar_series
from teleop.recording.streams import (
    close_stream,
    open_stream,
    recording_session,
    write_run_recording,
)
from teleop.recording.styles import log_styles
from teleop.recording.traces import send_series, send_trace, trace_series

__all__ = [
    "ArmVisual",
    "close_stream",
    "dashboard",
    "entity_paths",
    "has_blueprint",
    "log_plant_counters",
    "log_plant_mode",
    "log_styles",
    "open_stream",
    "recording_session",
    "scalar_series",
    "send_series",
    "send_trace",
    "set_timelines",
    "trace_series",
    "write_run_recording",
]
