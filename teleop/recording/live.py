"""Live, per-tick logging from a running process, on the same entities as the bulk path.

Two ways, same entities (:mod:`teleop.viz.paths`), so the dashboard and the readback work
unchanged:

* :func:`log_tick` logs one tick at once: one ``rec.log`` per entity (37 for 7 joints). Each
  costs about 15-30 µs of SDK overhead, so a tick costs 0.5-1.2 ms on the 2-vCPU VM: fine at
  viewer rates (≤ 100 Hz), too slow for a 1 kHz loop.
* :class:`TickBuffer` copies a tick into preallocated arrays (a few µs) and, when full, sends
  every entity in one ``send_record_batch`` call (0.5-1.9 ms per flush, nearly independent of the
  row count; about 30 µs per tick amortized at the default 50 rows). Use it in 1 kHz loops.

Logging 7-vectors instead would cost about 35 µs per signal, but then a view could not show
one joint's q against its q_R; one entity per joint keeps the per-joint views and the buffer
keeps the cost down.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
import pyarrow as pa
import rerun as rr

from teleop.robot.arm import ARM_JOINTS
from teleop.viz import fastlog, paths
from teleop.viz.traces import tick_series

_DEFAULT_FLUSH_ROWS = 50


def _log_scalars(rec: rr.RecordingStream, series: Mapping[str, object]) -> None:
    """Log one scalar per entity at the current time of ``rec``."""
    values = fastlog.scalar_array(np.fromiter((float(v) for v in series.values()), dtype=float))
    for i, entity in enumerate(series):
        rec.log(entity, [fastlog.described(values.slice(i, 1), fastlog.SCALAR)])


def set_tick_time(rec: rr.RecordingStream, t_s: float, wall_time_s: float | None = None) -> None:
    """Set ``sim_time`` (and ``wall`` if given) for the next ``rec.log`` calls.

    Args:
        rec: The recording.
        t_s: Simulated time in [s].
        wall_time_s: Wall-clock time, Unix [s], or None to leave ``wall`` unset.
    """
    rec.set_time(paths.SIM_TIME, duration=np.timedelta64(round(t_s * 1e9), "ns"))
    if wall_time_s is not None:
        rec.set_time(paths.WALL_TIME, timestamp=wall_time_s)


def log_tick(
    rec: rr.RecordingStream,
    t_s: float,
    q: np.ndarray,
    q_ref: np.ndarray,
    tau_cmd: np.ndarray,
    tau_applied: np.ndarray,
    delay_estimate_s: float,
    delay_true_s: float,
    *,
    wall_time_s: float | None = None,
    joint_names: Sequence[str] = ARM_JOINTS,
) -> None:
    """Log one controller tick now (0.5-1.2 ms; see the module docstring).

    Args:
        rec: The recording to log to.
        t_s: Simulated time of the tick in [s].
        q: Measured positions, shape (7,), in [rad].
        q_ref: Reference positions q_R, shape (7,), in [rad].
        tau_cmd: Commanded torques, shape (7,), in [N·m].
        tau_applied: Applied torques, shape (7,), in [N·m].
        delay_estimate_s: D̂ in [s].
        delay_true_s: True (or link-reported) delay in [s].
        wall_time_s: Wall-clock time, Unix [s], or None.
        joint_names: Arm joint names, in order.
    """
    set_tick_time(rec, t_s, wall_time_s)
    series = tick_series(
        joint_names, q, q_ref, tau_cmd, tau_applied, delay_estimate_s, delay_true_s
    )
    _log_scalars(rec, series)


def _scalar_field(entity: str) -> pa.Field:
    # The metadata send_columns would attach, so the chunks are Scalars the viewer plots.
    return pa.field(
        f"{entity}:Scalars:scalars",
        pa.float64(),
        metadata={
            b"rerun:kind": b"data",
            b"rerun:entity_path": entity.encode(),
            b"rerun:archetype": b"rerun.archetypes.Scalars",
            b"rerun:component": b"Scalars:scalars",
            b"rerun:component_type": b"rerun.components.Scalar",
        },
    )


def _index_field(name: str, arrow_type: pa.DataType) -> pa.Field:
    return pa.field(
        name, arrow_type, metadata={b"rerun:kind": b"index", b"rerun:index_name": name.encode()}
    )


class TickBuffer:
    """Buffers ticks and sends them in one call per ``capacity`` ticks.

    Attributes:
        joint_names: Arm joint names, in order.
        capacity: Rows buffered before :meth:`append` reports the buffer full.
        with_wall: Whether every tick carries a wall-clock time (the ``wall`` timeline).
    """

    def __init__(
        self,
        joint_names: Sequence[str] = ARM_JOINTS,
        capacity: int = _DEFAULT_FLUSH_ROWS,
        *,
        with_wall: bool = False,
    ) -> None:
        if not capacity >= 1:
            raise ValueError(f"capacity={capacity!r}: must be >= 1")
        self.joint_names = tuple(joint_names)
        self.capacity = int(capacity)
        self.with_wall = with_wall
        self._entities = paths.tick_entities(self.joint_names)
        nj = len(self.joint_names)
        self._values = np.empty((self.capacity, len(self._entities)))
        self._sim_ns = np.empty(self.capacity, dtype=np.int64)
        self._wall_ns = np.empty(self.capacity, dtype=np.int64)
        self._rows = 0
        self._nj = nj
        fields = [_index_field(paths.SIM_TIME, pa.duration("ns"))]
        if with_wall:
            fields.append(_index_field(paths.WALL_TIME, pa.timestamp("ns")))
        self._schema = pa.schema(fields + [_scalar_field(e) for e in self._entities])

    def __len__(self) -> int:
        return self._rows

    def append(
        self,
        t_s: float,
        q: np.ndarray,
        q_ref: np.ndarray,
        tau_cmd: np.ndarray,
        tau_applied: np.ndarray,
        delay_estimate_s: float,
        delay_true_s: float,
        *,
        wall_time_s: float | None = None,
    ) -> bool:
        """Copy one tick into the buffer (arguments as in :func:`log_tick`).

        Returns:
            True when the buffer is full and should be flushed.

        Raises:
            ValueError: if the buffer is already full, or ``wall_time_s`` is missing while
                ``with_wall`` is set.
        """
        k, nj = self._rows, self._nj
        if k >= self.capacity:
            raise ValueError("TickBuffer is full: call flush(rec) first")
        row = self._values[k]
        row[0:nj] = q
        row[nj : 2 * nj] = q_ref
        np.subtract(row[0:nj], row[nj : 2 * nj], out=row[2 * nj : 3 * nj])
        row[3 * nj : 4 * nj] = tau_cmd
        row[4 * nj : 5 * nj] = tau_applied
        row[5 * nj] = delay_estimate_s
        row[5 * nj + 1] = delay_true_s
        self._sim_ns[k] = round(t_s * 1e9)
        if self.with_wall:
            if wall_time_s is None:
                raise ValueError("wall_time_s is required: the buffer was made with_wall=True")
            self._wall_ns[k] = round(wall_time_s * 1e9)
        self._rows = k + 1
        return self._rows >= self.capacity

    def flush(self, rec: rr.RecordingStream) -> int:
        """Send the buffered ticks to ``rec`` in one call and empty the buffer.

        Returns:
            The number of ticks sent.
        """
        n = self._rows
        if n == 0:
            return 0
        cols = [pa.array(self._sim_ns[:n].astype("timedelta64[ns]"), pa.duration("ns"))]
        if self.with_wall:
            cols.append(pa.array(self._wall_ns[:n].astype("datetime64[ns]"), pa.timestamp("ns")))
        block = np.ascontiguousarray(self._values[:n].T)
        cols += [pa.array(block[i]) for i in range(block.shape[0])]
        rec.send_record_batch(pa.RecordBatch.from_arrays(cols, schema=self._schema))
        self._rows = 0
        return n


def log_controller(
    rec: rr.RecordingStream,
    *,
    compute_time_s: float | None = None,
    prediction_error: float | None = None,
    deadline_misses: int | None = None,
) -> None:
    """Log controller statistics at the current time of ``rec`` (see :func:`set_tick_time`).

    Args:
        rec: The recording.
        compute_time_s: Compute time of the last tick in [s] (logged in [ms]).
        prediction_error: Predictor error norm in [rad].
        deadline_misses: Cumulative count of late ticks.
    """
    series: dict[str, float] = {}
    if compute_time_s is not None:
        series[paths.CONTROLLER_COMPUTE_TIME_MS] = compute_time_s * 1e3
    if prediction_error is not None:
        series[paths.CONTROLLER_PREDICTION_ERROR] = prediction_error
    if deadline_misses is not None:
        series[paths.CONTROLLER_DEADLINE_MISSES] = deadline_misses
    if series:
        _log_scalars(rec, series)


def log_link(
    rec: rr.RecordingStream,
    *,
    realized_delay_s: float | None = None,
    dropped: int | None = None,
    delivered: int | None = None,
) -> None:
    """Log link statistics at the current time of ``rec`` (see :func:`set_tick_time`).

    Args:
        rec: The recording.
        realized_delay_s: Delay the link applied to the last message in [s].
        dropped: Cumulative count of dropped messages.
        delivered: Cumulative count of delivered messages.
    """
    series: dict[str, float] = {}
    if realized_delay_s is not None:
        series[paths.LINK_REALIZED_DELAY_S] = realized_delay_s
    if dropped is not None:
        series[paths.LINK_DROPPED] = dropped
    if delivered is not None:
        series[paths.LINK_DELIVERED] = delivered
    if series:
        _log_scalars(rec, series)


def log_plant_mode(rec: rr.RecordingStream, mode: str, *, level: str = "INFO") -> None:
    """Log a plant mode change as a text event at the current time of ``rec``.

    A ``TextLog`` (not a ``TextDocument``): modes change rarely and the log view lists every
    change with its time.

    Args:
        rec: The recording.
        mode: The new mode, e.g. ``"tracking"`` or ``"hold"``.
        level: Log level shown by the viewer (``"INFO"``, ``"WARN"``, ...).
    """
    rec.log(paths.PLANT_MODE, rr.TextLog(mode, level=level))


def log_plant_counters(rec: rr.RecordingStream, counters: Mapping[str, float]) -> None:
    """Log plant counters (``/plant/counters/<name>``) at the current time of ``rec``.

    Args:
        rec: The recording.
        counters: Counter name -> value.
    """
    _log_scalars(rec, {paths.plant_counter(k): v for k, v in counters.items()})
