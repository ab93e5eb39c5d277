"""The stability-map report: where each controller holds the arm, and the fixed one's margin.

Part 1 of the spec maps the true delay D against the initial estimate D̂0 for the adaptive and
the fixed-estimate controller; part 2 runs the fixed controller at D̂0 = D + small offsets.

Figures: ``rms_map.png`` (RMS error of the last 3 s, log colour, one panel per controller),
``settle_map.png`` (D̂'s settle time), ``margin.png`` (every fixed run's offset D̂0 − D
against D, with the measured margins). ``report.md`` holds the tables.

A fixed run "holds" under a criterion: it did not diverge (criterion ``not diverged``), or it
did not diverge and its RMS error of the last 3 s is below :data:`RMS_OK_RAD` (criterion
``RMS``). The margin on one side of D (below: D̂0 < D, above: D̂0 > D) is the largest tested
|D̂0 − D| such that every tested offset on that side up to it (D̂0 = D included) holds; "fails
from" is the smallest tested offset that does not. An adaptive run "converges" when D̂ settles
(|D̂ − D| ≤ 10 ms from some time to the end, ``delay_settle_time_s``) and it does not diverge.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from teleop.sweep.studies import common
from teleop.sweep.studies.common import Results, fmt, key, md_table

#: A run holds the arm "within RMS" if its RMS error of the last 3 s is below this, in [rad]
#: (about 6 x the error of a run whose estimate is exact).
RMS_OK_RAD = 0.02
#: The operating point the paper (and the acceptance check) singles out, in [s].
FOCUS_DELAY_S = 0.9
#: The fixed controller's rows at FOCUS_DELAY_S are listed for every D̂0 up to this, in [s].
FOCUS_MAX_ESTIMATE_S = 0.7
#: The adaptive controller's row at FOCUS_DELAY_S is listed for this D̂0, in [s].
FOCUS_ADAPTIVE_ESTIMATE_S = 0.0

CONTROLLERS = ("adaptive", "fixed")
CRITERIA = ("not diverged", f"RMS < {fmt(RMS_OK_RAD)} rad")


def report(out: Path) -> Path:
    """Write the figures and ``report.md`` into ``out``; returns the report's path."""
    out = Path(out)
    res = common.load(out)
    controller = res.text("controller")
    on_map = res.part == 0 if res.doc.get("parts") else np.ones(res.n, bool)
    sections = [
        _maps(out, res, controller, on_map),
        _focus(res, controller),
        _margins(out, res, controller),
        _convergence(res, controller, on_map),
    ]
    return common.write_report(out, "Stability map: D x D̂0 x controller", sections, res)


def holds(res: Results) -> dict[str, np.ndarray]:
    """Per criterion: which rows hold the arm (error rows never do; see :func:`known`)."""
    rms = res.num("rms_error_last3s_rad")
    stable = res.ok
    return {CRITERIA[0]: stable, CRITERIA[1]: stable & (rms < RMS_OK_RAD)}


def converged(res: Results) -> np.ndarray:
    """Rows whose D̂ settled and that did not diverge."""
    return res.ok & res.known("delay_settle_time_s")


# --- maps --------------------------------------------------------------------------------


def _maps(out: Path, res: Results, controller: np.ndarray, on_map: np.ndarray) -> list[str]:
    rms = res.num("rms_error_last3s_rad")
    settle = res.num("delay_settle_time_s")
    present = [c for c in CONTROLLERS if np.any(on_map & (controller == c))]
    if not present:
        return ["## Maps", "", "No run of the D x D̂0 map is in the table."]
    xs = common.axis_values(res.num("initial_estimate_s")[on_map])
    ys = common.axis_values(res.num("delay_s")[on_map])

    def grid(values: np.ndarray, c: str) -> common.Cells:
        mask = on_map & (controller == c)
        return common.cells(res, mask, "initial_estimate_s", "delay_s", values, xs=xs, ys=ys)

    for name, values, log, label, cmap in (
        ("rms_map.png", rms, True, "RMS error of the last 3 s [rad]", "viridis"),
        ("settle_map.png", settle, False, "D̂ settle time [s]", "cividis"),
    ):
        grids = [grid(values, c) for c in present]
        norm = common.norm_for([g.value for g in grids], log=log)
        fig = common.figure((5.0 * len(present) + 1.0, 5.0), label + " over D x D̂0")
        axes = fig.subplots(1, len(present), squeeze=False)[0]
        image = None
        for ax, c, g in zip(axes, present, grids, strict=True):
            never = None
            if name == "settle_map.png":
                settled = grid(res.known("delay_settle_time_s").astype(float), c)
                never = (settled.runs > 0) & ~(settled.value > 0) & ~settled.error
            image = common.heatmap(ax, g, norm, cmap=cmap, xlabel="initial estimate D̂0 [s]",
                                   ylabel="true delay D [s]", title=c, unmarked=never)  # fmt: skip
            _diagonal(ax, g)
        fig.colorbar(image, ax=list(axes), label=label, shrink=0.9)
        common.save(fig, out / name)
    return [
        "## Maps",
        "",
        "![RMS error of the last 3 s](rms_map.png)",
        "",
        "![D̂ settle time](settle_map.png)",
        "",
        common.legend_note() + " In the settle-time map a dot marks a run whose D̂ never "
        "settled (|D̂ − D| > 10 ms at the end). The white line is D̂0 = D.",
    ]


