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
* :mod:`~teleop.recording.ports`: the default ports of a served stream (no Rerun import).

Import from the modules: the package imports nothing, so that a command's ``--help`` does not
load Rerun.
"""
