"""``teleop experiment``: the paper's experiments in one process, in simulated time."""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path
from typing import Any

from teleop.control.estimator import GRADIENT_MODES
from teleop.errors import ConfigError
from teleop.experiment.scenario import PRESETS, Scenario, preset

FLAG_HELP = {
    "delay": "true constant delay D on the command path [s]",
    "initial_estimate": "initial delay estimate D̂0 [s] (also the stationary lead-in)",
}


def add_scenario_flags(p: argparse.ArgumentParser) -> None:
    """The flags shared by ``teleop experiment`` and ``teleop demo``."""
    p.add_argument("preset", nargs="?", help=f"one of {', '.join(PRESETS)} (default: custom)")
    p.add_argument("--delay", type=float, help=FLAG_HELP["delay"])
    p.add_argument("--initial-estimate", type=float, help=FLAG_HELP["initial_estimate"])
    p.add_argument("--no-adapt", action="store_true", help="keep D̂ fixed at D̂0")
    p.add_argument("--no-predictor", action="store_true", help="κ on the current state")
    p.add_argument("--gamma", type=float, help="adaptation rate γ of (33) (default 40)")
    p.add_argument("--beta", type=float, help="replay length β of (21) [s] (default 0.1)")
    p.add_argument("--rate", type=float, help="command rate [Hz] (default 100)")
    p.add_argument("--physics-rate", type=float, help="plant RK4 rate [Hz] (default 1000)")
    p.add_argument("--gradient", choices=GRADIENT_MODES, help="∂X_P/∂D̂ (default identity)")
    p.add_argument("--d-min", type=float, help="projection lower bound D_min [s] (default 0)")
    p.add_argument("--d-max", type=float, help="projection upper bound D_max [s] (default 2)")
    p.add_argument("--k1", type=float, help="gain k1 of (92) (default 5)")
    p.add_argument("--k2", type=float, help="gain k2 of (92) (default 5)")
    p.add_argument("--duration", type=float, help="simulated length [s] (default: lead-in + 6)")
    p.add_argument("--waypoints", type=Path, help="TOML/JSON waypoint file (see README)")
    p.add_argument("--repeat", type=int, help="do the motion N times back to back (default 1)")
    p.add_argument("--link-set", action="append", default=[], metavar="KEY=VALUE",
                   help="command-path impairment beyond --delay, as `teleop link --set` "
                   "takes it, e.g. jitter=normal jitter_std_s=0.005 (repeatable)")  # fmt: skip


#: Dataclass field -> the flag that sets it, so that errors name what the user typed.
FIELD_FLAGS = {
    "delay": "--delay",
    "initial_estimate_s": "--initial-estimate",
    "gamma": "--gamma",
    "beta_s": "--beta",
    "rate_hz": "--rate",
    "physics_rate_hz": "--physics-rate",
    "d_min_s": "--d-min",
    "d_max_s": "--d-max",
    "k1": "--k1",
    "k2": "--k2",
    "duration": "--duration",
    "repeat": "--repeat",
}


SCENARIO_FLAGS = (
    ("delay", "--delay"), ("initial_estimate", "--initial-estimate"), ("gamma", "--gamma"),
    ("beta", "--beta"), ("rate", "--rate"), ("physics_rate", "--physics-rate"),
    ("gradient", "--gradient"), ("d_min", "--d-min"), ("d_max", "--d-max"), ("k1", "--k1"),
    ("k2", "--k2"), ("duration", "--duration"), ("waypoints", "--waypoints"),
    ("repeat", "--repeat"),
)  # fmt: skip


def scenario_argv(args: argparse.Namespace) -> tuple[str, ...]:
    """The scenario flags that were given, as a command line another process can parse."""
    out: list[str] = [args.preset] if args.preset else []
    for attr, flag in SCENARIO_FLAGS:
        value = getattr(args, attr)
        if value is not None:
            out += [flag, repr(value) if isinstance(value, float) else str(value)]
    if args.no_adapt:
        out.append("--no-adapt")
    if args.no_predictor:
        out.append("--no-predictor")
    for item in args.link_set:
        out += ["--link-set", item]
    return tuple(out)


def scenarios_from_args(args: argparse.Namespace) -> list[Scenario]:
    """The scenarios the flags describe: the preset's (or one custom run), flags applied.

    Raises:
        ConfigError: naming the flag (not the internal field) that holds a bad value.
    """
    try:
        return _scenarios(args)
    except ConfigError as exc:
        if exc.field in FIELD_FLAGS:
            raise ConfigError(FIELD_FLAGS[exc.field], exc.value, exc.requirement) from None
        raise


def _scenarios(args: argparse.Namespace) -> list[Scenario]:
    base = preset(args.preset) if args.preset else [Scenario()]
    out = []
    for s in base:
        est_changes: dict[str, Any] = {}
        for flag, fld in (("gamma", "gamma"), ("beta", "beta_s"), ("gradient", "gradient")):
            if getattr(args, flag) is not None:
                est_changes[fld] = getattr(args, flag)
        if args.d_min is not None:
            est_changes["d_min_s"] = args.d_min
        if args.d_max is not None:
            est_changes["d_max_s"] = args.d_max
        est = replace(s.controller.estimator, **est_changes)
        ctrl_changes: dict[str, Any] = {"estimator": est}
        if args.initial_estimate is not None:
            ctrl_changes["initial_estimate_s"] = args.initial_estimate
        if args.no_adapt:
            ctrl_changes["adapt"] = False
        if args.no_predictor:
            ctrl_changes["use_predictor"] = False
        for flag, fld in (("rate", "rate_hz"), ("k1", "k1"), ("k2", "k2")):
            if getattr(args, flag) is not None:
                ctrl_changes[fld] = getattr(args, flag)
        changes: dict[str, Any] = {"controller": replace(s.controller, **ctrl_changes)}
        if args.delay is not None:
            changes["delay_s"] = args.delay
        if args.duration is not None:
            changes["duration_s"] = args.duration
        if args.physics_rate is not None:
            changes["plant"] = replace(s.plant, physics_rate_hz=args.physics_rate)
        if args.waypoints is not None:
            changes["waypoints_file"] = str(args.waypoints)
        if args.repeat is not None:
            changes["repeat"] = args.repeat
        if args.link_set:
            changes["link_settings"] = tuple(args.link_set)
        out.append(replace(s, **changes))
    return out


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``teleop experiment`` to the root parser."""
    p = sub.add_parser(
        "experiment",
        help="run the paper's experiments in one process (simulated time)",
        description="Closed loop controller -> exact delay -> plant in simulated time. "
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
    from teleop.experiment.closed_loop import run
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
        metrics = scenario_metrics(result.trace, s, arm.effort_limit_Nm, result.wall_time_s)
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
    return (
        f"{name}: D={m['delay_true_s']:g} s  D̂0={m['delay_initial_s']:g} s  "
        f"D̂_final={m['delay_final_s']:.4f} s  settle={settle_txt}  "
        f"rms_last3s={m['rms_error_last3s_rad']:.4f} rad  max_err={m['max_error_rad']:.4f} rad  "
        f"saturated={100 * m['saturated_fraction']:.1f}%  diverged={m['diverged']}  "
        f"wall={m['wall_time_s']:.2f} s"
    )