def _diagonal(ax, g: common.Cells) -> None:
    """The line D̂0 = D in the categorical axes (interpolated between the ticks)."""
    if len(g.xs) < 2 or len(g.ys) < 2:
        return
    d = np.linspace(min(g.ys), max(g.ys), 50)
    ax.plot(np.interp(d, g.xs, range(len(g.xs)), left=np.nan, right=np.nan),
            np.interp(d, g.ys, range(len(g.ys))), color="white", lw=0.8, ls="--")  # fmt: skip


# --- the acceptance rows -----------------------------------------------------------------


def focus_rows(res: Results, controller: np.ndarray) -> tuple[list[int], list[int]]:
    """The adaptive rows at (FOCUS_DELAY_S, FOCUS_ADAPTIVE_ESTIMATE_S) and the fixed rows at
    FOCUS_DELAY_S with D̂0 ≤ FOCUS_MAX_ESTIMATE_S, ordered by D̂0."""
    d = res.num("delay_s")
    e = res.num("initial_estimate_s")
    at = np.array([key(v) == key(FOCUS_DELAY_S) for v in d])
    adaptive = [int(i) for i in np.nonzero(at & (controller == "adaptive"))[0]
                if key(e[i]) == key(FOCUS_ADAPTIVE_ESTIMATE_S)]  # fmt: skip
    fixed = [int(i) for i in np.nonzero(at & (controller == "fixed") & (e <= FOCUS_MAX_ESTIMATE_S
                                                                       + 1e-9))[0]]  # fmt: skip
    return adaptive, sorted(fixed, key=lambda i: e[i])


def _focus(res: Results, controller: np.ndarray) -> list[str]:
    adaptive, fixed = focus_rows(res, controller)
    rms, settle = res.num("rms_error_last3s_rad"), res.num("delay_settle_time_s")
    rows = []
    for i in [*adaptive, *fixed]:
        err = res.error[i]
        rows.append([
            controller[i], res.values("delay_s")[i], res.values("initial_estimate_s")[i],
            res.status[i], "?" if err else fmt(bool(res.diverged[i])), rms[i],
            res.values("max_error_rad")[i],
            "?" if err else fmt(bool(math.isfinite(settle[i]))), settle[i],
            res.values("delay_final_s")[i],
        ])  # fmt: skip
    lines = [
        f"## The paper's operating point, D = {fmt(FOCUS_DELAY_S)} s",
        "",
        f"The adaptive controller from D̂0 = {fmt(FOCUS_ADAPTIVE_ESTIMATE_S)} s, and the fixed "
        f"controller at every D̂0 ≤ {fmt(FOCUS_MAX_ESTIMATE_S)} s in the table ('?' marks an "
        "error row, whose outcome is unknown).",
        "",
        md_table(
            [
                "controller",
                "D [s]",
                "D̂0 [s]",
                "status",
                "diverged?",
                "RMS last 3 s [rad]",
                "max error [rad]",
                "settled?",
                "settle time [s]",
                "D̂ final [s]",
            ],
            rows,
        ),  # fmt: skip
        "",
    ]
    if not adaptive:
        lines.append("No adaptive run at this point is in the table.")
    for i in adaptive:
        if res.error[i]:
            lines.append("The adaptive run at this point is an error row.")
            continue
        settled = "settled" if math.isfinite(settle[i]) else "did not settle"
        lines.append(
            f"Adaptive, D̂0 = {fmt(res.num('initial_estimate_s')[i])} s: {res.status[i]}, D̂ "
            f"{settled}"
            + (f" at {fmt(settle[i])} s" if math.isfinite(settle[i]) else "")
            + f", RMS error of the last 3 s {fmt(rms[i])} rad."
        )
    done = [i for i in fixed if not res.error[i]]
    n_div = sum(bool(res.diverged[i]) for i in done)
    lines.append(
        f"Fixed, D̂0 ≤ {fmt(FOCUS_MAX_ESTIMATE_S)} s: {n_div} of {len(done)} runs diverged"
        + (f" ({len(fixed) - len(done)} error rows)." if len(done) < len(fixed) else ".")
    )
    return lines


