"""The tracking report: how D̂ follows a delay that changes, on the command and the state path.

Each case of the spec is one run: a ramp, a step or a sinusoid of one path's delay d(t). The
report characterizes each from its settings (the path's d(t) sampled every millisecond: the
peak rate |dd/dt| outside jumps, the largest jump) and tabulates D̂'s lag and RMS error
against the true loop delay, the tracking error and the plant's held commands.

A run "keeps up" when it did not diverge, the plant did not end in HOLD and D̂'s RMS error
against the true delay over the run (``delay_rms_error_s``) is at most :data:`MAX_DELAY_RMS_S`;
D̂'s lag (``delay_lag_s``) is reported beside it, with the true loop delay for scale (on the
command path D̂ can see a change only through the states the affected commands produce, so its
lag there is expected to be of the order of the loop delay whatever the change; on the state
path the built-in controller measures a state's delay beyond the least from its stamp, so the
true delay it has to estimate there is the command path's plus the state path's least so far:
:mod:`teleop.loop.recorder`). It "catches
up" when |mean D̂ − D| over the last 3 s (``delay_bias_s``) is at most :data:`MAX_BIAS_S`.
Within each group of cases (path, kind, direction) ordered by severity (peak rate for ramps
and sinusoids, jump for steps), the report states the largest severity up to which every case
keeps up and the smallest at which one does not.

Figures: ``tracking_cases.png`` (per case: D̂'s lag, D̂'s RMS error, tracking RMS error),
``tracking_severity.png`` (lag and D̂ RMS error against the severity, per group).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from teleop.sim.gate import GateConfig
from teleop.sweep.studies import common
from teleop.sweep.studies.common import Results, fmt, md_table

#: A run keeps up if D̂'s RMS error against the true delay over the run is at most this, in
#: [s] (and it neither diverged nor ended in HOLD).
MAX_DELAY_RMS_S = 0.05
#: D̂ has caught up if its mean error over the last 3 s is at most this, in [s].
MAX_BIAS_S = 0.01
#: A change of d(t) faster than this is a jump (a step), in [s/s].
JUMP_RATE_S_PER_S = 5.0
#: d(t) is sampled this finely to characterize a case, in [s].
SAMPLE_S = 0.001
#: The length sampled when a row has no simulated time (an error row), in [s].
DEFAULT_SPAN_S = 10.0
PATHS = {"command": "link.", "state": "state_link."}


@dataclass(frozen=True)
class Change:
    """How one path's delay d(t) changes in a case.

    Attributes:
        path: ``command`` or ``state``.
        kind: The profile's kind (``ramp``, ``steps``, ``sinusoid``, ...).
        start_s, end_s, low_s, high_s: d at t = 0 and at the end, its min and max, in [s].
        rate: Peak |dd/dt| outside jumps, in [s/s].
        jump_s: The largest jump (signed), 0 if none, in [s].
    """

    path: str
    kind: str
    start_s: float
    end_s: float
    low_s: float
    high_s: float
    rate: float
    jump_s: float

    @property
    def direction(self) -> str:
        if self.kind == "sinusoid" or math.isclose(self.start_s, self.end_s, abs_tol=1e-9):
            return "±"
        return "up" if self.end_s > self.start_s else "down"

    @property
    def severity(self) -> float:
        """|jump| for steps, else the peak rate."""
        return abs(self.jump_s) if self.jump_s else self.rate

    @property
    def unit(self) -> str:
        return "s" if self.jump_s else "s/s"

    @property
    def group(self) -> str:
        return f"{self.path} path, {self.kind} {self.direction}"

    @property
    def label(self) -> str:
        if self.direction == "±":
            return f"{self.kind} {fmt(self.low_s)}–{fmt(self.high_s)} s"
        return f"{self.kind} {fmt(self.start_s)}→{fmt(self.end_s)} s"


def change_of(bundle: str, path: str, span_s: float) -> Change | None:
    """The change a case's bundle makes to ``path``'s delay over ``span_s``; None if none."""
    config = common.link_config(bundle, PATHS[path])
    if config is None:
        return None
    t = np.arange(0.0, span_s + SAMPLE_S / 2, SAMPLE_S)
    d = np.array([config.profile.delay_at(float(v)) for v in t])
    step = np.diff(d)
    jumps = np.abs(step) > JUMP_RATE_S_PER_S * SAMPLE_S
    smooth = np.abs(step[~jumps]) / SAMPLE_S
    jump = step[jumps][np.argmax(np.abs(step[jumps]))] if jumps.any() else 0.0
    return Change(path, config.profile.kind, float(d[0]), float(d[-1]), float(d.min()),
                  float(d.max()), float(smooth.max()) if smooth.size else 0.0,
                  float(jump))  # fmt: skip


def cases(res: Results) -> list[tuple[int, str, Change | None]]:
    """(row, case text, change) of every row that is a case of a path."""
    span = res.num("sim_time_s")
    found = []
    for i in range(res.n):
        for path in PATHS:
            bundle = res.values(path)[i]
            if bundle is not None:
                s = span[i] if math.isfinite(span[i]) else DEFAULT_SPAN_S
                found.append((i, str(bundle), change_of(str(bundle), path, s)))
                break
    return found


def keeps_up(res: Results) -> np.ndarray:
    """Rows that did not diverge or end in HOLD and whose D̂ RMS error is within the limit."""
    return res.ok & ~res.flag("hold") & (res.num("delay_rms_error_s") <= MAX_DELAY_RMS_S)


def caught_up(res: Results) -> np.ndarray:
    return res.ok & (np.abs(res.num("delay_bias_s")) <= MAX_BIAS_S)


def report(out: Path) -> Path:
    """Write the figures and ``report.md`` into ``out``; returns the report's path."""
    out = Path(out)
    res = common.load(out)
    found = cases(res)
    good, caught = keeps_up(res), caught_up(res)
    gap = GateConfig().max_gap_s
    rows = []
    for n, (i, _, ch) in enumerate(found, start=1):
        err = bool(res.error[i])
        rows.append([
            n, ch.path if ch else "?", ch.label if ch else common.MISSING,
            ch.rate if ch else None, ch.jump_s if ch and ch.jump_s else None,
            res.status[i], res.values("delay_true_s")[i], res.values("delay_lag_s")[i],
            res.values("delay_rms_error_s")[i],
            res.values("delay_bias_s")[i], res.values("rms_error_rad")[i],
            res.values("rms_error_last3s_rad")[i], res.values("commands_held")[i],
            res.values("commands_out_of_order")[i], res.values("hold")[i],
            "?" if err else fmt(bool(good[i])), "?" if err else fmt(bool(caught[i])),
        ])  # fmt: skip
    table = md_table(
        ["#", "path", "d(t)", "peak rate [s/s]", "jump [s]", "status", "D at end [s]", "D̂ lag [s]",
         "D̂ RMS error [s]", "D̂ bias last 3 s [s]", "RMS error [rad]", "RMS last 3 s [rad]",
         "held", "out of order", "HOLD at end", "keeps up?", "caught up?"], rows,
    )  # fmt: skip
    settings = md_table(["#", "case (as in the spec)"], [[n, f"`{b}`"] for n, (_, b, _) in
                                                         enumerate(found, start=1)])  # fmt: skip
    if found:
        _figures(out, res, found, good)
    sections = [
        [
            "## Criteria",
            "",
            "A run keeps up when it did not diverge, the plant did not end in HOLD and D̂'s RMS "
            f"error against the true delay over the run is at most {fmt(MAX_DELAY_RMS_S)} s; "
            "it has caught up when |mean D̂ − D| over the last 3 s "
            f"is at most {fmt(MAX_BIAS_S)} s. A change of d(t) faster than "
            f"{fmt(JUMP_RATE_S_PER_S)} s/s counts as a jump. The plant's watchdog gap is "
            f"{fmt(gap)} s (its default): a step up of the command path's delay larger than "
            "that leaves a gap without commands.",
        ],
        ["## Cases", "", table, "", settings],
        ["## Where the adaptive law stops keeping up", "", *_verdicts(res, found, good, gap)],
        [
            "## Figures",
            "",
            "![per case](tracking_cases.png)",
            "",
            "![against severity](tracking_severity.png)",
        ],
    ]
    return common.write_report(out, "Tracking a time-varying delay", sections, res)


