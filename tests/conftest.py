"""Shared fixtures: one arm model per session and a cache of closed-loop runs."""

from __future__ import annotations

import functools

import pytest

from teleop.robot import load_arm


@pytest.fixture(scope="session")
def arm():
    """The Baxter right-arm model."""
    return load_arm()


@functools.cache
def _cached_run(preset_name: str, index: int, gradient: str):
    from teleop.experiment.in_process import run
    from teleop.experiment.scenario import preset, with_estimator
    from teleop.trajectory import pick_and_place

    scenario = with_estimator(preset(preset_name)[index], gradient=gradient)
    return run(load_arm(), scenario, pick_and_place())


@pytest.fixture(scope="session")
def paper_run():
    """``paper_run(preset, index=0, gradient="identity")`` -> RunResult, computed once."""

    def get(preset_name: str, index: int = 0, gradient: str = "identity"):
        return _cached_run(preset_name, index, gradient)

    return get
