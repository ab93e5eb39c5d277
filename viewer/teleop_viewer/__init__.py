"""``teleop viewer``: a pure sink that streams everything under the prefix to Rerun.

* :mod:`teleop.viewer.sink`: decoded messages -> Rerun logging calls (recording injected).
* :mod:`teleop.viewer.timelines`: message stamps -> ``sim_time`` / ``wall``; arm decimation.
* :mod:`teleop.viewer.columns`: buffered scalar columns (one ``send_record_batch`` per flush).
* :mod:`teleop.viewer.process`: the loop over the Zenoh subscriber, and the process's run.
"""

from teleop.viewer.columns import ScalarColumns
from teleop.viewer.process import LoopConfig, ViewerOptions, run_loop, run_viewer
from teleop.viewer.sink import ViewerSink
from teleop.viewer.timelines import CLOCKS, FrameGate, TimeMapper

__all__ = [
    "CLOCKS",
    "FrameGate",
    "LoopConfig",
    "ScalarColumns",
    "TimeMapper",
    "ViewerOptions",
    "ViewerSink",
    "run_loop",
    "run_viewer",
]
