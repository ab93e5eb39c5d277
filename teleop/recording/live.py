"""Logging at the current time of a stream: the timelines, plant modes and plant counters.

For events that come one at a time (a mode change, a status message), on the entities of
:mod:`teleop.recording.paths`. Streams of many rows go in columns instead: whole runs with
``send_columns`` (:mod:`teleop.recording.traces`), live rows in one ``send_record_batch`` per
flush (fields from :func:`teleop.recording.arrow_log.scalar_field`).
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import rerun as rr

from teleop.recording import arrow_log, paths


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


def log_plant_counters(rec: rr.RecordingStream, counters: Mapping[str, float]) -> None:
    """Log plant counters (``/plant/counters/<name>``) at the current time of ``rec``.

    Args:
        rec: The recording.
        counters: Counter name -> value.
    """
    values = arrow_log.scalar_array(np.fromiter(map(float, counters.values()), dtype=float))
    for i, name in enumerate(counters):
        rec.log(
            paths.plant_counter(name), [arrow_log.described(values.slice(i, 1), arrow_log.SCALAR)]
        )
