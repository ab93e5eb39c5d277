"""The operator-side delay-adaptive predictor controller: (18), (20), (33)-(34), (92).

Each tick at time t, given the measured X(t):

1. estimator (when adapting): replay the last β seconds from the measured X(t − β) under
   U(s − D̂) and take one step of the normalized, projected gradient law (33)-(34);
2. predictor: X(t + D̂) from X(t) and the held inputs sent during [t − D̂, t), eq. (18);
   (with t the state's measurement instant, which can precede the tick: below)
3. control law (20): U(t) = κ(Z(t + D̂), X_R(t + D̂)), with κ the feedback linearization (92);
4. the command, saturated at the effort limits as the actuator will saturate it, enters the
   held-input history.

The class owns the controller's state (the history of sent commands and of measured states,
and D̂); the math lives in the pure functions it calls. No I/O, no clock: time is an argument.

Measurement instants. The paper measures X(t) at t. Over a network the state a tick holds was
measured some time before, and that time varies (a jittery state path, a stalled link or
plant). Taken as measured at the tick, a held-up state makes the arm look as if it had not
answered its commands yet: the replay's step pushes D̂ up, and repeated, D̂ runs to its bound.
So the loop says when each state was measured (``compute(..., measured_at_s=t_m)``, t_m ≤ t, on
the tick clock: :mod:`teleop.loop.operator` derives it from the plant's stamp). The state enters
the state history at t_m, the replay ends there, and the prediction runs from t_m to t + D̂ (the
inputs U(s − D̂) over [t_m, t + D̂]). A state measured no later than the last one (a tick with
no new state) takes no step: its replay would repeat the last one. D̂ then estimates the delay
that is not measured: the command path's and the loop's constant part (the delay of the
freshest states). t_m = t (the default) is the paper's law, bit for bit (docs/numerics.md).

When a state comes fresher than any before (the loop's constant part shrank by δ: a state delay
that fell, or the first moments of a jittery one), the loop says so
(:meth:`DelayAdaptiveController.fresher_states`): every stored measurement was δ earlier than it
was placed, and the delay left to D̂ is δ shorter, so both move by δ at once: a falling state
delay is measured, as a growing one is.

``--controller`` chooses it (adaptive, fixed, none) or a user's class (``MODULE:CLASS``, see
:mod:`teleop.control.interface`); :func:`controller_class` is the class a config runs.
"""

from __future__ import annotations

import enum
from bisect import bisect_left
from dataclasses import dataclass, field

import numpy as np

from teleop.clock import DEFAULT_RATE_HZ, TIME_TOL_S
from teleop.control.estimator import (
    EstimatorConfig,
    normalized_gradient_step,
    project_update,
    replay_with_sensitivity,
)
from teleop.control.feedback_linearization import kappa
from teleop.control.history import HeldInputHistory
from teleop.control.interface import (
    BAD_CHOICE,
    Controller,
    ControllerSpec,
    ControlOutput,
    class_flag,
    load_controller,
)
from teleop.control.predictor import predict
from teleop.errors import ConfigError
from teleop.robot.arm import NQ, ArmModel
from teleop.settings.flags import flag
from teleop.trajectory import JointTrajectory

MAX_MEASUREMENT_LAG_S = 2.0
"""The longest a state may have been measured before its tick, in [s] (``measured_at_s``): the
input and state histories reach this much further back, for the prediction and the replay from
a state that old."""


class ControllerMode(enum.StrEnum):
    """What the operator-side controller does with the delay."""

    ADAPTIVE = "adaptive"
    """Predict D̂ ahead and adapt D̂ by (33): the paper's controller."""
    FIXED = "fixed"
    """Predict D̂0 ahead; D̂ never changes (the paper's non-adaptive baseline, Figs. 2-3)."""
    NONE = "none"
    """No prediction: κ acts on the measured state (the uncompensated baseline)."""


#: What ``--controller`` chooses: a built-in mode or a user's class.
ControllerChoice = ControllerMode | ControllerSpec


def parse_controller(text: str) -> ControllerChoice:
    """``--controller`` text → a built-in mode, or a :class:`ControllerSpec` for anything else.

    Never raises: a spec is checked (imported) when :class:`ControllerConfig` validates it, so
    that every bad value is one ConfigError naming ``--controller``. The inverse is
    :func:`teleop.settings.flags.flag_text` (a mode's value, a spec's text).
    """
    modes = {m.value: m for m in ControllerMode}
    return modes[text] if text in modes else ControllerSpec(text)


