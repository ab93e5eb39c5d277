"""The ``teleop link`` process: the impairment model between operator and plant, over Zenoh.

The process wraps two pure :class:`~teleop.link.LinkModel` s, one per direction, and does the
I/O around them (docs/architecture.md, "link" row):

* **command path**: ``cmd/raw`` -> model -> ``cmd`` (realtime) or ``cmd/lockstep`` (lockstep);
* **state path**: ``state/raw`` -> model -> ``state`` (no impairment unless ``--state-set``;
  never any in lockstep);
* one :class:`~teleop.messages.LinkTelemetry` per message on ``telemetry/link``;
* a queryable on ``link/control`` (``teleop link get`` / ``set``) and one
  ``LinkControl(op="set")`` on ``link/changes`` per change it applies;
* the liveliness token ``alive/link``.

Payloads are forwarded as the exact bytes received; they are decoded only to read ``seq`` for the
records. A payload that does not decode is still forwarded (the plant counts it as invalid),
counted ``undecodable`` and gets no telemetry (a LinkTelemetry needs the carried ``seq``).

**Realtime**: every payload is submitted at its receive time on the link's
:class:`~teleop.clock.WallClock` and published at its release time. The loop sleeps until the
next release or the next input, whichever comes first; the last :data:`SPIN_S` before a release
is spent polling the clock, because a timed wait oversleeps by about 0.25 ms on Linux.
``realized_delay_s`` is publish time minus receive time on that clock, so it includes any FIFO
hold and this process's scheduling error; ``configured_delay_s`` is the model's chosen delay.

**Lockstep** (docs/architecture.md, steps 2 and 4): a state is forwarded at once; a
TorqueCommand is submitted at ``t_send = cmd.t_s`` and answered by exactly one
:class:`~teleop.messages.CommandBatch` with the releases of
``release_for_tick(model, up_to_s=(cmd.state_seq + 1) / rate_hz)``. Nothing sleeps;
``realized_delay_s`` is the simulated release time minus ``cmd.t_s`` (equal to
``configured_delay_s`` unless a FIFO hold adds to it).

**When a runtime change takes effect**: a ``set`` applies to every message the link receives
after the instant the query is processed (``at_s`` = the link's clock then; in lockstep, the
latest simulated time the link has seen); messages received before keep their old settings,
queued messages keep their release times. Relative ramps (``ramp_to_s=... ramp_duration_s=...``)
start at that instant. The reply and the ``link/changes`` record carry it as ``t_s``.

Threads: the Zenoh callbacks only put ``(kind, payload, receive time)`` into one
:class:`queue.Queue`; a single loop owns the models, so everything else is single-threaded.
Closing the session (the ``with`` block) ends the callback threads. (docs/architecture.md prefers
FIFO-channel subscribers; a Zenoh channel has no receive with a timeout, and this loop must wake at
the next release or the next input, whichever comes first, so it waits on the queue instead.)
"""

from __future__ import annotations

import json
import queue
import signal
import sys
import time
from collections.abc import Callable
from pathlib import Path

import zenoh

from teleop.clock import Clock, WallClock
from teleop.errors import TeleopError
from teleop.link.relay import (
    COMMAND,
    STATE,
    ControlRejectedError,
    LinkProcessConfig,
    LinkRelay,
    Outlet,
)
from teleop.messages import ENCODING
from teleop.transport.signals import install_termination_handlers
from teleop.transport.zenoh_io import ZenohConfig, open_session

CONTROL = "control"

SPIN_S = 4e-4
"""Last stretch before a release [s] spent polling the clock instead of in a timed wait, which
oversleeps by ~0.25 ms (p90 ~0.35 ms) on the 2-vCPU test VM."""
YIELD_ABOVE_S = 1e-4
"""While polling, yield the GIL (``time.sleep(0)``, ~50 µs of timer slack) only when more than
this is left [s], so the callback threads still get to stamp arrivals."""
IDLE_WAIT_S = 0.5
"""Longest single wait [s] when nothing is queued; signals interrupt it anyway."""


# -- loops -----------------------------------------------------------------------------------------


Item = tuple[str, object, float]
"""Queued by the callbacks: (COMMAND or STATE, payload, receive time) or (CONTROL, query, t)."""
ReplyFn = Callable[[object, bytes | None, str | None], None]
"""reply(query, ok_payload, error_line): answers one control query (exactly one of the two)."""


def wait_until(clock: Clock, t_s: float) -> None:
    """Poll ``clock`` until ``t_s`` [s], yielding the GIL while more than YIELD_ABOVE_S is left."""
    while (remaining := t_s - clock.now_s()) > 0:
        if remaining > YIELD_ABOVE_S:
            time.sleep(0)


def realtime_loop(relay: LinkRelay, inbox: queue.Queue[Item], reply: ReplyFn) -> None:
    """Realtime: submit inputs as they come, publish releases on time; until interrupted.

    A release due within :data:`SPIN_S` goes out before an input that arrived meanwhile is
    handled: the input's receive time is already stamped, the release's is not yet.
    """
    clock = relay.clock
    assert clock is not None
    while True:
        nxt = relay.next_release_s()
        wait_s = IDLE_WAIT_S if nxt is None else min(IDLE_WAIT_S, nxt - clock.now_s() - SPIN_S)
        try:
            item = inbox.get(timeout=wait_s) if wait_s > 0 else inbox.get_nowait()
        except queue.Empty:
            item = None
        _release_if_due(relay, clock)
        if item is not None:
            _handle(relay, item, reply)
            _release_if_due(relay, clock)


