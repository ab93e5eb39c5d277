"""``teleop operator`` (also ``python -m teleop_operator``): the controller as a Zenoh process.

Thin: parse the flags (the scenario's, as ``teleop experiment``), open the session with
``with``, run the operator's loop (:mod:`teleop.loop.operator`) on it, and write the trace and
the statistics whatever ends the run (its duration, SIGINT/SIGTERM, a timeout).
"""

from __future__ import annotations

import argparse
import json
import sys

import zenoh

from teleop.clock import ClockMode, WallClock
from teleop.errors import ConfigError
from teleop.experiment.flags import add_scenario_flags, scenarios_from_args
from teleop.host import thread_usage
from teleop.loop.operator import OperatorLoopConfig, OperatorNode, run_lockstep, run_realtime
from teleop.messages import Keys, StateRoute
from teleop.settings.flags import add_flags, given, with_values
from teleop.settings.one_line import one_line_errors, zenoh_error_line
from teleop.settings.outputs import check_writable
from teleop.transport.placement import format_cpus, isolate_thread
from teleop.transport.signals import install_termination_handlers, run_to_stop
from teleop.transport.zenoh_io import (
    LOSSY,
    Qos,
    ZenohTransport,
    add_zenoh_flags,
    open_session,
    say_started,
    zenoh_config_from_args,
)
from teleop_operator.config import OperatorProcessConfig

DESCRIPTION = (
    "Subscribes to <prefix>/state (realtime; <prefix>/state/raw with --states direct) or "
    "<prefix>/state/lockstep (lockstep), runs one "
    "controller step per tick (in realtime on the newest state), publishes <prefix>/cmd/raw and "
    "<prefix>/telemetry/controller. The scenario flags are those of `teleop experiment` (the "
    "link flags are ignored: the link sets the true delay). Also: python -m teleop_operator."
)


def add_operator_flags(p: argparse.ArgumentParser) -> None:
    """The scenario's flags and the process's own."""
    add_scenario_flags(p)
    add_flags(p, OperatorProcessConfig, exclude=("scenario",))


def config_from_args(args: argparse.Namespace) -> OperatorProcessConfig:
    """The process configuration the flags describe (one scenario).

    Raises:
        ConfigError: naming the flag that holds a bad value.
    """
    scenarios = scenarios_from_args(args)
    if len(scenarios) != 1:
        raise ConfigError("preset", args.preset, "the operator runs one scenario at a time")
    given_here = given(OperatorProcessConfig, args).items()
    own = {path: v for path, v in given_here if not path.startswith("scenario.")}
    return with_values(OperatorProcessConfig, OperatorProcessConfig(scenario=scenarios[0]), own)


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``teleop operator``."""
    p = sub.add_parser(
        "operator",
        help="run the delay-adaptive controller, sending torques over Zenoh",
        description=DESCRIPTION,
    )
    add_operator_flags(p)
    add_zenoh_flags(p, process="operator")
    p.set_defaults(func=run_command)


def run_command(args: argparse.Namespace) -> int:
    """Parse, build the config, open Zenoh, run the loop, write the trace and stats."""
    from teleop.experiment.reference import reference_for
    from teleop.experiment.waypoints import check_feasible
    from teleop.robot import load_arm

    install_termination_handlers()
    config = config_from_args(args)
    zenoh_config = zenoh_config_from_args(args)
    if config.control_cpu is not None and zenoh_config.rt_priority is not None:
        raise ConfigError("--rt-priority", zenoh_config.rt_priority,
                          "cannot go with --control-cpu: Linux throttles a busy-waiting "
                          "loop under SCHED_FIFO")  # fmt: skip
    check_writable(config.trace_path, "--trace")
    check_writable(config.stats_path, "--stats")
    s = config.scenario
    arm = load_arm()
    trajectory = reference_for(s)
    check_feasible(arm, trajectory)
    keys = Keys(args.prefix)
    lockstep = config.clock is ClockMode.LOCKSTEP
    loop_config = OperatorLoopConfig(
        controller=s.controller,
        duration_s=s.duration_s,
        clock=config.clock,
        state_timeout_s=config.state_timeout_s,
        go_to_start_s=config.go_to_start_s,
        coast_after_periods=config.coast_after_periods,
        coast_limit_periods=config.coast_limit_periods,
    )
    clock = WallClock()
    end = "duration"
    error: BaseException | None = None
    with one_line_errors():
        session = open_session(zenoh_config)
    with session:
        say_started("teleop operator", zenoh_config, keys.prefix)
        qos = {
            keys.command_raw: Qos(priority=zenoh.Priority.REAL_TIME),
            keys.controller_telemetry: LOSSY,
        }
        transport = ZenohTransport(session, clock, qos)
        meter = None if lockstep else thread_usage  # the control thread's, per tick
        node = OperatorNode(arm, trajectory, loop_config, keys, transport, clock,
                            thread_meter=meter)  # fmt: skip
        state_key = keys.state_lockstep if lockstep else keys.operator_states(config.states)
        subscribed = [state_key, keys.plant_status]
        direct = config.states is StateRoute.DIRECT
        link = None if lockstep else transport.watch(keys.link_alive)  # is it there?
        if direct:  # and a link that forwards the states too is refused (run_realtime)
            subscribed.append(keys.state)
        if config.control_cpu is None:
            inbox = transport.subscribe(subscribed)
        else:  # the control loop alone on its CPU, Zenoh's threads (and any other) off it
            inbox = transport.polling_subscribe(subscribed)
            for key in (keys.command_raw, keys.controller_telemetry):
                transport.publisher(key)  # declared now, before the loop moves
            rest = isolate_thread(config.control_cpu)
            print(f"teleop operator: control loop on CPU {config.control_cpu}, busy-waiting; "
                  f"other threads on CPUs {format_cpus(rest)}", file=sys.stderr)  # fmt: skip
        transport.announce(keys.operator_alive)
        try:
            stopped, error = run_to_stop(
                lambda: (
                    run_lockstep(node, inbox)
                    if lockstep
                    else run_realtime(node, inbox, link, direct=direct)
                )
            )
        except Exception as exc:  # not ours (a network error, a bug): write what we have, fail
            stopped, error = f"error: {type(exc).__name__}: {zenoh_error_line(str(exc))}", exc
        end = stopped or node.end_reason or "duration"
    summary = {**node.report(), "end_reason": end, "states": config.states.value}
    if config.trace_path is not None and node.stats.ticks:
        node.write_trace(config.trace_path)
    if config.stats_path is not None:
        config.stats_path.write_text(json.dumps(summary, indent=2) + "\n")
    short = {k: v for k, v in summary.items() if k not in ("command_seq", "state_seq")}
    print(f"operator: {json.dumps(short)}", file=sys.stderr)
    if error is not None:
        raise error
    return 0


def main(argv: list[str] | None = None) -> int:
    """``python -m teleop_operator``: the same flags and behaviour as ``teleop operator``."""
    from teleop.cli import OneLineParser, run_reporting_errors

    parser = OneLineParser(prog="python -m teleop_operator", description=DESCRIPTION)
    add_operator_flags(parser)
    add_zenoh_flags(parser, process="operator")
    args = parser.parse_args(argv)
    return run_reporting_errors(parser.prog, run_command, args)


__all__ = ["add_operator_flags", "config_from_args", "main", "register"]
