"""Scenario settings for a closed-loop run, and the paper's presets (§VII)."""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from teleop.control.controller import ControllerConfig, ControllerMode
from teleop.control.estimator import EstimatorConfig
from teleop.errors import ConfigError
from teleop.link import ConstantDelay, LinkConfig
from teleop.settings.flags import flag
from teleop.sim.dynamics import PlantConfig
from teleop.sim.gate import GateConfig

#: The paper's delay D, in [s] (§VII): the default command-path delay.
PAPER_DELAY_S = 0.9


@dataclass(frozen=True)
class Scenario:
    """One closed-loop run: the same settings in process, in lockstep and in realtime.

    Attributes:
        name: Label used for the output folder.
        link: The command path's impairment (operator → plant): the true delay D(t), jitter,
            loss, ... (see :mod:`teleop.link`).
        state_link: The state path's impairment (plant → operator): a measurement delay etc.
            (default: none).
        link_seed: Seed of the link's random generator (the state path's derives from it).
        controller: The operator-side controller's parameters (D̂0, mode, rate, ...).
        plant: The physics parameters.
        gate: The plant's command gate (stale age, watchdog gap); ``max_age_s`` must exceed
            the command path's largest base delay.
        duration_s: Simulated length; ``None`` means the trajectory's lead-in + motion, in [s].
        waypoints_file: Optional file of user waypoints (see :mod:`teleop.experiment.waypoints`).
        divergence_threshold_rad: |q − q_R| beyond which a run counts as diverged, in [rad].
        repeat: How many times the pick-and-place (or the waypoint file's motion) is done.
    """

    name: str = "custom"
    link: LinkConfig = field(default_factory=lambda: LinkConfig(ConstantDelay(PAPER_DELAY_S)))
    state_link: LinkConfig = field(default_factory=LinkConfig)
    link_seed: int = flag(0, name="--link-seed", help="seed of the link's impairment model")
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    plant: PlantConfig = field(default_factory=PlantConfig)
    gate: GateConfig = field(default_factory=GateConfig)
    duration_s: float | None = flag(
        None, name="--duration", help="simulated length [s]", show_default="lead-in + motion"
    )
    waypoints_file: Path | None = flag(
        None, name="--waypoints", metavar="FILE", help="TOML/JSON waypoint file (see README)"
    )
    divergence_threshold_rad: float = 1.0
    repeat: int = flag(1, help="do the motion N times back to back")

    def __post_init__(self) -> None:
        for name in ("link", "state_link"):
            if not isinstance(getattr(self, name), LinkConfig):
                raise ConfigError(name, getattr(self, name), "must be a LinkConfig")
        longest = max_base_delay_s(self.link)
        if not self.gate.max_age_s > longest:
            raise ConfigError(
                "max_age_s",
                self.gate.max_age_s,
                f"must exceed the command path's largest base delay, {longest:g} s",
            )
        if self.duration_s is not None and not (
            np.isfinite(self.duration_s) and self.duration_s > 0
        ):
            raise ConfigError("duration_s", self.duration_s, "must be finite and > 0")
        if isinstance(self.repeat, bool) or not isinstance(self.repeat, int) or self.repeat < 1:
            raise ConfigError("repeat", self.repeat, "must be an integer >= 1")
        seed = self.link_seed
        if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
            raise ConfigError("link_seed", seed, "must be an integer >= 0")
        if not (np.isfinite(self.divergence_threshold_rad) and self.divergence_threshold_rad > 0):
            raise ConfigError("divergence_threshold_rad", self.divergence_threshold_rad, "> 0")

    @property
    def nominal_delay_s(self) -> float:
        """The command path's base delay at t = 0, in [s] (for titles and summaries)."""
        return self.link.profile.delay_at(0.0)


#: How far ahead the base delay is checked against the plant's max_age_s, in [s].
DELAY_CHECK_HORIZON_S = 120.0


def max_base_delay_s(config: LinkConfig, horizon_s: float = DELAY_CHECK_HORIZON_S) -> float:
    """The largest base delay d(t) (jitter aside) over [0, horizon], exactly."""
    return config.profile.max_delay_s(0.0, horizon_s)


def _case(name: str, delay_s: float, d0_s: float, mode: ControllerMode) -> Scenario:
    return Scenario(
        name=name,
        link=LinkConfig(ConstantDelay(delay_s)),
        controller=ControllerConfig(initial_estimate_s=d0_s, mode=mode),
    )


_ADAPTIVE, _FIXED = ControllerMode.ADAPTIVE, ControllerMode.FIXED

#: The paper's cases. ``paper-fixed`` is four runs without adaptation, D = 0.9 s (Figs. 2-3).
PRESETS: dict[str, list[Scenario]] = {
    "paper-under": [_case("paper-under", 0.9, 0.0, _ADAPTIVE)],
    "paper-over": [_case("paper-over", 0.4, 0.9, _ADAPTIVE)],
    "paper-fixed": [_case(f"paper-fixed-{d:.2f}", 0.9, d, _FIXED) for d in (0.9, 0.85, 0.8, 0.78)],
}


def preset(name: str) -> list[Scenario]:
    """The scenarios of a named preset; ConfigError for an unknown name."""
    if name not in PRESETS:
        raise ConfigError("preset", name, f"unknown; choose one of {sorted(PRESETS)}")
    return list(PRESETS[name])


def with_estimator(s: Scenario, **changes: object) -> Scenario:
    """A copy of ``s`` with estimator fields changed (validated again)."""
    est = replace(s.controller.estimator, **changes)
    return replace(s, controller=replace(s.controller, estimator=est))


def with_controller(s: Scenario, **changes: object) -> Scenario:
    """A copy of ``s`` with controller fields changed (validated again)."""
    return replace(s, controller=replace(s.controller, **changes))


__all__ = [
    "PAPER_DELAY_S",
    "PRESETS",
    "EstimatorConfig",
    "Scenario",
    "preset",
    "with_controller",
    "with_estimator",
]