def _verdicts(
    res: Results, found: list[tuple[int, str, Change | None]], good: np.ndarray, gap: float
) -> list[str]:
    groups: dict[str, list[tuple[int, Change]]] = {}
    for i, _, ch in found:
        if ch is not None and not res.error[i]:
            groups.setdefault(ch.group, []).append((i, ch))
    if not groups:
        return ["No case with metrics is in the table."]
    lag, drms = res.num("delay_lag_s"), res.num("delay_rms_error_s")
    lines = []
    for name, members in groups.items():
        members.sort(key=lambda m: m[1].severity)
        unit = members[0][1].unit
        what = "jump" if unit == "s" else "peak rate"
        failing = [(i, ch) for i, ch in members if not good[i]]
        passing = [(i, ch) for i, ch in members
                   if not failing or ch.severity < failing[0][1].severity]  # fmt: skip
        tested = ", ".join(fmt(ch.severity) for _, ch in members)
        head = f"- {name} ({what}s tested: {tested} {unit}): "
        if not failing:
            worst = max(lag[i] for i, _ in members)
            lines.append(head + f"keeps up at every tested {what}, up to "
                         f"{fmt(members[-1][1].severity)} {unit} (largest D̂ lag "
                         f"{fmt(worst)} s).")  # fmt: skip
            continue
        i, ch = failing[0]
        why = f"{res.status[i]}, D̂ lag {fmt(lag[i])} s, D̂ RMS error {fmt(drms[i])} s"
        if res.flag("hold")[i]:
            why += ", the plant ended in HOLD"
        if not passing:
            lines.append(head + f"does not keep up even at the smallest, {fmt(ch.severity)} "
                         f"{unit} ({why}).")  # fmt: skip
        else:
            lines.append(head + f"keeps up up to {fmt(passing[-1][1].severity)} {unit}; not "
                         f"from {fmt(ch.severity)} {unit} on ({why}).")  # fmt: skip
    lines.append("")
    truth = res.num("delay_true_s")
    for path in PATHS:
        mine = [i for i, _, ch in found if ch is not None and ch.path == path and not res.error[i]]
        lags = lag[mine][np.isfinite(lag[mine])] if mine else np.zeros(0)
        if lags.size:
            lines.append(
                f"D̂'s lag over the {path}-path cases: {fmt(lags.min())}–{fmt(lags.max())} s "
                f"(median {fmt(float(np.median(lags)))} s); the true delay to estimate at "
                "their end: "
                f"{fmt(np.nanmin(truth[mine]))}–{fmt(np.nanmax(truth[mine]))} s."
            )
    held = [i for i, _, ch in found if ch is not None and res.flag("hold")[i]]
    if held:
        jumps = ", ".join(f"#{n}" for n, (i, _, _) in enumerate(found, start=1) if i in set(held))
        lines += ["", f"Runs that ended in HOLD (watchdog gap {fmt(gap)} s): {jumps}."]
    return lines


