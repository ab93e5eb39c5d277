"""A minimal progress bar on stderr, silent when stderr is not a terminal."""

from __future__ import annotations

import sys
from typing import TextIO


class ProgressBar:
    """Draws ``label [#####.....]  42%`` in place.

    Args:
        label: Text before the bar.
        stream: Where to draw; defaults to stderr.
        enabled: Force on or off; by default on only when ``stream`` is a terminal.
        width: Bar width in characters.
    """

    def __init__(
        self,
        label: str,
        stream: TextIO | None = None,
        enabled: bool | None = None,
        width: int = 30,
    ) -> None:
        self.stream = stream if stream is not None else sys.stderr
        self.enabled = self.stream.isatty() if enabled is None else enabled
        self.label = label
        self.width = width
        self._last: tuple[int, str] = (-1, "")

    def __call__(self, fraction: float, note: str = "") -> None:
        """Show ``fraction`` ∈ [0, 1] done and a note after it; finishes the line at 1."""
        if not self.enabled:
            return
        pct = int(round(100 * min(max(fraction, 0.0), 1.0)))
        if (pct, note) == self._last:
            return
        self._last = (pct, note)
        filled = self.width * pct // 100
        bar = "#" * filled + "." * (self.width - filled)
        end = "\n" if pct >= 100 else ""
        tail = f"  {note}" if note else ""
        self.stream.write(f"\r{self.label} [{bar}] {pct:3d}%{tail}\033[K{end}")
        self.stream.flush()
