"""Logging at the current time of a stream: the timelines and plant modes.

For events that come one at a time (a mode change, a status message), on the entities of
:mod:`teleop.recording.paths`. Streams of many rows go in columns instead: whole runs with
``send_columns`` (:mod:`teleop.recording.traces`), live rows (the plant counters among them) in
one ``send_record_batch`` per flush (fields from :mod:`teleop.recording.arrow_log`).
"""

from __future__ import annotations

import numpy as np
import rerun as rr

from teleop.recording import paths


def set_timelines(rec: rr.RecordingStream, sim_s: float, wall_s: float | None = None) -> None:
    """Set ``sim_time`` (and ``wall`` if given) for the next ``rec.log`` calls.

    Args:
        rec: The recording.
        sim_s: Simulated time in [s] (stored rounded to the nearest ns, as
            :func:`teleop.recording.paths.sim_time_ns` rounds the bulk path's).
        wall_s: Wall-clock time, Unix [s], or None to leave ``wall`` unset.
    """
    rec.set_time(paths.SIM_TIME, duration=np.timedelta64(round(sim_s * 1e9), "ns"))
    if wall_s is not None:
        rec.set_time(paths.WALL_TIME, timestamp=wall_s)


def log_plant_mode(rec: rr.RecordingStream, mode: str, *, level: str = "INFO") -> None:
    """Log a plant mode change as a text event at the current time of ``rec``.

    A ``TextLog`` (not a ``TextDocument``): modes change rarely and the log view lists every
    change with its time.

    Args:
        rec: The recording.
        mode: The new mode, e.g. ``"ACTIVE"`` or ``"HOLD: watchdog"``.
        level: Log level shown by the viewer (``"INFO"``, ``"WARN"``, ...).
    """
    rec.log(paths.PLANT_MODE, rr.TextLog(mode, level=level))
