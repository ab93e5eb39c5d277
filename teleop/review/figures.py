"""The review's run colours: those of the comparison figures
(:func:`teleop.experiment.figures.write_comparison_figures`), for the comparison recording."""

from __future__ import annotations

from matplotlib.colors import to_rgb

from teleop.experiment import figures as experiment_figures


def run_colors(n: int) -> list[tuple[int, int, int]]:
    """The colours of ``n`` runs (RGB, 0-255), those of the comparison figures, in order."""
    palette = experiment_figures.RUN_COLORS
    return [
        tuple(round(255 * c) for c in to_rgb(palette[i % len(palette)]))  # type: ignore[misc]
        for i in range(n)
    ]
