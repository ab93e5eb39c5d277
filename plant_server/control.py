"""``teleop plant hold | rearm | status``: the control client of a running plant.

Each action sends one PlantControl query to ``<prefix>/plant/control`` and prints the plant's
PlantStatus reply as JSON on stdout: ``hold`` latches HOLD (the pose at that instant is held),
``rearm`` leaves HOLD for INIT (the next valid command is applied), ``status`` changes nothing.
Under ``--secure DIR`` the client presents the admin certificate (only admin may query
plant/control, docs/security.md). No reply within ``--timeout`` or a refusal: one line on
stderr, exit 2.
"""

from __future__ import annotations

import argparse
import json
import time
import typing
from dataclasses import fields

from teleop.errors import ConfigError, TeleopError
from teleop.messages import PLANT_OPS, Keys, PlantControl, PlantStatus
from teleop.transport.zenoh_io import (
    NoAnswerError,
    RejectedError,
    ZenohConfig,
    add_zenoh_flags,
    control_query,
    zenoh_config_from_args,
)

DEFAULT_TIMEOUT_S = 2.0
"""How long a control client waits for a plant's reply by default, in [s]."""

ACTION_HELP = {
    "hold": "latch HOLD now: the plant holds the pose of this instant until a rearm",
    "rearm": "leave HOLD for INIT: the plant applies the next valid command",
    "status": "change nothing",
}
EXIT_HELP = (
    "Prints the plant's PlantStatus after the request as JSON. Exit status: 0 done, 2 no plant "
    "answered within --timeout, the plant refused the request, or bad input."
)


class NoPlantAnswerError(TeleopError):
    """No plant replied on the control key within the timeout."""


def register_actions(parser: argparse.ArgumentParser) -> None:
    """Add the ``hold``, ``rearm`` and ``status`` actions to ``teleop plant``'s parser.

    ``dest="action"``: under ``--secure`` a command with an action presents the admin role
    (:func:`teleop.transport.zenoh_io.identity_of`).
    """
    actions = parser.add_subparsers(
        dest="action", metavar="{" + ",".join(PLANT_OPS) + "}", parser_class=type(parser)
    )
    for op in PLANT_OPS:
        a = actions.add_parser(
            op,
            help=f"query the running plant: {ACTION_HELP[op]}",
            description=f"Send '{op}' to <prefix>/plant/control: {ACTION_HELP[op]}. " + EXIT_HELP,
        )
        a.add_argument(
            "--timeout",
            type=float,
            default=DEFAULT_TIMEOUT_S,
            metavar="S",
            help=f"wait this long for a plant, in [s] (default: {DEFAULT_TIMEOUT_S:g})",
        )
        # Zenoh flags given before the action (teleop plant --connect X status) must survive.
        add_zenoh_flags(a, defaults=False)
        a.set_defaults(func=run_action)


def query_plant(
    zenoh_config: ZenohConfig, keys: Keys, request: PlantControl, timeout_s: float
) -> PlantStatus:
    """Send one request to ``plant/control`` and return the plant's PlantStatus reply.

    Retries while no queryable is known yet (a fresh session learns the plant's declarations a
    moment after it connects); a query without replies reached no plant, so a retry never
    applies a request twice.

    Raises:
        NoPlantAnswerError: nothing answered within ``timeout_s`` [s].
        TeleopError: the plant refused the request (its one-line reason), its reply does not
            decode, or the session cannot open.
    """
    try:
        reply = control_query(zenoh_config, keys.plant_control, request, PlantStatus, timeout_s,
                              "the plant")  # fmt: skip
    except NoAnswerError:
        raise NoPlantAnswerError(_no_answer(keys, timeout_s)) from None
    except RejectedError as e:
        raise TeleopError(f"the plant refused it: {e}") from None
    return typing.cast(PlantStatus, reply)


def _no_answer(keys: Keys, timeout_s: float) -> str:
    return f"no plant answered on {keys.plant_control} within {timeout_s:g} s"


def status_json(status: PlantStatus) -> dict[str, object]:
    """A PlantStatus as plain JSON values, its fields in schema order."""
    return {f.name: getattr(status, f.name) for f in fields(status)}


def run_action(args: argparse.Namespace) -> int:
    """``teleop plant <action>``: query, print the PlantStatus as JSON; 0 on a reply.

    Raises:
        ConfigError: ``--timeout`` is not a positive finite number.
        TeleopError: no plant answered, or it refused the request.
    """
    if not (0 < args.timeout < float("inf")):
        raise ConfigError("--timeout", args.timeout, "must be finite and > 0 [s]")
    keys = Keys(args.prefix)
    request = PlantControl(seq=0, t_s=time.monotonic(), wall_s=time.time(), op=args.action)
    status = query_plant(zenoh_config_from_args(args), keys, request, args.timeout)
    print(json.dumps(status_json(status), indent=2))
    return 0


__all__ = ["NoPlantAnswerError", "query_plant", "register_actions", "run_action", "status_json"]
