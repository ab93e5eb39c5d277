"""``teleop link`` (also ``python -m teleop_link``): the latency link process, and
``teleop link get`` / ``set`` to control it.

Thin: parse the flags into a :class:`~teleop_link.config.LinkProcessConfig` (the KEY=VALUE
settings parsed once, here, into typed configs), open the session with ``with``, run the link's
loop (:mod:`teleop.loop.link`) and write the report whatever stops it.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Sequence
from dataclasses import replace

from teleop.clock import ClockMode, WallClock
from teleop.errors import DecodeError
from teleop.loop.link import COMMAND, STATE, LinkNode, run_lockstep, run_realtime
from teleop.messages import Keys, LinkControl, StateRoute
from teleop.settings.flags import add_flags, build
from teleop.settings.link import config_from_settings, parse_assignments, resolve_trace_file
from teleop.settings.one_line import one_line_errors, zenoh_error_line
from teleop.settings.outputs import check_writable
from teleop.transport.signals import install_termination_handlers, run_to_stop
from teleop.transport.zenoh_io import (
    LOSSY,
    NoAnswerError,
    RejectedError,
    UnreadableReplyError,
    ZenohConfig,
    ZenohTransport,
    add_query_flags,
    add_zenoh_flags,
    control_query,
    open_session,
    start_line,
    zenoh_config_from_args,
)
from teleop_link.config import LinkProcessConfig

EFFECT_HELP = (
    "A change takes effect for every message the link receives after the instant it processes "
    "the query (in lockstep: from the latest simulated time it has seen); messages already "
    "queued keep their release times. Relative ramps (ramp_to_s=... ramp_duration_s=...) start "
    "at that instant."
)
KEYS_HELP = (
    "Keys (see teleop.settings.link): profile, delay_s, steps, ramp_to_s, ramp_duration_s, "
    "ramp_end_s, ramp_start_s, ramp_from_s, sin_*, trace_*, jitter, jitter_*, loss, loss_p, ge_*, "
    "dup_p, reorder; trace_file=CSV (columns t_s, delay_s; its t = 0 plays at the link's start "
    "or at trace_start_s) is read by this command and sent as trace_t_s/trace_delay_s."
)
EXIT_HELP = "Exit status: 0 done, 2 no link answered within --timeout, rejected, or bad input."


STOP_GRACE_S = 0.1
"""Realtime: how long the link still takes arrivals after it withdrew its liveliness token as
it stops [s]: an operator hears the token go within milliseconds, plus the tick it may be in."""


class NoLinkAnswerError(Exception):
    """No link replied on the control key within the timeout."""


class LinkRejectedError(Exception):
    """The link refused the request; the message is its one-line reason."""


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``teleop link`` (and its ``get`` / ``set`` actions) to the root parser."""
    p = sub.add_parser(
        "link",
        help="the latency/loss link between operator and plant (and get/set its settings)",
        description="Without an action: run the link process, cmd/raw -> cmd (or cmd/lockstep) "
        "and state/raw -> state through the impairment model, one LinkTelemetry per message on "
        "telemetry/link, runtime control on link/control. Stop with SIGINT or SIGTERM (exit 0; "
        "--report is written). " + EFFECT_HELP,
        epilog="Examples: teleop link --listen tcp/127.0.0.1:7447 --set delay_s=0.9 "
        "--set jitter=normal --set jitter_std_s=0.01;  teleop link set delay_s=0.5 --connect "
        "tcp/127.0.0.1:7447;  teleop link get --connect tcp/127.0.0.1:7447",
    )
    add_flags(p, LinkProcessConfig)
    p.add_argument(
        "--set",
        dest="settings",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="initial command-path impairment, repeatable, e.g. --set delay_s=0.9 (default: "
        "none, forward at once). " + KEYS_HELP,
    )
    p.add_argument(
        "--state-set",
        dest="state_settings",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="state-path impairment, repeatable (default: forward at once)",
    )
    add_zenoh_flags(p, process="link")
    p.set_defaults(func=run_process)

    actions = p.add_subparsers(dest="action", metavar="{get,set}", parser_class=type(p))
    g = actions.add_parser(
        "get",
        help="print the running link's settings as JSON",
        description="Query link/control and print the settings in force as JSON. " + EXIT_HELP,
    )
    add_query_flags(g, "link")
    g.set_defaults(func=run_get)
    s = actions.add_parser(
        "set",
        help="change the running link's settings",
        description="Change the running link's command-path settings; prints the change "
        "(effective time on the link's clock, requested, changed key: [old, new]) and the "
        "settings now in force, as JSON. " + EFFECT_HELP + " " + EXIT_HELP,
        epilog=KEYS_HELP + " Example: teleop link set ramp_to_s=0.3 ramp_duration_s=5",
    )
    s.add_argument("assignments", nargs="+", metavar="KEY=VALUE", help="settings to change")
    add_query_flags(s, "link")
    s.set_defaults(func=run_set)


