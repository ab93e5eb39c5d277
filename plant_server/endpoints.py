"""The plant server's Zenoh side: its endpoints, and PlantCore wired to them.

:class:`PlantServer` owns no loop: it turns the core's state into JointState and PlantStatus
messages, drains the ``cmd`` (or ``cmd/lockstep``) subscriber and answers the ``plant/control``
queryable, both drained by the caller's single loop: the queryable is a FIFO channel, the
command subscriber a :class:`~teleop.transport.zenoh_io.QueueSubscriber` (its callback only
enqueues) so that the loop can block until a command arrives (docs/architecture.md;
api_notes.md §1.9). The loops are in :mod:`plant_server.server`.
"""

from __future__ import annotations

import contextlib
import time
from dataclasses import dataclass

import zenoh

from teleop.clock import wall_time_s
from teleop.errors import DecodeError, TeleopError
from teleop.messages import (
    ENCODING,
    CommandBatch,
    JointState,
    Keys,
    PlantControl,
    PlantStatus,
    decode,
    encode,
)
from teleop.robot.arm import NQ
from teleop.sim.core import Arrival, PlantCore
from teleop.transport.zenoh_io import QueueSubscriber

#: Tolerance when comparing plant times on a grid, in [s] (as BREAKPOINT_TOL_S in the core).
TIME_TOL_S = 1e-9
#: Most commands taken from the channel per physics step (the rest wait for the next step).
MAX_DRAIN = 256
#: Capacity of the command and query channels (a full FIFO blocks the sender: nothing is lost).
CHANNEL_CAPACITY = 1024
#: Longest the lockstep wait blocks for a batch before serving queries again, in [s].
POLL_S = 0.01
#: Longest hold_reason a PlantStatus carries (SCHEMA.md).
MAX_REASON = 256


class LockstepTimeoutError(TeleopError):
    """No usable CommandBatch (or no state subscriber) within ``lockstep_timeout_s``."""


@dataclass
class Endpoints:
    """The Zenoh entities of one plant server."""

    state: zenoh.Publisher
    status: zenoh.Publisher
    commands: QueueSubscriber
    control: zenoh.Queryable
    token: zenoh.LivelinessToken


def declare_endpoints(session: zenoh.Session, keys: Keys, clock: str) -> Endpoints:
    """Declare the publishers, the command channel, the queryable and the liveliness token."""
    block = zenoh.CongestionControl.BLOCK
    cmd_key = keys.command_lockstep if clock == "lockstep" else keys.command
    return Endpoints(
        state=session.declare_publisher(
            keys.state_raw, encoding=ENCODING, congestion_control=block
        ),
        status=session.declare_publisher(
            keys.plant_status, encoding=ENCODING, congestion_control=block
        ),
        commands=QueueSubscriber(session, cmd_key, CHANNEL_CAPACITY),
        control=session.declare_queryable(
            keys.plant_control, zenoh.handlers.FifoChannel(CHANNEL_CAPACITY)
        ),
        token=session.liveliness().declare_token(keys.plant_alive),
    )


