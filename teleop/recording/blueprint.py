"""The dashboard layout, built in code and stored in every recording as its default blueprint."""

from __future__ import annotations

from collections.abc import Sequence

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
