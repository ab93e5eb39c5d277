"""Reading a saved .rrd back with ``rerun.chunk.RrdReader`` (no DataFusion needed).

The file must have its footer (every writer in :mod:`teleop.recording.streams` closes its stream).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from rerun.chunk import RrdReader

from teleop.recording import paths

SCALARS_COMPONENT = "Scalars:scalars"


def entity_paths(path: str | Path) -> list[str]:
    """Every entity path of the (first) recording in the .rrd at ``path``, sorted."""
    return sorted(RrdReader(str(path)).store().schema().entity_paths())


def has_blueprint(path: str | Path) -> bool:
    """Whether the .rrd at ``path`` carries a blueprint store (the default layout)."""
    return len(RrdReader(str(path)).blueprints()) > 0


def component_series(
    path: str | Path,
    entity: str,
    component: str,
    timeline: str = paths.SIM_TIME,
) -> tuple[np.ndarray, np.ndarray]:
    """The temporal values of one component of one entity, sorted by ``timeline``.

    Args:
        path: The .rrd file.
        entity: Entity path, e.g. ``/joints/right_s0/q``.
        component: Component column, e.g. ``Scalars:scalars`` or ``Transform3D:translation``.
        timeline: Timeline to sort and report by.

    Returns:
        The raw times (``timedelta64[ns]`` for durations, ``datetime64[ns]`` for timestamps),
        shape (N,), and the values, shape (N, k, ...) (k instances per row, e.g. (N, 1) for a
        scalar entity, (N, 1, 3) for a translation).

    Raises:
        KeyError: if the entity has no such component on that timeline.
    """
    store = RrdReader(str(path)).store()
    times, values = [], []
    chunks = store.stream().filter(content=entity, has_timeline=timeline, components=component)
    for chunk in chunks:
        if chunk.entity_path != entity:
            continue
        rb = chunk.to_record_batch()
        column = next(n for n in rb.schema.names if n.endswith(component))
        times.append(rb.column(timeline).to_numpy())
        rows = rb.column(column).to_numpy(zero_copy_only=False)
        values.append(np.stack([np.stack(r) if r.dtype == object else r for r in rows]))
    if not times:
        raise KeyError(f"{entity} has no {component} on timeline {timeline}")
    t, v = np.concatenate(times), np.concatenate(values)
    order = np.argsort(t, kind="stable")
    return t[order], v[order]


def scalar_series(
    path: str | Path, entity: str, timeline: str = paths.SIM_TIME
) -> tuple[np.ndarray, np.ndarray]:
    """One scalar entity of a saved recording, as it was logged.

    Args:
        path: The .rrd file.
        entity: Scalar entity path, e.g. ``/errors/right_s0``.
        timeline: Timeline to read the times from (``sim_time``, or ``wall``).

    Returns:
        Times in [s] (float64, from the stored nanoseconds; Unix time for ``wall``), shape (N,),
        and the values,
        shape (N,) for a scalar or (N, k) for a k-vector entity.

    Raises:
        KeyError: if the entity has no scalars on that timeline.
    """
    t, v = component_series(path, entity, SCALARS_COMPONENT, timeline)
    return times_s(t), (v[:, 0] if v.shape[1] == 1 else v)


def times_s(t: np.ndarray) -> np.ndarray:
    """Stored times as float [s]: durations from 0, timestamps as Unix time; sequences as is."""
    if t.dtype.kind == "m":
        return t.astype("timedelta64[ns]").astype(np.int64) / 1e9
    if t.dtype.kind == "M":
        return t.astype("datetime64[ns]").astype(np.int64) / 1e9
    return np.asarray(t, dtype=float)