# -- the process -----------------------------------------------------------------------------------


def config_from_args(args: argparse.Namespace) -> LinkProcessConfig:
    """The process configuration the flags describe.

    Raises:
        ConfigError: a flag or setting is invalid (named in the message).
    """
    command = config_from_settings(resolve_trace_file(parse_assignments(args.settings)), at_s=0.0)
    state = config_from_settings(resolve_trace_file(parse_assignments(args.state_settings)))
    config = build(LinkProcessConfig, args)
    config = replace(config, loop=replace(config.loop, command=command, state=state))
    check_writable(config.report_path, "--report")
    return config


def serve(session, keys: Keys, config: LinkProcessConfig, started: str = "") -> dict[str, object]:
    """Run the link on an open session until SIGINT/SIGTERM; write the report; return it.

    ``started`` (its endpoints, :func:`~teleop.transport.zenoh_io.start_line`) goes to stderr
    once the link's keys are declared: from then on it forwards.

    Raises:
        TeleopError: lockstep cannot go on (after writing the report).
    """
    clock = WallClock()
    qos = {keys.link_telemetry: LOSSY}
    transport = ZenohTransport(session, clock, qos)
    node = LinkNode(config.loop, keys, transport, clock)
    lockstep = config.loop.clock is ClockMode.LOCKSTEP
    carries_states = config.states is StateRoute.LINK
    outputs = (
        (keys.command_lockstep, keys.state_lockstep) if lockstep else (keys.command, keys.state)
    )
    for key in outputs[: 2 if carries_states else 1]:
        transport.publisher(key)  # declared before the token: the peers see them at once
    queries = transport.queryable(keys.link_control)
    if lockstep:
        inbox = transport.subscribe([keys.command_raw, keys.state_raw])

        def loop() -> None:
            run_lockstep(node, inbox, queries)
    else:  # each arrival is taken on its subscriber's callback thread (teleop.loop.link)
        channel = {keys.command_raw: COMMAND}
        if carries_states:
            channel[keys.state_raw] = STATE
        transport.listen(list(channel), lambda key, payload: node.arrive(channel[key], payload))

        def loop() -> None:
            run_realtime(node, queries)

    transport.announce(keys.link_alive)
    if started:
        print(started, file=sys.stderr, flush=True)
    # SIGINT/SIGTERM are the normal way to stop a link.
    error: BaseException | None
    try:
        _, error = run_to_stop(loop)
    except Exception as exc:  # not ours (a network error, a bug): still report, then fail
        print(f"teleop link: {type(exc).__name__}: {zenoh_error_line(str(exc))}", file=sys.stderr)
        error = exc
    # The token goes first: an operator that takes its states from the plant (--states
    # direct) stops sending when it hears, and what it sent meanwhile is still taken.
    transport.withdraw(keys.link_alive)
    if not lockstep:
        time.sleep(STOP_GRACE_S)
    node.stop()  # arrivals from now on are not taken: the report's counts stay put
    report = {**node.report(), "states": config.states.value}
    cmd = report["channels"][COMMAND]
    print(
        f"teleop link: stopped; commands submitted {cmd['submitted']}, delivered "
        f"{cmd['delivered']}, dropped {cmd['dropped']}, queued {cmd['queued']}, "
        f"undecodable {cmd['undecodable']}",
        file=sys.stderr,
        flush=True,
    )
    if config.report_path is not None:
        config.report_path.write_text(json.dumps(report, indent=2) + "\n", encoding="utf-8")
    if error is not None:
        raise error
    return report


