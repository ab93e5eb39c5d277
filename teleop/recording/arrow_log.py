"""Ready Arrow arrays for Rerun: fast ``rec.log`` calls, and scalar columns for record batches.

Building an archetype (``rr.Scalars``, ``rr.Transform3D``) costs 10-60 µs of Python per call;
handing ``rec.log`` an Arrow array with the archetype's own component descriptor stores the
same data (same descriptor, same Arrow type) for about 20 µs. Only public SDK interfaces are
used: ``rr.DescribedComponentBatch`` / ``rr.ComponentBatchLike`` for ``rec.log``, and for
``rec.send_record_batch`` the field metadata the SDK itself gives a ``Scalars`` column.
"""

from __future__ import annotations

import functools

import numpy as np
import pyarrow as pa
import rerun as rr
from rerun.chunk import Chunk

SCALAR = rr.Scalars.descriptor_scalars()
TRANSLATION = rr.Transform3D.descriptor_translation()
MAT3X3 = rr.Transform3D.descriptor_mat3x3()

_F32 = pa.field("item", pa.float32(), nullable=False)


class ArrowBatch:
    """A ready Arrow array seen as a component batch (the ``rr.ComponentBatchLike`` protocol)."""

    __slots__ = ("_array",)

    def __init__(self, array: pa.Array) -> None:
        self._array = array

    def as_arrow_array(self) -> pa.Array:
        """The wrapped array."""
        return self._array


def described(array: pa.Array, descriptor: rr.ComponentDescriptor) -> rr.DescribedComponentBatch:
    """``array`` tagged with ``descriptor``, ready for ``rec.log(entity, [...])``."""
    return rr.DescribedComponentBatch(ArrowBatch(array), descriptor)


def scalar_array(values: np.ndarray) -> pa.Array:
    """Float64 array of scalars (the ``rerun.components.Scalar`` type)."""
    return pa.array(np.asarray(values, dtype=np.float64))


def translation_array(translations: np.ndarray) -> pa.Array:
    """Translations, shape (M, 3), in [m], as ``Transform3D:translation`` rows."""
    flat = pa.array(np.ascontiguousarray(translations, dtype=np.float32).reshape(-1))
    return pa.FixedSizeListArray.from_arrays(flat, type=pa.list_(_F32, 3))


def mat3x3_array(rotations: np.ndarray) -> pa.Array:
    """Rotation matrices, shape (M, 3, 3), as ``Transform3D:mat3x3`` rows (column-major)."""
    col_major = np.ascontiguousarray(np.swapaxes(rotations, 1, 2), dtype=np.float32)
    return pa.FixedSizeListArray.from_arrays(col_major.reshape(-1), type=pa.list_(_F32, 9))


@functools.cache
def _sdk_metadata(component: str) -> dict[bytes, bytes]:
    # Read off one-row chunks built by the SDK, so that each descriptor (archetype, component,
    # component type: what makes the viewer plot or place the column) is the SDK's, never
    # re-typed here.
    scalars = Chunk.from_columns("/", [], rr.Scalars.columns(scalars=[0.0]))
    poses = Chunk.from_columns(
        "/", [], rr.Transform3D.columns(translation=[[0.0, 0.0, 0.0]], mat3x3=[np.eye(3)])
    )
    for chunk in (scalars, poses):
        schema = chunk.to_record_batch().schema
        if component in schema.names:
            return dict(schema.field(component).metadata)
    raise KeyError(component)


def _field(entity: str, component: str, arrow_type: pa.DataType) -> pa.Field:
    return pa.field(f"{entity}:{component}", arrow_type, metadata=_sdk_metadata(component))


def scalar_field(entity: str) -> pa.Field:
    """The field of ``entity``'s scalars in a record batch for ``rec.send_record_batch``.

    The field is named ``<entity>:Scalars:scalars``, the column-name convention from which
    ``send_record_batch`` takes the entity path, and carries the descriptor metadata that
    ``send_columns(entity, ..., rr.Scalars.columns(...))`` would store. Pass the time columns
    with ``index=[...]``.

    Args:
        entity: Entity path, e.g. ``/joints/right_s0/q``.

    Returns:
        A float64 field.
    """
    return _field(entity, SCALAR.component, pa.float64())


def pose_fields(entity: str) -> tuple[pa.Field, pa.Field]:
    """The fields of ``entity``'s ``Transform3D`` translation and rotation in a record batch
    (as :func:`scalar_field`): the columns :func:`translation_array` and
    :func:`mat3x3_array` make, with the descriptors ``send_columns(entity, ...,
    rr.Transform3D.columns(translation=..., mat3x3=...))`` would store."""
    return (
        _field(entity, TRANSLATION.component, pa.list_(_F32, 3)),
        _field(entity, MAT3X3.component, pa.list_(_F32, 9)),
    )
