"""Shared fixtures: one arm model per session and a cache of closed-loop runs."""

from __future__ import annotations

import functools
import os
import shutil
import tempfile

import pytest

from teleop.robot import load_arm

_made_cache: str | None = None  # the cache folder this process made (the xdist controller)


def pytest_configure(config):
    """Every run starts with an empty cache (teleop.recording.visual_cache), as on a fresh
    machine: the first 3D arm of the run parses the meshes, the later ones (the processes the
    tests start inherit the variable, and so do pytest-xdist's workers) read them back."""
    global _made_cache
    if "TELEOP_CACHE_DIR" not in os.environ:
        _made_cache = os.environ["TELEOP_CACHE_DIR"] = tempfile.mkdtemp(prefix="teleop-cache-")


def pytest_unconfigure(config):
    if _made_cache is not None:
        shutil.rmtree(_made_cache, ignore_errors=True)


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