def controller_choice(value: object) -> ControllerChoice:
    """A mode, a spec or their text as a :data:`ControllerChoice`.

    Raises:
        ConfigError: anything else, or a spec that does not load (see
            :func:`teleop.control.interface.load_controller`).
    """
    if isinstance(value, ControllerMode):
        return value
    if isinstance(value, str):
        value = parse_controller(value)
        if isinstance(value, ControllerMode):
            return value
    if not isinstance(value, ControllerSpec):
        raise ConfigError("mode", value, BAD_CHOICE)
    if value.text in {m.value for m in ControllerMode}:
        return ControllerMode(value.text)
    load_controller(value.text)
    return value


@dataclass(frozen=True)
class ControllerConfig:
    """Parameters of the operator-side controller.

    Attributes:
        rate_hz: Command rate; the period is the zero-order-hold interval, in [Hz].
        k1: Gain k1 of (92), in [1/s].
        k2: Gain k2 of (92), in [1/s].
        initial_estimate_s: D̂(0), in [s]; must lie in [d_min_s, d_max_s].
        mode: adaptive (the paper's), fixed (D̂ stays at ``initial_estimate_s``), none (κ on
            the measured state: no prediction, no adaptation), or a user's class
            (:class:`~teleop.control.interface.ControllerSpec`, given as ``MODULE:CLASS``).
            Text is accepted and parsed; a spec is imported and checked here.
        predictor_max_step_s: Longest RK4 step of the predictor, in [s].
        estimator: Parameters of the delay update law.
    """

    rate_hz: float = flag(DEFAULT_RATE_HZ, name="--rate", help="command rate [Hz]")
    k1: float = flag(5.0, help="gain k1 of (92) [1/s]")
    k2: float = flag(5.0, help="gain k2 of (92) [1/s]")
    initial_estimate_s: float = flag(
        0.0, name="--initial-estimate", help="initial delay estimate D̂0 (also the lead-in) [s]"
    )
    mode: ControllerChoice = flag(
        ControllerMode.ADAPTIVE,
        name="--controller",
        metavar="{adaptive,fixed,none,MODULE:CLASS}",
        parse=parse_controller,
        help="adaptive (the paper's), fixed (D̂ stays D̂0), none (no prediction), or your own "
        "class: MODULE:CLASS, MODULE a dotted module or a .py path (docs/controllers.md)",
    )
    predictor_max_step_s: float = 0.01
    estimator: EstimatorConfig = field(default_factory=EstimatorConfig)

    def __post_init__(self) -> None:
        if not (np.isfinite(self.rate_hz) and self.rate_hz > 0):
            raise ConfigError("rate_hz", self.rate_hz, "must be finite and > 0")
        max_rate_hz = 1000.0  # 10x the paper's; a run of T s is T * rate ticks (1e7 Hz: forever)
        if self.rate_hz > max_rate_hz:
            raise ConfigError("rate_hz", self.rate_hz, f"must be <= {max_rate_hz:g} Hz")
        for name in ("k1", "k2"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ConfigError(name, v, "must be finite and > 0")
        object.__setattr__(self, "mode", controller_choice(self.mode))
        est = self.estimator
        if not (est.d_min_s <= self.initial_estimate_s <= est.d_max_s):
            raise ConfigError(
                "initial_estimate_s",
                self.initial_estimate_s,
                f"must lie in [d_min_s, d_max_s] = [{est.d_min_s}, {est.d_max_s}]",
            )
        if not (np.isfinite(self.predictor_max_step_s) and self.predictor_max_step_s > 0):
            raise ConfigError("predictor_max_step_s", self.predictor_max_step_s, "must be > 0")

    @property
    def period_s(self) -> float:
        """The command period 1 / rate, in [s]."""
        return 1.0 / self.rate_hz

    @property
    def label(self) -> str:
        """The controller's name as flags and metrics.json write it: a mode or MODULE:CLASS."""
        return choice_label(self.mode)

    @property
    def predicts(self) -> bool | None:
        """Whether κ acts on a prediction D̂ ahead; see :func:`choice_predicts`."""
        return choice_predicts(self.mode)

    @property
    def adapts(self) -> bool | None:
        """Whether D̂ adapts by (33); see :func:`choice_adapts`."""
        return choice_adapts(self.mode)


def choice_label(mode: ControllerChoice) -> str:
    """A mode's value or a spec's MODULE:CLASS text (the ``--controller`` text)."""
    return mode.value if isinstance(mode, ControllerMode) else mode.text


def choice_predicts(mode: ControllerChoice) -> bool | None:
    """Whether the controller predicts: adaptive and fixed do, none does not; a user's class
    as its ``predicts`` class attribute says (None without one)."""
    if isinstance(mode, ControllerSpec):
        return class_flag(mode.load(), "predicts")
    return mode is not ControllerMode.NONE


def choice_adapts(mode: ControllerChoice) -> bool | None:
    """Whether the controller adapts D̂: adaptive does; a user's class as its ``adapts`` class
    attribute says (None without one)."""
    if isinstance(mode, ControllerSpec):
        return class_flag(mode.load(), "adapts")
    return mode is ControllerMode.ADAPTIVE


class DelayAdaptiveController:
    """The controller of the paper, with the two baselines as configurations.

    With a built-in mode the config says whether it predicts and adapts. A subclass named by
    ``--controller MODULE:CLASS`` runs as its class attributes ``predicts`` and ``adapts`` say
    (both True here: the paper's law), so ``class Mine(DelayAdaptiveController)`` that overrides
    nothing is the adaptive controller, bit for bit.

    Args:
        arm: The arm model.
        trajectory: The reference; its lead-in should equal the initial estimate (§VII).
        config: Controller parameters.
        initial_u: The input in force before the first command (the gravity-holding torque at
            the initial pose, the same signal the plant holds; docs/numerics.md), (7,), [N·m].
    """

    predicts: bool = True
    """Whether κ acts on the prediction D̂ ahead (set from a built-in mode per instance)."""
    adapts: bool = True
    """Whether D̂ adapts by (33) (set from a built-in mode per instance)."""

    def __init__(
        self,
        arm: ArmModel,
        trajectory: JointTrajectory,
        config: ControllerConfig,
        initial_u: np.ndarray,
    ) -> None:
        if isinstance(config.mode, ControllerMode):
            self.predicts = bool(config.predicts)
            self.adapts = bool(config.adapts)
        self.arm = arm
        self.trajectory = trajectory
        self.config = config
        est = config.estimator
        keep = (est.d_max_s + est.beta_s + (est.fd_step_s or config.period_s)
                + 2 * config.period_s + MAX_MEASUREMENT_LAG_S)  # fmt: skip
        self.history = HeldInputHistory(initial_u, keep_s=keep)
        self._state_t: list[float] = []  # the measurement times (the module's text)
        self._state_x: list[np.ndarray] = []
        self._keep_s = keep
        self.delay_estimate_s = float(config.initial_estimate_s)
        self._last_t: float | None = None  # the tick time of the last call
        self._last_m: float | None = None  # the measurement time of the last new state

    def _remember_state(self, t_s: float, x: np.ndarray) -> None:
        self._state_t.append(t_s)
        self._state_x.append(x)
        if len(self._state_t) > 256 and t_s - self._state_t[128] > self._keep_s:
            del self._state_t[:128]
            del self._state_x[:128]

    def _adapt(self, t_m: float, x: np.ndarray) -> float:
        """One step of (33)-(34) on the state measured at ``t_m``; returns |X_P − X(t_m)|."""
        cfg, est = self.config, self.config.estimator
        # X(t − β): the stored sample closest to t − β at or after it (β_eff ≤ β early on).
        i = bisect_left(self._state_t, t_m - est.beta_s - TIME_TOL_S)
        if i >= len(self._state_t) - 1:
            return 0.0
        t0, x0 = self._state_t[i], self._state_x[i]
        res = replay_with_sensitivity(
            self.arm,
            x0,
            t0,
            t_m,
            self.delay_estimate_s,
            self.history,
            est,
            est.fd_step_s or cfg.period_s,
        )
        rho = normalized_gradient_step(res.x_end, x, res.sensitivity)
        dt = cfg.period_s if self._last_m is None else t_m - self._last_m
        self.delay_estimate_s = project_update(
            self.delay_estimate_s, rho, est.gamma, dt, est.d_min_s, est.d_max_s
        )
        return float(np.linalg.norm(res.x_end - x))

    def fresher_states(self, delta_s: float) -> None:
        """A state came ``delta_s`` [s] fresher than any before: the stored measurements move
        ``delta_s`` earlier, and an adaptive D̂ ``delta_s`` down (projected into [D_min,
        D_max]); the module's text. The next :meth:`compute` places its state with the new
        constant part.

        Raises:
            ValueError: ``delta_s`` not finite and > 0.
        """
        if not (np.isfinite(delta_s) and delta_s > 0):
            raise ValueError(f"delta_s={delta_s!r}: must be finite and > 0 [s]")
        self._state_t = [t - delta_s for t in self._state_t]
        if self._last_m is not None:
            self._last_m -= delta_s
        if self.adapts:
            est = self.config.estimator
            d_hat = self.delay_estimate_s - delta_s
            self.delay_estimate_s = float(min(est.d_max_s, max(est.d_min_s, d_hat)))

    def compute(
        self, t_s: float, x: np.ndarray, *, adapt: bool = True, measured_at_s: float | None = None
    ) -> ControlOutput:
        """The command for time ``t_s`` from the measured state ``x`` = [q, q̇] (14,).

        Updates D̂ and the state history; the command enters the input history only with
        :meth:`commit` (or use :meth:`step`, which does both at ``t_s``).

        Args:
            t_s: The tick time, in [s]; later than the previous call's.
            x: The measured state [q, q̇], (14,).
            adapt: False: no step of (33)-(34) on this tick, whatever the mode (D̂ stays as it
                is, the prediction error is 0); the state is still remembered and the
                adaptation's clock moves to its measurement, so the next adaptive step spans
                one period, not the pause. For ticks whose command the plant would not apply
                (it holds: :class:`~teleop.loop.operator.OperatorNode`). True (the default) is
                the paper's law, bit for bit.
            measured_at_s: When ``x`` was measured, on the tick clock, in [s]: at most
                ``t_s`` and at most :data:`MAX_MEASUREMENT_LAG_S` before it; None: at
                ``t_s`` (the module's text).

        Returns:
            The output: ``delay_estimate_s`` is D̂ (0 without prediction); the prediction
            covers D̂ + (t − t_m) from the measurement.
        """
        cfg = self.config
        x = np.array(x, dtype=float)
        if self._last_t is not None and not t_s > self._last_t:
            raise ValueError(f"tick time {t_s} does not follow {self._last_t}")
        t_m = t_s if measured_at_s is None else float(measured_at_s)
        if not t_s - MAX_MEASUREMENT_LAG_S - TIME_TOL_S <= t_m <= t_s:
            raise ValueError(
                f"measurement time {t_m} is not within {MAX_MEASUREMENT_LAG_S:g} s before the "
                f"tick time {t_s}"
            )
        new = self._last_m is None or t_m > self._last_m + TIME_TOL_S
        err = 0.0
        if new:
            self._remember_state(t_m, x)
            if self.adapts and adapt:
                err = self._adapt(t_m, x)
            self._last_m = t_m
        self._last_t = t_s
        horizon = self.delay_estimate_s if self.predicts else 0.0
        # X(t + D̂) from X(t_m): under the inputs U(s − D̂) over [t_m, t + D̂]
        start = t_m if self.predicts else t_s
        covered = horizon + (t_s - start)
        x_pred = predict(self.arm, x, start, covered, self.history, cfg.predictor_max_step_s,
                         shift_s=horizon)  # fmt: skip
        q_r, qd_r, qdd_r = self.trajectory.sample(t_s + horizon)
        tau = kappa(self.arm, x_pred, q_r, qd_r, qdd_r, cfg.k1, cfg.k2)
        lim = self.arm.effort_limit_Nm
        sent = np.clip(tau, -lim, lim) if np.all(np.isfinite(tau)) else self.history.value(t_s)
        return ControlOutput(tau, sent, horizon, err, x_pred)

    def commit(self, sent_at_s: float, tau_sent: np.ndarray) -> None:
        """Record that ``tau_sent`` left for the plant at ``sent_at_s`` (≥ the tick's time).

        In simulated time the command leaves at its tick; in realtime a process commits it at
        the instant it actually sends it, after the compute time, so that the held-input
        history (and with it the predictor and the replay) holds the true send times.
        """
        self.history.append(sent_at_s, tau_sent)

    def step(self, t_s: float, x: np.ndarray) -> ControlOutput:
        """:meth:`compute` and :meth:`commit` at ``t_s``: one tick in simulated time."""
        out = self.compute(t_s, x)
        self.commit(t_s, out.tau_sent)
        return out


def controller_class(config: ControllerConfig) -> type[Controller]:
    """The class ``config`` runs: the paper's for a built-in mode, else the user's class."""
    if isinstance(config.mode, ControllerSpec):
        return config.mode.load()
    return DelayAdaptiveController


def gravity_hold(arm: ArmModel, q: np.ndarray) -> np.ndarray:
    """The torque that holds the arm at rest at q: G(q) (damping is zero at rest), (7,)."""
    return arm.gravity(np.asarray(q, dtype=float)[:NQ])
