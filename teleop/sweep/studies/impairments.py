"""The impairments report: jitter x loss x reordering on the command path, D̂ adapting.

Per run: D̂'s bias over the last 3 s (``delay_bias_s``), the tracking error, the plant's held
commands and whether it ended in HOLD, and the commands the link dropped. The jitter and loss
of a case are named from its settings (the link's model kinds and parameters).

D̂ is "unbiased" when |bias| is at most :data:`MAX_BIAS_S`; a run "tracks" when it did not
diverge and its RMS error of the last 3 s is below :data:`RMS_OK_RAD`.

Figures: ``impairments_bias.png``, ``impairments_rms.png``, ``impairments_held.png``: heat
maps jitter x loss, one panel per reordering setting.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.colors import SymLogNorm

from teleop.sweep.studies import common
from teleop.sweep.studies.common import Results, fmt, md_table

#: D̂ counts as unbiased if |mean D̂ − D| over the last 3 s is at most this, in [s].
MAX_BIAS_S = 0.01
#: A run tracks if it did not diverge and its RMS error of the last 3 s is below this, in [rad].
RMS_OK_RAD = 0.02
JITTER, LOSS, REORDER = "jitter_model", "loss_model", "link.reorder"


def model_names(res: Results, column: str, family: str) -> dict[str, str]:
    """Case text → the name of the jitter / loss model it sets (its text if it sets none)."""
    names = {}
    for text in dict.fromkeys(t for t in res.text(column) if t):
        config = common.link_config(text)
        names[text] = common.describe(getattr(config, family)) if config else text
    return names


def report(out: Path) -> Path:
    """Write the figures and ``report.md`` into ``out``; returns the report's path."""
    out = Path(out)
    res = common.load(out)
    jitter, loss = res.text(JITTER), res.text(LOSS)
    reorder = np.array([fmt(v) if v is not None else "" for v in res.values(REORDER)])
    jn, ln = model_names(res, JITTER, "jitter"), model_names(res, LOSS, "loss")
    bias = res.num("delay_bias_s")
    rms = res.num("rms_error_last3s_rad")
    unbiased = ~res.error & (np.abs(bias) <= MAX_BIAS_S)
    tracks = res.ok & (rms < RMS_OK_RAD)
    rows = [
        [jn.get(jitter[i], jitter[i]), ln.get(loss[i], loss[i]), reorder[i], res.status[i],
         bias[i], res.values("delay_rms_error_s")[i], res.values("rms_error_rad")[i], rms[i],
         res.values("commands_held")[i], res.values("hold")[i], res.values("commands_dropped")[i],
         res.values("commands_out_of_order")[i], res.values("commands_stale")[i]]
        for i in range(res.n)
    ]  # fmt: skip
    table = md_table(
        ["jitter", "loss", "reorder", "status", "D̂ bias [s]", "D̂ RMS error [s]",
         "RMS error [rad]", "RMS last 3 s [rad]", "held", "HOLD at end", "dropped",
         "out of order", "stale"], rows,
    )  # fmt: skip
    figures = _figures(out, res, jitter, loss, reorder, jn, ln)
    done = ~res.error
    hold = res.flag("hold")
    summary = [
        f"D̂ unbiased (|bias| ≤ {fmt(MAX_BIAS_S)} s) in {int(unbiased.sum())} of "
        f"{int(done.sum())} runs with metrics; the run tracks (not diverged, RMS of the last "
        f"3 s < {fmt(RMS_OK_RAD)} rad) in {int(tracks.sum())}; {int((done & hold).sum())} "
        f"ended in HOLD. Of the {int((done & ~hold).sum())} runs that did not end in HOLD, "
        f"D̂ is unbiased in {int((unbiased & ~hold).sum())}.",
    ]
    if np.isfinite(bias).any():
        k = int(np.nanargmax(np.abs(bias)))
        summary.append(
            f"The largest |bias| is {fmt(abs(bias[k]))} s (jitter {jn.get(jitter[k], jitter[k])},"
            f" loss {ln.get(loss[k], loss[k])}, reorder {reorder[k]}; ended in HOLD: "
            f"{fmt(bool(hold[k]))})."
        )
    groups = [
        (JITTER, jitter, jn, "jitter"),
        (LOSS, loss, ln, "loss"),
        (REORDER, reorder, None, "reorder"),
    ]
    by_factor = []
    for _, values, names, label in groups:
        for v in dict.fromkeys(x for x in values if x):
            mine = done & (values == v)
            by_factor.append([
                label, names.get(v, v) if names else v, int(mine.sum()),
                _mean(bias[mine]), _mean(np.abs(bias[mine])), _mean(rms[mine]),
                _mean(res.num("commands_held")[mine]), int((mine & hold).sum()),
                int((mine & res.diverged).sum()),
            ])  # fmt: skip
    factor_table = md_table(
        ["factor", "value", "runs", "mean D̂ bias [s]", "mean abs. D̂ bias [s]",
         "mean RMS last 3 s [rad]", "mean held", "ended in HOLD", "diverged"], by_factor,
    )  # fmt: skip
    sections = [
        ["## Summary", "", *summary, "", "Per factor (over the other two; error rows left out):",
         "", factor_table],
        ["## Figures", "", *[f"![{p.stem}]({p.name})" + "\n" for p in figures],
         common.legend_note()],
        ["## Every run", "", table],
    ]  # fmt: skip
    return common.write_report(out, "Impairments: jitter x loss x reordering", sections, res)


