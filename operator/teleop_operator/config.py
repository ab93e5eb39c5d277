"""The operator's configuration, built from command-line flags at the process edge."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from teleop.errors import ConfigError
from teleop.experiment.scenario import Scenario

CLOCKS = ("realtime", "lockstep")


@dataclass(frozen=True)
class OperatorConfig:
    """What the operator runs and how.

    Attributes:
        scenario: The controller settings, the reference and the run length (the same
            flags as ``teleop experiment``; the true delay is the link's business).
        clock: "realtime" (the operator's own monotonic clock, t = 0 at the first state) or
            "lockstep" (t = the received state's ``t_s``, the plant's simulated time).
        trace_path: Where to write the run's ``timeseries.csv`` at exit, if anywhere.
        state_timeout_s: Exit with an error if no state arrives for this long, in [s].
        go_to_start_s: In realtime, if the first measured pose is more than 0.01 rad from the
            reference's start, a C5 segment of this length is prepended to get there, in [s].
    """

    scenario: Scenario
    clock: str = "realtime"
    trace_path: Path | None = None
    state_timeout_s: float = 10.0
    go_to_start_s: float = 3.0

    def __post_init__(self) -> None:
        if self.clock not in CLOCKS:
            raise ConfigError("--clock", self.clock, f"must be one of {CLOCKS}")
        if not (np.isfinite(self.state_timeout_s) and self.state_timeout_s > 0):
            raise ConfigError("--state-timeout", self.state_timeout_s, "must be > 0")
        if not (np.isfinite(self.go_to_start_s) and self.go_to_start_s > 0):
            raise ConfigError("--go-to-start", self.go_to_start_s, "must be > 0")