class PlantServer:
    """A PlantCore with its endpoints: states and statuses out, commands and queries in.

    Args:
        core: The simulated plant.
        endpoints: Its Zenoh entities.
        keys: The key expressions.
    """

    def __init__(self, core: PlantCore, endpoints: Endpoints, keys: Keys) -> None:
        self.core = core
        self.ep = endpoints
        self.keys = keys
        self.stopped = False
        self.state_seq = 0
        self.status_seq = 0
        self.published_mode: str | None = None
        self.physics_overruns = 0
        self.max_lag_s = 0.0
        self.batches_other_seq = 0
        self.batches_invalid = 0
        self.queries = 0

    @property
    def mode(self) -> str:
        """INIT, ACTIVE, HOLD, or STOPPED once :meth:`stop` ran."""
        return "STOPPED" if self.stopped else self.core.gate.mode

    # --- outgoing --------------------------------------------------------------------------

    def status(self) -> PlantStatus:
        """The current mode and counters."""
        g = self.core.gate.state
        return PlantStatus(
            seq=self.status_seq,
            t_s=max(self.core.t_s, 0.0),
            wall_s=wall_time_s(),
            mode=self.mode,
            hold_reason=g.hold_reason[:MAX_REASON],
            last_applied_seq=g.last_applied_seq,
            **g.counters,
        )

    def publish_status(self) -> None:
        """Put a PlantStatus on ``status/plant``."""
        self.ep.status.put(encode(self.status()))
        self.status_seq += 1
        self.published_mode = self.mode

    def publish_status_if_mode_changed(self) -> None:
        """Put a PlantStatus at once when the mode differs from the last one published."""
        if self.mode != self.published_mode:
            self.publish_status()

    def publish_state(self, t_s: float) -> None:
        """Put the JointState stamped ``t_s`` (plant time) with the next ``seq``."""
        core = self.core
        msg = JointState(
            seq=self.state_seq,
            t_s=t_s,
            wall_s=wall_time_s(),
            q=core.x[:NQ],
            qd=core.x[NQ:],
            tau_applied=core.tau_applied,
            mode=self.mode,
            last_cmd_seq=core.gate.state.last_applied_seq,
        )
        self.ep.state.put(encode(msg))
        self.state_seq += 1

    # --- incoming --------------------------------------------------------------------------

    def drain_commands(self, t_s: float | None = None) -> list[Arrival]:
        """Every command waiting (up to MAX_DRAIN), arriving at plant time ``t_s`` (default: the
        core's current time), aged by wall time."""
        t = self.core.t_s if t_s is None else t_s
        out: list[Arrival] = []
        while len(out) < MAX_DRAIN:
            item = self.ep.commands.get_nowait()
            if item is None:
                break
            out.append(Arrival(t, item[0], wall_time_s()))
        return out

    def wait_command(self, timeout_s: float) -> bytes | None:
        """Block up to ``timeout_s`` for the next command payload; None on timeout."""
        item = self.ep.commands.get(max(timeout_s, 0.0))
        return None if item is None else item[0]

    def serve_control(self) -> None:
        """Answer every waiting ``plant/control`` query."""
        while (query := self.ep.control.try_recv()) is not None:
            self.queries += 1
            with query:  # finalizes the query for the caller
                reply = self._control(query.payload)
                try:
                    if isinstance(reply, str):
                        query.reply_err(reply.encode())
                    else:
                        query.reply(self.keys.plant_control, reply, encoding=ENCODING)
                except zenoh.ZError:  # the caller gave up or left: nothing to answer
                    pass
            self.publish_status_if_mode_changed()

    def _control(self, payload: zenoh.ZBytes | None) -> bytes | str:
        """Apply one PlantControl; the encoded PlantStatus after it, or a one-line error."""
        if payload is None:
            return "plant/control: the query needs a plant_control payload"
        try:
            req = decode(payload.to_bytes(), expected=PlantControl)
        except DecodeError as exc:
            return " ".join(f"plant/control: {exc}".split())[:MAX_REASON]
        if req.op == "rearm":
            self.core.rearm()
        elif req.op == "hold" and self.core.gate.mode != "HOLD":
            self.core.request_hold("hold requested on plant/control")
        return encode(self.status())

    def await_batch(self, k: int, t_k: float, t_next: float, timeout_s: float) -> CommandBatch:
        """Wait for the CommandBatch of tick ``k``, serving queries meanwhile.

        Batches with another ``seq`` and invalid payloads (including batches whose times do not
        match the tick) are counted and ignored.

        Raises:
            LockstepTimeoutError: if none came within ``timeout_s`` wall seconds.
        """
        deadline = time.monotonic() + timeout_s
        while True:
            item = self.ep.commands.get(POLL_S)
            if item is not None:
                batch = self._check_batch(item[0], k, t_k, t_next)
                if batch is not None:
                    return batch
                continue
            self.serve_control()
            if time.monotonic() > deadline:
                raise LockstepTimeoutError(
                    f"lockstep: no command batch for tick {k} (t = {t_k:.3f} s) within "
                    f"{timeout_s:g} s (ignored so far: {self.batches_other_seq} with another "
                    f"seq, {self.batches_invalid} invalid)"
                )
            time.sleep(POLL_S)

    def _check_batch(
        self, payload: bytes, k: int, t_k: float, t_next: float
    ) -> CommandBatch | None:
        try:
            batch = decode(payload, expected=CommandBatch)
        except DecodeError:
            self.batches_invalid += 1
            return None
        if batch.seq != k:
            self.batches_other_seq += 1
            return None
        if abs(batch.t_s - t_k) > TIME_TOL_S or any(r >= t_next for r in batch.release_s):
            self.batches_invalid += 1
            return None
        return batch

    # --- stopping --------------------------------------------------------------------------

    def stop(self, reason: str) -> None:
        """Hold the arm where it is and publish the final PlantStatus (mode STOPPED)."""
        self.core.request_hold(f"stopped: {reason}")
        self.stopped = True
        with contextlib.suppress(zenoh.ZError):  # a closing network must not block the exit
            self.publish_status()

    def report(self, exit_reason: str, wall_s: float, cpu_s: float) -> dict[str, object]:
        """The final status fields plus the loop's own counters, for ``--report``."""
        st = self.status()
        out: dict[str, object] = {"mode": st.mode, "hold_reason": st.hold_reason}
        out.update({name: getattr(st, name) for name in PlantStatus.COUNTERS})
        out.update(
            last_applied_seq=st.last_applied_seq,
            t_s=float(self.core.t_s),
            physics_overruns=self.physics_overruns,
            max_lag_s=float(self.max_lag_s),
            states_published=self.state_seq,
            statuses_published=self.status_seq,
            queries=self.queries,
            batches_other_seq=self.batches_other_seq,
            batches_invalid=self.batches_invalid,
            exit_reason=exit_reason,
            wall_time_s=wall_s,
            cpu_time_s=cpu_s,
        )
        return out
