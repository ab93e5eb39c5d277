"""Tests of teleop.experiment.figures: valid PNGs of the requested size, NaN-safe, leak-free."""

from __future__ import annotations

import gc
import struct
import threading
from pathlib import Path

import matplotlib
import numpy as np
import pytest
from matplotlib.figure import Figure

from teleop.errors import ConfigError
from teleop.experiment import figures
from teleop.trace import RunTrace

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
LIMIT_NM = np.array([50.0, 50.0, 50.0, 50.0, 15.0, 15.0, 15.0])  # Baxter's effort limits


def _trace(n: int = 200, t0_s: float = 0.0, seed: int = 0) -> RunTrace:
    rng = np.random.default_rng(seed)
    t = t0_s + np.arange(n) * 0.01
    q_ref = 0.5 * np.sin(t[:, None] + np.arange(7))
    q = q_ref + 0.05 * rng.standard_normal((n, 7))
    tau = 10.0 * np.cos(3.0 * t[:, None] + np.arange(7))
    return RunTrace(
        t_s=t,
        q=q,
        qd=np.gradient(q, t, axis=0),
        q_ref=q_ref,
        tau_cmd=tau,
        tau_applied=np.clip(tau, -LIMIT_NM, LIMIT_NM),
        delay_estimate_s=0.8 + 0.1 * np.exp(-t),
        delay_true_s=np.full(n, 0.9),
        compute_time_s=np.full(n, 1e-4),
    )


def _png_size(path: Path) -> tuple[int, int]:
    """(width, height) in [pixel] from the IHDR chunk, which must come first."""
    head = path.read_bytes()[:24]
    assert head[:8] == PNG_SIGNATURE
    assert head[12:16] == b"IHDR"
    return struct.unpack(">II", head[16:24])


def _assert_png(path: Path, size_in: tuple[float, float], dpi: int = figures.DPI) -> None:
    assert path.is_file()
    assert path.stat().st_size > 10_000  # a blank canvas compresses to far less
    assert _png_size(path) == (round(size_in[0] * dpi), round(size_in[1] * dpi))


@pytest.fixture(scope="module")
def written(tmp_path_factory: pytest.TempPathFactory) -> tuple[list[Path], list[Path]]:
    """One run's figures and a three-run comparison (lengths and lead-ins differ), written once:
    a grid costs about half a second to draw."""
    out = tmp_path_factory.mktemp("figures")
    run = figures.write_run_figures(_trace(), out, effort_limit_Nm=LIMIT_NM, title="run")
    runs = [
        ("D̂ = 0.85 s", _trace(300, t0_s=-1.0, seed=1)),
        ("D̂ = 0.8 s", _trace(200, seed=2)),
        ("D̂ = 0.78 s", _trace(150, t0_s=0.5, seed=3)),
    ]
    cmp = figures.write_comparison_figures(
        runs, out / "new" / "dir", effort_limit_Nm=LIMIT_NM, title="compare"
    )
    return run, cmp


def test_run_figures_write_pngs_of_requested_size(written: tuple[list[Path], list[Path]]) -> None:
    paths = written[0]
    assert [p.name for p in paths] == ["joints.png", "errors.png", "torques.png", "delay.png"]
    for p in paths[:3]:
        _assert_png(p, figures.GRID_FIGSIZE_IN)
    _assert_png(paths[3], figures.DELAY_FIGSIZE_IN)


def test_comparison_figures_write_pngs_of_requested_size(
    written: tuple[list[Path], list[Path]],
) -> None:
    paths = written[1]
    names = ["compare_joints.png", "compare_torques.png", "compare_errors.png"]
    assert [p.name for p in paths] == [*names, "compare_delay.png"]
    for p in paths[:3]:
        _assert_png(p, figures.GRID_FIGSIZE_IN)
    _assert_png(paths[3], figures.DELAY_FIGSIZE_IN)


def test_diverged_trace_still_plots(tmp_path: Path) -> None:
    tr = _trace()
    for name in ("q", "tau_cmd", "tau_applied"):
        a = getattr(tr, name)
        a[100:120, :] = 1e200  # blown up, then gone
        a[120:, :] = np.nan
        a[110, 2] = np.inf
        a[111, 3] = -np.inf
    tr.q[:, 6] = np.nan  # a panel with nothing finite at all
    tr.delay_estimate_s[150:] = np.nan
    paths = figures.write_run_figures(
        tr, tmp_path, effort_limit_Nm=LIMIT_NM, title="diverged", dpi=40
    )
    for p in paths:
        assert _png_size(p)[0] > 0


@pytest.mark.parametrize(
    "limit", [np.ones(6), np.array([1.0, 1, 1, 1, 1, 1, np.nan]), -LIMIT_NM], ids=str
)
def test_bad_effort_limit_is_rejected(tmp_path: Path, limit: np.ndarray) -> None:
    with pytest.raises(ConfigError, match="effort_limit_Nm"):
        figures.write_run_figures(_trace(10), tmp_path, effort_limit_Nm=limit, title="x")


def test_no_runs_is_rejected(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="traces"):
        figures.write_comparison_figures([], tmp_path, effort_limit_Nm=LIMIT_NM, title="x")


def _live_figures() -> int:
    gc.collect()
    return sum(isinstance(o, Figure) for o in gc.get_objects())


def test_calls_from_threads_and_in_a_row_free_every_figure(tmp_path: Path) -> None:
    """Two threads draw at once, then one more call: no error, no Figure left alive, no
    pyplot figure, the backend untouched. (Each grid takes ~0.5 s to draw, hence so few calls;
    counting live Figures catches a leak on the first call.)"""
    import matplotlib.pyplot as plt

    backend = matplotlib.get_backend()
    before = _live_figures()
    errors: list[BaseException] = []

    def work(k: int) -> None:
        try:
            figures.write_comparison_figures(
                [("a", _trace(30, seed=k))],
                tmp_path / str(k),
                effort_limit_Nm=LIMIT_NM,
                title="t",
                dpi=20,
            )
        except BaseException as e:  # handed to the main thread
            errors.append(e)

    threads = [threading.Thread(target=work, args=(k,)) for k in range(2)]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    work(2)
    assert errors == []
    for k in range(3):
        assert _png_size(tmp_path / str(k) / "compare_joints.png") == (200, 160)  # dpi = 20
    assert plt.get_fignums() == []
    assert _live_figures() == before
    assert matplotlib.get_backend() == backend
