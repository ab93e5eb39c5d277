"""Series styles (names, colours, widths), logged once as static data.

Rerun draws no dashed lines, so the reference q_R is told apart from the measurement by colour
and width: the measurement in the joint's colour, the reference thinner and grey. Errors and
torques reuse the joint colours so the same joint has the same colour in every view.
"""

from __future__ import annotations

from collections.abc import Sequence

import rerun as rr

from teleop.recording import paths

# Tableau-10 colours, one per joint (RGB, 0-255).
JOINT_COLORS: tuple[tuple[int, int, int], ...] = (
    (31, 119, 180),
    (255, 127, 14),
    (44, 160, 44),
    (214, 39, 40),
    (148, 103, 189),
    (140, 86, 75),
    (227, 119, 194),
)
REFERENCE_COLOR = (150, 150, 150)
ESTIMATE_COLOR = (255, 127, 14)
TRUE_DELAY_COLOR = (90, 90, 90)
MEASURED_WIDTH = 2.0
REFERENCE_WIDTH = 1.0
APPLIED_WIDTH = 1.0


def joint_color(index: int) -> tuple[int, int, int]:
    """Colour of the joint at ``index`` (wraps after 7)."""
    return JOINT_COLORS[index % len(JOINT_COLORS)]


def lighter(color: tuple[int, int, int], amount: float = 0.5) -> tuple[int, int, int]:
    """``color`` blended towards white by ``amount`` (0: unchanged, 1: white)."""
    return tuple(round(c + (255 - c) * amount) for c in color)  # type: ignore[return-value]


def series_styles(
    joint_names: Sequence[str],
    *,
    prefix: str = "",
    run_label: str | None = None,
    run_color: tuple[int, int, int] | None = None,
) -> dict[str, rr.SeriesLines]:
    """The style of every scalar entity of the convention in :mod:`teleop.recording.paths`.

    Args:
        joint_names: Arm joint names, in order.
        prefix: Prepended to every entity path (see :func:`teleop.recording.paths.under`).
        run_label: With ``run_color``, style one run of a multi-run recording: q, errors,
            torques and D̂ take the run's colour and are named by ``run_label`` (so the views
            that overlay runs tell them apart), the true delay a lighter shade of it.
        run_color: The run's colour (RGB, 0-255).

    Returns:
        Entity path -> ``rr.SeriesLines`` to log there as static.
    """
    styles: dict[str, rr.SeriesLines] = {}
    for i, joint in enumerate(joint_names):
        c = joint_color(i) if run_color is None else run_color
        name = joint if run_label is None else run_label
        styles[paths.joint_q(joint)] = rr.SeriesLines(
            names="q" if run_label is None else run_label, colors=c, widths=MEASURED_WIDTH
        )
        styles[paths.joint_q_ref(joint)] = rr.SeriesLines(
            names="q_R", colors=REFERENCE_COLOR, widths=REFERENCE_WIDTH
        )
        styles[paths.error(joint)] = rr.SeriesLines(names=name, colors=c, widths=MEASURED_WIDTH)
        styles[paths.torque_commanded(joint)] = rr.SeriesLines(
            names=name, colors=c, widths=MEASURED_WIDTH
        )
        styles[paths.torque_applied(joint)] = rr.SeriesLines(
            names=name, colors=c, widths=APPLIED_WIDTH
        )
    if run_label is None or run_color is None:
        styles[paths.DELAY_ESTIMATE] = rr.SeriesLines(
            names="D̂ estimate", colors=ESTIMATE_COLOR, widths=MEASURED_WIDTH
        )
        styles[paths.DELAY_TRUE] = rr.SeriesLines(
            names="D true", colors=TRUE_DELAY_COLOR, widths=REFERENCE_WIDTH
        )
    else:
        styles[paths.DELAY_ESTIMATE] = rr.SeriesLines(
            names=f"{run_label} D̂", colors=run_color, widths=MEASURED_WIDTH
        )
        styles[paths.DELAY_TRUE] = rr.SeriesLines(
            names=f"{run_label} D", colors=lighter(run_color), widths=REFERENCE_WIDTH
        )
    styles[paths.CONTROLLER_COMPUTE_TIME_MS] = rr.SeriesLines(names="compute [ms]")
    styles[paths.CONTROLLER_PREDICTION_ERROR] = rr.SeriesLines(names="prediction error")
    styles[paths.CONTROLLER_DEADLINE_MISSES] = rr.SeriesLines(names="deadline misses")
    styles[paths.LINK_REALIZED_DELAY_S] = rr.SeriesLines(names="realized delay [s]")
    styles[paths.LINK_DROPPED] = rr.SeriesLines(names="dropped", colors=(214, 39, 40))
    styles[paths.LINK_DELIVERED] = rr.SeriesLines(names="delivered", colors=(44, 160, 44))
    return {paths.under(prefix, entity): style for entity, style in styles.items()}


def log_styles(
    rec: rr.RecordingStream,
    joint_names: Sequence[str],
    *,
    prefix: str = "",
    run_label: str | None = None,
    run_color: tuple[int, int, int] | None = None,
) -> None:
    """Log every series style once, as static data, to ``rec``.

    Args:
        rec: The recording to log to.
        joint_names: Arm joint names, in order.
        prefix: Prepended to every entity path.
        run_label: One run of a multi-run recording (see :func:`series_styles`).
        run_color: That run's colour (RGB, 0-255).
    """
    styles = series_styles(joint_names, prefix=prefix, run_label=run_label, run_color=run_color)
    for entity, style in styles.items():
        rec.log(entity, style, static=True)
