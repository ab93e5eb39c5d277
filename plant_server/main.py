"""``teleop plant`` (also ``python -m plant_server``): the simulated Baxter arm as a Zenoh process.

Thin: parse the flags into a :class:`~plant_server.config.PlantServerConfig`, open the Zenoh
session with ``with``, run the plant's loop (:mod:`teleop.loop.plant`) on it, and on every exit
(end of the duration, SIGINT, SIGTERM, a lockstep timeout) hold the arm, publish a final
PlantStatus with mode STOPPED and write the report. What the process does is in
:mod:`plant_server`.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
import time
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path

from plant_server.config import PEERS, PlantServerConfig
from plant_server.control import register_actions
from teleop.clock import ClockMode, WallClock
from teleop.errors import ConfigError
from teleop.loop.plant import (
    INBOX_CAPACITY,
    PlantNode,
    check_physics_rate,
    run_lockstep,
    run_realtime,
    step_cost_s,
)
from teleop.messages import Keys
from teleop.robot.arm import ArmModel
from teleop.settings.flags import add_flags, build, flag_text
from teleop.settings.one_line import one_line_errors, zenoh_error_line
from teleop.settings.outputs import check_writable
from teleop.sim.plant import Plant
from teleop.transport.signals import install_termination_handlers, run_to_stop
from teleop.transport.zenoh_io import (
    ZenohTransport,
    add_zenoh_flags,
    open_session,
    say_started,
    wait_for_liveliness,
    zenoh_config_from_args,
)

DESCRIPTION = (
    "The simulated Baxter right arm (RK4 physics, command gate, watchdog, holding controller) "
    "served over Zenoh. Subscribes to <prefix>/cmd (realtime) or <prefix>/cmd/lockstep "
    "(lockstep); publishes JointState on <prefix>/state/raw and PlantStatus on "
    "<prefix>/status/plant; answers PlantControl (rearm, hold, status) on <prefix>/plant/control "
    "and model queries on <prefix>/plant/model; "
    "liveliness token <prefix>/alive/plant. Modes: INIT holds the initial pose until the first "
    "valid command; ACTIVE applies commands (zero-order hold, clamped to the effort limits); HOLD "
    "(no valid command for --max-gap, or a hold request) holds the pose latched at that instant "
    "with tau = G(q_l) + Kp (q_l - q) - Kd qd until a rearm query (-> INIT). Joint position "
    "limits are stiff damped stops. The gate refuses, and counts, commands older than --max-age, "
    "stamped more than --max-future ahead, with a seq more than --max-seq-jump past the last "
    "applied, with float32 stamps or longer than 256 bytes (teleop/messages/SCHEMA.md). "
    "SIGINT/SIGTERM or the end of --duration: hold, publish a final PlantStatus (mode STOPPED), "
    "write --report, exit 0; the report is written on an error too."
)

ACTIONS_TEXT = (
    "With an action, a client of a running plant instead: teleop plant hold | rearm | status "
    "sends that PlantControl and prints the PlantStatus reply as JSON; teleop plant model "
    "prints the PlantModel of <prefix>/plant/model (exit 2 if no plant answers within "
    "--timeout)."
)


def add_plant_flags(p: argparse.ArgumentParser) -> None:
    """The plant server's flags (the Zenoh flags are added separately)."""
    add_flags(p, PlantServerConfig)
    p.add_argument("--waypoints", type=Path, metavar="FILE",
                   help="start at waypoint 0 of this TOML/JSON waypoint file (as teleop "
                   "experiment); instead of --initial-pose (default: none)")  # fmt: skip


def config_from_args(args: argparse.Namespace, arm: ArmModel) -> PlantServerConfig:
    """The PlantServerConfig the flags describe; ConfigError naming the flag that holds a bad
    value (a pose outside the joint limits, an unwritable report folder included),
    TrajectoryError if the waypoint file does not load."""
    from teleop.experiment.waypoints import load_waypoints

    config = build(PlantServerConfig, args)
    flag, text = "--initial-pose", flag_text(config.initial_pose_rad)
    if args.waypoints is not None:
        if "--initial-pose" in vars(args):
            raise ConfigError("--waypoints", str(args.waypoints), "conflicts with --initial-pose")
        flag, text = "--waypoints", str(args.waypoints)
        q0 = tuple(float(v) for v in load_waypoints(args.waypoints).waypoints_rad[0])
        config = replace(config, initial_pose_rad=q0)
    lo, hi, names = arm.lower_limit_rad, arm.upper_limit_rad, arm.joint_names
    for i, v in enumerate(config.initial_pose_rad):
        if not (lo[i] <= v <= hi[i]):  # also rejects NaN
            raise ConfigError(flag, text, f"joint {names[i]}={v:g} is outside its limits "
                              f"[{lo[i]:.4f}, {hi[i]:.4f}] rad")  # fmt: skip
    stamp = "t_s" if config.loop.clock is ClockMode.LOCKSTEP else "wall_s"
    config = replace(config, gate=replace(config.gate, stamp=stamp))
    check_writable(config.report_path, "--report")
    return config


