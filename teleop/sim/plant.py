"""The plant as one component: physics, the command gate and the holding controller.

Used unchanged by the in-process experiment and by the plant-server process; only who calls
:meth:`Plant.run_until` (a simulated loop, a lockstep tick, a realtime 1-kHz loop) differs.

Holding (INIT and HOLD): τ = G(q_l) + K_p (q_l − q) − K_d q̇, clamped to the effort limits, with
q_l the latched pose (the initial pose in INIT, the pose at the instant of latching in HOLD),
evaluated at every physics step. At rest at q_l it is exactly the gravity-holding torque, the
input history both the plant and the controller assume before t = 0 (docs/numerics.md).

Applied torque in ACTIVE: the last accepted command u, as the gate passed it (already clamped
to the effort limits; ``clamped`` counts those), held until the next (zero-order hold). With
gravity compensation (``gravity_compensation=True``, ``teleop plant --gravity-compensation``,
off by default as in the paper's experiments) it is instead τ = sat(u + G(q)), as Baxter's
torque mode adds gravity to the commanded torque: G is evaluated at the state at the start of
every physics step, and the sum is clamped to the effort limits there, at each step (that second
clamp is not counted). INIT and HOLD holding is the same either way. ``tau_applied`` (and the
JointState's) is the torque that acts, the sum included. The paper's controller (the built-in
operator) commands the full torque, G included, so it must not run against a plant that adds G.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from teleop.control.history import BREAKPOINT_TOL_S
from teleop.errors import ConfigError, TeleopError
from teleop.messages import PlantModel
from teleop.robot.arm import NQ, ArmModel
from teleop.sim.dynamics import PlantConfig, PlantDynamics
from teleop.sim.gate import CommandGate, Fate, GateConfig

#: Holding gains: stiff enough to stop the arm within a few centiradians from tracking speeds,
#: critically damped for the URDF inertias at the default poses.
HOLD_KP_NM_PER_RAD = (400.0, 400.0, 200.0, 200.0, 30.0, 30.0, 20.0)
HOLD_KD_NMS_PER_RAD = (60.0, 60.0, 30.0, 30.0, 3.0, 3.0, 2.0)


@dataclass(frozen=True)
class HoldConfig:
    """Gains of the holding controller.

    Attributes:
        kp_Nm_per_rad: Proportional gains K_p, (7,), in [N·m/rad].
        kd_Nms_per_rad: Derivative gains K_d, (7,), in [N·m·s/rad].
    """

    kp_Nm_per_rad: tuple[float, ...] = HOLD_KP_NM_PER_RAD
    kd_Nms_per_rad: tuple[float, ...] = HOLD_KD_NMS_PER_RAD

    def __post_init__(self) -> None:
        for name in ("kp_Nm_per_rad", "kd_Nms_per_rad"):
            v = np.asarray(getattr(self, name), dtype=float)
            if v.shape != (NQ,) or not np.all(np.isfinite(v) & (v >= 0)):
                raise ConfigError(name, getattr(self, name), "must be 7 finite values >= 0")


@dataclass(frozen=True)
class Arrival:
    """A payload reaching the plant.

    Attributes:
        t_s: When it arrives (plant time), in [s].
        payload: The TorqueCommand bytes as received.
        now_s: The time the gate ages it against (``t_s`` of the plant clock in simulated modes,
            the wall clock in realtime), in [s].
    """

    t_s: float
    payload: bytes
    now_s: float


class Plant:
    """The simulated arm behind its gate.

    Args:
        arm: The arm model.
        q0: Initial pose (at rest), (7,), in [rad].
        plant: Physics parameters.
        gate: Gate parameters.
        hold: Holding gains.
        t0_s: Initial plant time, in [s].
        gravity_compensation: While ACTIVE, apply sat(u + G(q)) instead of the command u
            (see the module's docstring).
    """

    def __init__(
        self,
        arm: ArmModel,
        q0: np.ndarray,
        plant: PlantConfig | None = None,
        gate: GateConfig | None = None,
        hold: HoldConfig | None = None,
        t0_s: float = 0.0,
        gravity_compensation: bool = False,
    ) -> None:
        self.arm = arm
        self.gravity_compensation = bool(gravity_compensation)
        self.q0 = np.array(q0, dtype=float)
        self.q0.flags.writeable = False
        self._urdf: str | None = None
        self.dynamics = PlantDynamics(arm, plant or PlantConfig())
        self.gate = CommandGate(gate or GateConfig(), arm.effort_limit_Nm)
        h = hold or HoldConfig()
        self._kp = np.asarray(h.kp_Nm_per_rad, dtype=float)
        self._kd = np.asarray(h.kd_Nms_per_rad, dtype=float)
        self.x = np.concatenate((np.asarray(q0, dtype=float), np.zeros(NQ)))
        self.t_s = float(t0_s)
        self.latched_q = self.x[:NQ].copy()
        self.command_tau = np.zeros(NQ)  # the held command in ACTIVE
        self.tau_applied = self.hold_torque()
        self.fates: list[tuple[float, Fate, int | None]] = []  # (time, fate, seq), if recording
        self.record_fates = False

    # --- holding ---------------------------------------------------------------------------

    @property
    def latched_q(self) -> np.ndarray:
        """The latched pose q_l, (7,), in [rad] (assign a new array to move it)."""
        return self._latched_q

    @latched_q.setter
    def latched_q(self, q: np.ndarray) -> None:
        self._latched_q = q
        self._latched_g = self.arm.gravity(q)  # G(q_l), constant while q_l is

    def hold_torque(self) -> np.ndarray:
        """G(q_l) + K_p (q_l − q) − K_d q̇, clamped, at the current state, (7,), [N·m]."""
        q, v = self.x[:NQ], self.x[NQ:]
        tau = self._latched_g + self._kp * (self._latched_q - q) - self._kd * v
        return self.dynamics.saturate(tau)

    def _torque_now(self) -> np.ndarray:
        if self.gate.mode != "ACTIVE":
            return self.hold_torque()
        if self.gravity_compensation:
            return self.dynamics.saturate(self.command_tau + self.arm.gravity(self.x[:NQ]))
        return self.command_tau

    def request_hold(self, reason: str) -> None:
        """Latch HOLD at the current pose (an operator's or a user's request)."""
        self.gate.hold(reason)
        self.latched_q = self.x[:NQ].copy()

    def rearm(self, now_s: float | None = None) -> bool:
        """Leave HOLD (to INIT, holding the latched pose until a command); False if not held.
        Commands stamped before ``now_s`` (the gate's stamp clock), if given, are then stale."""
        return self.gate.rearm(now_s)

    # --- the model, for third-party operators ---------------------------------------------

    def urdf_text(self) -> str:
        """The URDF the arm model was built from, as text (read once, then kept).

        Raises:
            TeleopError: it cannot be read, or it is not UTF-8 (one line).
        """
        if self._urdf is None:
            path = self.arm.urdf_path
            try:
                self._urdf = path.read_bytes().decode("utf-8")
            except OSError as exc:
                raise TeleopError(f"cannot read the URDF {path}: {exc.strerror}") from None
            except UnicodeDecodeError:
                raise TeleopError(f"the URDF {path} is not UTF-8 text") from None
        return self._urdf

    def model(self, state_rate_hz: float, t_s: float, wall_s: float) -> PlantModel:
        """What this plant simulates, stamped ``t_s`` (plant time) and ``wall_s``.

        Args:
            state_rate_hz: The rate its JointStates go out at (the loop's), in [Hz].

        Raises:
            TeleopError: the URDF cannot be read, or the model does not validate (one line).
        """
        a = self.arm
        return PlantModel(
            seq=0,
            t_s=t_s,
            wall_s=wall_s,
            urdf=self.urdf_text(),
            joints=" ".join(a.joint_names),
            damping=a.damping_Nms_per_rad,
            lower_limit=a.lower_limit_rad,
            upper_limit=a.upper_limit_rad,
            velocity_limit=a.velocity_limit_rad_s,
            effort_limit=a.effort_limit_Nm,
            q0=self.q0,
            physics_rate_hz=self.dynamics.config.physics_rate_hz,
            state_rate_hz=state_rate_hz,
            gravity_compensation=self.gravity_compensation,
        )

    # --- commands and physics --------------------------------------------------------------

    def _offer(self, arrival: Arrival) -> Fate:
        fate, cmd, tau = self.gate.offer(arrival.payload, arrival.now_s, arrival.t_s)
        if tau is not None:
            self.command_tau = tau
        if self.record_fates:
            self.fates.append((arrival.t_s, fate, None if cmd is None else cmd.seq))
        return fate

    def _watchdog(self) -> None:
        if self.gate.watchdog(self.t_s):
            self.latched_q = self.x[:NQ].copy()

    def run_until(self, t1_s: float, arrivals: list[Arrival] = ()) -> None:  # type: ignore[assignment]
        """Advance the plant to ``t1_s``, delivering each arrival at its time (in order).

        Arrivals at or before the current time (within 1e-12 s) are delivered at once. Physics
        steps lie on the global grid of the physics rate and are split at arrival instants, so
        the zero-order hold of each command starts exactly when it arrives. The watchdog runs
        at every step boundary, on the plant clock.
        """
        dt = self.dynamics.config.dt_s
        queue = sorted(arrivals, key=lambda a: a.t_s)
        qi = 0
        while qi < len(queue) and queue[qi].t_s <= self.t_s + BREAKPOINT_TOL_S:
            self._offer(queue[qi])
            qi += 1
        while self.t_s < t1_s - BREAKPOINT_TOL_S:
            k_next = math.floor(self.t_s / dt + 1e-6) + 1
            t_next = min(k_next * dt, t1_s)
            if qi < len(queue) and queue[qi].t_s < t_next - BREAKPOINT_TOL_S:
                t_next = queue[qi].t_s
            tau = self._torque_now()
            self.tau_applied = tau
            self.x = self.dynamics.step(self.x, tau, t_next - self.t_s)
            self.t_s = t_next
            while qi < len(queue) and queue[qi].t_s <= self.t_s + BREAKPOINT_TOL_S:
                self._offer(queue[qi])
                qi += 1
            self._watchdog()
        for a in queue[qi:]:  # arrivals stamped after t1 (should not happen): deliver at t1
            self._offer(a)