def _figures(
    out: Path, res: Results, found: list[tuple[int, str, Change | None]], good: np.ndarray
) -> None:
    idx = [i for i, _, _ in found]
    names = [f"#{n} {ch.path[:3]} {ch.label}" if ch else f"#{n}"
             for n, (_, _, ch) in enumerate(found, start=1)]  # fmt: skip
    y = np.arange(len(idx))
    fig = common.figure((13.0, 0.35 * len(idx) + 2.0), "Time-varying delay: per case")
    axes = fig.subplots(1, 3, sharey=True)
    for ax, (col, label, limit) in zip(axes, (
        ("delay_lag_s", "D̂ lag [s]", None),
        ("delay_rms_error_s", "D̂ RMS error against D [s]", MAX_DELAY_RMS_S),
        ("rms_error_rad", "RMS tracking error [rad]", None),
    ), strict=True):  # fmt: skip
        v = res.num(col)[idx]
        colors = ["0.7" if res.error[i] else ("tab:blue" if good[i] else "tab:red") for i in idx]
        ax.barh(y, np.nan_to_num(v), color=colors)
        for k, i in enumerate(idx):
            if res.error[i]:
                ax.text(0, y[k], " err", va="center", fontsize=7)
            elif res.diverged[i]:
                ax.text(np.nan_to_num(v[k]), y[k], " diverged", va="center", fontsize=7)
        if limit is not None:
            ax.axvline(limit, color="0.4", ls="--", lw=0.8, label="limit")
            ax.legend(loc="lower right", fontsize=7)
        ax.set_xlabel(label)
        ax.grid(True, axis="x", alpha=0.3)
    axes[0].set_yticks(y, names, fontsize=7)
    axes[0].invert_yaxis()
    fig.text(0.01, 0.005, "blue: keeps up, red: does not, grey: error row", fontsize=8)
    common.save(fig, out / "tracking_cases.png")

    fig = common.figure((11.0, 8.0), "Time-varying delay: D̂ against the severity of the change")
    grid = fig.subplots(2, 2)
    markers = "osD^v<>p*h"
    changes = [ch for _, _, ch in found if ch is not None]
    for c, (steps, xlabel) in enumerate(((False, "peak rate of d(t) [s/s]"),
                                         (True, "jump of d(t) [s]"))):  # fmt: skip
        groups = sorted({ch.group for ch in changes if bool(ch.jump_s) == steps})
        for r, (col, label, limit) in enumerate((("delay_lag_s", "D̂ lag [s]", None),
                                                 ("delay_rms_error_s", "D̂ RMS error [s]",
                                                  MAX_DELAY_RMS_S))):  # fmt: skip
            ax, v = grid[r, c], res.num(col)
            for g, name in enumerate(groups):
                pts = sorted((ch.jump_s if steps else ch.rate, v[i]) for i, _, ch in found
                             if ch is not None and ch.group == name)  # fmt: skip
                xs, ys = zip(*pts, strict=True)
                ax.plot(xs, ys, marker=markers[g % len(markers)], lw=1, label=name)
            if limit is not None:
                ax.axhline(limit, color="0.4", ls="--", lw=0.8, label="keep-up limit")
            ax.set_xlabel(xlabel)
            ax.set_ylabel(label)
            ax.grid(True, alpha=0.3)
            if groups:
                ax.legend(fontsize=7, loc="best")
        grid[0, c].set_title("steps" if steps else "ramps and sinusoids", fontsize=10)
    common.save(fig, out / "tracking_severity.png")
