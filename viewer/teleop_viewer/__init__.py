"""The viewer process: a pure sink that records everything under the prefix to Rerun.

Lives in the repository's ``viewer/`` folder and is imported as ``teleop_viewer``. Run it as
``teleop viewer`` or ``python -m teleop_viewer``. The Rerun side (entity paths, styles, layout,
3D arm, .rrd files) is the library's :mod:`teleop.recording`, shared with ``teleop experiment``.

* :mod:`teleop_viewer.config`: the frozen settings (:class:`~teleop_viewer.config.ViewerConfig`,
  :class:`~teleop_viewer.config.LoopConfig`).
* :mod:`teleop_viewer.loop`: the loop over an injected subscription and clock.
* :mod:`teleop_viewer.sink`: decoded messages -> Rerun logging calls (recording injected).
* :mod:`teleop_viewer.timelines`: message stamps -> ``sim_time`` / ``wall``; arm decimation.
* :mod:`teleop_viewer.columns`: buffered scalar columns (one ``send_record_batch`` per flush).
* :mod:`teleop_viewer.subscription`: the Zenoh ring-channel subscription and liveliness token.
* :mod:`teleop_viewer.main`: the flags, the session and the recording opened and closed; signals.
"""
