"""The compiled RK4 stage loop (``rk4_kernel.cpp``): how it is built, found and loaded.

:class:`teleop.control.integrate.Rk4Workspace` runs its RK4 steps either in NumPy or, when the
library has been built, in this kernel: the same operations in the same order around
Pinocchio's own ``aba``, compiled in the kernel from Pinocchio's templates for the arm's one
joint type (revolute-Z), so both give the same result bit for bit (``tests/test_kernel.py``).
It removes the ~1.5 µs of Python calls per stage and the library's per-joint dispatch. That
the numbers agree depends on this installation too (its compiler, and the Pinocchio build's
Eigen and instruction set): each workspace checks a few steps both ways as it is made, and
a kernel that disagrees is not used (:func:`disagrees`).

Building needs a C++17 compiler (``$CXX``, else ``c++``) and the Eigen headers
(``cmeel-eigen``, the ``kernel`` extra); Pinocchio's headers and library come with ``pin``. The
Makefile's install step runs ``python -m teleop.control.kernel build``; when it cannot build, it
says why in one line and the NumPy loop is used. The library is written next to this module,
named by a hash of its source, the Pinocchio version and the flags, so a stale build is never
loaded.

``$TELEOP_KERNEL`` chooses: ``auto`` (default: the kernel if built), ``numpy`` (never the
kernel), ``required`` (an error if it is not built: for a benchmark that must not measure the
NumPy loop by mistake).
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import shutil
import subprocess
import sys
import tempfile
from collections.abc import Mapping
from functools import cache
from pathlib import Path

import numpy as np

from teleop.errors import TeleopError

SOURCE = Path(__file__).with_name("rk4_kernel.cpp")
VERSION = 3  # teleop_rk4_version() of the source; a library that says otherwise is refused
FLAGS = ("-O3", "-std=c++17", "-fPIC", "-shared", "-ffp-contract=off", "-DNDEBUG",
         "-DPINOCCHIO_ENABLE_TEMPLATE_INSTANTIATION", "-DBOOST_MPL_LIMIT_LIST_SIZE=30",
         "-DBOOST_MPL_LIMIT_VECTOR_SIZE=30", "-DBOOST_MPL_CFG_NO_PREPROCESSED_HEADERS",
         "-DBOOST_FUSION_INVOKE_MAX_ARITY=12")  # fmt: skip
"""-ffp-contract=off: no fused multiply-add, as NumPy's separate multiply and add; no flag that
lets the compiler reorder or approximate floating-point operations. The defines are those
Pinocchio's CMake package gives its users (the template-instantiation one takes the library's
instances for its default joint collection; the kernel's revolute-Z model instantiates its own
from the same templates, rk4_kernel.cpp). -O3: the revolute-Z instances' loops optimized, the
same operations in the same order."""

MODES = ("auto", "numpy", "required")


class KernelError(TeleopError):
    """The kernel was required but is not built, or does not load."""


def _prefix() -> Path:
    """The cmeel prefix that holds Pinocchio's headers and libraries."""
    import pinocchio

    for parent in Path(pinocchio.__file__).resolve().parents:
        if parent.name == "cmeel.prefix":
            return parent
    raise KernelError(f"no cmeel.prefix above {pinocchio.__file__}")


def _key() -> str:
    import pinocchio

    text = SOURCE.read_bytes() + pinocchio.__version__.encode() + " ".join(FLAGS).encode()
    return hashlib.sha256(text).hexdigest()[:16]


def library_path() -> Path:
    """Where the library for this source, Pinocchio and flags is (or would be) built."""
    return SOURCE.with_name(f"_rk4_kernel-{_key()}.so")


