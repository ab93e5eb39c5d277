"""Scenario settings for a closed-loop run, and the paper's presets (§VII)."""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from teleop.control.controller import ControllerConfig
from teleop.control.estimator import EstimatorConfig
from teleop.errors import ConfigError
from teleop.link.config import LinkConfig
from teleop.link.settings import config_from_settings, parse_assignments
from teleop.sim.gate import GateConfig
from teleop.sim.plant import PlantConfig


@dataclass(frozen=True)
class Scenario:
    """One closed-loop run.

    Attributes:
        name: Label used for the output folder.
        delay_s: The true constant delay D on the command path, in [s].
        controller: The operator-side controller's parameters (D̂0, adaptation, rate, ...).
        plant: The physics parameters.
        gate: The plant's command gate (stale age, watchdog gap); ``max_age_s`` must exceed
            ``delay_s``.
        duration_s: Simulated length; ``None`` means the trajectory's lead-in + motion, in [s].
        waypoints_file: Optional file of user waypoints (see :mod:`teleop.experiment.waypoints`).
        divergence_threshold_rad: |q − q_R| beyond which a run counts as diverged, in [rad].
        repeat: How many times the pick-and-place (or the waypoint file's motion) is done.
        link_settings: Extra impairments of the command path as ``KEY=VALUE`` words, the keys
            of :mod:`teleop.link.settings` (jitter, loss, profiles ...), on top of
            ``delay_s``; the same words ``teleop link --set`` takes, so a lockstep demo with
            them reproduces the in-process run. The model's seed is 0, the link's default.
    """

    name: str = "custom"
    delay_s: float = 0.9
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    plant: PlantConfig = field(default_factory=PlantConfig)
    gate: GateConfig = field(default_factory=GateConfig)
    duration_s: float | None = None
    waypoints_file: str | None = None
    divergence_threshold_rad: float = 1.0
    repeat: int = 1
    link_settings: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if not (np.isfinite(self.delay_s) and self.delay_s >= 0):
            raise ConfigError("delay", self.delay_s, "must be finite and >= 0")
        if not self.gate.max_age_s > self.delay_s:
            raise ConfigError(
                "delay", self.delay_s, f"must be below the plant's max_age_s={self.gate.max_age_s}"
            )
        longest = max_base_delay_s(self.link_config())
        if not self.gate.max_age_s > longest:
            raise ConfigError(
                "--link-set",
                " ".join(self.link_settings),
                f"reaches a base delay of {longest:g} s, not below the plant's max_age_s="
                f"{self.gate.max_age_s}",
            )
        if self.duration_s is not None and not (
            np.isfinite(self.duration_s) and self.duration_s > 0
        ):
            raise ConfigError("duration", self.duration_s, "must be finite and > 0")
        if isinstance(self.repeat, bool) or not isinstance(self.repeat, int) or self.repeat < 1:
            raise ConfigError("repeat", self.repeat, "must be an integer >= 1")
        if not (np.isfinite(self.divergence_threshold_rad) and self.divergence_threshold_rad > 0):
            raise ConfigError("divergence_threshold_rad", self.divergence_threshold_rad, "> 0")

    def link_config(self) -> LinkConfig:
        """The command path's impairment model: ``delay_s`` and then ``link_settings``.

        Raises:
            ConfigError: an unknown key or a bad value, naming the key.
        """
        words = (f"delay_s={self.delay_s!r}", *self.link_settings)
        return config_from_settings(parse_assignments(words), at_s=0.0)


#: How far ahead the base delay is checked against the plant's max_age_s, in [s].
DELAY_CHECK_HORIZON_S = 120.0


def max_base_delay_s(config: LinkConfig, horizon_s: float = DELAY_CHECK_HORIZON_S) -> float:
    """The largest base delay d(t) (jitter aside) over [0, horizon], sampled every 10 ms."""
    ts = np.arange(0.0, horizon_s + 0.01, 0.01)
    return float(max(config.profile.delay_at(float(t)) for t in ts))


def _case(name: str, delay_s: float, d0_s: float, adapt: bool) -> Scenario:
    return Scenario(
        name=name,
        delay_s=delay_s,
        controller=ControllerConfig(initial_estimate_s=d0_s, adapt=adapt),
    )


#: The paper's cases. ``paper-fixed`` is four runs without adaptation, D = 0.9 s (Figs. 2-3).
PRESETS: dict[str, list[Scenario]] = {
    "paper-under": [_case("paper-under", 0.9, 0.0, True)],
    "paper-over": [_case("paper-over", 0.4, 0.9, True)],
    "paper-fixed": [_case(f"paper-fixed-{d:.2f}", 0.9, d, False) for d in (0.9, 0.85, 0.8, 0.78)],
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


__all__ = ["Scenario", "PRESETS", "preset", "with_estimator", "with_controller", "EstimatorConfig"]
