"""The entity-path and timeline convention every teleop recording follows.

One scalar entity per signal and joint, so a view can pick any subset (the per-joint views put
``/joints/<joint>/q`` and ``/joints/<joint>/q_ref`` side by side because they share a parent):

    /joints/<joint>/q               measured position q [rad]
    /joints/<joint>/q_ref           reference position q_R [rad]
    /errors/<joint>                 tracking error q − q_R [rad]
    /torque/commanded/<joint>       torque the controller commanded [N·m]
    /torque/applied/<joint>         torque acting on the plant [N·m]
    /delay/estimate                 D̂, the controller's delay estimate [s]
    /delay/true                     the true (or link-reported) delay [s]
    /controller/compute_time_ms     controller compute time per tick [ms]
    /controller/prediction_error    predictor error norm [rad]
    /controller/deadline_misses     cumulative count of late ticks
    /link/realized_delay_s          delay the link actually applied [s]
    /link/dropped                   cumulative count of dropped messages
    /link/delivered                 cumulative count of delivered messages
    /plant/mode                     plant mode changes (``rr.TextLog``)
    /plant/counters/<name>          any plant counter
    /world/baxter/<geometry>        the Baxter visual geometry (3D)

Several runs in one recording (``teleop review``'s ``compare.rrd``) each keep this layout under
their own prefix, ``/runs/<label>`` (:func:`run_root`): ``/runs/<label>/errors/<joint>``,
``/runs/<label>/world/baxter/<geometry>``, and so on.

Timelines: ``sim_time`` (a duration, simulated seconds) on everything temporal, plus ``wall``
(a timestamp, Unix seconds) when live code has a wall clock to report.
"""

from __future__ import annotations

import numpy as np

SIM_TIME = "sim_time"
WALL_TIME = "wall"

JOINTS = "/joints"
ERRORS = "/errors"
TORQUE = "/torque"
TORQUE_COMMANDED = "/torque/commanded"
TORQUE_APPLIED = "/torque/applied"
DELAY = "/delay"
DELAY_ESTIMATE = "/delay/estimate"
DELAY_TRUE = "/delay/true"
CONTROLLER = "/controller"
CONTROLLER_COMPUTE_TIME_MS = "/controller/compute_time_ms"
CONTROLLER_PREDICTION_ERROR = "/controller/prediction_error"
CONTROLLER_DEADLINE_MISSES = "/controller/deadline_misses"
LINK = "/link"
LINK_REALIZED_DELAY_S = "/link/realized_delay_s"
LINK_DROPPED = "/link/dropped"
LINK_DELIVERED = "/link/delivered"
PLANT = "/plant"
PLANT_MODE = "/plant/mode"
PLANT_COUNTERS = "/plant/counters"
WORLD = "/world"
BAXTER = "/world/baxter"
RUNS = "/runs"


def under(prefix: str, path: str) -> str:
    """``path`` moved under ``prefix`` (an entity path like ``/runs/a``, or ``""`` for none)."""
    return f"{prefix.rstrip('/')}{path}" if prefix else path


def run_root(label: str) -> str:
    """Prefix of one run of a multi-run recording, e.g. ``/runs/paper-under``.

    Args:
        label: The run's label; only ``[A-Za-z0-9._-]`` (an entity-path part that needs no
            escaping).

    Raises:
        ValueError: if ``label`` is empty or holds another character.
    """
    if not label or any(not (c.isascii() and (c.isalnum() or c in "._-")) for c in label):
        raise ValueError(f"run label {label!r} must be non-empty [A-Za-z0-9._-]")
    return f"{RUNS}/{label}"


def joint_root(joint: str) -> str:
    """Parent of one joint's q and q_ref entities, e.g. ``/joints/right_s0``."""
    return f"{JOINTS}/{joint}"


def joint_q(joint: str) -> str:
    """Entity of the measured position of ``joint`` [rad]."""
    return f"{JOINTS}/{joint}/q"


def joint_q_ref(joint: str) -> str:
    """Entity of the reference position of ``joint`` [rad]."""
    return f"{JOINTS}/{joint}/q_ref"


def error(joint: str) -> str:
    """Entity of the tracking error q − q_R of ``joint`` [rad]."""
    return f"{ERRORS}/{joint}"


def torque_commanded(joint: str) -> str:
    """Entity of the commanded torque of ``joint`` [N·m]."""
    return f"{TORQUE_COMMANDED}/{joint}"


def torque_applied(joint: str) -> str:
    """Entity of the applied torque of ``joint`` [N·m]."""
    return f"{TORQUE_APPLIED}/{joint}"


def plant_counter(name: str) -> str:
    """Entity of the plant counter ``name``."""
    return f"{PLANT_COUNTERS}/{name}"


def geometry(name: str) -> str:
    """Entity of one Baxter visual geometry object, e.g. ``/world/baxter/right_wrist_0``."""
    return f"{BAXTER}/{name}"


def sim_time_ns(t_s: np.ndarray | float) -> np.ndarray:
    """Simulated time as the ``sim_time`` column stores it, rounded to the nearest [ns].

    Rerun's ``TimeColumn(duration=float_array)`` truncates while ``set_time(duration=float)``
    rounds; converting here makes the bulk and the live paths agree to the nanosecond.

    Args:
        t_s: Times in [s], scalar or any shape.

    Returns:
        The same times as ``timedelta64[ns]``.
    """
    return np.round(np.asarray(t_s, dtype=float) * 1e9).astype(np.int64).astype("timedelta64[ns]")
