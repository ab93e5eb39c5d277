"""What a controller is: the interface the operator loop ticks, and the loader of a user's class.

The operator loop (:class:`teleop.loop.operator.OperatorNode`) builds one controller when the
first measured state arrives and ticks it once per command period. Any class with this shape
can stand in for the paper's :class:`~teleop.control.controller.DelayAdaptiveController`
(docs/controllers.md)::

    class MyController:
        adapts = True     # optional: what metrics.json reports as "adaptive" (else null)
        predicts = True   # optional: what metrics.json reports as "predictor" (else null)

        def __init__(self, arm, trajectory, config, initial_u): ...
        def compute(self, t_s, x) -> ControlOutput: ...
        def commit(self, sent_at_s, tau_sent) -> None: ...

and is chosen with ``--controller MODULE:CLASS``, where MODULE is a dotted importable module
(``mypkg.ctrl``) or the path of a ``.py`` file (``docs/examples/smith_predictor.py``). The spec
is resolved (imported and checked) when the config is validated, so a wrong one fails at once
with one :class:`~teleop.errors.ConfigError` line.

Each ``.py`` file is executed once per process (a module cache keyed by its absolute path);
a dotted module is imported the usual way (``sys.modules``).
"""

from __future__ import annotations

import hashlib
import importlib
import importlib.util
import inspect
import sys
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType
from typing import TYPE_CHECKING, Protocol

import numpy as np

from teleop.errors import ConfigError, TeleopError
from teleop.robot.arm import NQ

if TYPE_CHECKING:
    from teleop.control.controller import ControllerConfig
    from teleop.robot.arm import ArmModel
    from teleop.trajectory import JointTrajectory


@dataclass(frozen=True)
class ControlOutput:
    """One tick's result.

    Attributes:
        tau_cmd: The torque before saturation, (7,), in [N·m] (may be non-finite: the loop
            records it as it is and sends ``tau_sent``).
        tau_sent: The command sent: ``tau_cmd`` clamped to the effort limits, (7,), finite, in
            [N·m].
        delay_estimate_s: D̂ used for this tick's prediction, finite, >= 0, in [s] (0 for a
            controller that does not predict).
        prediction_error: |X_P(1, t, D̂) − X(t)| of the replay, finite, >= 0 (0 when not
            adapting).
        x_pred: The predicted state X(t + D̂), (14,) (the measured X(t) without prediction).
    """

    tau_cmd: np.ndarray
    tau_sent: np.ndarray
    delay_estimate_s: float
    prediction_error: float
    x_pred: np.ndarray


class Controller(Protocol):
    """The operator-side controller as the loop sees it. No I/O and no clock: time is an argument.

    A class is built at the first measured state, and again at each re-entry after a re-arm
    (:mod:`teleop.loop.operator`: then ``trajectory`` is a
    :class:`~teleop.control.reentry.ReentryReference`, which offers ``derivative``, ``sample``
    and ``duration_s`` only, ``config.initial_estimate_s`` the frozen D̂ and ``initial_u`` the
    gravity-holding torque at the held pose), as ``cls(arm, trajectory, config, initial_u)``:

    - ``arm``: the :class:`~teleop.robot.arm.ArmModel` (the plant's own model: exact);
    - ``trajectory``: the reference :class:`~teleop.trajectory.JointTrajectory`, its lead-in
      already ``config.initial_estimate_s`` (in realtime with a move to its start prepended);
    - ``config``: the :class:`~teleop.control.controller.ControllerConfig` of the run (rate,
      gains k1 and k2, D̂0, estimator settings); ``config.mode`` is this class's spec;
    - ``initial_u``: the input the plant holds before the first command arrives (the
      gravity-holding torque at the first pose), (7,), in [N·m].

    Optional class attributes ``adapts`` and ``predicts`` (bool) say what the class does, for
    ``metrics.json``'s ``adaptive`` and ``predictor`` keys; without them those keys are null.

    Attributes:
        delay_estimate_s: The current delay estimate D̂, in [s].
    """

    delay_estimate_s: float

    def __init__(
        self,
        arm: ArmModel,
        trajectory: JointTrajectory,
        config: ControllerConfig,
        initial_u: np.ndarray,
    ) -> None: ...

    def compute(self, t_s: float, x: np.ndarray) -> ControlOutput:
        """The command for tick time ``t_s`` from the measured state ``x`` = [q, q̇] (14,).

        Tick times increase strictly. The command does not count as sent until :meth:`commit`.
        """
        ...

    def commit(self, sent_at_s: float, tau_sent: np.ndarray) -> None:
        """``tau_sent`` left for the plant at ``sent_at_s`` (>= the tick's time).

        In lockstep (and ``teleop experiment``) that is the tick time; in realtime it is the
        instant it was actually sent, after the compute time.
        """
        ...