def _release_if_due(relay: LinkRelay, clock: Clock) -> None:
    nxt = relay.next_release_s()
    if nxt is not None and nxt - clock.now_s() <= SPIN_S:
        wait_until(clock, nxt)
        relay.release_due()


def lockstep_loop(
    relay: LinkRelay, inbox: queue.Queue[Item], reply: ReplyFn, timeout_s: float
) -> None:
    """Lockstep: forward states, one batch per command; until interrupted.

    Waits without limit for the first state or command; afterwards a wait of more than
    ``timeout_s`` [s] (wall) for the next one is an error.

    Raises:
        TeleopError: the timeout passed, or a command cannot be turned into a batch.
    """
    deadline: float | None = None
    while True:
        left = IDLE_WAIT_S if deadline is None else deadline - time.monotonic()
        try:
            kind, payload, _ = inbox.get(timeout=max(left, 0.0))
        except queue.Empty:
            if deadline is not None and time.monotonic() >= deadline:
                raise TeleopError(
                    f"lockstep: no state or command for {timeout_s:g} s (--lockstep-timeout)"
                ) from None
            continue
        if kind == CONTROL:
            _handle(relay, (kind, payload, 0.0), reply)
            continue
        if kind == STATE:
            relay.lockstep_state(payload)
        else:
            relay.lockstep_command(payload)
        deadline = time.monotonic() + timeout_s


def _handle(relay: LinkRelay, item: Item, reply: ReplyFn) -> None:
    kind, payload, t_s = item
    if kind == CONTROL:
        query = payload
        body = query.payload.to_bytes() if query.payload is not None else None
        try:
            reply(query, relay.control(body), None)
        except ControlRejectedError as e:
            reply(query, None, str(e))
    else:
        relay.receive(kind, payload, t_s)


def _reply_zenoh(key: str) -> ReplyFn:
    def reply(query: zenoh.Query, ok: bytes | None, err: str | None) -> None:
        with query:  # finalizes the get on the caller's side
            if ok is not None:
                query.reply(key, ok, encoding=ENCODING)
            else:
                query.reply_err(err or "rejected")

    return reply


def run(config: LinkProcessConfig, zenoh_config: ZenohConfig) -> dict[str, object]:
    """Run the link until SIGINT/SIGTERM; write the report; return it.

    Raises:
        TeleopError: Zenoh cannot open, or lockstep cannot go on (one line).
        OSError: the report cannot be written.
    """
    install_termination_handlers()
    keys = config.keys
    clock = WallClock() if config.clock == "realtime" else None
    inbox: queue.Queue[Item] = queue.Queue()
    stamp = clock.now_s if clock is not None else time.monotonic
    relay: LinkRelay | None = None
    try:
        with open_session(zenoh_config) as session:
            block = {"congestion_control": zenoh.CongestionControl.BLOCK, "express": True}
            cmd_key = keys.command if clock is not None else keys.command_lockstep
            pubs = [
                session.declare_publisher(cmd_key, encoding=ENCODING, **block),
                session.declare_publisher(keys.state, encoding=ENCODING, **block),
                session.declare_publisher(
                    keys.link_telemetry,
                    encoding=ENCODING,
                    congestion_control=zenoh.CongestionControl.DROP,
                ),
                session.declare_publisher(keys.link_changes, encoding=ENCODING, **block),
            ]
            relay = LinkRelay(config, Outlet(*(p.put for p in pubs)), clock)

            def on(kind: str) -> Callable[[zenoh.Sample], None]:
                return lambda s: inbox.put((kind, s.payload.to_bytes(), stamp()))

            subs = [  # noqa: F841 - kept for the session's lifetime
                session.declare_subscriber(keys.command_raw, on(COMMAND)),
                session.declare_subscriber(keys.state_raw, on(STATE)),
                session.declare_queryable(
                    keys.link_control, lambda q: inbox.put((CONTROL, q, stamp()))
                ),
            ]
            token = session.liveliness().declare_token(keys.link_alive)  # noqa: F841
            print(
                f"teleop link: {config.clock}, listening on {keys.command_raw} and "
                f"{keys.state_raw}",
                file=sys.stderr,
                flush=True,
            )
            reply = _reply_zenoh(keys.link_control)
            try:
                if clock is not None:
                    realtime_loop(relay, inbox, reply)
                else:
                    lockstep_loop(relay, inbox, reply, config.lockstep_timeout_s)
            finally:
                _ignore_signals()  # a second Ctrl-C must not cut the close and the report short
    except KeyboardInterrupt:
        pass  # SIGINT/SIGTERM: the normal way to stop
    finally:
        _ignore_signals()
        if relay is not None:
            _finish(relay, config.report_path)
    return relay.report() if relay is not None else {}


def _ignore_signals() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)


def _finish(relay: LinkRelay, report_path: str | None) -> None:
    report = relay.report()
    cmd = report["channels"][COMMAND]
    print(
        f"teleop link: stopped; commands submitted {cmd['submitted']}, delivered "
        f"{cmd['delivered']}, dropped {cmd['dropped']}, queued {cmd['queued']}, "
        f"undecodable {cmd['undecodable']}",
        file=sys.stderr,
        flush=True,
    )
    if report_path is not None:
        Path(report_path).parent.mkdir(parents=True, exist_ok=True)
        Path(report_path).write_text(json.dumps(report, indent=2) + "\n", encoding="utf-8")
