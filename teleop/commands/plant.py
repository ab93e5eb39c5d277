"""``teleop plant`` (also ``python -m plant_server``): the simulated Baxter arm as a Zenoh process.

Thin: parse the flags, build a :class:`~plant_server.config.PlantServerConfig`, open the Zenoh
session with ``with``, run :func:`plant_server.server.run`. What the process does (keys, modes,
holding, limit stops) is described in :mod:`plant_server`.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from teleop.errors import ConfigError

if TYPE_CHECKING:
    from plant_server.config import PlantServerConfig
    from teleop.robot.arm import ArmModel

DESCRIPTION = (
    "The simulated Baxter right arm (RK4 physics, command gate, watchdog, holding controller) "
    "served over Zenoh. Subscribes to <prefix>/cmd (realtime) or <prefix>/cmd/lockstep "
    "(lockstep); publishes JointState on <prefix>/state/raw and PlantStatus on "
    "<prefix>/status/plant; answers PlantControl (rearm, hold, status) on <prefix>/plant/control; "
    "liveliness token <prefix>/alive/plant. Modes: INIT holds the initial pose until the first "
    "valid command; ACTIVE applies commands (zero-order hold, clamped to the effort limits); HOLD "
    "(no valid command for --max-gap, or a hold request) holds the pose latched at that instant "
    "with tau = G(q_l) + Kp (q_l - q) - Kd qd until a rearm query (-> INIT). Joint position "
    "limits are stiff damped stops. SIGINT/SIGTERM or the end of --duration: hold, publish a final "
    "PlantStatus (mode STOPPED), write --report, exit 0."
)

#: PlantServerConfig field -> the flag that sets it, so that errors name what the user typed.
FIELD_FLAGS = {
    "clock": "--clock",
    "initial_pose_rad": "--initial-pose",
    "rate_hz": "--rate",
    "physics_rate_hz": "--physics-rate",
    "max_age_s": "--max-age",
    "max_gap_s": "--max-gap",
    "status_rate_hz": "--status-rate",
    "duration_s": "--duration",
    "wait_for": "--wait-for",
    "lockstep_timeout_s": "--lockstep-timeout",
}


def add_plant_flags(p: argparse.ArgumentParser) -> None:
    """The plant server's flags (the Zenoh flags are added separately)."""
    from plant_server.config import CLOCKS, MAX_GAP_PERIODS, PEERS

    p.add_argument(
        "--clock",
        choices=CLOCKS,
        default="realtime",
        help="realtime: physics paced by the wall clock, commands aged by wall_s; lockstep: one "
        "tick per CommandBatch on cmd/lockstep, no sleeping (default realtime)",
    )
    p.add_argument(
        "--rate",
        type=float,
        default=100.0,
        help="JointState rate, and the lockstep tick rate [Hz] (default 100)",
    )
    p.add_argument(
        "--physics-rate", type=float, default=1000.0, help="RK4 physics rate [Hz] (default 1000)"
    )
    p.add_argument(
        "--max-age",
        type=float,
        default=2.0,
        help="drop commands older than this as stale [s] (default 2); must exceed the link delay",
    )
    p.add_argument(
        "--max-gap",
        type=float,
        help=f"watchdog: HOLD after this long without a valid command [s] (default "
        f"{MAX_GAP_PERIODS} periods of --rate: 0.2 s at 100 Hz)",
    )
    pose = p.add_mutually_exclusive_group()
    pose.add_argument(
        "--initial-pose",
        metavar="Q0,...,Q6",
        help="initial pose: 7 comma-separated joint angles s0..w2 [rad], within the joint limits "
        "(default: the first waypoint of the default pick-and-place)",
    )
    pose.add_argument(
        "--waypoints",
        type=Path,
        metavar="FILE",
        help="start at waypoint 0 of this TOML/JSON waypoint file (as teleop experiment)",
    )
    p.add_argument(
        "--duration",
        type=float,
        help="stop after this much plant time [s]; lockstep runs ticks 0..round(duration*rate), "
        "as teleop experiment (default: until SIGINT/SIGTERM)",
    )
    p.add_argument(
        "--status-rate",
        type=float,
        default=10.0,
        help="PlantStatus rate [Hz of plant time], plus one at every mode change (default 10)",
    )
    p.add_argument(
        "--wait-for",
        default="",
        metavar="NAMES",
        help=f"comma-separated peers among {','.join(PEERS)} whose liveliness tokens must exist "
        "before the plant starts (default none)",
    )
    p.add_argument(
        "--lockstep-timeout",
        type=float,
        default=10.0,
        help="longest wall-clock wait for a lockstep batch, a state subscriber or the --wait-for "
        "tokens; then exit with an error [s] (default 10)",
    )
    p.add_argument(
        "--report",
        type=Path,
        metavar="FILE",
        help="write the final PlantStatus fields, plant time and physics overruns as JSON at exit",
    )