@dataclass(frozen=True)
class ControllerSpec:
    """A user's controller class, named ``MODULE:CLASS`` (the ``--controller`` text as given).

    Only the text is held (so a config holding it pickles and compares by text); the class is
    resolved by :meth:`load`. ``str(spec)`` is the text, which is its flag text.

    Attributes:
        text: ``MODULE:CLASS``; MODULE a dotted module name or the path of a ``.py`` file
            (relative paths are relative to the working directory), CLASS a (dotted) attribute.
    """

    text: str

    def __post_init__(self) -> None:
        if not isinstance(self.text, str):
            raise ConfigError("mode", self.text, "a controller spec is text: MODULE:CLASS")

    def __str__(self) -> str:
        return self.text

    def load(self) -> type[Controller]:
        """The class it names, imported and checked (see :func:`load_controller`)."""
        return load_controller(self.text)


def split_spec(text: str) -> tuple[str, str]:
    """``MODULE:CLASS`` → (MODULE, CLASS), split at the last colon.

    Raises:
        ConfigError: no colon, or an empty part.
    """
    module, colon, name = text.rpartition(":")
    if not colon:
        raise ConfigError("mode", text, BAD_CHOICE)
    if not module or not name:
        raise ConfigError("mode", text, "MODULE:CLASS needs both a module and a class name")
    return module, name


#: The requirement of a ``--controller`` value that is neither a built-in mode nor a spec.
BAD_CHOICE = "invalid choice: choose adaptive, fixed, none or MODULE:CLASS"


def is_path(module: str) -> bool:
    """Whether MODULE names a file (ends in ``.py`` or holds a path separator)."""
    return module.endswith(".py") or "/" in module or "\\" in module


_FILE_MODULES: dict[Path, ModuleType] = {}


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


def _import_file(text: str, module: str) -> ModuleType:
    path = Path(module).expanduser()
    if path.suffix != ".py":
        raise ConfigError("mode", text, f"{module} is not a .py file")
    if not path.is_file():
        raise ConfigError("mode", text, f"no such file: {module}")
    path = path.resolve()
    if path in _FILE_MODULES:
        return _FILE_MODULES[path]
    digest = hashlib.sha1(str(path).encode()).hexdigest()[:10]
    name = f"teleop_controller_{path.stem}_{digest}"
    spec = importlib.util.spec_from_file_location(name, path)
    if spec is None or spec.loader is None:
        raise ConfigError("mode", text, f"{module} cannot be imported as a module")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod  # so that classes, dataclasses and pickle inside it resolve
    try:
        spec.loader.exec_module(mod)
    except Exception as exc:
        del sys.modules[name]
        raise ConfigError("mode", text, f"importing {module} failed: {_one_line(exc)}") from None
    _FILE_MODULES[path] = mod
    return mod


def _import_dotted(text: str, module: str) -> ModuleType:
    if not all(part.isidentifier() for part in module.split(".")):
        raise ConfigError("mode", text, f"{module!r} is neither a dotted module nor a .py path")
    try:
        return importlib.import_module(module)
    except ModuleNotFoundError as exc:
        if exc.name is not None and (module == exc.name or module.startswith(exc.name + ".")):
            raise ConfigError(
                "mode", text, f"no module named {exc.name!r} (install it or add its folder to "
                "PYTHONPATH; or give the path of a .py file)",
            ) from None  # fmt: skip
        raise ConfigError("mode", text, f"importing {module} failed: {_one_line(exc)}") from None
    except Exception as exc:
        raise ConfigError("mode", text, f"importing {module} failed: {_one_line(exc)}") from None


