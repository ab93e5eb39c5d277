"""The operator process's settings, built from the flags at the process edge."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from teleop.clock import ClockMode
from teleop.errors import ConfigError
from teleop.experiment.scenario import Scenario
from teleop.link import LinkConfig
from teleop.loop.link import check_state_route
from teleop.loop.operator import OperatorLoopConfig
from teleop.messages import DEFAULT_STATE_ROUTE, StateRoute
from teleop.settings.flags import flag


@dataclass(frozen=True)
class OperatorProcessConfig:
    """What the operator process runs and where it writes.

    Attributes:
        scenario: The controller settings, the reference and the run length (the same flags
            as ``teleop experiment``; the link's flags are accepted and ignored: the true delay
            is the link's business).
        clock: realtime or lockstep.
        state_timeout_s: Exit with an error if no state arrives for this long, or (``states``
            direct) the link's liveliness token is away that long, in [s].
        go_to_start_s: Realtime: duration of the move to the reference's start, in [s].
        trace_path: Where to write the run's ``timeseries.csv`` at exit, if anywhere.
        stats_path: Where to write the tick statistics (JSON) at exit, if anywhere.
        control_cpu: Realtime: run the control loop on this CPU alone, busy-waiting for states
            (:mod:`teleop.transport.placement`); the process's other threads run on its other
            CPUs. None: the loop sleeps while it waits, wherever the system puts it.
        states: Realtime: take the states from the link (``state``) or directly from the
            plant (``state/raw``, for a link started with ``--states direct``); directly, it
            ticks only while the link's liveliness token is declared.
        coast_after_periods: Realtime: tick on the state held when none came this many
            command periods after the last tick.
        coast_limit_periods: Realtime: coast for at most this many command periods after the
            last state came; 0: never.
    """

    scenario: Scenario = field(default_factory=Scenario)
    clock: ClockMode = flag(ClockMode.REALTIME, help="realtime or lockstep")
    state_timeout_s: float = flag(
        OperatorLoopConfig.state_timeout_s,
        name="--state-timeout",
        help="exit with an error after this long without a state (with --states direct, or "
        "without the link's liveliness token) [s]",
    )
    go_to_start_s: float = flag(
        OperatorLoopConfig.go_to_start_s,
        name="--go-to-start",
        help="duration of the move to the reference's start when the arm is elsewhere "
        "(realtime) [s]",
    )
    trace_path: Path | None = flag(
        None, name="--trace", metavar="FILE", help="write the run's timeseries.csv here at exit"
    )
    stats_path: Path | None = flag(
        None, name="--stats", metavar="FILE", help="write tick statistics (JSON) here at exit"
    )
    control_cpu: int | None = flag(
        None,
        metavar="CPU",
        help="realtime: run the control loop alone on this CPU, busy-waiting for states (the "
        "process's other threads keep off it)",
        show_default="none: the loop sleeps while it waits",
    )

    states: StateRoute = flag(
        DEFAULT_STATE_ROUTE,
        help="realtime: take the states from the link (state) or directly from the plant "
        "(state/raw, for a link started with --states direct; ticks only while a link is up)",
    )
    coast_after_periods: float = flag(
        OperatorLoopConfig.coast_after_periods,
        name="--coast-after",
        help="realtime: with no state this many command periods after the last tick, tick on "
        "the state held (> 1, < 2)",
    )
    coast_limit_periods: float = flag(
        OperatorLoopConfig.coast_limit_periods,
        name="--coast-limit",
        help="realtime: coast ticks come at most this many command periods after the last state "
        "(0: never coast; a gap in the states over 2 periods then freezes D̂ on the next tick, "
        "as a stall does)",
    )

    def __post_init__(self) -> None:
        object.__setattr__(self, "states", StateRoute(self.states))
        # the operator impairs no state itself: only the clock rule applies
        check_state_route(self.states, self.clock, LinkConfig(), "--state-link-set")
        if self.control_cpu is not None and self.clock is ClockMode.LOCKSTEP:
            raise ConfigError("--control-cpu", self.control_cpu, "is for the realtime clock")
