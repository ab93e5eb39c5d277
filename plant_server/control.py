"""``teleop plant hold | rearm | status | model``: the control client of a running plant.

``hold``, ``rearm`` and ``status`` send one PlantControl query to ``<prefix>/plant/control`` and
print the plant's PlantStatus reply as JSON on stdout: ``hold`` latches HOLD (the pose at that
instant is held), ``rearm`` leaves HOLD for INIT (the next valid command is applied), ``status``
changes nothing. ``model`` asks ``<prefix>/plant/model`` and prints the PlantModel as JSON
without its URDF text (``--urdf FILE`` writes that, byte for byte). Under ``--secure DIR`` the
client presents the admin certificate (only admin may query plant/control; every role may ask
plant/model, docs/security.md). No reply within ``--timeout``, a refusal or a file that cannot
be written: one line on stderr, exit 2.
"""

from __future__ import annotations

import argparse
import json
import time
import typing
from dataclasses import fields
from pathlib import Path

import numpy as np

from teleop.errors import ConfigError, TeleopError
from teleop.messages import PLANT_OPS, Keys, Message, PlantControl, PlantModel, PlantStatus
from teleop.settings.outputs import check_writable
from teleop.transport.zenoh_io import (
    NoAnswerError,
    RejectedError,
    ZenohConfig,
    add_query_flags,
    control_query,
    zenoh_config_from_args,
)

ACTION_HELP = {
    "hold": "latch HOLD now: the plant holds the pose of this instant until a rearm",
    "rearm": "leave HOLD for INIT: the plant applies the next valid command",
    "status": "change nothing",
    "model": "print what it simulates (joints, damping, limits, initial pose, rates, gravity "
    "compensation); --urdf FILE writes its URDF",
}
EXIT_HELP = (
    "Prints the plant's PlantStatus after the request as JSON. Exit status: 0 done, 2 no plant "
    "answered within --timeout, the plant refused the request, or bad input."
)
MODEL_HELP = (
    "Ask <prefix>/plant/model (any role may, under --secure) and print the PlantModel as JSON, "
    "its vectors as lists in joint order, without the URDF text. Exit status: 0 done, 2 no "
    "plant answered within --timeout, the plant refused, --urdf cannot be written, or bad input."
)


class NoPlantAnswerError(TeleopError):
    """No plant replied on the control key within the timeout."""


def register_actions(parser: argparse.ArgumentParser) -> None:
    """Add the ``hold``, ``rearm``, ``status`` and ``model`` actions to ``teleop plant``'s parser.

    ``dest="action"``: under ``--secure`` a command with an action presents the admin role
    (:func:`teleop.transport.zenoh_io.identity_of`).
    """
    actions = parser.add_subparsers(
        dest="action", metavar="{" + ",".join(PLANT_OPS) + "}", parser_class=type(parser)
    )
    for op in PLANT_OPS:
        if op == "model":
            description = MODEL_HELP
        else:
            description = f"Send '{op}' to <prefix>/plant/control: {ACTION_HELP[op]}. " + EXIT_HELP
        a = actions.add_parser(
            op, help=f"query the running plant: {ACTION_HELP[op]}", description=description
        )
        if op == "model":
            a.add_argument(
                "--urdf",
                type=Path,
                metavar="FILE",
                help="also write the plant's URDF text to FILE, byte for byte (checked at "
                "start) (default: none)",
            )
        add_query_flags(a, "plant")
        a.set_defaults(func=run_model if op == "model" else run_action)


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


def query_model(zenoh_config: ZenohConfig, keys: Keys, timeout_s: float) -> PlantModel:
    """Ask ``plant/model`` (a PlantControl with op "model") and return the plant's PlantModel.

    Raises:
        NoPlantAnswerError: nothing answered within ``timeout_s`` [s].
        TeleopError: the plant refused, its reply does not decode, or the session cannot open.
    """
    request = PlantControl(seq=0, t_s=time.monotonic(), wall_s=time.time(), op="model")
    try:
        reply = control_query(zenoh_config, keys.plant_model, request, PlantModel, timeout_s,
                              "the plant")  # fmt: skip
    except NoAnswerError:
        raise NoPlantAnswerError(_no_answer(keys, timeout_s, keys.plant_model)) from None
    except RejectedError as e:
        raise TeleopError(f"the plant refused it: {e}") from None
    return typing.cast(PlantModel, reply)


def _no_answer(keys: Keys, timeout_s: float, key: str | None = None) -> str:
    return f"no plant answered on {key or keys.plant_control} within {timeout_s:g} s"


def _json_value(value: object) -> object:
    return value.tolist() if isinstance(value, np.ndarray) else value


def status_json(status: PlantStatus) -> dict[str, object]:
    """A PlantStatus as plain JSON values, its fields in schema order."""
    return message_json(status)


def message_json(msg: Message, skip: tuple[str, ...] = ()) -> dict[str, object]:
    """A message as plain JSON values, its fields in schema order (vectors as lists), without
    the fields in ``skip``."""
    return {f.name: _json_value(getattr(msg, f.name)) for f in fields(msg) if f.name not in skip}


def model_json(model: PlantModel) -> dict[str, object]:
    """A PlantModel as plain JSON values without the URDF text; ``joints`` as a list."""
    out = message_json(model, skip=("urdf",))
    out["joints"] = list(model.joint_names)
    return out


def _check_timeout(timeout_s: float) -> None:
    if not (0 < timeout_s < float("inf")):
        raise ConfigError("--timeout", timeout_s, "must be finite and > 0 [s]")


def run_action(args: argparse.Namespace) -> int:
    """``teleop plant <action>``: query, print the PlantStatus as JSON; 0 on a reply.

    Raises:
        ConfigError: ``--timeout`` is not a positive finite number.
        TeleopError: no plant answered, or it refused the request.
    """
    _check_timeout(args.timeout)
    keys = Keys(args.prefix)
    request = PlantControl(seq=0, t_s=time.monotonic(), wall_s=time.time(), op=args.action)
    status = query_plant(zenoh_config_from_args(args), keys, request, args.timeout)
    print(json.dumps(status_json(status), indent=2))
    return 0


def run_model(args: argparse.Namespace) -> int:
    """``teleop plant model [--urdf FILE]``: print the PlantModel as JSON; 0 on a reply.

    Raises:
        ConfigError: ``--timeout`` is not a positive finite number, or ``--urdf`` cannot be
            written (checked before asking).
        TeleopError: no plant answered, it refused, or the URDF file cannot be written.
    """
    _check_timeout(args.timeout)
    check_writable(args.urdf, "--urdf")
    model = query_model(zenoh_config_from_args(args), Keys(args.prefix), args.timeout)
    if args.urdf is not None:
        try:
            args.urdf.write_bytes(model.urdf.encode("utf-8"))
        except OSError as exc:
            raise TeleopError(f"--urdf {args.urdf}: cannot write it: {exc.strerror}") from None
    print(json.dumps(model_json(model), indent=2))
    return 0


__all__ = [
    "NoPlantAnswerError",
    "message_json",
    "model_json",
    "query_model",
    "query_plant",
    "register_actions",
    "run_action",
    "run_model",
    "status_json",
]