def run_process(args: argparse.Namespace) -> int:
    """Run the link until SIGINT/SIGTERM; 0 on a clean stop."""
    install_termination_handlers()
    config = config_from_args(args)
    keys, zenoh_config = Keys(args.prefix), zenoh_config_from_args(args)
    with one_line_errors():
        session = open_session(zenoh_config)
    with session:
        serve(session, keys, config, start_line("teleop link", zenoh_config, keys.prefix))
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m teleop_link``: the same as ``teleop link``."""
    from teleop.cli import main as teleop_main

    return teleop_main(["link", *(sys.argv[1:] if argv is None else argv)])


# -- the control clients ---------------------------------------------------------------------------


def query_link(
    zenoh_config: ZenohConfig, keys: Keys, request: LinkControl, timeout_s: float
) -> LinkControl:
    """Send one request to ``link/control`` and return the link's reply.

    Retries while no queryable is known yet (a fresh session learns the link's declarations a
    moment after it connects); a get without replies reached no link, so retrying never applies
    a change twice.

    Raises:
        NoLinkAnswerError: nothing answered within ``timeout_s`` [s].
        LinkRejectedError: the link refused the request (its one-line reason).
        TeleopError: the session cannot open.
    """
    try:
        return control_query(zenoh_config, keys.link_control, request, LinkControl, timeout_s,
                             "the link")  # fmt: skip
    except NoAnswerError:
        raise NoLinkAnswerError from None
    except (RejectedError, UnreadableReplyError) as e:
        raise LinkRejectedError(str(e)) from None


def _request(op: str, settings: dict[str, object]) -> LinkControl:
    return LinkControl(seq=0, t_s=time.monotonic(), wall_s=time.time(), op=op, settings=settings)


def _client(args: argparse.Namespace, call) -> int:
    name = f"teleop link {args.action}"
    keys = Keys(args.prefix)
    if not (args.timeout > 0):
        print(f"{name}: error: --timeout={args.timeout}: must be > 0 [s]", file=sys.stderr)
        return 2
    try:
        return call(zenoh_config_from_args(args), keys)
    except NoLinkAnswerError:
        print(
            f"{name}: error: no link answered on {keys.link_control} within {args.timeout:g} s",
            file=sys.stderr,
        )
        return 2
    except LinkRejectedError as e:
        print(f"{name}: error: the link rejected it: {e}", file=sys.stderr)
        return 2


def run_get(args: argparse.Namespace) -> int:
    """Print the link's settings as JSON."""

    def call(zcfg: ZenohConfig, keys: Keys) -> int:
        reply = query_link(zcfg, keys, _request("get", {}), args.timeout)
        print(json.dumps(_plain(reply.settings), indent=2))
        return 0

    return _client(args, call)


def run_set(args: argparse.Namespace) -> int:
    """Apply KEY=VALUE changes; print the change record and the settings now in force."""
    changes = resolve_trace_file(parse_assignments(args.assignments))
    try:
        request = _request("set", changes)
    except DecodeError as e:
        print(f"teleop link set: error: {e}", file=sys.stderr)
        return 2

    def call(zcfg: ZenohConfig, keys: Keys) -> int:
        start = time.monotonic()
        before = query_link(zcfg, keys, _request("get", {}), args.timeout)
        left = args.timeout - (time.monotonic() - start)
        after = query_link(zcfg, keys, request, max(left, 0.1))
        old, new = _plain(before.settings), _plain(after.settings)
        changed = {k: [old.get(k), new.get(k)] for k in {**old, **new} if old.get(k) != new.get(k)}
        record = {"effective_s": after.t_s, "requested": _plain(changes), "changed": changed}
        print(json.dumps({"change": record, "settings": new}, indent=2))
        return 0

    return _client(args, call)


def _plain(settings) -> dict[str, object]:
    return {k: list(v) if isinstance(v, tuple) else v for k, v in settings.items()}
