"""Buffered scalar columns: many rows of a few entities, sent in one ``send_record_batch``.

The viewer receives each message type on its own clock (states, telemetry and link records
arrive at different times), so it keeps one :class:`ScalarColumns` per message type: each row is
one message, with its ``sim_time`` and ``wall`` stamps and one value per entity. Appending costs
a few µs; a flush costs well under 1 ms for a handful of entities, whatever the row count (one
``rec.log`` per entity and row would cost 15-30 µs each). The stored chunks are those
``send_columns`` would store: the same Scalars descriptor, times to the nanosecond.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pyarrow as pa
import rerun as rr

from teleop.recording import paths
from teleop.recording.arrow_log import scalar_field

_INDEX = [paths.SIM_TIME, paths.WALL_TIME]  # the batch's time columns, named for send_record_batch


class ScalarColumns:
    """Rows of scalars for a fixed list of entities, on the ``sim_time`` and ``wall`` timelines.

    Attributes:
        entities: Entity paths, one column each, in row order.
        capacity: Rows held before :meth:`row` reports the buffer full.
    """

    def __init__(self, entities: Sequence[str], capacity: int = 256) -> None:
        """Preallocate the buffer.

        Args:
            entities: Entity paths (at least one).
            capacity: Rows to hold before a flush is needed, >= 1.

        Raises:
            ValueError: if ``entities`` is empty or ``capacity`` < 1.
        """
        if not entities:
            raise ValueError("ScalarColumns needs at least one entity")
        if not capacity >= 1:
            raise ValueError(f"capacity={capacity!r}: must be >= 1")
        self.entities = tuple(entities)
        self.capacity = int(capacity)
        self._values = np.empty((self.capacity, len(self.entities)))
        self._sim_ns = np.empty(self.capacity, dtype=np.int64)
        self._wall_ns = np.empty(self.capacity, dtype=np.int64)
        self._rows = 0
        times = [
            pa.field(paths.SIM_TIME, pa.duration("ns")),
            pa.field(paths.WALL_TIME, pa.timestamp("ns")),
        ]
        self._schema = pa.schema(times + [scalar_field(e) for e in self.entities])

    def __len__(self) -> int:
        return self._rows

    @property
    def full(self) -> bool:
        """Whether the next :meth:`row` needs a :meth:`flush` first."""
        return self._rows >= self.capacity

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
        k = self._rows
        if k >= self.capacity:
            raise ValueError("ScalarColumns is full: call flush(rec) first")
        self._sim_ns[k] = round(sim_s * 1e9)
        self._wall_ns[k] = round(wall_s * 1e9)
        self._rows = k + 1
        return self._values[k]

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
        ]
        # A copy, always: pyarrow wraps contiguous numpy memory without copying, and the SDK
        # may read it after the next rows have overwritten the buffer (seen with 1 entity).
        block = self._values[:n].T.copy()
        cols += [pa.array(block[i]) for i in range(block.shape[0])]
        rec.send_record_batch(pa.RecordBatch.from_arrays(cols, schema=self._schema), index=_INDEX)
        self._rows = 0
        return n
