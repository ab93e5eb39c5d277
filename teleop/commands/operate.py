"""``teleop operator``: the delay-adaptive controller as a process over Zenoh."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from teleop.commands.experiment import add_scenario_flags, scenarios_from_args
from teleop.errors import ConfigError
from teleop.transport.zenoh_io import add_zenoh_flags


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``teleop operator``."""
    p = sub.add_parser(
        "operator",
        help="run the delay-adaptive controller, sending torques over Zenoh",
        description="Subscribes to <prefix>/state, runs one controller step per state (in "
        "realtime on the newest state), publishes <prefix>/cmd/raw and "
        "<prefix>/telemetry/controller. The scenario flags are those of `teleop experiment` "
        "(--delay is only recorded: the link sets the true delay). Also: python -m "
        "teleop_operator.",
    )
    add_scenario_flags(p)
    p.add_argument("--clock", choices=("realtime", "lockstep"), default="realtime")
    p.add_argument("--trace", type=Path, help="write the run's timeseries.csv here at exit")
    p.add_argument("--stats", type=Path, help="write tick statistics (JSON) here at exit")
    p.add_argument(
        "--state-timeout",
        type=float,
        default=10.0,
        help="exit with an error after this long without a state [s]",
    )
    p.add_argument("--go-to-start", type=float, default=3.0,
                   help="duration of the move to the reference's start when the arm is "
                   "elsewhere (realtime) [s]")  # fmt: skip
    add_zenoh_flags(p)
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    """Parse, build the config, open Zenoh, run the loop, write the trace."""
    import numpy as np
    import zenoh

    from teleop.experiment.reference import reference_for
    from teleop.experiment.waypoints import check_feasible
    from teleop.messages import ENCODING, Keys
    from teleop.robot import load_arm
    from teleop.transport.signals import install_termination_handlers
    from teleop.transport.zenoh_io import QueueSubscriber, open_session, zenoh_config_from_args
    from teleop_operator.config import OperatorConfig
    from teleop_operator.loop import OperatorStats, TraceRecorder, Transport, run_operator

    install_termination_handlers()
    scenarios = scenarios_from_args(args)
    if len(scenarios) != 1:
        raise ConfigError("preset", args.preset, "the operator runs one scenario at a time")
    config = OperatorConfig(
        scenario=scenarios[0],
        clock=args.clock,
        trace_path=args.trace,
        state_timeout_s=args.state_timeout,
        go_to_start_s=args.go_to_start,
    )
    arm = load_arm()
    trajectory = reference_for(config.scenario)
    check_feasible(arm, trajectory)
    keys = Keys(args.prefix)
    zconf = zenoh_config_from_args(args)
    recorder, stats = TraceRecorder(), OperatorStats()
    interrupted = False
    with open_session(zconf) as session:
        states = QueueSubscriber(session, keys.state)
        cmd_pub = session.declare_publisher(
            keys.command_raw, congestion_control=zenoh.CongestionControl.BLOCK,
            priority=zenoh.Priority.REAL_TIME, express=True, encoding=ENCODING,
        )  # fmt: skip
        tel_pub = session.declare_publisher(keys.controller_telemetry, encoding=ENCODING)
        token = session.liveliness().declare_token(keys.operator_alive)

        def recv(timeout_s: float) -> bytes | None:
            item = states.get(timeout_s)
            return None if item is None else item[0]

        def poll() -> bytes | None:
            item = states.get_nowait()
            return None if item is None else item[0]

        transport = Transport(recv, poll, cmd_pub.put, tel_pub.put)
        try:
            run_operator(arm, trajectory, config, transport, recorder=recorder, stats=stats)
        except KeyboardInterrupt:
            interrupted = True
        finally:
            token.undeclare()
    if config.trace_path is not None and stats.ticks:
        config.trace_path.parent.mkdir(parents=True, exist_ok=True)
        recorder.trace().write_csv(config.trace_path)
    cpu = np.array(stats.compute_times_s) if stats.compute_times_s else np.zeros(1)
    summary = {
        "ticks": stats.ticks,
        "invalid_states": stats.invalid_states,
        "skipped_states": stats.skipped_states,
        "deadline_misses": stats.deadline_misses,
        "compute_time_p50_ms": float(np.percentile(cpu, 50) * 1e3),
        "compute_time_p99_ms": float(np.percentile(cpu, 99) * 1e3),
        "compute_time_max_ms": float(cpu.max() * 1e3),
        "interrupted": interrupted,
    }
    if args.stats is not None:
        args.stats.parent.mkdir(parents=True, exist_ok=True)
        args.stats.write_text(json.dumps(summary, indent=2) + "\n")
    print(f"operator: {json.dumps(summary)}", file=sys.stderr)
    return 0


__all__ = ["register", "main"]
