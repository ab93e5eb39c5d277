"""``teleop demo``: plant, link, operator and viewer as separate processes over Zenoh."""

from __future__ import annotations

import argparse
import json
import sys

from teleop.clock import ClockMode
from teleop.commands.experiment import HOLD_LIMIT, add_allow_hold
from teleop.demo.plan import DemoOptions
from teleop.errors import ConfigError, TeleopError
from teleop.experiment.flags import add_scenario_flags, scenarios_from_args
from teleop.messages import StateRoute
from teleop.settings.flags import add_flags, build

DESCRIPTION = (
    "Starts `teleop plant`, `teleop link`, `teleop viewer` and `teleop operator` "
    "as OS processes over Zenoh on loopback (peer mode, fixed endpoints, no multicast), "
    "runs the scenario (default: paper-under in realtime), writes the recording, the "
    "time series and metrics.json under --out, and stops every process. Every flag of "
    "`teleop experiment` works here; with --clock lockstep the result is teleop "
    "experiment's, bit for bit. Exit status: 0 a valid run that converged; 3 a valid run "
    "that diverged; 2 bad input, a process that failed, or a run that was not a valid "
    f"experiment: the plant held (HOLD) for more than {HOLD_LIMIT:.0%} of the time commands "
    "were coming (unless --allow-hold), or applied no command. Every process's report is "
    "written either way, and metrics.json says why (valid, invalid_reason)."
)

