"""Shared fixtures: one arm model per session and a cache of closed-loop runs."""

from __future__ import annotations

import fcntl
import functools
import os
import pickle
import shutil
import tempfile
from pathlib import Path

import pytest

from teleop.cli import single_threaded_blas
from teleop.robot import load_arm

_made_dir: str | None = None  # the run's folder, made by this process (the xdist controller)


def pytest_configure(config):
    """One folder per test run, shared by pytest-xdist's workers and the processes the tests
    start (they inherit the variables): ``runs/``, the closed-loop runs computed once per test
    run (:func:`_cached_run`), and ``cache/``, the user cache (teleop.recording.visual_cache)
    unless one is set: empty, as on a fresh machine, so the first 3D arm of the run parses the
    meshes and the later ones read them back."""
    global _made_dir
    single_threaded_blas()  # as every `teleop` process does; pytest-xdist's workers inherit it
    if "TELEOP_TEST_RUN_DIR" not in os.environ:
        _made_dir = os.environ["TELEOP_TEST_RUN_DIR"] = tempfile.mkdtemp(prefix="teleop-test-")
        os.environ.setdefault("TELEOP_CACHE_DIR", os.path.join(_made_dir, "cache"))


def pytest_unconfigure(config):
    if _made_dir is not None:
        shutil.rmtree(_made_dir, ignore_errors=True)


@pytest.fixture(scope="session")
def arm():
    """The Baxter right-arm model."""
    return load_arm()


@functools.cache
def _cached_run(preset_name: str, index: int, gradient: str):
    """The run, computed by the first worker that needs it in this test run (the others wait
    for it under a file lock, then read it back: pickled arrays are bit for bit)."""
    folder = Path(os.environ["TELEOP_TEST_RUN_DIR"]) / "runs"
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{preset_name}-{index}-{gradient}.pickle"
    with open(path.with_suffix(".lock"), "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if path.exists():
            return pickle.loads(path.read_bytes())
        from teleop.experiment.in_process import run
        from teleop.experiment.scenario import preset, with_estimator
        from teleop.trajectory import pick_and_place

        scenario = with_estimator(preset(preset_name)[index], gradient=gradient)
        result = run(load_arm(), scenario, pick_and_place())
        tmp = path.with_suffix(".tmp")
        tmp.write_bytes(pickle.dumps(result))
        tmp.replace(path)
        return result


@pytest.fixture(scope="session")
def paper_run():
    """``paper_run(preset, index=0, gradient="identity")`` -> RunResult, computed once."""

    def get(preset_name: str, index: int = 0, gradient: str = "identity"):
        return _cached_run(preset_name, index, gradient)

    return get
