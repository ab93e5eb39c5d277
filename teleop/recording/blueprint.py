"""The dashboard layout, built in code and stored in every recording as its default blueprint."""

from __future__ import annotations

from collections.abc import Callable, Sequence

import rerun.blueprint as rrb

from teleop.recording import paths


def joint_views(joint_names: Sequence[str]) -> list[rrb.TimeSeriesView]:
    """One time-series view per joint, q against q_R (the entity parent holds both)."""
    return [rrb.TimeSeriesView(name=j, origin=paths.joint_root(j)) for j in joint_names]


def dashboard(
    joint_names: Sequence[str], *, with_3d: bool = True, with_link: bool = False
) -> rrb.Blueprint:
    """The teleop dashboard.

    Left: a grid of the per-joint q vs q_R views. Middle: the errors, the commanded and applied
    torques, D̂ vs the true delay (tabbed with the controller's compute time), and, with
    ``with_link``, the link statistics, plant counters and the plant mode log. Right: the arm
    in 3D.

    Args:
        joint_names: Arm joint names, in order.
        with_3d: Include the 3D view of ``/world``.
        with_link: Include the link statistics and plant views.

    Returns:
        The blueprint, to pass as ``default_blueprint`` to a sink.
    """
    joints = rrb.Grid(*joint_views(joint_names), grid_columns=2, name="Joints q vs q_R")
    delay_tabs = rrb.Tabs(
        rrb.TimeSeriesView(name="Delay: D̂ vs true", origin=paths.DELAY),
        rrb.TimeSeriesView(name="Controller", origin=paths.CONTROLLER),
        name="Delay / controller",
    )
    signals: list[rrb.Container | rrb.View] = [
        rrb.TimeSeriesView(name="Tracking error q - q_R [rad]", origin=paths.ERRORS),
        rrb.TimeSeriesView(name="Commanded torque [N·m]", origin=paths.TORQUE_COMMANDED),
        rrb.TimeSeriesView(name="Applied torque [N·m]", origin=paths.TORQUE_APPLIED),
        delay_tabs,
    ]
    if with_link:
        signals.append(
            rrb.Tabs(
                # Seconds and counts on separate axes: one axis would flatten the delay.
                rrb.TimeSeriesView(
                    name="Link delay [s]",
                    contents=[paths.LINK_REALIZED_DELAY_S, paths.DELAY_TRUE],
                ),
                rrb.TimeSeriesView(
                    name="Link counts", contents=[paths.LINK_DELIVERED, paths.LINK_DROPPED]
                ),
                rrb.TimeSeriesView(name="Plant counters", origin=paths.PLANT_COUNTERS),
                rrb.TextLogView(name="Plant mode", origin=paths.PLANT_MODE),
                rrb.TextLogView(name="Link changes", origin=paths.LINK + "/changes"),
                name="Link / plant",
            )
        )
    columns: list[rrb.Container | rrb.View] = [joints, rrb.Vertical(*signals, name="Signals")]
    shares = [2.0, 2.0]
    if with_3d:
        columns.append(rrb.Spatial3DView(name="Baxter", origin=paths.WORLD))
        shares.append(1.5)
    return rrb.Blueprint(
        rrb.Horizontal(*columns, column_shares=shares),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        collapse_panels=False,
    )


def comparison(
    labels: Sequence[str],
    joint_names: Sequence[str],
    *,
    with_3d: bool = True,
    eye: rrb.EyeControls3D | None = None,
) -> rrb.Blueprint:
    """The layout of a multi-run recording whose runs sit under ``/runs/<label>``.

    Left, on top: D̂ and the true delay of every run in one view. Below it, in tabs, one view per
    joint overlaying the runs' tracking errors, commanded torques, and positions (against the
    first run's reference). Right: every run's arm in one 3D view (placed side by side by the
    writer, :func:`teleop.recording.compare.log_comparison`).

    Args:
        labels: Run labels, in order (see :func:`teleop.recording.paths.run_root`).
        joint_names: Arm joint names, in order.
        with_3d: Include the 3D view.
        eye: The 3D view's initial camera (the viewer's default if None).

    Returns:
        The blueprint, to pass as ``default_blueprint`` to a sink.
    """
    roots = [paths.run_root(label) for label in labels]
    # Bottom right: the emptiest corner of D̂ (rising onto D) and of errors around zero.
    legend = rrb.PlotLegend(corner=rrb.Corner2D.RightBottom)

    def overlay(name: str, contents: list[str]) -> rrb.TimeSeriesView:
        return rrb.TimeSeriesView(name=name, contents=contents, plot_legend=legend)

    def per_joint(name: str, path_of: Callable[[str], str]) -> rrb.Grid:
        views = [overlay(j, [paths.under(root, path_of(j)) for root in roots]) for j in joint_names]
        return rrb.Grid(*views, grid_columns=2, name=name)

    def q_and_ref(j: str) -> rrb.TimeSeriesView:
        contents = [paths.under(root, paths.joint_q(j)) for root in roots]
        return overlay(j, [*contents, paths.under(roots[0], paths.joint_q_ref(j))])

    tabs = rrb.Tabs(
        per_joint("Tracking error q - q_R [rad]", paths.error),
        per_joint("Commanded torque [N·m]", paths.torque_commanded),
        rrb.Grid(*(q_and_ref(j) for j in joint_names), grid_columns=2, name="Joints q"),
        name="Per joint",
    )
    delay = overlay(
        "Delay: D̂ vs true D [s]", [paths.under(root, paths.DELAY) + "/**" for root in roots]
    )
    columns: list[rrb.Container | rrb.View] = [
        rrb.Vertical(delay, tabs, row_shares=[1.0, 2.5], name="Runs compared")
    ]
    shares = [3.0]
    if with_3d:
        columns.append(
            rrb.Spatial3DView(
                name="Arms side by side",
                origin=paths.RUNS,
                contents=[paths.under(root, paths.WORLD) + "/**" for root in roots],
                eye_controls=eye,
            )
        )
        shares.append(2.0)
    return rrb.Blueprint(
        rrb.Horizontal(*columns, column_shares=shares),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(state="collapsed"),
        collapse_panels=False,
    )
