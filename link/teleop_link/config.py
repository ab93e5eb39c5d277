"""The link process's settings, built from the flags at the process edge."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from teleop.loop.link import LinkLoopConfig, check_state_route
from teleop.messages import DEFAULT_STATE_ROUTE, StateRoute
from teleop.settings.flags import flag


@dataclass(frozen=True)
class LinkProcessConfig:
    """What the link process runs and where it writes.

    Attributes:
        loop: The loop's clock, rate, both paths' impairments and seed.
        report_path: Where to write the JSON report at exit (its folder is checked at start).
        states: link: carry the state path (``state/raw`` → ``state``); direct: leave the
            states alone, the operator takes them from ``state/raw`` (realtime, a state path with
            no impairment only).
    """

    loop: LinkLoopConfig = field(default_factory=LinkLoopConfig)
    report_path: Path | None = flag(
        None, name="--report", metavar="FILE", help="write the JSON report here at exit"
    )
    states: StateRoute = flag(
        DEFAULT_STATE_ROUTE,
        help="link: carry the state path, state/raw -> state; direct: do not, the operator "
        "takes the plant's states from state/raw (realtime, no --state-set only)",
    )

    def __post_init__(self) -> None:
        object.__setattr__(self, "states", StateRoute(self.states))
        check_state_route(self.states, self.loop.clock, self.loop.state, "--state-set")
