"""The gains report: the adaptation rate γ and replay length β of (33), from both sides of D.

Per (D̂0, γ, β): D̂'s settle time (``delay_settle_time_s``, |D̂ − D| ≤ 10 ms to the end), its
overshoot past D (``delay_overshoot_s``) and the tracking error (whole run and last 3 s).

A setting "converges" when D̂ settles and the run does not diverge; it is "clean" when it also
overshoots by at most :data:`MAX_OVERSHOOT_S`. Per D̂0 the report names the fastest clean
setting and where the default (γ, β) of the estimator ranks.

Figures: ``gains_settle.png``, ``gains_overshoot.png``, ``gains_rms.png``: heat maps γ x β,
one panel per D̂0.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from teleop.control.estimator import EstimatorConfig
from teleop.sweep.studies import common
from teleop.sweep.studies.common import Results, fmt, key, md_table

#: A converged setting is clean if D̂ overshoots D by at most this, in [s].
MAX_OVERSHOOT_S = 0.01
GAMMA, BETA, START = "gamma", "beta_s", "initial_estimate_s"


def converged(res: Results) -> np.ndarray:
    return res.ok & res.known("delay_settle_time_s")


def clean(res: Results) -> np.ndarray:
    return converged(res) & (res.num("delay_overshoot_s") <= MAX_OVERSHOOT_S)


def report(out: Path) -> Path:
    """Write the figures and ``report.md`` into ``out``; returns the report's path."""
    out = Path(out)
    res = common.load(out)
    g, b, d0 = res.num(GAMMA), res.num(BETA), res.num(START)
    settle, over = res.num("delay_settle_time_s"), res.num("delay_overshoot_s")
    default = EstimatorConfig()
    conv, good = converged(res), clean(res)
    order = sorted(range(res.n), key=lambda i: (d0[i], g[i], b[i]))
    rows = [
        [res.values(START)[i], res.values(GAMMA)[i], res.values(BETA)[i], res.status[i],
         settle[i], over[i], res.values("delay_rms_error_s")[i], res.values("rms_error_rad")[i],
         res.values("rms_error_last3s_rad")[i], res.values("delay_final_s")[i],
         "?" if res.error[i] else fmt(bool(good[i]))]
        for i in order
    ]  # fmt: skip
    table = md_table(
        ["D̂0 [s]", "γ [1/s]", "β [s]", "status", "settle time [s]", "overshoot [s]",
         "D̂ RMS error [s]", "RMS error [rad]", "RMS last 3 s [rad]", "D̂ final [s]", "clean?"],
        rows,
    )  # fmt: skip
    summary = []
    for start in common.axis_values(d0):
        mine = np.array([key(v) == start for v in d0]) & ~res.error
        n = int(mine.sum())
        line = (
            f"- D̂0 = {fmt(start)} s: {int((mine & conv).sum())} of {n} settings converge, "
            f"{int((mine & good).sum())} cleanly (overshoot ≤ {fmt(MAX_OVERSHOOT_S)} s), "
            f"{int((mine & res.diverged).sum())} diverge."
        )
        best = [i for i in np.nonzero(mine & good)[0]]
        if best:
            i = min(best, key=lambda k: settle[k])
            line += (f" Fastest clean: γ = {fmt(g[i])} 1/s, β = {fmt(b[i])} s, settling at "
                     f"{fmt(settle[i])} s (overshoot {fmt(over[i])} s).")  # fmt: skip
        at_default = [
            i
            for i in np.nonzero(mine)[0]
            if key(g[i]) == key(default.gamma) and key(b[i]) == key(default.beta_s)
        ]
        for i in at_default:
            ranked = sorted((settle[k], k) for k in np.nonzero(mine & conv)[0])
            rank = next((r for r, (_, k) in enumerate(ranked, start=1) if k == i), None)
            place = (
                f"rank {rank} of {len(ranked)} converging by settle time"
                if rank
                else "not converging"
            )
            line += (f" The default (γ = {fmt(default.gamma)} 1/s, β = {fmt(default.beta_s)} s):"
                     f" {res.status[i]}, settle time {fmt(settle[i])} s, overshoot "
                     f"{fmt(over[i])} s ({place}).")  # fmt: skip
        summary.append(line)
    figures = _figures(out, res) if res.n else []
    sections = [
        ["## Summary", "", *(summary or ["No run is in the table."])],
        ["## Figures", "", *[f"![{p.stem}]({p.name})\n" for p in figures], common.legend_note()
         + " A dot in the settle-time map marks a setting whose D̂ never settled."],
        ["## Every setting", "", table],
    ]  # fmt: skip
    return common.write_report(out, "Adaptation gains γ x β", sections, res)


def _figures(out: Path, res: Results) -> list[Path]:
    starts = common.axis_values(res.num(START)) or [math.nan]
    d0 = res.num(START)
    paths = []
    for name, column, log, label, cmap in (
        ("gains_settle.png", "delay_settle_time_s", False, "D̂ settle time [s]", "cividis"),
        ("gains_overshoot.png", "delay_overshoot_s", False, "D̂ overshoot past D [s]", "magma"),
        ("gains_rms.png", "rms_error_rad", True, "RMS tracking error, whole run [rad]",
         "viridis"),
    ):  # fmt: skip
        values = res.num(column)
        masks = [np.array([key(v) == s if math.isfinite(s) else True for v in d0])
                 for s in starts]  # fmt: skip
        grids = [common.cells(res, m, GAMMA, BETA, values) for m in masks]
        norm = common.norm_for([gr.value for gr in grids], log=log)
        fig = common.figure((5.5 * len(starts) + 1.0, 4.5), label + ": γ x β")
        axes = fig.subplots(1, len(starts), squeeze=False)[0]
        image = None
        for ax, s, gr, m in zip(axes, starts, grids, masks, strict=True):
            never = None
            if column == "delay_settle_time_s":
                settled = common.cells(res, m, GAMMA, BETA, res.known(column).astype(float))
                never = (settled.runs > 0) & ~(settled.value > 0) & ~settled.error
            image = common.heatmap(ax, gr, norm, cmap=cmap, xlabel="γ [1/s]", ylabel="β [s]",
                                   title=f"D̂0 = {fmt(s)} s", annotate=_short,
                                   unmarked=never)  # fmt: skip
        fig.colorbar(image, ax=list(axes), label=label, shrink=0.9)
        paths.append(common.save(fig, out / name))
    return paths


def _short(v: float) -> str:
    return fmt(v, 2)
