"""``teleop experiment``: the paper's experiments in one process, in simulated time."""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from teleop.errors import TeleopError
from teleop.experiment.flags import add_scenario_flags, scenarios_from_args
from teleop.settings.flags import add_flags, build, flag

#: A run whose plant was in HOLD for more than this share of the time commands were coming is
#: not a valid experiment: the controller was not driving the arm. ``--allow-hold`` accepts it.
HOLD_LIMIT = 0.03


@dataclass(frozen=True)
class ExperimentOptions:
    """``teleop experiment``'s own flags (the scenario's are :mod:`teleop.experiment.flags`)."""

    out: Path | None = flag(None, metavar="DIR", help="write each run's folder under DIR")
    recording: bool = flag(True, help="write recording.rrd")
    figures: bool = flag(True, help="write the PNG figures")
    json: bool = flag(False, help="print the metrics as JSON lines")


VERDICT_HELP = (
    "A diverged run is a valid result of an experiment (exit 0; its summary says diverged=True). "
    f"A run whose plant held (HOLD) for more than {HOLD_LIMIT:.0%} of the time commands were "
    "coming, or that applied no command, is not a valid experiment: its outputs are written, "
    "then the command exits 2, unless --allow-hold."
)


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``teleop experiment`` to the root parser."""
    p = sub.add_parser(
        "experiment",
        help="run the paper's experiments in one process (simulated time)",
        description="The plant, link and operator loops of `teleop demo` in one process, on an "
        "in-memory bus in simulated time (lockstep): exact delays, deterministic. "
        "Presets: paper-under (D=0.9, D̂0=0), paper-over (D=0.4, D̂0=0.9), "
        "paper-fixed (no adaptation, D=0.9, D̂0 in 0.9/0.85/0.8/0.78). " + VERDICT_HELP,
    )
    add_scenario_flags(p)
    add_flags(p, ExperimentOptions)
    add_allow_hold(p)
    p.set_defaults(func=run_command)


def add_allow_hold(p: argparse.ArgumentParser) -> None:
    """``--allow-hold``, shared with ``teleop demo``."""
    p.add_argument(
        "--allow-hold",
        action="store_true",
        help=f"accept a run whose plant held for more than {HOLD_LIMIT:.0%}% of the commanded "
        "time (exit 0 instead of 2)",
    )


def invalid_reason(m: dict[str, Any], allow_hold: bool) -> str | None:
    """Why a run with metrics ``m`` is not a valid experiment, or None (see VERDICT_HELP)."""
    if m.get("commands_received") and not m.get("commands_applied"):
        return f"the plant applied none of the {m['commands_received']} commands it received"
    share = m.get("hold_share")
    if share is not None and share > HOLD_LIMIT and not allow_hold:
        return (
            f"the plant held for {m['hold_time_s']:.2f} s, {share:.1%} of the time commands were "
            f"coming (> {HOLD_LIMIT:.0%}), {m.get('commands_held')} commands held: not a valid "
            "experiment (--allow-hold accepts it)"
        )
    return None


def run_command(args: argparse.Namespace) -> int:
    """Run the scenarios, write their outputs, print a summary."""
    from teleop.experiment.in_process import run
    from teleop.experiment.metrics import scenario_metrics
    from teleop.experiment.outputs import write_run
    from teleop.experiment.progress import ProgressBar
    from teleop.experiment.reference import reference_for
    from teleop.experiment.waypoints import check_feasible
    from teleop.loop.plant import check_physics_rate
    from teleop.robot import load_arm

    opts = build(ExperimentOptions, args)
    scenarios = scenarios_from_args(args)
    for s in scenarios:
        check_physics_rate(s.plant.physics_rate_hz)
    arm = load_arm()
    results = []
    invalid = []
    for s in scenarios:
        traj = reference_for(s)
        check_feasible(arm, traj)
        result = run(arm, s, traj, progress=ProgressBar(f"{s.name:>18}"))
        metrics = scenario_metrics(
            result.trace,
            s,
            arm.effort_limit_Nm,
            result.wall_time_s,
            stopped_early=result.end_reason != "duration",
            reports=result.reports,
        )
        if (why := invalid_reason(metrics, args.allow_hold)) is not None:
            invalid.append(f"{s.name}: {why}")
        if opts.out is not None:
            write_run(
                opts.out / s.name,
                result,
                metrics,
                arm,
                recording=opts.recording,
                figures=opts.figures,
            )
        results.append((s, result, metrics))
        if opts.json:
            print(json.dumps({"name": s.name, **metrics}), flush=True)
        else:
            print(summary_line(s.name, metrics), flush=True)
    if opts.out is not None and len(results) > 1 and opts.figures:
        from teleop.experiment.figures import write_comparison_figures

        labelled = [(f"D̂0 = {s.controller.initial_estimate_s:g} s", r.trace) for s, r, _ in results]
        folder = opts.out / f"{args.preset or 'custom'}-comparison"
        folder.mkdir(parents=True, exist_ok=True)
        write_comparison_figures(
            labelled, folder, effort_limit_Nm=arm.effort_limit_Nm, title=args.preset or "runs"
        )
    if opts.out is not None:
        print(f"outputs written under {opts.out}/", file=sys.stderr)
    if invalid:
        raise TeleopError("; ".join(invalid))
    return 0


def summary_line(name: str, m: dict[str, Any]) -> str:
    """One human-readable line of a run's key metrics."""
    settle = m["delay_settle_time_s"]
    settle_txt = "never" if settle is None else f"{settle:.2f} s"
    d_true = "?" if m["delay_true_s"] is None else f"{m['delay_true_s']:g}"
    hold = ""
    bound = " (at its bound)" if m.get("delay_at_bound") else ""
    op = m.get("operator") or {}
    if op.get("overload_ticks"):  # realtime: ticks on which D̂ froze, the loop out of its period
        hold = f"overloaded={op['overload_ticks']}/{op.get('ticks')} ticks  "
    if m.get("hold_share") is not None:
        hold += (f"hold={m['hold_time_s']:.2f} s ({100 * m['hold_share']:.1f}%)  "
                f"held={m.get('commands_held')}/{m.get('commands_received')}  ")  # fmt: skip
    return (
        f"{name}: D={d_true} s  D̂0={m['delay_initial_s']:g} s  "
        f"D̂_final={m['delay_final_s']:.4f} s{bound}  settle={settle_txt}  "
        f"rms_last3s={m['rms_error_last3s_rad']:.4f} rad  max_err={m['max_error_rad']:.4f} rad  "
        f"saturated={100 * m['saturated_fraction']:.1f}%  diverged={m['diverged']}  {hold}"
        f"wall={m['wall_time_s']:.2f} s"
    )