def config_from_args(args: argparse.Namespace, arm: ArmModel) -> PlantServerConfig:
    """The PlantServerConfig the flags describe.

    Raises:
        ConfigError: naming the flag that holds a bad value (an initial pose outside the joint
            limits included).
        TrajectoryError: the waypoint file does not load.
    """
    from plant_server.config import MAX_GAP_PERIODS, PlantServerConfig

    pose = _initial_pose(args, arm)
    max_gap = args.max_gap
    if max_gap is None:
        rate = args.rate
        max_gap = MAX_GAP_PERIODS / rate if np.isfinite(rate) and rate > 0 else 0.2
    wait_for = tuple(x.strip() for x in args.wait_for.split(",") if x.strip())
    if args.report is not None:  # fail now, not at the end
        try:
            args.report.parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            msg = f"cannot create its folder: {exc.strerror}"
            raise ConfigError("--report", str(args.report), msg) from None
    try:
        return PlantServerConfig(
            clock=args.clock,
            initial_pose_rad=pose,
            rate_hz=args.rate,
            physics_rate_hz=args.physics_rate,
            max_age_s=args.max_age,
            max_gap_s=max_gap,
            status_rate_hz=args.status_rate,
            duration_s=args.duration,
            wait_for=wait_for,
            lockstep_timeout_s=args.lockstep_timeout,
            report_path=args.report,
        )
    except ConfigError as exc:
        if exc.field in FIELD_FLAGS:
            raise ConfigError(FIELD_FLAGS[exc.field], exc.value, exc.requirement) from None
        raise


def _initial_pose(args: argparse.Namespace, arm: ArmModel) -> tuple[float, ...]:
    from plant_server.config import default_pose
    from teleop.experiment.waypoints import load_waypoints

    if args.initial_pose is not None:
        flag, text = "--initial-pose", args.initial_pose
        try:
            q = [float(v) for v in text.split(",")]
        except ValueError:
            raise ConfigError(flag, text, "must be 7 comma-separated numbers [rad]") from None
        if len(q) != arm.nq:
            raise ConfigError(flag, text, f"must be {arm.nq} comma-separated numbers, not {len(q)}")
    elif args.waypoints is not None:
        flag, q = "--waypoints", list(load_waypoints(args.waypoints).waypoints_rad[0])
    else:
        return default_pose()
    lo, hi = arm.lower_limit_rad, arm.upper_limit_rad
    for i, v in enumerate(q):
        if not (lo[i] <= v <= hi[i]):  # also rejects NaN
            raise ConfigError(
                flag,
                args.initial_pose or str(args.waypoints),
                f"joint {arm.joint_names[i]}={v:g} is outside its limits "
                f"[{lo[i]:.4f}, {hi[i]:.4f}] rad",
            )
    return tuple(float(v) for v in q)


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``teleop plant`` to the root parser."""
    from teleop.transport.zenoh_io import add_zenoh_flags

    p = sub.add_parser("plant", help="serve the simulated arm over Zenoh", description=DESCRIPTION)
    add_plant_flags(p)
    add_zenoh_flags(p)
    p.set_defaults(func=run_command)


def run_command(args: argparse.Namespace) -> int:
    """Parse → config → session → loop; prints a one-line summary on stderr at the end."""
    from plant_server import server
    from teleop.messages import Keys
    from teleop.robot import load_arm
    from teleop.transport.signals import install_termination_handlers
    from teleop.transport.zenoh_io import open_session, zenoh_config_from_args

    install_termination_handlers()
    arm = load_arm()
    config = config_from_args(args, arm)
    keys = Keys(args.prefix)
    zconf = zenoh_config_from_args(args)
    with open_session(zconf) as session:
        report = server.run(session, keys, arm, config)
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
    from teleop.transport.zenoh_io import add_zenoh_flags

    parser = OneLineParser(prog="python -m plant_server", description=DESCRIPTION)
    add_plant_flags(parser)
    add_zenoh_flags(parser)
    args = parser.parse_args(argv)
    return run_reporting_errors(parser.prog, run_command, args)
