"""The Baxter's visual geometry as plain arrays, parsed once per machine and then read back.

Parsing the COLLADA meshes with Pinocchio takes 1–2 s (assimp reads every file and coal builds
a bounding-volume tree we do not need), and every viewer, review and recording pays it. The
parts the 3D arm needs — each geometry's name, parent joint, placement, color and shape (mesh
vertices and triangles, or a primitive's sizes) — are arrays, so they are kept in one ``.npz``
file in the user's cache folder, keyed by everything they depend on: the URDF text, the
installed mesh package and Pinocchio versions, and this module's format. A missing, unreadable
or stale file is rebuilt; a cache folder that cannot be written only costs the parse.

The folder is ``$TELEOP_CACHE_DIR`` if set, else ``$XDG_CACHE_HOME/teleop``, else
``~/.cache/teleop``.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import tempfile
import zipfile
from collections.abc import Mapping
from dataclasses import dataclass
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

import numpy as np

FORMAT = 1
"""Bumped whenever what is stored changes, so that an older file is rebuilt."""


@dataclass(frozen=True)
class VisualPart:
    """One visual geometry object, as arrays.

    Attributes:
        name: Pinocchio geometry name, e.g. ``right_wrist_0``.
        parent_joint: The id of the joint it hangs on, in the full model.
        placement: Its pose in that joint's frame, a 4×4 homogeneous matrix [m].
        kind: ``mesh``, ``box``, ``cylinder`` or ``sphere``.
        color: RGBA, uint8 (4,).
        vertices: Mesh vertices, scaled, float32 (N, 3) [m]; empty for a primitive.
        triangles: Mesh triangle indices, uint32 (M, 3); empty for a primitive.
        size: Box half sizes (3,), cylinder (length, radius), sphere (radius,) [m]; empty for a
            mesh.
    """

    name: str
    parent_joint: int
    placement: np.ndarray
    kind: str
    color: np.ndarray
    vertices: np.ndarray
    triangles: np.ndarray
    size: np.ndarray


def cache_dir(env: Mapping[str, str] = os.environ) -> Path:
    """Where cached files live (the module's text)."""
    if env.get("TELEOP_CACHE_DIR"):
        return Path(env["TELEOP_CACHE_DIR"])
    if env.get("XDG_CACHE_HOME"):
        return Path(env["XDG_CACHE_HOME"]) / "teleop"
    return Path.home() / ".cache" / "teleop"


def _installed(package: str) -> str:
    try:
        return version(package)
    except PackageNotFoundError:
        return "none"


def cache_key(urdf_text: str) -> str:
    """A digest of everything the parts depend on."""
    h = hashlib.sha256()
    for part in (f"format {FORMAT}", _installed("example-robot-data"), _installed("pin"),
                 urdf_text):  # fmt: skip
        h.update(part.encode())
        h.update(b"\0")
    return h.hexdigest()[:24]


def parse_parts(model, urdf_path: Path, package_dir: Path) -> list[VisualPart]:
    """Every visual geometry of the URDF that Rerun can show, parsed with Pinocchio.

    Args:
        model: The full Pinocchio model of the same URDF (joint ids).
    """
    import coal
    import pinocchio as pin

    # An AABB tree is the cheapest to build, but its Python type hides the mesh; OBB's does not.
    loader = coal.MeshLoader(coal.NODE_TYPE.BV_OBB)
    geometry = pin.buildGeomFromUrdf(
        model, str(urdf_path), pin.GeometryType.VISUAL, None, [str(package_dir)], loader
    )
    parts = []
    no_vertices, no_triangles = np.zeros((0, 3), np.float32), np.zeros((0, 3), np.uint32)
    for go in geometry.geometryObjects:
        g = go.geometry
        kind = type(g).__name__
        vertices, triangles, size = no_vertices, no_triangles, np.zeros(0)
        if kind.startswith("BVHModel"):
            vertices = (np.asarray(g.vertices(), dtype=np.float64)
                        * np.asarray(go.meshScale)).astype(np.float32)  # fmt: skip
            tris = (g.tri_indices(i) for i in range(g.num_tris))
            triangles = np.array([[t[0], t[1], t[2]] for t in tris], dtype=np.uint32).reshape(-1, 3)
            kind = "mesh"
        elif kind == "Box":
            size, kind = np.asarray(g.halfSide, dtype=float), "box"
        elif kind == "Cylinder":
            size, kind = np.array([2.0 * g.halfLength, g.radius]), "cylinder"
        elif kind == "Sphere":
            size, kind = np.array([g.radius]), "sphere"
        else:
            continue
        color = np.clip(np.round(np.asarray(go.meshColor, dtype=float) * 255.0), 0, 255)
        placement = go.placement.homogeneous.copy()
        parts.append(VisualPart(go.name, int(go.parentJoint), placement, kind,
                                color.astype(np.uint8), vertices, triangles, size))  # fmt: skip
    return parts


def save_parts(path: Path, parts: list[VisualPart]) -> None:
    """Write ``parts`` to ``path`` atomically (a reader never sees half a file)."""
    arrays: dict[str, np.ndarray] = {}
    meta = []
    for i, p in enumerate(parts):
        meta.append({"name": p.name, "parent_joint": p.parent_joint, "kind": p.kind})
        for field in ("placement", "color", "vertices", "triangles", "size"):
            arrays[f"{i}.{field}"] = getattr(p, field)
    arrays["meta"] = np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            np.savez(f, **arrays)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def load_parts(path: Path) -> list[VisualPart]:
    """The parts saved in ``path``.

    Raises:
        OSError, ValueError, KeyError, zipfile.BadZipFile: missing, truncated or foreign file.
    """
    with np.load(path, allow_pickle=False) as z:
        meta = json.loads(z["meta"].tobytes().decode())
        return [
            VisualPart(m["name"], int(m["parent_joint"]), z[f"{i}.placement"], m["kind"],
                       z[f"{i}.color"], z[f"{i}.vertices"], z[f"{i}.triangles"], z[f"{i}.size"])
            for i, m in enumerate(meta)
        ]  # fmt: skip


def visual_parts(model, urdf_path: Path, package_dir: Path) -> list[VisualPart]:
    """The parts, from the cache if it holds them for this URDF, else parsed (and cached)."""
    path = cache_dir() / f"baxter-visual-{cache_key(Path(urdf_path).read_text())}.npz"
    try:
        return load_parts(path)
    except (OSError, ValueError, KeyError, zipfile.BadZipFile):
        pass  # not cached yet, or unreadable: parse it again
    parts = parse_parts(model, urdf_path, package_dir)
    with contextlib.suppress(OSError):  # a read-only cache only costs the parse next time
        save_parts(path, parts)
    return parts
