"""Releasing a link's messages tick by tick in simulated time (in-process and lockstep)."""

from __future__ import annotations

from teleop.control.history import BREAKPOINT_TOL_S
from teleop.link.model import LinkModel
from teleop.link.records import Delivery


def release_for_tick(model: LinkModel, up_to_s: float) -> list[Delivery]:
    """Every delivery released before ``up_to_s`` (the end of the plant's current tick).

    A release within 1e-12 s of ``up_to_s`` belongs to the next tick, where the plant applies it
    at the tick's first instant: the same rule in the in-process loop and in lockstep.
    """
    return model.pop_due(up_to_s - BREAKPOINT_TOL_S)
