"""The plant server's settings: one frozen value built from the flags at the process edge."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from teleop.errors import ConfigError
from teleop.robot.arm import NQ
from teleop.trajectory import pick_and_place

CLOCKS: tuple[str, ...] = ("realtime", "lockstep")
PEERS: tuple[str, ...] = ("operator", "link", "viewer")

#: The watchdog's default gap, in command periods (Baxter SDK, ros2_control: ~20 periods).
MAX_GAP_PERIODS = 20


def default_pose() -> tuple[float, ...]:
    """The first waypoint of the default pick-and-place, in [rad]: where its run starts."""
    return tuple(float(v) for v in pick_and_place().waypoints_rad[0])


@dataclass(frozen=True)
class PlantServerConfig:
    """How the plant server runs.

    Attributes:
        clock: ``"realtime"`` (physics paced by the wall clock) or ``"lockstep"`` (one tick
            per CommandBatch, no sleeping).
        initial_pose_rad: The pose the arm starts (and is held) at, (7,), in [rad].
        rate_hz: JointState publishing rate, and the lockstep tick rate, in [Hz].
        physics_rate_hz: RK4 grid of the physics, in [Hz]; >= ``rate_hz``.
        max_age_s: Commands older than this are dropped as stale, in [s].
        max_gap_s: HOLD latches after this long without a valid command, in [s].
        status_rate_hz: PlantStatus publishing rate (plant time), in [Hz].
        duration_s: Stop after this much plant time; None runs until SIGINT/SIGTERM, in [s].
        wait_for: Peers (among ``PEERS``) whose liveliness tokens must exist before starting.
        lockstep_timeout_s: Longest wait for a lockstep batch, and for the ``wait_for`` tokens,
            in wall [s].
        report_path: Where to write the JSON report at exit; None for no report.
    """

    clock: str = "realtime"
    initial_pose_rad: tuple[float, ...] = field(default_factory=default_pose)
    rate_hz: float = 100.0
    physics_rate_hz: float = 1000.0
    max_age_s: float = 2.0
    max_gap_s: float = MAX_GAP_PERIODS / 100.0
    status_rate_hz: float = 10.0
    duration_s: float | None = None
    wait_for: tuple[str, ...] = ()
    lockstep_timeout_s: float = 10.0
    report_path: Path | None = None

    def __post_init__(self) -> None:
        if self.clock not in CLOCKS:
            raise ConfigError("clock", self.clock, f"must be one of {', '.join(CLOCKS)}")
        q = np.asarray(self.initial_pose_rad, dtype=float)
        if q.shape != (NQ,) or not np.all(np.isfinite(q)):
            raise ConfigError("initial_pose_rad", self.initial_pose_rad, f"must be {NQ} finite")
        for name in (
            "rate_hz",
            "physics_rate_hz",
            "max_age_s",
            "max_gap_s",
            "status_rate_hz",
            "lockstep_timeout_s",
        ):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and np.isfinite(v) and v > 0):
                raise ConfigError(name, v, "must be finite and > 0")
        if not self.physics_rate_hz >= self.rate_hz:
            raise ConfigError(
                "physics_rate_hz", self.physics_rate_hz, f"must be >= rate_hz={self.rate_hz:g}"
            )
        if self.duration_s is not None and not (
            np.isfinite(self.duration_s) and self.duration_s > 0
        ):
            raise ConfigError("duration_s", self.duration_s, "must be finite and > 0")
        unknown = [p for p in self.wait_for if p not in PEERS]
        if unknown:
            raise ConfigError("wait_for", ",".join(unknown), f"must be among {', '.join(PEERS)}")

    @property
    def q0(self) -> np.ndarray:
        """The initial pose as an array, (7,), in [rad]."""
        return np.asarray(self.initial_pose_rad, dtype=float)
