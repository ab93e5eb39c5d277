"""Named studies: a sweep spec (a TOML file beside this module) and the report made from it.

Each study ``NAME`` is ``NAME.toml`` (the grid, in the format of :mod:`teleop.sweep.grid`) and
a module ``teleop.sweep.studies.<name>`` (dashes as underscores) whose ``report(out)`` reads
``out/results.parquet`` and writes the study's PNG figures and ``report.md`` into ``out``.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from pathlib import Path

from teleop.sweep.grid import Sweep, load_spec

_HERE = Path(__file__).parent


@dataclass(frozen=True)
class Study:
    """A named sweep and its report."""

    name: str

    @property
    def spec_path(self) -> Path:
        """The study's spec file."""
        return _HERE / f"{self.name}.toml"

    def sweep(self) -> Sweep:
        """The study's sweep."""
        return load_spec(self.spec_path)

    def report(self, out: Path) -> Path:
        """Write the figures and ``report.md`` into ``out``; returns the report's path."""
        module = importlib.import_module(f"{__name__}.{self.name.replace('-', '_')}")
        return module.report(out)


#: The studies, by name.
STUDIES: dict[str, Study] = {p.stem: Study(p.stem) for p in sorted(_HERE.glob("*.toml"))}
