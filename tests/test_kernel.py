"""The compiled RK4 loop (teleop.control.kernel) against the NumPy loop it replaces.

`make test`'s install step builds the kernel wherever it can be built (a C++ compiler and the
Eigen headers); where it can, the kernel must be there (the first test), so the comparisons
below do not skip.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys

import numpy as np
import pytest

from teleop.control import kernel
from teleop.control.integrate import Rk4Workspace

lib = kernel.library()
needs_kernel = pytest.mark.skipif(lib is None, reason="the kernel is not built (TELEOP_KERNEL)")


def _plans(rng: np.random.Generator, arm):
    """Plans as the predictor, the replay and the plant make them: many short held segments,
    a few long ones split into substeps, single plant steps; inputs around gravity holding."""
    q0 = 0.5 * (arm.lower_limit_rad + arm.upper_limit_rad)
    g = arm.gravity(q0)
    for _ in range(20):
        k = int(rng.integers(1, 120))
        yield [(g + rng.normal(0.0, 5.0, 7), float(rng.uniform(1e-4, 0.01)),
                int(rng.integers(1, 4))) for _ in range(k)]  # fmt: skip
    yield [(g, 0.001, 1)]
    yield [(g * 0.0, 0.01, 90)]


def test_the_kernel_is_built_wherever_it_can_be():
    can = (
        shutil.which("c++") is not None
        and (kernel._prefix() / "include/eigen3/Eigen/Core").is_file()
    )
    if can and kernel.mode() != "numpy":
        assert lib is not None, "not built: python -m teleop.control.kernel build"


@needs_kernel
def test_a_kernel_whose_numbers_differ_is_not_used(arm, monkeypatch, capsys):
    """A workspace runs a few steps both ways as it is made; a kernel one ulp off is dropped
    with one line on stderr (once per process), and TELEOP_KERNEL=required refuses it."""
    run = kernel.Rk4Kernel.run

    def off_by_an_ulp(self, plan):
        run(self, plan)
        self._rows[0, 0] = np.nextafter(self._rows[0, 0], np.inf)

    monkeypatch.setattr(kernel.Rk4Kernel, "run", off_by_an_ulp)
    monkeypatch.setattr(kernel, "_told", [])
    assert Rk4Workspace(arm).kernel is None and Rk4Workspace(arm).kernel is None
    err = capsys.readouterr().err
    assert err.count("gives other numbers than Pinocchio's own aba") == 1 and err.count("\n") == 1
    monkeypatch.setenv("TELEOP_KERNEL", "required")
    with pytest.raises(kernel.KernelError, match="TELEOP_KERNEL=required"):
        Rk4Workspace(arm)
    monkeypatch.undo()
    ws = Rk4Workspace(arm)
    assert ws.kernel is not None and not ws.rows.any()  # the check leaves the rows zeroed


@needs_kernel
def test_the_kernel_is_the_numpy_loop_bit_for_bit(arm):
    rng = np.random.default_rng(3)
    compiled, numpy_loop = Rk4Workspace(arm), Rk4Workspace(arm)
    assert compiled.kernel is not None
    q0 = 0.5 * (arm.lower_limit_rad + arm.upper_limit_rad)
    for plan in _plans(rng, arm):
        x = np.r_[q0 + rng.normal(0.0, 0.3, 7), rng.normal(0.0, 0.5, 7)]
        compiled.load(x)
        numpy_loop.load(x)
        compiled.run(plan)
        numpy_loop.run_numpy(plan)
        # every stage of the last step too: the plant checks their joint limits
        np.testing.assert_array_equal(compiled.rows, numpy_loop.rows)
        assert np.isfinite(compiled.rows).all()


@needs_kernel
def test_the_exact_replay_is_the_numpy_one_bit_for_bit(arm):
    """Random windows of held segments, with and without a jump at the start, some segments
    longer than a step: the augmented state [X, ∂X/∂D̂] at the end, every bit."""
    from teleop.control import sensitivity
    from teleop.control.history import Segment

    rng = np.random.default_rng(11)
    kern = Rk4Workspace(arm).kernel
    q0 = 0.5 * (arm.lower_limit_rad + arm.upper_limit_rad)
    g = arm.gravity(q0)
    for trial in range(40):
        t, segments = 0.0, []
        for _ in range(int(rng.integers(1, 30))):
            length = float(rng.uniform(1e-4, 0.025))
            segments.append(Segment(t, t + length, g + rng.normal(0.0, 8.0, 7)))
            t += length
        start_jump = rng.normal(0.0, 5.0, 7) if trial % 2 else None
        plan = sensitivity.exact_plan(segments, 0.01, start_jump)
        xs = np.r_[q0 + rng.normal(0.0, 0.3, 7), rng.normal(0.0, 0.5, 7), np.zeros(14)]
        got, want = kern.exact(xs, plan), sensitivity.run_numpy(arm, xs, plan)
        np.testing.assert_array_equal(got, want)
        assert np.isfinite(got).all()
        jumps = len(segments) > 1 or start_jump is not None
        assert (np.abs(got[21:]).max() > 0) == jumps  # S starts at 0 and moves by the jumps


@needs_kernel
def test_the_plants_limit_checked_step_is_the_numpy_one(arm):
    """Inside, on and beyond the limits (and NaN): the same verdict and the same stages."""
    rng = np.random.default_rng(5)
    compiled, numpy_loop = Rk4Workspace(arm), Rk4Workspace(arm)
    numpy_loop.kernel = None
    lo, hi = arm.lower_limit_rad, arm.upper_limit_rad
    verdicts = set()
    for i in range(300):
        q = rng.uniform(lo - 0.05, hi + 0.05) if i % 3 else rng.uniform(lo, hi)
        if i % 50 == 7:
            q = hi.copy()  # on the limit: inside (closed)
        if i == 11:
            q[2] = np.nan
        x = np.r_[q, rng.normal(0.0, 3.0, 7)]
        u = arm.gravity(np.clip(q, lo, hi)) + rng.normal(0.0, 20.0, 7)
        h = float(rng.choice([1e-3, 4e-4]))
        compiled.load(x)
        numpy_loop.load(x)
        verdict = compiled.plant_step(u, h)
        assert verdict == numpy_loop.plant_step(u, h)
        np.testing.assert_array_equal(compiled.rows, numpy_loop.rows)
        verdicts.add(verdict)
    assert verdicts == {True, False}


@needs_kernel
def test_a_plan_longer_than_the_buffers_grows_them(arm):
    ws, ref = Rk4Workspace(arm), Rk4Workspace(arm)
    plan = [(arm.gravity(np.zeros(7)) * (1 + 1e-3 * i), 1e-3, 1) for i in range(1000)]
    ws.load(np.zeros(14))
    ref.load(np.zeros(14))
    ws.run(plan)
    ref.run_numpy(plan)
    np.testing.assert_array_equal(ws.rows, ref.rows)


def test_numpy_mode_never_loads_the_kernel():
    code = ("from teleop.control import kernel; from teleop.robot import load_arm; "
            "from teleop.control.integrate import Rk4Workspace; "
            "print(kernel.library(), Rk4Workspace(load_arm()).kernel)")  # fmt: skip
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         env={**os.environ, "TELEOP_KERNEL": "numpy"})  # fmt: skip
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["None", "None"]


def test_a_bad_mode_is_refused():
    with pytest.raises(kernel.KernelError, match="TELEOP_KERNEL"):
        kernel.mode({"TELEOP_KERNEL": "fast"})
    assert kernel.mode({}) == "auto"


def test_the_library_name_changes_with_the_source(tmp_path, monkeypatch):
    """An edited source gets a new library name, so a stale build is never loaded."""
    before = kernel.library_path().name
    edited = tmp_path / kernel.SOURCE.name
    edited.write_bytes(kernel.SOURCE.read_bytes() + b"\n// edited\n")
    monkeypatch.setattr(kernel, "SOURCE", edited)
    assert kernel.library_path().name != before


def test_a_broken_library_is_one_clear_error(tmp_path, monkeypatch):
    source = tmp_path / kernel.SOURCE.name
    source.write_bytes(kernel.SOURCE.read_bytes())
    monkeypatch.setattr(kernel, "SOURCE", source)
    monkeypatch.setenv("TELEOP_KERNEL", "auto")
    kernel.library_path().write_bytes(b"not an ELF file")
    kernel.library.cache_clear()
    try:
        with pytest.raises(kernel.KernelError, match="does not load.*TELEOP_KERNEL=numpy"):
            kernel.library()
    finally:
        kernel.library.cache_clear()


def test_a_failed_build_is_one_line_and_exit_1(tmp_path, monkeypatch, capsys):
    """The compiler's first error line, nothing left behind (a stand-in compiler that fails as
    g++ does, so the test does not spend a real compile)."""
    source = tmp_path / kernel.SOURCE.name
    source.write_bytes(kernel.SOURCE.read_bytes())
    monkeypatch.setattr(kernel, "SOURCE", source)
    cxx = tmp_path / "c++"
    cxx.write_text(
        "#!/bin/sh\necho 'In file included from x.hpp:1,' >&2\n"
        "echo 'rk4_kernel.cpp:9:1: error: boom' >&2\necho '1 error' >&2\nexit 1\n"
    )
    cxx.chmod(0o755)
    monkeypatch.setenv("CXX", str(cxx))
    assert kernel.main(["build"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["teleop: RK4 kernel not built, the NumPy loop will run: c++ failed: "
                   "rk4_kernel.cpp:9:1: error: boom"]  # fmt: skip
    assert list(tmp_path.glob("*.so")) == [] and list(tmp_path.glob("tmp*")) == []
    assert kernel.main(["frobnicate"]) == 2