def _mean(v: np.ndarray) -> float | None:
    v = v[np.isfinite(v)]
    return float(np.mean(v)) if v.size else None


def _figures(out, res, jitter, loss, reorder, jn, ln) -> list[Path]:
    """Heat maps jitter (x) x loss (y), one panel per reorder value."""
    j_axis = list(dict.fromkeys(x for x in jitter if x))
    l_axis = list(dict.fromkeys(x for x in loss if x))
    r_axis = list(dict.fromkeys(x for x in reorder if x)) or [""]
    if not j_axis or not l_axis:
        return []
    # Categorical axes: each case's position stands in for its value.
    jx = np.array([j_axis.index(x) if x in j_axis else np.nan for x in jitter], dtype=float)
    ly = np.array([l_axis.index(x) if x in l_axis else np.nan for x in loss], dtype=float)
    columns = {**res.columns, "_j": list(jx), "_l": list(ly)}
    grid_res = Results(columns, res.part, res.doc)
    paths = []
    for name, column, log, label, cmap in (
        ("impairments_bias.png", "delay_bias_s", False, "D̂ bias, last 3 s [s]", "coolwarm"),
        ("impairments_rms.png", "rms_error_last3s_rad", True, "RMS error of the last 3 s [rad]",
         "viridis"),
        ("impairments_held.png", "commands_held", False, "commands held (HOLD)", "magma"),
    ):  # fmt: skip
        values = grid_res.num(column)
        grids = [
            common.cells(grid_res, reorder == r, "_j", "_l", values,
                         xs=range(len(j_axis)), ys=range(len(l_axis)))
            for r in r_axis
        ]  # fmt: skip
        norm = common.norm_for([g.value for g in grids], log=log)
        if column == "delay_bias_s":  # centred on zero, linear within the unbiased band
            top = max(abs(norm.vmin), abs(norm.vmax), 2 * MAX_BIAS_S)
            norm = SymLogNorm(MAX_BIAS_S, vmin=-top, vmax=top)
        fig = common.figure((12.0, 3.8 * len(r_axis) + 1.0), label + ": jitter x loss")
        axes = fig.subplots(len(r_axis), 1, squeeze=False)[:, 0]
        image = None
        for ax, r, g in zip(axes, r_axis, grids, strict=True):
            image = common.heatmap(ax, g, norm, cmap=cmap, xlabel="jitter", ylabel="loss",
                                   title=f"reorder = {r}", annotate=_short)  # fmt: skip
            ax.set_xticks(range(len(j_axis)), [_wrap(jn.get(x, x)) for x in j_axis], fontsize=7)
            ax.set_yticks(range(len(l_axis)), [_wrap(ln.get(x, x)) for x in l_axis], fontsize=7)
        fig.colorbar(image, ax=list(axes), label=label, shrink=0.9)
        paths.append(common.save(fig, out / name))
    return paths


def _short(v: float) -> str:
    return fmt(v, 2)


def _wrap(name: str) -> str:
    """A model's name on several lines (kind, then one parameter a line), for tick labels."""
    return name.replace(" ", "\n")