def serve(session, keys: Keys, arm: ArmModel, config: PlantServerConfig) -> dict[str, object]:
    """Serve the plant on an open session until its duration ends, SIGINT or SIGTERM.

    Returns:
        The report (also written to ``config.report_path`` if set).

    Raises:
        TeleopError: the ``--wait-for`` peers or a lockstep batch did not come in time (after
            stopping and writing the report).
        OSError: the report cannot be written.
    """
    wall0, cpu0 = time.monotonic(), time.process_time()
    loop = config.loop
    clock = WallClock()
    transport = ZenohTransport(session, clock)
    plant = Plant(arm, config.q0, config.physics, config.gate,
                  gravity_compensation=config.gravity_compensation)  # fmt: skip
    node = PlantNode(plant, loop, keys, transport, clock)
    cmd_key = keys.command_lockstep if loop.clock is ClockMode.LOCKSTEP else keys.command
    inbox = transport.subscribe([cmd_key], INBOX_CAPACITY)
    queries = transport.queryable(keys.plant_control)
    transport.announce(keys.plant_alive)

    def loop_to_end() -> None:
        node.publish_status()
        if config.wait_for:
            peers = [getattr(keys, f"{name}_alive") for name in config.wait_for]
            wait_for_liveliness(session, peers, loop.lockstep_timeout_s)
        if loop.clock is ClockMode.LOCKSTEP:
            run_lockstep(node, inbox, queries)
        else:
            clock.origin = time.monotonic()  # plant time 0 is now
            run_realtime(node, inbox, queries)

    error: BaseException | None
    try:
        stopped, error = run_to_stop(loop_to_end)
    except Exception as exc:  # not ours (a network error, a bug): still hold and report, then fail
        stopped, error = f"error: {type(exc).__name__}: {zenoh_error_line(str(exc))}", exc
    reason = stopped or node.end_reason or "duration"
    with contextlib.suppress(Exception):  # a closing network must not lose the report
        node.stop(reason)
    report = node.report(reason, time.monotonic() - wall0, time.process_time() - cpu0)
    if config.report_path is not None:
        config.report_path.write_text(json.dumps(report, indent=2) + "\n")
    if error is not None:
        raise error
    return report


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``teleop plant`` (and its ``hold``, ``rearm``, ``status`` actions) to the root parser."""
    p = sub.add_parser(
        "plant",
        help="serve the simulated arm over Zenoh (and hold, rearm or query it)",
        description=DESCRIPTION + " " + ACTIONS_TEXT,
    )
    add_plant_flags(p)
    add_zenoh_flags(p, process="plant")
    p.set_defaults(func=run_command)
    register_actions(p)  # teleop plant hold | rearm | status: plant_server.control


def run_command(args: argparse.Namespace) -> int:
    """Parse → config → session → loop; prints a one-line summary on stderr at the end."""
    from teleop.robot import load_arm

    install_termination_handlers()
    arm = load_arm()
    config = config_from_args(args, arm)
    if config.loop.clock is ClockMode.REALTIME:  # can this machine keep up? 140 steps, ~4 ms
        probe = Plant(arm, config.q0, config.physics, config.gate)
        check_physics_rate(config.physics.physics_rate_hz, step_cost_s(probe, time.perf_counter))
    keys = Keys(args.prefix)
    zenoh_config = zenoh_config_from_args(args)
    with one_line_errors():
        session = open_session(zenoh_config)
    with session:
        say_started("teleop plant", zenoh_config, keys.prefix)
        report = serve(session, keys, arm, config)
    print(
        f"plant: stopped ({report['exit_reason']}) at t = {report['t_s']:.3f} s; "
        f"{report['applied']} of {report['received']} commands applied, "
        f"{report['physics_overruns']} physics overruns",
        file=sys.stderr,
    )
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m plant_server``: the same flags and behaviour as ``teleop plant``."""
    from teleop.cli import OneLineParser, run_reporting_errors

    parser = OneLineParser(prog="python -m plant_server", description=DESCRIPTION)
    add_plant_flags(parser)
    add_zenoh_flags(parser, process="plant")
    args = parser.parse_args(argv)
    return run_reporting_errors(parser.prog, run_command, args)


__all__ = ["PEERS", "add_plant_flags", "config_from_args", "main", "register", "serve"]