def build(force: bool = False) -> Path:
    """Compile the kernel next to this module (atomically), unless it is built already (or
    ``force``); returns the library's path.

    Raises:
        KernelError: no compiler, no Eigen headers, the folder is not writable, or the
            compiler failed (its first error line).
    """
    out = library_path()
    if out.is_file() and not force:
        return out
    cxx = os.environ.get("CXX") or shutil.which("c++") or shutil.which("g++")
    if not cxx:
        raise KernelError("no C++ compiler ($CXX, c++ or g++) on PATH")
    prefix = _prefix()
    include = prefix / "include"
    eigen = include / "eigen3"
    if not (eigen / "Eigen" / "Core").is_file():
        raise KernelError(f"no Eigen headers in {eigen} (pip install cmeel-eigen)")
    lib = prefix / "lib"
    try:
        with tempfile.TemporaryDirectory(dir=out.parent) as tmp:
            part = Path(tmp) / out.name
            cmd = [cxx, *FLAGS, f"-I{include}", f"-I{eigen}", str(SOURCE), "-o", str(part),
                   f"-L{lib}", "-lpinocchio_default", f"-Wl,-rpath,{lib}"]  # fmt: skip
            done = subprocess.run(cmd, capture_output=True, text=True)
            if done.returncode != 0:
                lines = done.stderr.strip().splitlines() or ["(no output)"]
                first = next((line for line in lines if "error" in line), lines[-1])
                raise KernelError(f"{Path(cxx).name} failed: {first}")
            os.replace(part, out)
        for stale in out.parent.glob("_rk4_kernel-*.so"):  # builds of older sources
            if stale != out:
                stale.unlink(missing_ok=True)
    except OSError as exc:
        raise KernelError(f"cannot write the library in {out.parent}: {exc.strerror}") from None
    return out


def mode(env: Mapping[str, str] = os.environ) -> str:
    """``$TELEOP_KERNEL``, checked."""
    value = env.get("TELEOP_KERNEL", "auto")
    if value not in MODES:
        raise KernelError(f"TELEOP_KERNEL={value!r}: must be one of {', '.join(MODES)}")
    return value


@cache
def library() -> ctypes.CDLL | None:
    """The loaded kernel, or None (not built, or ``$TELEOP_KERNEL`` is ``numpy``).

    Raises:
        KernelError: ``$TELEOP_KERNEL`` is ``required`` and the kernel is not there, or a
            library is there but does not load or is of another version.
    """
    chosen = mode()
    if chosen == "numpy":
        return None
    if not SOURCE.is_file():  # an install without the source: nothing can have been built
        if chosen == "required":
            raise KernelError(f"TELEOP_KERNEL=required but {SOURCE} is not installed")
        return None
    path = library_path()
    if not path.is_file():
        if chosen == "required":
            raise KernelError(f"TELEOP_KERNEL=required but {path.name} is not built "
                              "(python -m teleop.control.kernel build)")  # fmt: skip
        return None
    try:
        lib = ctypes.CDLL(str(path))
    except OSError as exc:
        raise KernelError(f"{path} does not load ({exc}); delete it to rebuild, or set "
                          "TELEOP_KERNEL=numpy") from None  # fmt: skip
    if lib.teleop_rk4_version() != VERSION:
        raise KernelError(f"{path.name} is version {lib.teleop_rk4_version()}, want {VERSION}")
    p, i64 = ctypes.c_void_p, ctypes.c_int64
    lib.teleop_rk4_new.restype = p
    lib.teleop_rk4_new.argtypes = [ctypes.c_int, p, p, p, p, p, p]
    lib.teleop_rk4_free.argtypes = [p]
    lib.teleop_rk4_free.restype = None
    lib.teleop_rk4_run.argtypes = [p, p, p, p, p, i64]
    lib.teleop_rk4_run.restype = None
    lib.teleop_rk4_plant_step.argtypes = [p, p, p, ctypes.c_double, p, p]
    lib.teleop_rk4_plant_step.restype = ctypes.c_int
    lib.teleop_rk4_exact.argtypes = [p, p, p, p, p, p, p, i64]
    lib.teleop_rk4_exact.restype = None
    return lib