# --- margins -----------------------------------------------------------------------------


def margins(res: Results, controller: np.ndarray) -> list[dict]:
    """Per D and side, per criterion: (holds up to, fails from, runs used), from every fixed run.

    Returns one dict per (D, side): ``delay_s``, ``side`` (below/above), ``tested`` (the
    offsets' count, D̂0 = D included), ``errors`` (error rows, left out) and per criterion
    ``(largest holding offset or None, smallest failing offset or None)`` under its name.
    """
    d, e = res.num("delay_s"), res.num("initial_estimate_s")
    fixed = (controller == "fixed") & np.isfinite(d) & np.isfinite(e)
    ok = holds(res)
    found = []
    for delay in common.axis_values(d[fixed]):
        at = fixed & np.array([key(v) == delay for v in d])
        offset = np.array([key(v - delay) for v in e])
        for side, sign in (("below", -1.0), ("above", 1.0)):
            mine = at & ((offset * sign > 0) | (offset == 0))
            used = mine & ~res.error
            row = {"delay_s": delay, "side": side, "tested": int(used.sum()),
                   "errors": int((mine & res.error).sum())}  # fmt: skip
            if not used.any() or not (used & (offset != 0)).any():
                continue
            for name, good in ok.items():
                size = np.abs(offset)
                order = sorted(set(size[used]))
                bad = [s for s in order if np.any(used & (size == s) & ~good)]
                fails = bad[0] if bad else None
                held = [s for s in order if fails is None or s < fails]
                row[name] = (held[-1] if held else None, fails)
            found.append(row)
    return found


def _margins(out: Path, res: Results, controller: np.ndarray) -> list[str]:
    found = margins(res, controller)
    if not found:
        return ["## Margin of the fixed controller", "", "No fixed run is in the table."]
    rows = [
        [m["delay_s"], m["side"], m["tested"], m["errors"], *(v for c in CRITERIA for v in m[c])]
        for m in found
    ]
    _margin_figure(out, res, controller, found)
    lines = [
        "## Margin of the fixed controller |D̂0 − D|",
        "",
        "From every fixed-estimate run (the map and the fine offsets of part 2). On each side "
        "of D, 'holds up to' is the largest tested |D̂0 − D| such that every tested offset on "
        "that side up to it holds the arm; 'fails from' the smallest tested offset that does "
        f"not ('—': none). Criteria: the run did not diverge; and its RMS error of the last "
        f"3 s is below {fmt(RMS_OK_RAD)} rad. 'holds up to' = 0 means only D̂0 = D holds.",
        "",
        md_table(
            [
                "D [s]",
                "side",
                "runs",
                "error rows",
                "not diverged: holds up to [s]",
                "not diverged: fails from [s]",
                "RMS: holds up to [s]",
                "RMS: fails from [s]",
            ],
            rows,
        ),  # fmt: skip
        "",
        "![margin of the fixed controller](margin.png)",
        "",
    ]
    for m in found:
        if m["delay_s"] == key(FOCUS_DELAY_S):
            held, fails = m[CRITERIA[0]]
            if held is None:
                lines.append(f"At D = {fmt(m['delay_s'])} s {m['side']} D, the fixed controller "
                             "fails even at the smallest tested offset.")  # fmt: skip
                continue
            lines.append(
                f"At D = {fmt(m['delay_s'])} s {m['side']} D, the fixed controller does not "
                f"diverge up to |D̂0 − D| = {fmt(held)} s"
                + (f" and diverges from {fmt(fails)} s." if fails is not None else
                   "; no tested offset on this side diverged.")
            )  # fmt: skip
    return lines


