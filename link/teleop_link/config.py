"""The link process's settings, built from the flags at the process edge."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from teleop.loop.link import LinkLoopConfig
from teleop.settings.flags import flag


@dataclass(frozen=True)
class LinkProcessConfig:
    """What the link process runs and where it writes.

    Attributes:
        loop: The loop's clock, rate, both paths' impairments and seed.
        report_path: Where to write the JSON report at exit (its folder is checked at start).
    """

    loop: LinkLoopConfig = field(default_factory=LinkLoopConfig)
    report_path: Path | None = flag(
        None, name="--report", metavar="FILE", help="write the JSON report here at exit"
    )