_PLAN_START = 256  # segments the plan holds before it grows (a 0.9-s prediction needs ~90)


def _ptr(a: np.ndarray) -> int:
    return a.ctypes.data


_told: list[bool] = []  # whether disagrees() has said so in this process


def disagrees() -> None:
    """A workspace found the kernel's numbers different from NumPy's: say so on stderr, once per
    process, and let the NumPy loop run.

    Raises:
        KernelError: ``$TELEOP_KERNEL`` is ``required``.
    """
    line = (f"{library_path().name} gives other numbers than Pinocchio's own aba on this "
            "installation")  # fmt: skip
    if mode() == "required":
        raise KernelError(f"TELEOP_KERNEL=required but {line}")
    if not _told:
        _told.append(True)
        print(f"teleop: {line}; the NumPy loop runs (the same results, slower)", file=sys.stderr)


class Rk4Kernel:
    """The kernel's model of one arm, bound to a workspace's stage array.

    The model is a revolute-Z chain rebuilt from the Pinocchio model's own numbers (placements,
    inertias, gravity, armature); the arrays it works on are the caller's ``rows`` and limits
    and its own plan buffers, their addresses taken once.

    Args:
        lib: The loaded library (:func:`library`).
        model: The arm's Pinocchio model.
        damping: Viscous damping d, (7,), in [N·m·s/rad].
        rows: The workspace's (4, 21) C-contiguous float64 stage array, updated in place.
        lower, upper: Joint position limits, (7,), in [rad].

    Raises:
        KernelError: the model is not a chain of 7 revolute-Z joints.
    """

    def __init__(self, lib: ctypes.CDLL, model, damping: np.ndarray, rows: np.ndarray,
                 lower: np.ndarray, upper: np.ndarray) -> None:  # fmt: skip
        names = [j.shortname() for j in model.joints[1:]]
        if model.njoints != 8 or any(n != "JointModelRZ" for n in names):
            raise KernelError(f"the kernel takes 7 revolute-Z joints, not {names}")
        if rows.shape != (4, 21) or rows.dtype != np.float64 or not rows.flags.c_contiguous:
            raise KernelError("rows must be a C-contiguous (4, 21) float64 array")
        parents = np.array(model.parents, dtype=np.int32)
        placements = np.array(
            [np.r_[m.rotation.ravel(), m.translation] for m in model.jointPlacements[1:]]
        )
        inertias = np.array([np.r_[y.mass, y.lever, y.inertia.ravel()] for y in model.inertias[1:]])
        gravity = np.array(model.gravity.linear, dtype=float)
        armature = np.array(model.armature, dtype=float)
        d = np.array(damping, dtype=float)
        self._lib = lib
        self._handle = lib.teleop_rk4_new(
            model.njoints, _ptr(parents), _ptr(placements), _ptr(inertias), _ptr(gravity),
            _ptr(armature), _ptr(d),
        )  # fmt: skip
        if not self._handle:
            raise KernelError("the kernel refused the model")
        self._rows = rows  # kept alive: the kernel writes to it through its address
        self._limits = np.array([lower, upper], dtype=float)
        self._u = np.empty(7)
        self._run_fn, self._step_fn = lib.teleop_rk4_run, lib.teleop_rk4_plant_step
        self._exact_fn = lib.teleop_rk4_exact
        self._rows_p, self._u_p = _ptr(rows), _ptr(self._u)
        self._lower_p, self._upper_p = _ptr(self._limits[0]), _ptr(self._limits[1])
        self._size = 0
        self._grow(_PLAN_START)

    def _grow(self, size: int) -> None:
        self._plan_u = np.empty((size, 7))
        self._plan_h = np.empty(size)
        self._plan_n = np.empty(size, dtype=np.int64)
        self._plan_p = (_ptr(self._plan_u), _ptr(self._plan_h), _ptr(self._plan_n))
        self._plan_du = np.empty((size, 7))
        self._plan_jump = np.empty(size, dtype=np.int64)
        self._size = size

    def _reserve(self, plan):
        """``plan`` as a sequence, the plan buffers grown to hold it (their contents are not
        kept)."""
        plan = plan if isinstance(plan, list | tuple) else list(plan)
        self._reserve_rows(len(plan))
        return plan

    def _reserve_rows(self, m: int) -> None:
        """The plan buffers grown to hold ``m`` rows (their contents are not kept)."""
        size = self._size
        while size < m:
            size *= 2
        if size != self._size:
            self._grow(size)

    def run(self, plan) -> None:
        """For each (u, h, n) of ``plan`` in turn, n steps of h under u, on the rows."""
        plan = self._reserve(plan)
        us, hs, ns = self._plan_u, self._plan_h, self._plan_n
        for k, (u, h, n) in enumerate(plan):
            us[k] = u
            hs[k] = h
            ns[k] = n
        self._run_fn(self._handle, self._rows_p, *self._plan_p, len(plan))

    def run_arrays(self, us: np.ndarray, hs: np.ndarray, ns: np.ndarray) -> None:
        """:meth:`run` for a plan given as arrays: ``us`` (m, 7), ``hs`` (m,), ``ns`` (m,)."""
        m = len(hs)
        self._reserve_rows(m)
        self._plan_u[:m] = us
        self._plan_h[:m] = hs
        self._plan_n[:m] = ns
        self._run_fn(self._handle, self._rows_p, *self._plan_p, m)

    def exact(self, xs: np.ndarray, plan) -> np.ndarray:
        """The exact replay (:mod:`teleop.control.sensitivity`): for each (u, ΔU or None, h, n)
        of ``plan``, the sensitivity's jump under ΔU if given, then n steps of h of the
        augmented ODE under u, from ``xs`` (28,); returns the end state (a new array)."""
        out = np.array(xs, dtype=float)
        if out.shape != (28,):
            raise ValueError(f"xs has shape {out.shape}, want (28,)")
        plan = self._reserve(plan)
        us, dus, jumps, hs, ns = (self._plan_u, self._plan_du, self._plan_jump, self._plan_h,
                                  self._plan_n)  # fmt: skip
        for k, (u, du, h, n) in enumerate(plan):
            us[k] = u
            jumps[k] = du is not None
            if du is not None:
                dus[k] = du
            hs[k] = h
            ns[k] = n
        self._exact_fn(self._handle, _ptr(out), _ptr(us), _ptr(dus), _ptr(jumps), _ptr(hs),
                       _ptr(ns), len(plan))  # fmt: skip
        return out

    def plant_step(self, u: np.ndarray, h: float) -> bool:
        """One step of ``h`` under ``u`` if the state and then the step's stages 2-4 lie within
        the limits; False as soon as one does not."""
        self._u[:] = u
        step = self._step_fn(self._handle, self._rows_p, self._u_p, h, self._lower_p,
                             self._upper_p)  # fmt: skip
        return step == 1

    def __del__(self) -> None:
        handle, self._handle = getattr(self, "_handle", None), None
        if handle:
            self._lib.teleop_rk4_free(handle)


def main(argv: list[str] | None = None) -> int:
    """``python -m teleop.control.kernel build|where``: build the kernel, or say where it is."""
    args = sys.argv[1:] if argv is None else argv
    if args not in (["build"], ["where"]):
        print("usage: python -m teleop.control.kernel build|where", file=sys.stderr)
        return 2
    try:
        if args == ["where"]:
            path = library_path()
            print(f"{path} ({'built' if path.is_file() else 'not built'})")
            return 0
        print(f"teleop: RK4 kernel built: {build()}")
    except KernelError as exc:
        print(f"teleop: RK4 kernel not built, the NumPy loop will run: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