#: The methods a controller class must have.
REQUIRED_METHODS = ("compute", "commit")
#: The optional class attributes (bool) that metrics.json reports.
FLAG_ATTRIBUTES = ("adapts", "predicts")


def check_controller_class(cls: object, text: str) -> type[Controller]:
    """``cls`` if it has the shape of :class:`Controller`.

    Checks it is a class, has callable ``compute`` and ``commit``, that its constructor takes
    ``(arm, trajectory, config, initial_u)`` and that ``adapts`` / ``predicts``, if present,
    are bools.

    Raises:
        ConfigError: naming ``text`` and what is wrong.
    """
    if not inspect.isclass(cls):
        raise ConfigError("mode", text, f"is not a class (it is a {type(cls).__name__})")
    missing = [m for m in REQUIRED_METHODS if not callable(getattr(cls, m, None))]
    if missing:
        raise ConfigError(
            "mode", text, f"class {cls.__name__} has no {' or '.join(missing)} method; see "
            "teleop.control.interface.Controller",
        )  # fmt: skip
    try:
        inspect.signature(cls).bind(None, None, None, None)
    except TypeError:
        raise ConfigError(
            "mode", text, f"{cls.__name__}() must take (arm, trajectory, config, initial_u)"
        ) from None
    except ValueError:  # no signature to inspect (a C type): let the call tell
        pass
    for attr in FLAG_ATTRIBUTES:
        value = getattr(cls, attr, None)
        if value is not None and not isinstance(value, bool):
            raise ConfigError("mode", text, f"{cls.__name__}.{attr} must be True, False or unset")
    return cls  # type: ignore[return-value]


def load_controller(text: str) -> type[Controller]:
    """The controller class named by ``MODULE:CLASS``, imported and checked.

    MODULE is the path of a ``.py`` file (it ends in ``.py`` or holds a ``/``) or a dotted
    module importable from ``sys.path``; CLASS may be dotted (``Outer.Inner``).

    Raises:
        ConfigError: one line (field ``mode``, the text as value) for every failure: no colon,
            no such module or file, an exception while importing it, no such attribute, not a
            class, or not the shape of :class:`Controller`.
    """
    module, name = split_spec(text)
    mod = _import_file(text, module) if is_path(module) else _import_dotted(text, module)
    obj: object = mod
    for part in name.split("."):
        if not hasattr(obj, part):
            raise ConfigError("mode", text, f"{module} has no attribute {name!r}")
        obj = getattr(obj, part)
    return check_controller_class(obj, text)


def class_flag(cls: type, attr: str) -> bool | None:
    """The optional ``adapts`` / ``predicts`` class attribute: True, False or None (unset)."""
    value = getattr(cls, attr, None)
    return None if value is None else bool(value)


class ControllerOutputError(TeleopError):
    """A controller's :meth:`Controller.compute` returned something the loop cannot send."""


def check_output(out: object, name: str) -> ControlOutput:
    """``out`` if it is a :class:`ControlOutput` the loop can send and record.

    Raises:
        ControllerOutputError: naming the controller ``name`` and the field at fault.
    """
    if not isinstance(out, ControlOutput):
        raise ControllerOutputError(
            f"controller {name}: compute() returned {type(out).__name__}, not a ControlOutput"
        )
    for field in ("tau_cmd", "tau_sent"):
        v = getattr(out, field)
        if not (isinstance(v, np.ndarray) and v.shape == (NQ,)):
            shape = getattr(v, "shape", type(v).__name__)
            raise ControllerOutputError(
                f"controller {name}: {field} must be an array of shape ({NQ},), got {shape}"
            )
    if not np.all(np.isfinite(out.tau_sent)):
        raise ControllerOutputError(f"controller {name}: tau_sent is not finite")
    for field in ("delay_estimate_s", "prediction_error"):
        v = getattr(out, field)
        try:
            ok = bool(np.isfinite(v) and v >= 0)
        except TypeError:
            ok = False
        if not ok:
            raise ControllerOutputError(f"controller {name}: {field}={v!r} must be finite, >= 0")
    return out


__all__ = [
    "ControlOutput",
    "Controller",
    "ControllerOutputError",
    "ControllerSpec",
    "check_controller_class",
    "check_output",
    "class_flag",
    "load_controller",
]
