"""PNG figures of closed-loop runs, laid out like the paper's Figs. 2-11.

Every joint figure is a 4 × 2 grid with one panel per joint (``ARM_JOINTS`` in order), time on
a shared x axis, and the legend in the eighth cell. One run gives ``joints.png`` (Figs. 4, 8),
``errors.png`` (Figs. 5, 9), ``torques.png`` (Figs. 6, 10) and ``delay.png`` (Figs. 7, 11);
several runs give ``compare_joints.png`` (Fig. 2), ``compare_torques.png`` (Fig. 3) and
``compare_errors.png``.

A diverged run would squash every other line to zero, so a panel whose data leave a window
(the reference's span padded, ±π rad of error, ±2 × the effort limit) is cut to that window and
marked "off scale"; non-finite samples are drawn as gaps.

No pyplot: each figure is a bare :class:`matplotlib.figure.Figure` drawn by the Agg canvas and
dropped after saving, so these functions hold no global state and are safe to call repeatedly
and from several threads.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from teleop.errors import ConfigError
from teleop.robot.arm import ARM_JOINTS
from teleop.trace import RunTrace

GRID_FIGSIZE_IN = (10.0, 8.0)  # per-joint grids: 7 panels of about 5 × 2 in each
DELAY_FIGSIZE_IN = (8.0, 4.0)  # the single delay panel
DPI = 100  # 10 × 8 in → 1000 × 800 px

_MEASURED = "tab:blue"  # the paper's measured/experimental lines are blue
_REFERENCE = "tab:red"  # ... and its references red dashed
# Run colours for comparisons: tab10 without red, which the reference owns.
RUN_COLORS = (
    "tab:blue",
    "tab:green",
    "tab:orange",
    "tab:purple",
    "tab:brown",
    "tab:pink",
    "tab:olive",
    "tab:cyan",
    "tab:gray",
)
_LIMIT_STYLE = {"color": "0.55", "linestyle": "--", "linewidth": 0.8}
_LINE_W = 1.2
# y windows beyond which a diverged run is cut off rather than let to squash the good data:
MIN_Q_PAD_RAD = 1.0  # q may leave the reference's span by max(this, the span) [rad]
MAX_ERR_RAD = np.pi  # |q − q_R| beyond half a turn is divergence, whatever its size [rad]
TORQUE_WINDOW = 2.0  # commanded torque shown up to this multiple of the effort limit


def write_run_figures(
    trace: RunTrace,
    out_dir: Path,
    *,
    effort_limit_Nm: np.ndarray,
    title: str,
    dpi: int = DPI,
) -> list[Path]:
    """Write the four figures of one run.

    Args:
        trace: The run, N ticks. Non-finite samples (a diverged run) leave gaps in the lines.
        out_dir: Directory to write into; created if missing.
        effort_limit_Nm: Torque limit of each joint, shape (7,), in [N·m]; drawn at ±limit.
        title: Suptitle of every figure.
        dpi: Resolution in [pixel/in]; the grids are ``GRID_FIGSIZE_IN`` and the delay figure
            ``DELAY_FIGSIZE_IN`` inches.

    Returns:
        The paths written: ``joints.png``, ``errors.png``, ``torques.png``, ``delay.png``.

    Raises:
        ConfigError: If ``effort_limit_Nm`` is not 7 finite positive values.
    """
    limit = _check_limit(effort_limit_Nm)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    t = trace.t_s

    fig, axes = _joint_grid(title, "q [rad]", dpi)
    for j, ax in enumerate(axes):
        ax.plot(t, _finite(trace.q[:, j]), color=_MEASURED, lw=_LINE_W, label="measured q")
        ax.plot(t, _finite(trace.q_ref[:, j]), color=_REFERENCE, ls="--", lw=_LINE_W,
                label="reference $q_R$")  # fmt: skip
        _cap_ylim(ax, *_q_window([trace.q_ref[:, j]]))
    paths = [_save(fig, out_dir / "joints.png", axes)]

    fig, axes = _joint_grid(title, "$q - q_R$ [rad]", dpi)
    for j, ax in enumerate(axes):
        ax.axhline(0.0, color="0.7", lw=0.6)
        ax.plot(t, _finite(trace.err[:, j]), color=_MEASURED, lw=_LINE_W,
                label="tracking error $q - q_R$")  # fmt: skip
        _cap_ylim(ax, -MAX_ERR_RAD, MAX_ERR_RAD)
    paths.append(_save(fig, out_dir / "errors.png", axes))

    fig, axes = _joint_grid(title, "τ [N·m]", dpi)
    for j, ax in enumerate(axes):
        ax.plot(t, _finite(trace.tau_cmd[:, j]), color=_MEASURED, lw=_LINE_W, zorder=3,
                label="commanded τ")  # fmt: skip
        # Applied under commanded: it shows only where the two differ (saturation, hold).
        ax.plot(t, _finite(trace.tau_applied[:, j]), color="tab:orange", lw=_LINE_W, alpha=0.5,
                zorder=2, label="applied τ")  # fmt: skip
        _draw_limits(ax, limit[j])
        _cap_ylim(ax, -TORQUE_WINDOW * limit[j], TORQUE_WINDOW * limit[j])
    paths.append(_save(fig, out_dir / "torques.png", axes))

    fig = _figure(DELAY_FIGSIZE_IN, dpi, title)
    ax = fig.add_subplot()
    ax.plot(t, _finite(trace.delay_estimate_s), color=_MEASURED, lw=1.5, label="estimate $\\hat D$")
    ax.plot(t, _finite(trace.delay_true_s), color=_REFERENCE, ls="--", lw=1.5, label="true $D$")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("delay [s]")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best")
    paths.append(_save(fig, out_dir / "delay.png"))
    return paths


def write_comparison_figures(
    traces: Sequence[tuple[str, RunTrace]],
    out_dir: Path,
    *,
    effort_limit_Nm: np.ndarray,
    title: str,
    dpi: int = DPI,
) -> list[Path]:
    """Write several runs over one another, like the paper's Figs. 2-3.

    Each run is drawn against its own ``t_s``, so runs of different lengths or lead-ins line up
    on simulated time. The reference is drawn once, from the first run.

    Args:
        traces: ``(label, trace)`` pairs, e.g. ``("D̂ = 0.85 s", trace)``; at least one.
        out_dir: Directory to write into; created if missing.
        effort_limit_Nm: Torque limit of each joint, shape (7,), in [N·m]; drawn at ±limit.
        title: Suptitle of every figure.
        dpi: Resolution in [pixel/in]; every figure is ``GRID_FIGSIZE_IN`` inches.

    Returns:
        The paths written: ``compare_joints.png``, ``compare_torques.png``,
        ``compare_errors.png`` (per joint) and ``compare_delay.png`` (each run's D̂, solid,
        and true delay D, dashed, in the run's colour).

    Raises:
        ConfigError: If ``traces`` is empty or ``effort_limit_Nm`` is not 7 finite positive
            values.
    """
    if len(traces) == 0:
        raise ConfigError("traces", traces, "need at least one (label, RunTrace) pair")
    limit = _check_limit(effort_limit_Nm)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    colors = [RUN_COLORS[i % len(RUN_COLORS)] for i in range(len(traces))]
    ref = traces[0][1]

    fig, axes = _joint_grid(title, "q [rad]", dpi)
    for j, ax in enumerate(axes):
        for (label, tr), c in zip(traces, colors, strict=True):
            ax.plot(tr.t_s, _finite(tr.q[:, j]), color=c, lw=_LINE_W, label=label)
        ax.plot(ref.t_s, _finite(ref.q_ref[:, j]), color=_REFERENCE, ls="--", lw=_LINE_W,
                label="reference $q_R$")  # fmt: skip
        _cap_ylim(ax, *_q_window([tr.q_ref[:, j] for _, tr in traces]))
    paths = [_save(fig, out_dir / "compare_joints.png", axes)]

    fig, axes = _joint_grid(title, "commanded τ [N·m]", dpi)
    for j, ax in enumerate(axes):
        for (label, tr), c in zip(traces, colors, strict=True):
            ax.plot(tr.t_s, _finite(tr.tau_cmd[:, j]), color=c, lw=_LINE_W, label=label)
        _draw_limits(ax, limit[j])
        _cap_ylim(ax, -TORQUE_WINDOW * limit[j], TORQUE_WINDOW * limit[j])
    paths.append(_save(fig, out_dir / "compare_torques.png", axes))

    fig, axes = _joint_grid(title, "$q - q_R$ [rad]", dpi)
    for j, ax in enumerate(axes):
        ax.axhline(0.0, color="0.7", lw=0.6)
        for (label, tr), c in zip(traces, colors, strict=True):
            ax.plot(tr.t_s, _finite(tr.err[:, j]), color=c, lw=_LINE_W, label=label)
        _cap_ylim(ax, -MAX_ERR_RAD, MAX_ERR_RAD)
    paths.append(_save(fig, out_dir / "compare_errors.png", axes))

    fig = _figure(DELAY_FIGSIZE_IN, dpi, title)
    ax = fig.add_subplot()
    for (label, tr), c in zip(traces, colors, strict=True):
        ax.plot(tr.t_s, _finite(tr.delay_estimate_s), color=c, lw=1.5, label=f"{label}: $\\hat D$")
        ax.plot(tr.t_s, _finite(tr.delay_true_s), color=c, lw=1.0, ls="--", alpha=0.8,
                label=f"{label}: $D$")  # fmt: skip
    ax.set_xlabel("t [s]")
    ax.set_ylabel("delay [s]")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    paths.append(_save(fig, out_dir / "compare_delay.png"))
    return paths


def _check_limit(effort_limit_Nm: np.ndarray) -> np.ndarray:
    limit = np.asarray(effort_limit_Nm, dtype=float)
    if limit.shape != (len(ARM_JOINTS),) or not np.all(np.isfinite(limit) & (limit > 0)):
        raise ConfigError("effort_limit_Nm", effort_limit_Nm, "need 7 finite values > 0 [N·m]")
    return limit


def _finite(x: np.ndarray) -> np.ndarray:
    """``x`` with ±inf turned into NaN, which matplotlib draws as a gap."""
    return np.where(np.isfinite(x), x, np.nan)


def _q_window(refs: list[np.ndarray]) -> tuple[float, float]:
    """y window [rad] of a joint-position panel: the references' span, padded."""
    finite = np.concatenate([r[np.isfinite(r)] for r in refs])
    if finite.size == 0:
        return -np.inf, np.inf
    lo, hi = float(finite.min()), float(finite.max())
    pad = max(MIN_Q_PAD_RAD, hi - lo)
    return lo - pad, hi + pad


def _cap_ylim(ax: Axes, lo: float, hi: float) -> None:
    """Shrink the autoscaled y range to [lo, hi] if the data go beyond, and say so."""
    cur_lo, cur_hi = ax.get_ylim()
    if cur_lo >= lo and cur_hi <= hi:
        return
    ax.set_ylim(max(cur_lo, lo), min(cur_hi, hi))
    ax.text(0.99, 0.03, "off scale", transform=ax.transAxes, ha="right", va="bottom",
            fontsize=7, color="0.4")  # fmt: skip


#: The joint grids' fixed margins (figure fractions, fit to GRID_FIGSIZE_IN and its labels).
#: Constrained layout measures every label to place the panels, which was about half of a
#: grid's drawing time (1.3 s instead of 2.4 s of CPU for a run's figures).
GRID_MARGINS = {"left": 0.08, "right": 0.98, "bottom": 0.07, "top": 0.92, "wspace": 0.25,
                "hspace": 0.35}  # fmt: skip


def _figure(figsize_in: tuple[float, float], dpi: int, title: str,
            layout: str | None = "constrained") -> Figure:  # fmt: skip
    fig = Figure(figsize=figsize_in, dpi=dpi, layout=layout)
    FigureCanvasAgg(fig)  # attaches itself to fig; no pyplot, no global backend
    fig.suptitle(title)
    return fig


def _joint_grid(title: str, ylabel: str, dpi: int) -> tuple[Figure, list[Axes]]:
    """A 4 × 2 grid with a shared time axis; the seven joint panels, the eighth left for
    the legend."""
    fig = _figure(GRID_FIGSIZE_IN, dpi, title, layout=None)
    fig.subplots_adjust(**GRID_MARGINS)
    grid = fig.subplots(4, 2, sharex=True)
    axes = list(grid.flat[: len(ARM_JOINTS)])
    for ax, name in zip(axes, ARM_JOINTS, strict=True):
        ax.set_title(name, fontsize=10, pad=3)
        ax.set_ylabel(ylabel, fontsize=9)
        ax.tick_params(labelsize=8)
        ax.grid(True, alpha=0.3)
    # The panel above the legend cell is the last of its column: give it the time labels.
    axes[-2].xaxis.set_tick_params(labelbottom=True)
    for ax in (axes[-1], axes[-2]):
        ax.set_xlabel("t [s]", fontsize=9)
    grid.flat[-1].set_axis_off()
    return fig, axes


def _draw_limits(ax: Axes, limit_Nm: float) -> None:
    ax.axhline(limit_Nm, label="effort limit", **_LIMIT_STYLE)
    ax.axhline(-limit_Nm, **_LIMIT_STYLE)


def _save(fig: Figure, path: Path, joint_axes: list[Axes] | None = None) -> Path:
    """Put a grid's legend in its empty eighth cell, write the PNG, and free the figure."""
    if joint_axes is not None:
        handles, labels = joint_axes[0].get_legend_handles_labels()
        legend_ax = fig.axes[-1]
        legend_ax.legend(handles, labels, loc="center", frameon=False, fontsize=10)
    fig.savefig(path, dpi=fig.dpi)
    fig.clear()  # drop artists now rather than at the next garbage collection
    return path
