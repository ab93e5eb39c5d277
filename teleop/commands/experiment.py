"""``teleop experiment``: the paper's experiments in one process, in simulated time."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from teleop.experiment.flags import add_scenario_flags, scenarios_from_args


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``teleop experiment`` to the root parser."""
    p = sub.add_parser(
        "experiment",
        help="run the paper's experiments in one process (simulated time)",
        description="The plant, link and operator loops of `teleop demo` in one process, on an "
        "in-memory bus in simulated time (lockstep): exact delays, deterministic. "
        "Presets: paper-under (D=0.9, D̂0=0), paper-over (D=0.4, D̂0=0.9), "
        "paper-fixed (no adaptation, D=0.9, D̂0 in 0.9/0.85/0.8/0.78).",
    )
    add_scenario_flags(p)
    p.add_argument("--out", type=Path, help="write each run's folder under DIR")
    p.add_argument("--no-recording", action="store_true", help="skip recording.rrd")
    p.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    p.add_argument("--json", action="store_true", help="print the metrics as JSON lines")
    p.set_defaults(func=run_command)


def run_command(args: argparse.Namespace) -> int:
    """Run the scenarios, write their outputs, print a summary."""
    from teleop.experiment.in_process import run
    from teleop.experiment.metrics import scenario_metrics
    from teleop.experiment.outputs import write_run
    from teleop.experiment.progress import ProgressBar
    from teleop.experiment.reference import reference_for
    from teleop.experiment.waypoints import check_feasible
    from teleop.robot import load_arm

    scenarios = scenarios_from_args(args)
    arm = load_arm()
    results = []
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
        if args.out is not None:
            write_run(
                args.out / s.name,
                result,
                metrics,
                arm,
                recording=not args.no_recording,
                figures=not args.no_figures,
            )
        results.append((s, result, metrics))
        if args.json:
            print(json.dumps({"name": s.name, **metrics}), flush=True)
        else:
            print(summary_line(s.name, metrics), flush=True)
    if args.out is not None and len(results) > 1 and not args.no_figures:
        from teleop.experiment.figures import write_comparison_figures

        labelled = [(f"D̂0 = {s.controller.initial_estimate_s:g} s", r.trace) for s, r, _ in results]
        folder = args.out / f"{args.preset or 'custom'}-comparison"
        folder.mkdir(parents=True, exist_ok=True)
        write_comparison_figures(
            labelled, folder, effort_limit_Nm=arm.effort_limit_Nm, title=args.preset or "runs"
        )
    if args.out is not None:
        print(f"outputs written under {args.out}/", file=sys.stderr)
    return 0


def summary_line(name: str, m: dict[str, Any]) -> str:
    """One human-readable line of a run's key metrics."""
    settle = m["delay_settle_time_s"]
    settle_txt = "never" if settle is None else f"{settle:.2f} s"
    d_true = "?" if m["delay_true_s"] is None else f"{m['delay_true_s']:g}"
    return (
        f"{name}: D={d_true} s  D̂0={m['delay_initial_s']:g} s  "
        f"D̂_final={m['delay_final_s']:.4f} s  settle={settle_txt}  "
        f"rms_last3s={m['rms_error_last3s_rad']:.4f} rad  max_err={m['max_error_rad']:.4f} rad  "
        f"saturated={100 * m['saturated_fraction']:.1f}%  diverged={m['diverged']}  "
        f"wall={m['wall_time_s']:.2f} s"
    )
