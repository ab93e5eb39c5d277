"""``teleop demo``: plant, link, operator and viewer as separate processes over Zenoh."""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path

from teleop.commands.experiment import add_scenario_flags, scenario_argv, scenarios_from_args
from teleop.errors import ConfigError


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``teleop demo``."""
    p = sub.add_parser(
        "demo",
        help="run plant, link, operator and viewer as separate processes over Zenoh",
        description="Starts `teleop plant`, `teleop link`, `teleop viewer` and `teleop operator` "
        "as OS processes over Zenoh on loopback (peer mode, fixed endpoints, no multicast), "
        "runs the scenario (default: paper-under in realtime), writes the recording, the "
        "time series and metrics.json under --out, and stops every process.",
    )
    add_scenario_flags(p)
    p.add_argument("--clock", choices=("realtime", "lockstep"), default="realtime")
    p.add_argument("--out", type=Path, default=Path("recordings"), help="output folder")
    p.add_argument("--name", help="run folder name (default: <preset>-<clock>)")
    p.add_argument("--base-port", type=int, default=7447, help="first of 4 TCP ports")
    p.add_argument("--prefix", default="teleop/baxter", help="key-expression prefix")
    p.add_argument("--max-gap", type=float, default=0.2, help="plant watchdog gap [s]")
    p.add_argument("--max-age", type=float, default=2.0, help="plant stale age [s]")
    p.add_argument("--serve", action="store_true", help="also serve a web viewer (headless)")
    p.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    p.add_argument("--print-compose", action="store_true",
                   help="print docker-compose.yml (the same four processes in containers) "
                   "and exit")  # fmt: skip
    p.set_defaults(func=main, preset="paper-under")


def main(args: argparse.Namespace) -> int:
    """Plan, run, collect, summarize."""
    from teleop import orchestrate

    if args.print_compose:
        print(compose_text(), end="")
        return 0
    from teleop.transport.signals import install_termination_handlers

    install_termination_handlers()  # SIGTERM unwinds like Ctrl-C: the children are stopped
    from teleop.experiment.metrics import scenario_metrics
    from teleop.experiment.reference import reference_for, run_duration_s
    from teleop.experiment.trace import RunTrace
    from teleop.experiment.waypoints import check_feasible
    from teleop.robot import load_arm

    scenarios = scenarios_from_args(args)
    if len(scenarios) != 1:
        raise ConfigError("preset", args.preset, "the demo runs one scenario (not paper-fixed)")
    s = scenarios[0]
    arm = load_arm()
    traj = reference_for(s)
    check_feasible(arm, traj)
    duration = run_duration_s(s, traj)
    settings = orchestrate.DemoSettings(
        name=args.name or f"{args.preset or 'custom'}-{args.clock}",
        out_dir=args.out,
        clock=args.clock,
        scenario_args=scenario_argv(args),
        delay_s=s.delay_s,
        rate_hz=s.controller.rate_hz,
        duration_s=duration,
        link_settings=s.link_settings,
        base_port=args.base_port,
        prefix=args.prefix,
        viewer_args=("--serve",) if args.serve else (),
        max_gap_s=args.max_gap,
        max_age_s=args.max_age,
    )
    print(f"demo: {settings.clock} {settings.name}, {duration:.2f} s of scenario; logs in "
          f"{settings.run_dir / 'logs'}", file=sys.stderr)  # fmt: skip
    reports = orchestrate.run(settings)
    run_dir = settings.run_dir
    trace = RunTrace.read_csv(run_dir / "timeseries.csv")
    d_eff = effective_delay_s(reports["link"])
    d_true = s.delay_s if args.clock == "lockstep" or d_eff is None else d_eff
    trace = replace(trace, delay_true_s=trace.delay_true_s * 0 + d_true)
    metrics = scenario_metrics(
        trace, s, arm.effort_limit_Nm, float(reports["elapsed_s"]), delay_true_s=d_true
    )
    metrics.update(
        clock=args.clock,
        delay_configured_s=s.delay_s,
        delay_effective_s=d_eff,
        operator=reports["operator"],
        plant=reports["plant"],
        link=reports["link"],
    )
    (run_dir / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")
    if not args.no_figures:
        from teleop.experiment.figures import write_run_figures

        write_run_figures(trace, run_dir, effort_limit_Nm=arm.effort_limit_Nm,
                          title=f"{settings.name}: multi-process demo")  # fmt: skip
    from teleop.commands.experiment import summary_line

    print(summary_line(settings.name, metrics))
    op = reports["operator"]
    if op:
        p50, p99 = op.get("compute_time_p50_ms", 0.0), op.get("compute_time_p99_ms", 0.0)
        print(f"operator ticks {op.get('ticks')}, compute p50 {p50:.2f} ms, p99 {p99:.2f} ms, "
              f"deadline misses {op.get('deadline_misses')}")  # fmt: skip
    print(f"recording: {run_dir / 'recording.rrd'}  (open with: rerun {run_dir / 'recording.rrd'})")
    return 0


def compose_text() -> str:
    """docker-compose.yml's text: JSON, which is valid YAML, so the test needs no YAML parser."""
    from teleop.orchestrate import compose_document

    return json.dumps(compose_document(), indent=2) + "\n"


def effective_delay_s(link_report: dict) -> float | None:
    """The link-reported mean realized delay of delivered commands, if the report has it."""
    for path in (("command", "mean_realized_delay_s"), ("channels", "command",
                 "mean_realized_delay_s"), ("command", "realized_delay_mean_s")):  # fmt: skip
        node: object = link_report
        for key in path:
            node = node.get(key) if isinstance(node, dict) else None
        if isinstance(node, int | float):
            return float(node)
    return None