def _margin_figure(out: Path, res: Results, controller: np.ndarray, found: list[dict]) -> None:
    d, e = res.num("delay_s"), res.num("initial_estimate_s")
    rms = res.num("rms_error_last3s_rad")
    fixed = (controller == "fixed") & np.isfinite(d) & np.isfinite(e)
    fig = common.figure((8.0, 8.0), "Fixed-estimate controller: margin |D̂0 − D| against D")
    runs_ax, margin_ax = fig.subplots(2, 1, sharex=True)
    off = e - d
    kinds = (
        (fixed & res.ok & (rms < RMS_OK_RAD), "o", "tab:green", f"RMS < {fmt(RMS_OK_RAD)} rad"),
        (fixed & res.ok & ~(rms < RMS_OK_RAD), "o", "tab:orange",
         f"not diverged, RMS ≥ {fmt(RMS_OK_RAD)} rad"),
        (fixed & res.diverged, "x", "tab:red", "diverged"),
        (fixed & res.error, "s", "0.6", "error row"),
    )  # fmt: skip
    for mask, marker, color, label in kinds:
        if mask.any():
            runs_ax.scatter(d[mask], off[mask], marker=marker, color=color, s=22, label=label)
    runs_ax.axhline(0.0, color="0.6", lw=0.6)
    runs_ax.set_yscale("symlog", linthresh=0.01)
    runs_ax.set_ylabel("D̂0 − D [s] (symlog)")
    runs_ax.set_title("every fixed run", fontsize=10)
    runs_ax.legend(loc="best", fontsize=8)
    shift = {"below": -0.012, "above": 0.012}
    for crit, color in zip(CRITERIA, ("tab:blue", "tab:purple"), strict=True):
        for side, marker in (("below", "v"), ("above", "^")):
            mine = [m for m in found if m["side"] == side]
            x = np.array([m["delay_s"] + shift[side] * (1 if color == "tab:blue" else 2)
                          for m in mine])  # fmt: skip
            held = np.array([math.nan if m[crit][0] is None else m[crit][0] for m in mine])
            fails = np.array([math.nan if m[crit][1] is None else m[crit][1] for m in mine])
            margin_ax.plot(x, held, marker=marker, color=color, ls="none",
                           label=f"{side} D, {crit}: holds up to")  # fmt: skip
            margin_ax.vlines(x, np.nan_to_num(held), fails, color=color, lw=3, alpha=0.25)
    margin_ax.set_xlabel("true delay D [s]")
    margin_ax.set_ylabel("|D̂0 − D| [s]")
    margin_ax.set_title("margin per side (shaded: up to the smallest failing offset)",
                        fontsize=10)  # fmt: skip
    margin_ax.legend(loc="best", fontsize=7)
    for ax in (runs_ax, margin_ax):
        ax.grid(True, alpha=0.3)
    common.save(fig, out / "margin.png")


# --- convergence -------------------------------------------------------------------------


def _convergence(res: Results, controller: np.ndarray, on_map: np.ndarray) -> list[str]:
    d, e = res.num("delay_s"), res.num("initial_estimate_s")
    mine = on_map & (controller == "adaptive")
    if not mine.any():
        return ["## Where the adaptive law converges", "", "No adaptive run is in the table."]
    good = converged(res)
    settled = res.known("delay_settle_time_s")
    rows = []
    for delay in common.axis_values(d[mine]):
        at = mine & np.array([key(v) == delay for v in d])

        def listed(mask: np.ndarray) -> str:
            return ", ".join(fmt(v) for v in sorted(e[mask])) or common.MISSING

        conv = at & good
        rows.append([
            delay, int((at & ~res.error).sum()), int(conv.sum()),
            float(np.min(e[conv])) if conv.any() else None,
            float(np.max(e[conv])) if conv.any() else None,
            listed(at & ~res.error & ~settled), listed(at & res.diverged), listed(at & res.error),
        ])  # fmt: skip
    n, c = int((mine & ~res.error).sum()), int((mine & good).sum())
    return [
        "## Where the adaptive law converges",
        "",
        f"Converged (D̂ settled within 10 ms and the run did not diverge) in {c} of {n} "
        "adaptive runs of the map (error rows left out). Per D: the smallest and largest D̂0 "
        "from which it converged, and the D̂0 at which D̂ did not settle or the run diverged.",
        "",
        md_table(
            [
                "D [s]",
                "runs",
                "converged",
                "from D̂0 min [s]",
                "from D̂0 max [s]",
                "D̂0 not settled [s]",
                "D̂0 diverged [s]",
                "D̂0 error rows [s]",
            ],
            rows,
        ),  # fmt: skip
    ]
