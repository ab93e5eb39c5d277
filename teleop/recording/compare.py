"""Several runs in one recording: each under ``/runs/<label>``, the arms side by side in 3D.

Each run keeps the single-run layout of :mod:`teleop.recording.paths` under its own prefix
(:func:`teleop.recording.paths.run_root`), logged by the same code as a run's own .rrd
(:func:`teleop.recording.streams.log_run`); its arm is shifted along +y by
``ARM_SPACING_M`` per run and labelled, and the default blueprint is
:func:`teleop.recording.blueprint.comparison`.
"""

from __future__ import annotations

import uuid
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from teleop.recording import paths
from teleop.recording.arm3d import ArmVisual
from teleop.recording.blueprint import comparison
from teleop.recording.streams import DEFAULT_APP_ID, close_stream, decimate, log_run
from teleop.robot.arm import ArmModel
from teleop.trace import RunTrace

#: Distance between neighbouring robots in the 3D view [m] (a Baxter with an arm out spans about
#: 2 m).
ARM_SPACING_M = 2.5
#: Height of a run's 3D label above its robot's base frame [m].
LABEL_HEIGHT_M = 1.0


@dataclass(frozen=True, eq=False)
class ComparedRun:
    """One run of a comparison.

    Attributes:
        label: Its name and entity-path part, ``[A-Za-z0-9._-]`` only.
        trace: The run.
        color: Its colour in every overlaid view (RGB, 0-255).
        properties: Shown by the viewer as the recording property ``run <label>``
            (scalars and strings; e.g. the run's metrics).
    """

    label: str
    trace: RunTrace
    color: tuple[int, int, int]
    properties: Mapping[str, object] = field(default_factory=dict)

    def __post_init__(self) -> None:
        paths.run_root(self.label)  # raises ValueError for a label that is no path part


def _check_labels(runs: Sequence[ComparedRun]) -> None:
    labels = [r.label for r in runs]
    if not labels:
        raise ValueError("a comparison needs at least one run")
    if len(set(labels)) != len(labels):
        raise ValueError(f"run labels must be unique: {labels}")


def arm_offset_m(index: int) -> np.ndarray:
    """Where the ``index``-th run's robot stands in the 3D view, shape (3,), in [m]."""
    return np.array([0.0, ARM_SPACING_M * index, 0.0])


def comparison_eye(n_runs: int) -> rrb.EyeControls3D:
    """A camera in front of the row of ``n_runs`` arms (the first on the left), seeing all."""
    center_y = ARM_SPACING_M * (n_runs - 1) / 2.0
    distance = 3.5 + 1.1 * ARM_SPACING_M * (n_runs - 1)
    return rrb.EyeControls3D(
        kind=rrb.Eye3DKind.Orbital,
        position=[0.4 + 0.9 * distance, center_y - 0.3 * distance, 0.6 + 0.35 * distance],
        look_target=[0.4, center_y, 0.2],
        eye_up=[0.0, 0.0, 1.0],
    )


def log_comparison(
    rec: rr.RecordingStream,
    runs: Sequence[ComparedRun],
    arm: ArmModel,
    visual: ArmVisual,
    *,
    arm_rate_hz: float = 20.0,
) -> None:
    """Log every run of ``runs`` under ``/runs/<label>`` to ``rec``.

    Args:
        rec: The recording (its blueprint, if any, set by the caller).
        runs: The runs, labels unique.
        arm: The arm model.
        visual: The loaded visual geometry (shared by the runs).
        arm_rate_hz: Rate of the 3D arm poses in [Hz].

    Raises:
        ValueError: if ``runs`` is empty or its labels repeat.
        ConfigError: if ``arm_rate_hz`` is not positive.
    """
    _check_labels(runs)
    rec.log(paths.RUNS, rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    for i, run in enumerate(runs):
        root = paths.run_root(run.label)
        if run.properties:
            rec.send_property(f"run {run.label}", rr.AnyValues(**dict(run.properties)))
        world = paths.under(root, paths.WORLD)
        rec.log(world, rr.Transform3D(translation=arm_offset_m(i)), static=True)
        rec.log(
            f"{world}/label",
            rr.Points3D(
                [[0.0, 0.0, LABEL_HEIGHT_M]], labels=[run.label], colors=[run.color], radii=0.03
            ),
            static=True,
        )
        frames = decimate(run.trace.t_s, arm_rate_hz)
        log_run(
            rec, run.trace, arm, visual, frames, prefix=root, run_label=run.label,
            run_color=run.color,
        )  # fmt: skip


def write_comparison_recording(
    path: str | Path,
    runs: Sequence[ComparedRun],
    arm: ArmModel,
    *,
    visual: ArmVisual | None = None,
    application_id: str = DEFAULT_APP_ID,
    recording_id: str | None = None,
    arm_rate_hz: float = 20.0,
) -> Path:
    """Write ``runs`` as one self-contained .rrd with the comparison blueprint.

    Args:
        path: Output file (overwritten).
        runs: The runs, labels unique.
        arm: The arm model.
        visual: A loaded :class:`ArmVisual` to reuse (the first load on a
            machine parses the meshes, about 2 s; later ones read them from the cache).
        application_id: Rerun application id.
        recording_id: Recording id; a fresh UUID if None.
        arm_rate_hz: Rate of the 3D arm poses in [Hz].

    Returns:
        ``path``, closed and with its footer.

    Raises:
        ValueError: if ``runs`` is empty or its labels repeat.
        TeleopError: if the Baxter meshes are not installed.
    """
    _check_labels(runs)
    path = Path(path)
    visual = ArmVisual(arm) if visual is None else visual
    rec = rr.RecordingStream(application_id, recording_id=recording_id or uuid.uuid4().hex)
    blueprint = comparison([r.label for r in runs], arm.joint_names, eye=comparison_eye(len(runs)))
    rec.save(path, default_blueprint=blueprint)
    try:
        log_comparison(rec, runs, arm, visual, arm_rate_hz=arm_rate_hz)
    finally:
        close_stream(rec)
    return path
