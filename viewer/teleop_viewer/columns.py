"""Buffered columns: many rows of a few entities, sent in one ``send_record_batch``.

The viewer receives each message type on its own clock (states, telemetry and link records
arrive at different times), so it keeps one buffer per message type: each row is one message,
with its ``sim_time`` and ``wall`` stamps and its values for every entity of the buffer.
Appending costs a few µs; a flush costs well under 1 ms for a handful of entities, whatever the
row count (one ``rec.log`` per entity and row would cost 15-100 µs each). The stored chunks are
those ``send_columns`` would store: the SDK's descriptors, times to the nanosecond.

* :class:`ScalarColumns`: one scalar per entity and row (``Scalars``).
* :class:`PoseColumns`: one rigid pose per entity and row (``Transform3D`` translation and
  rotation matrix): the 3D arm's moving parts, one row per frame.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pyarrow as pa
import rerun as rr

from teleop.recording import paths
from teleop.recording.arrow_log import mat3x3_array, pose_fields, scalar_field, translation_array

_INDEX = [paths.SIM_TIME, paths.WALL_TIME]  # the batch's time columns, named for send_record_batch


class _TimedRows:
    """The part every buffer shares: rows stamped on ``sim_time`` and ``wall``, a capacity, and
    a flush that sends the time columns with the values :meth:`_values` gives.

    Attributes:
        entities: Entity paths, in column order.
        capacity: Rows held before the buffer reports itself full.
    """

    def __init__(self, entities: Sequence[str], capacity: int, fields: list[pa.Field]) -> None:
        """Preallocate the time columns (a subclass preallocates its values).

        Args:
            entities: Entity paths (at least one).
            capacity: Rows to hold before a flush is needed, >= 1.
            fields: The value columns' Arrow fields, in schema order.

        Raises:
            ValueError: if ``entities`` is empty or ``capacity`` < 1.
        """
        if not entities:
            raise ValueError(f"{type(self).__name__} needs at least one entity")
        if not capacity >= 1:
            raise ValueError(f"capacity={capacity!r}: must be >= 1")
        self.entities = tuple(entities)
        self.capacity = int(capacity)
        self._sim_ns = np.empty(self.capacity, dtype=np.int64)
        self._wall_ns = np.empty(self.capacity, dtype=np.int64)
        self._rows = 0
        times = [
            pa.field(paths.SIM_TIME, pa.duration("ns")),
            pa.field(paths.WALL_TIME, pa.timestamp("ns")),
        ]
        self._schema = pa.schema(times + fields)

    def __len__(self) -> int:
        return self._rows

    @property
    def full(self) -> bool:
        """Whether the next row needs a :meth:`flush` first."""
        return self._rows >= self.capacity

    def _next(self, sim_s: float, wall_s: float) -> int:
        """Stamp the next row (``sim_time`` rounded to the nearest ns) and return its index.

        Raises:
            ValueError: if the buffer is full.
        """
        k = self._rows
        if k >= self.capacity:
            raise ValueError(f"{type(self).__name__} is full: call flush(rec) first")
        self._sim_ns[k] = round(sim_s * 1e9)
        self._wall_ns[k] = round(wall_s * 1e9)
        self._rows = k + 1
        return k

    def _values(self, n: int) -> list[pa.Array]:
        """The value columns of the first ``n`` rows, in schema order (copies: see flush)."""
        raise NotImplementedError

    def flush(self, rec: rr.RecordingStream) -> int:
        """Send the buffered rows to ``rec`` in one call and empty the buffer.

        Returns:
            The number of rows sent.
        """
        n = self._rows
        if n == 0:
            return 0
        cols = [
            pa.array(self._sim_ns[:n].astype("timedelta64[ns]"), pa.duration("ns")),
            pa.array(self._wall_ns[:n].astype("datetime64[ns]"), pa.timestamp("ns")),
            *self._values(n),
        ]
        rec.send_record_batch(pa.RecordBatch.from_arrays(cols, schema=self._schema), index=_INDEX)
        self._rows = 0
        return n


class ScalarColumns(_TimedRows):
    """Rows of scalars for a fixed list of entities, on the ``sim_time`` and ``wall`` timelines.

    Attributes:
        entities: Entity paths, one column each, in row order.
        capacity: Rows held before :meth:`row` reports the buffer full.
    """

    def __init__(self, entities: Sequence[str], capacity: int = 256) -> None:
        """One scalar column per entity (arguments and errors: :class:`_TimedRows`)."""
        super().__init__(entities, capacity, [scalar_field(e) for e in entities])
        self._block = np.empty((self.capacity, len(self.entities)))

    def row(self, sim_s: float, wall_s: float) -> np.ndarray:
        """Start a row at these times and return it to fill in place.

        Args:
            sim_s: ``sim_time`` of the row in [s] (stored rounded to the nearest ns).
            wall_s: ``wall`` time of the row, Unix [s].

        Returns:
            The row's values, shape (len(entities),), uninitialized: the caller writes every
            element.

        Raises:
            ValueError: if the buffer is full.
        """
        return self._block[self._next(sim_s, wall_s)]

    def _values(self, n: int) -> list[pa.Array]:
        # A copy, always: pyarrow wraps contiguous numpy memory without copying, and the SDK
        # may read it after the next rows have overwritten the buffer (seen with 1 entity).
        block = self._block[:n].T.copy()
        return [pa.array(block[i]) for i in range(block.shape[0])]


class PoseColumns(_TimedRows):
    """Rows of rigid poses (``Transform3D`` translation and rotation) for a fixed list of
    entities, on the ``sim_time`` and ``wall`` timelines.

    Attributes:
        entities: Entity paths, two columns each, in row order.
        capacity: Rows held before :meth:`add` reports the buffer full.
    """

    def __init__(self, entities: Sequence[str], capacity: int = 64) -> None:
        """A translation and a rotation column per entity (arguments and errors:
        :class:`_TimedRows`)."""
        super().__init__(entities, capacity, [f for e in entities for f in pose_fields(e)])
        m = len(self.entities)
        self._translations = np.empty((m, self.capacity, 3))
        self._rotations = np.empty((m, self.capacity, 3, 3))

    def add(self, sim_s: float, wall_s: float, translations: np.ndarray,
            rotations: np.ndarray) -> None:  # fmt: skip
        """Add one row: every entity's pose at these times.

        Args:
            sim_s: ``sim_time`` of the row in [s] (stored rounded to the nearest ns).
            wall_s: ``wall`` time of the row, Unix [s].
            translations: Shape (len(entities), 3), in [m].
            rotations: Rotation matrices, shape (len(entities), 3, 3).

        Raises:
            ValueError: if the buffer is full.
        """
        k = self._next(sim_s, wall_s)
        self._translations[:, k] = translations
        self._rotations[:, k] = rotations

    def _values(self, n: int) -> list[pa.Array]:
        cols: list[pa.Array] = []
        for i in range(len(self.entities)):  # the converters copy (to float32)
            cols += [translation_array(self._translations[i, :n]),
                     mat3x3_array(self._rotations[i, :n])]  # fmt: skip
        return cols
