"""The whole Baxter in 3D: Pinocchio visual geometry logged as Rerun meshes and primitives.

Rerun's URDF importer cannot read most Baxter COLLADA meshes, so the visual
geometry is loaded with Pinocchio, logged once as static ``Mesh3D``/``Boxes3D``/
``Cylinders3D``/``Ellipsoids3D``, and moved with one ``Transform3D`` (the world pose of the
geometry) per entity. Only the geometries carried by the right arm move, so only they are
re-logged per frame; the others get one static pose at the neutral configuration.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin
import rerun as rr

from teleop.recording import arrow_log, paths
from teleop.recording.visual_cache import VisualPart, visual_parts
from teleop.robot.arm import ArmModel
from teleop.robot.urdf import package_share_dir


@dataclass(frozen=True)
class GeometryVisual:
    """One visual geometry object, ready to log.

    Attributes:
        name: Pinocchio geometry name, e.g. ``right_wrist_0``.
        entity: Its entity path, ``/world/baxter/<name>``.
        index: Its index in :attr:`ArmVisual.parts` (and in :meth:`ArmVisual.placements`).
        shape: The static Rerun archetype (mesh or primitive), in the geometry's frame [m].
        moves_with_arm: Whether its pose depends on the right arm's joints.
    """

    name: str
    entity: str
    index: int
    shape: rr.AsComponents
    moves_with_arm: bool


def _shape(part: VisualPart) -> rr.AsComponents:
    """The Rerun archetype of one visual part."""
    color, size = part.color, part.size
    if part.kind == "mesh":
        return rr.Mesh3D(
            vertex_positions=part.vertices, triangle_indices=part.triangles, albedo_factor=color
        )
    if part.kind == "box":
        return rr.Boxes3D(half_sizes=[size], colors=[color], fill_mode="solid")
    if part.kind == "cylinder":
        return rr.Cylinders3D(lengths=[size[0]], radii=[size[1]], colors=[color], fill_mode="solid")
    return rr.Ellipsoids3D(half_sizes=[[size[0]] * 3], colors=[color], fill_mode="solid")


def _depends_on(model: pin.Model, joint_id: int, movers: set[int]) -> bool:
    """Whether ``joint_id`` is one of ``movers`` or below one of them in the kinematic tree."""
    while joint_id != 0:
        if joint_id in movers:
            return True
        joint_id = model.parents[joint_id]
    return False


def _transform(placement: pin.SE3) -> rr.Transform3D:
    return rr.Transform3D(translation=placement.translation, mat3x3=placement.rotation)


class ArmVisual:
    """The full Baxter's visual geometry, posed by the 7 right-arm joints.

    Holds a Pinocchio workspace (``data``), so one instance is not safe to share between
    threads.

    Attributes:
        arm: The arm model (for ``full_configuration``).
        model: Full Baxter Pinocchio model the geometry hangs on (``arm.full_model``).
        parts: Every loggable geometry, as arrays (:mod:`teleop.recording.visual_cache`).
        geometries: Every loggable geometry, ready to log, in ``parts`` order.
        moving: The geometries that move with the right arm (re-logged per frame).
    """

    def __init__(self, arm: ArmModel) -> None:
        """Load the visual geometry: from the cache, or about 2 s parsing the COLLADA meshes.

        Args:
            arm: The arm model; its URDF provides the geometry.

        Raises:
            TeleopError: if example-robot-data (the mesh files) is not installed.
        """
        model = arm.full_model
        self.arm = arm
        self.model = model
        self.data = model.createData()
        self.parts = visual_parts(model, arm.urdf_path, package_share_dir())
        self._joint_to_part = [pin.SE3(p.placement) for p in self.parts]
        movers = {model.getJointId(name) for name in arm.joint_names}
        self.geometries: tuple[GeometryVisual, ...] = tuple(
            GeometryVisual(
                name=p.name,
                entity=paths.geometry(p.name),
                index=index,
                shape=_shape(p),
                moves_with_arm=_depends_on(model, p.parent_joint, movers),
            )
            for index, p in enumerate(self.parts)
        )
        self.moving: tuple[GeometryVisual, ...] = tuple(
            g for g in self.geometries if g.moves_with_arm
        )

    def placements(self, q7: np.ndarray) -> list[pin.SE3]:
        """World pose of every geometry object with the arm at ``q7``, the rest at neutral.

        Args:
            q7: Right-arm joint positions, shape (7,), in [rad].

        Returns:
            One ``pin.SE3`` per part, in ``parts`` order.
        """
        qf = self.arm.full_configuration(np.asarray(q7, dtype=float))
        pin.forwardKinematics(self.model, self.data, qf)
        oMi = self.data.oMi
        pairs = zip(self.parts, self._joint_to_part, strict=True)
        return [oMi[p.parent_joint] * m for p, m in pairs]

    def moving_poses(self, q7: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World pose of each moving geometry (``moving`` order) with the arm at ``q7``.

        Args:
            q7: Right-arm joint positions, shape (7,), in [rad].

        Returns:
            Translations, shape (M, 3), in [m], and rotation matrices, shape (M, 3, 3).
        """
        placements = self.placements(q7)
        moving = [placements[g.index] for g in self.moving]
        return np.array([m.translation for m in moving]), np.array([m.rotation for m in moving])

    def log_static(
        self, rec: rr.RecordingStream, q7: np.ndarray | None = None, *, prefix: str = ""
    ) -> None:
        """Log every shape once (static), and the fixed poses of the non-moving geometries.

        The moving geometries also get a static pose at ``q7`` so the arm shows before the
        first :meth:`log_pose`; temporal poses override it on the timelines.

        Args:
            rec: The recording.
            q7: Arm pose for that initial placement, shape (7,), [rad]; zeros if None.
            prefix: Prepended to every entity path (e.g. ``/runs/<label>``; see
                :func:`teleop.recording.paths.under`).
        """
        placements = self.placements(np.zeros(7) if q7 is None else q7)
        rec.log(paths.under(prefix, paths.BAXTER), rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        for g in self.geometries:
            entity = paths.under(prefix, g.entity)
            rec.log(entity, g.shape, static=True)
            rec.log(entity, _transform(placements[g.index]), static=True)

    def log_pose(self, rec: rr.RecordingStream, q7: np.ndarray, *, prefix: str = "") -> None:
        """Log the world pose of each moving geometry at the current time of ``rec``.

        Args:
            rec: The recording (its ``sim_time`` set by the caller).
            q7: Right-arm joint positions, shape (7,), in [rad].
            prefix: Prepended to every entity path.
        """
        t, r = self.moving_poses(q7)
        translations, rotations = arrow_log.translation_array(t), arrow_log.mat3x3_array(r)
        for i, g in enumerate(self.moving):
            rec.log(
                paths.under(prefix, g.entity),
                [
                    arrow_log.described(translations.slice(i, 1), arrow_log.TRANSLATION),
                    arrow_log.described(rotations.slice(i, 1), arrow_log.MAT3X3),
                ],
            )

    def send_poses(
        self, rec: rr.RecordingStream, t_s: np.ndarray, q: np.ndarray, *, prefix: str = ""
    ) -> None:
        """Log the moving geometries' poses for a whole trajectory, one ``send_columns`` each.

        Args:
            rec: The recording.
            t_s: Simulated time of each frame, shape (N,), in [s].
            q: Arm positions, shape (N, 7), in [rad].
            prefix: Prepended to every entity path.

        Raises:
            ValueError: if the shapes disagree.
        """
        t_s, q = np.asarray(t_s, dtype=float), np.asarray(q, dtype=float)
        if q.shape != (t_s.shape[0], 7):
            raise ValueError(f"q has shape {q.shape}, want ({t_s.shape[0]}, 7)")
        n, m = t_s.shape[0], len(self.moving)
        translations = np.empty((m, n, 3))
        rotations = np.empty((m, n, 3, 3))
        for k in range(n):
            translations[:, k], rotations[:, k] = self.moving_poses(q[k])
        index = [rr.TimeColumn(paths.SIM_TIME, duration=paths.sim_time_ns(t_s))]
        for i, g in enumerate(self.moving):
            columns = rr.Transform3D.columns(translation=translations[i], mat3x3=rotations[i])
            rec.send_columns(paths.under(prefix, g.entity), indexes=index, columns=columns)