#: The exit status of a valid demo run that diverged (2 is bad input or an invalid run).
EXIT_DIVERGED = 3


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``teleop demo``."""
    from teleop.transport.zenoh_io import add_secure_flag

    p = sub.add_parser(
        "demo",
        help="run plant, link, operator and viewer as separate processes over Zenoh",
        description=DESCRIPTION,
    )
    add_scenario_flags(p)
    add_flags(p, DemoOptions)
    add_secure_flag(p)
    add_allow_hold(p)
    p.set_defaults(func=main, preset="paper-under")


def main(args: argparse.Namespace) -> int:
    """Plan, run, collect, summarize."""
    opts = build(DemoOptions, args)
    if opts.print_compose:
        print(compose_text(), end="")
        return 0
    from teleop.commands.experiment import invalid_reason, summary_line
    from teleop.demo import plan, run
    from teleop.experiment.metrics import scenario_metrics
    from teleop.experiment.reference import reference_for, run_duration_s
    from teleop.experiment.waypoints import check_feasible
    from teleop.host import on_hypervisor
    from teleop.loop.plant import check_physics_rate
    from teleop.loop.recorder import join_truth, truth_from_report
    from teleop.robot import load_arm
    from teleop.trace import RunTrace
    from teleop.transport.placement import (
        allowed_cpus,
        isolation,
        priority_unavailable,
    )
    from teleop.transport.signals import install_termination_handlers
    from teleop.transport.wakeup import limit_wakeup, unavailable

    install_termination_handlers()  # SIGTERM unwinds like Ctrl-C: the children are stopped
    scenarios = scenarios_from_args(args)
    if len(scenarios) != 1:
        raise ConfigError("preset", args.preset, "the demo runs one scenario (not paper-fixed)")
    s = scenarios[0]
    check_physics_rate(s.plant.physics_rate_hz)
    arm = load_arm()
    traj = reference_for(s)
    check_feasible(arm, traj)
    duration = run_duration_s(s, traj)
    clock = opts.clock
    states = plan.state_route(opts.states, clock, s.state_link)
    cpus_here = allowed_cpus()
    realtime = clock is ClockMode.REALTIME
    why_not_fifo = (
        priority_unavailable(max(plan.RT_PRIORITIES.values()))
        if realtime and opts.priority is not plan.Priority.OFF
        else None
    )
    cpus, rt_priority = plan.placement(opts.isolate, opts.priority, clock, cpus_here,
                                       why_not_fifo)  # fmt: skip
    for line in plan.placement_lines(opts.isolate, opts.priority, clock, cpus_here, cpus,
                                     rt_priority, why_not_fifo):  # fmt: skip
        print(f"demo: {line}", file=sys.stderr)
    split = None if cpus is None else isolation(cpus)
    why_not = unavailable()
    limit_us, declined = plan.wakeup_limit(opts.cpu_latency, clock, why_not,
                                           isolated=split is not None,
                                           period_s=s.controller.period_s,
                                           virtual=on_hypervisor())  # fmt: skip
    if limit_us is not None:
        limit_wakeup(limit_us)  # held by this process until it ends: the whole run
        print(f"demo: idle CPUs wake within {limit_us} µs while it runs (Linux PM QoS; "
              "--cpu-latency off to leave them to the system)", file=sys.stderr)  # fmt: skip
    elif declined is not None:
        print(f"demo: the CPUs' wake-up latency is left to the system: {declined}",
              file=sys.stderr)  # fmt: skip
    settings = plan.DemoSettings(
        name=opts.name or f"{args.preset or 'custom'}-{clock.value}",
        out_dir=opts.out_dir,
        clock=clock,
        scenario=s,
        duration_s=duration,
        base_port=opts.base_port,
        prefix=opts.prefix,
        viewer_args=("--serve",) if opts.serve else (),
        secure=args.secure,
        cpus=cpus,
        rt_priority=rt_priority,
        states=states,
    )
    if settings.states is StateRoute.DIRECT:
        print("demo: the states go from the plant to the operator directly, the link carries "
              "the commands (the state path has no impairment; --states link to pass them "
              "through it)", file=sys.stderr)  # fmt: skip
    run_dir = settings.run_dir
    print(f"demo: {clock.value} {settings.name}, {duration:.2f} s of scenario; logs in "
          f"{run_dir / 'logs'}", file=sys.stderr)  # fmt: skip
    reports = run.run(settings)
    op, link = reports["operator"], reports["link"]
    trace = join_truth(
        RunTrace.read_csv(run_dir / "operator_timeseries.csv"),
        op,
        truth_from_report(link, "command"),
        truth_from_report(link, "state", "realized_delay_s"),
    )
    trace.write_csv(run_dir / "timeseries.csv")
    stopped = str(reports["plant"].get("exit_reason", "")).startswith("diverged")
    metrics = scenario_metrics(
        trace,
        s,
        arm.effort_limit_Nm,
        float(reports["elapsed_s"]),
        stopped_early=stopped,
        reports=reports,
    )
    why = invalid_reason(metrics, args.allow_hold)
    metrics.update(valid=why is None, invalid_reason=why)
    measured = link.get("channels", {}).get("command", {}).get("mean_realized_delay_s")
    metrics.update(
        clock=clock.value,
        wakeup_limit_us=limit_us,
        rt_priority=dict(plan.RT_PRIORITIES) if rt_priority else None,
        control_cpu=None if split is None else split[1],
        delay_realized_mean_s=measured,
        operator={k: v for k, v in op.items() if k not in ("command_seq", "state_seq")},
        plant=reports["plant"],
        run_wall_s=reports["run_wall_s"],
        cpu_share={r: s / reports["run_wall_s"] for r, s in reports["cpu_s"].items()},
        steal_share=None
        if reports["steal_s"] is None
        else {str(n): s / reports["run_wall_s"] for n, s in reports["steal_s"].items()},
        link={k: v for k, v in link.items() if k != "channels"}
        | {"channels": _without_truth(link.get("channels", {}))},
    )
    (run_dir / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")
    if opts.figures:
        from teleop.experiment.figures import write_run_figures

        write_run_figures(trace, run_dir, effort_limit_Nm=arm.effort_limit_Nm,
                          title=f"{settings.name}: multi-process demo")  # fmt: skip
    print(summary_line(settings.name, metrics))
    p50, p99 = op.get("compute_time_p50_ms") or 0.0, op.get("compute_time_p99_ms") or 0.0
    print(f"operator ticks {op.get('ticks')}, compute p50 {p50:.2f} ms, p99 {p99:.2f} ms, "
          f"deadline misses {misses_text(op)}{steal_text(metrics)}")  # fmt: skip
    print(f"recording: {run_dir / 'recording.rrd'}  (open with: rerun {run_dir / 'recording.rrd'})")
    if why is not None:
        raise TeleopError(f"{settings.name}: {why}")
    if metrics["diverged"]:
        if stopped:
            reason = str(reports["plant"].get("exit_reason"))
        else:
            reason = f"max |q - q_R| {metrics['max_error_rad']:.3f} rad > "
            reason += f"{s.divergence_threshold_rad:g} rad"
        print(f"teleop demo: {settings.name} diverged ({reason})", file=sys.stderr)
        return EXIT_DIVERGED
    return 0


def misses_text(op: dict) -> str:
    """The operator's missed deadlines, with how many of them it spent off its CPU and in how
    many of those it was switched out (preempted or blocked)."""
    misses, off = op.get("deadline_misses"), op.get("deadline_misses_off_cpu")
    if not misses or off is None:
        return f"{misses}"
    return (
        f"{misses} ({off} off the CPU, {op.get('deadline_misses_switched')} of them switched out)"
    )


def steal_text(metrics: dict) -> str:
    """``; the host took X % of CPU N`` for the control loop's CPU (or every CPU, with the
    loop placed by the system) where a hypervisor took any of it while the operator ran."""
    shares, cpu = metrics.get("steal_share") or {}, metrics.get("control_cpu")
    shown = {n: v for n, v in shares.items() if cpu is None or n == str(cpu)}
    if not any(v > 0 for v in shown.values()):
        return ""
    return "; the host took " + ", ".join(f"{v:.1%} of CPU {n}" for n, v in shown.items())


def _without_truth(channels: dict) -> dict:
    return {name: {k: v for k, v in ch.items() if k != "truth"} for name, ch in channels.items()}


def compose_text() -> str:
    """docker-compose.yml's text: JSON, which is valid YAML, so the test needs no YAML parser."""
    from teleop.demo.plan import compose_document

    return json.dumps(compose_document(), indent=2) + "\n"
