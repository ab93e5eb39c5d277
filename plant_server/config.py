"""The plant server's settings: one frozen value built from the flags at the process edge."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from teleop.errors import ConfigError
from teleop.loop.plant import PlantLoopConfig, check_physics_rate
from teleop.robot.arm import NQ
from teleop.settings.flags import flag
from teleop.sim.dynamics import PlantConfig
from teleop.sim.gate import GateConfig
from teleop.trajectory import pick_and_place

PEERS: tuple[str, ...] = ("operator", "link", "viewer")


def default_pose() -> tuple[float, ...]:
    """The first waypoint of the default pick-and-place, in [rad]: where its run starts."""
    return tuple(float(v) for v in pick_and_place().waypoints_rad[0])


@dataclass(frozen=True)
class PlantServerConfig:
    """How the plant server runs.

    Attributes:
        loop: The loop's clock, rates, duration and lockstep timeout.
        physics: The physics parameters.
        gate: The command gate (stale age, watchdog gap); its stamp follows the clock.
        initial_pose_rad: The pose the arm starts (and is held) at, (7,), in [rad].
        gravity_compensation: While ACTIVE, apply sat(u + G(q)) instead of the command u, as
            Baxter's torque mode does (:mod:`teleop.sim.plant`); for third-party operators
            that command torque without gravity. Off by default, as in the paper's
            experiments; never with the built-in operator, which commands G itself.
        wait_for: Peers (among ``PEERS``) whose liveliness tokens must exist before starting.
        report_path: Where to write the JSON report at exit; None for no report.
    """

    loop: PlantLoopConfig = field(default_factory=PlantLoopConfig)
    physics: PlantConfig = field(default_factory=PlantConfig)
    gate: GateConfig = field(default_factory=GateConfig)
    initial_pose_rad: tuple[float, ...] = flag(
        default_factory=default_pose,
        name="--initial-pose",
        metavar="Q0,...,Q6",
        help="initial pose: 7 comma-separated joint angles s0..w2 [rad], within the joint limits",
        show_default="the first waypoint of the default pick-and-place",
    )
    gravity_compensation: bool = flag(
        False,
        help="while ACTIVE, add G(q) to the command at every physics step and clamp the sum to "
        "the effort limits, as Baxter's torque mode does (INIT/HOLD holding is unchanged); for "
        "operators that command torque without gravity. Not with teleop operator: the paper's "
        "controller commands G itself, and with both the arm gets G twice",
    )
    wait_for: tuple[str, ...] = flag(
        (), metavar="NAMES", help=f"peers among {','.join(PEERS)} to wait for before starting"
    )
    report_path: Path | None = flag(
        None, name="--report", metavar="FILE", help="write the final status as JSON at exit"
    )

    def __post_init__(self) -> None:
        q = np.asarray(self.initial_pose_rad, dtype=float)
        if q.shape != (NQ,) or not np.all(np.isfinite(q)):
            raise ConfigError("initial_pose_rad", self.initial_pose_rad, f"must be {NQ} finite")
        check_physics_rate(self.physics.physics_rate_hz)
        if not self.physics.physics_rate_hz >= self.loop.rate_hz:
            raise ConfigError(
                "physics_rate_hz",
                self.physics.physics_rate_hz,
                f"must be >= the state rate {self.loop.rate_hz:g} Hz",
            )
        if not isinstance(self.gravity_compensation, bool):
            raise ConfigError("gravity_compensation", self.gravity_compensation, "must be a bool")
        unknown = [p for p in self.wait_for if p not in PEERS]
        if unknown:
            raise ConfigError("wait_for", ",".join(unknown), f"must be among {', '.join(PEERS)}")

    @property
    def q0(self) -> np.ndarray:
        """The initial pose as an array, (7,), in [rad]."""
        return np.asarray(self.initial_pose_rad, dtype=float)
