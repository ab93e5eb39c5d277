"""The viewer's mapping from wire samples to Rerun logging calls (a pure sink).

:class:`ViewerSink` takes ``(key, payload)`` pairs, decodes them with
:func:`teleop.messages.decode` and logs them to an injected ``rr.RecordingStream`` on the
entities of :mod:`teleop.recording.paths`:

    JointState (state/raw)        /joints/<j>/q, /torque/applied/<j>, 3D arm, /plant/mode
    ControllerTelemetry           /joints/<j>/q_ref, /torque/commanded/<j>, /errors/<j>,
                                  /delay/estimate, /controller/{compute_time_ms,
                                  prediction_error, deadline_misses}
    LinkTelemetry (command)       /delay/true (configured delay), /link/realized_delay_s (both
                                  at the command's send time, as D̂ is plotted),
                                  /link/delivered, /link/dropped; each record of a
                                  LinkTelemetryBatch alike (a bad record is counted
                                  undecodable, the others are logged)
    PlantStatus                   /plant/counters/<name>, /plant/mode
    LinkControl (link/changes)    /link/changes (TextLog)
    every key                     /viewer/received/<key>, /viewer/undecodable/<key>,
                                  /viewer/missed/<key> (gaps in ``seq``: samples the viewer
                                  never saw, lost upstream or dropped by its ring buffer)

Where the link carries the states, each reaches the bus twice (``state/raw`` from the plant,
``state`` forwarded by the link; with ``--states direct`` only the first): only ``state/raw``,
the plant's truth, is logged, unless no ``state/raw`` has been seen.
Commands and lockstep batches are counted, not logged (the telemetry carries what they hold);
the viewer only receives them with ``--monitor-all`` (:func:`subscribed_keys`).

The high-rate streams go through :class:`~teleop_viewer.columns.ScalarColumns` (a few µs per
message); the caller calls :meth:`ViewerSink.flush` every ~0.25 s. Nothing the sink receives can
make it raise: undecodable payloads are counted per key.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import rerun as rr

from teleop.errors import DecodeError
from teleop.messages import (
    CommandBatch,
    ControllerTelemetry,
    JointState,
    Keys,
    LinkControl,
    LinkTelemetry,
    LinkTelemetryBatch,
    Message,
    PlantStatus,
    decode,
)
from teleop.recording import paths
from teleop.recording.arm3d import ArmVisual
from teleop.recording.live import log_plant_mode, set_timelines
from teleop.recording.styles import log_styles
from teleop.robot.arm import ARM_JOINTS
from teleop_viewer.columns import PoseColumns, ScalarColumns
from teleop_viewer.timelines import FrameGate, TimeMapper


def subscribed_keys(keys: Keys, monitor_all: bool) -> tuple[str, ...]:
    """The key expressions the viewer subscribes to: ``<prefix>/**``, or those whose messages
    the sink logs, ``state/raw`` first (unless ``--monitor-all``). Commands and lockstep
    batches, which it only counts, stay off: every command would otherwise reach the viewer
    twice (``cmd/raw`` from the operator, ``cmd`` from the link), a sixth of the viewer's CPU at
    100 Hz (docs/performance.md)."""
    if monitor_all:
        return (keys.all,)
    return (keys.state_raw, keys.state, keys.controller_telemetry, keys.link_telemetry,
            keys.plant_status, keys.link_changes)  # fmt: skip


LINK_CHANGES = "/link/changes"
"""TextLog of every impairment change the link announces on ``link/changes``."""
VIEWER = "/viewer"
RECEIVED = "/viewer/received"
UNDECODABLE = "/viewer/undecodable"
MISSED = "/viewer/missed"

STATE_RAW, STATE = "state/raw", "state"
LINK_CHANGES_KEY = "link/changes"

_PAIRING_WINDOW = 1024  # recent states kept to pair telemetry.state_seq with its q
_MODE_LEVEL = {"INIT": "INFO", "ACTIVE": "INFO", "HOLD": "WARN", "STOPPED": "WARN"}


def key_suffix(keys: Keys, key: str) -> str:
    """``key`` relative to the prefix, e.g. ``state/raw`` (the whole key if outside it)."""
    head = keys.prefix + "/"
    return key[len(head) :] if key.startswith(head) else key


def viewer_entity(root: str, suffix: str) -> list[str]:
    """Entity path parts under ``root`` for a key suffix; parts are escaped by Rerun."""
    return [*root.strip("/").split("/"), *(p for p in suffix.split("/") if p)]


def settings_text(msg: LinkControl) -> str:
    """One line listing a LinkControl's settings, e.g. ``delay_s=0.5 loss=0.01``."""
    items = " ".join(f"{k}={_short(v)}" for k, v in sorted(msg.settings.items()))
    return f"link {msg.op}: {items or '(no settings)'}"


def _short(value: object) -> str:
    if isinstance(value, tuple):
        head = ", ".join(f"{x:g}" for x in value[:4])
        return f"[{head}{', ...' if len(value) > 4 else ''}] ({len(value)} values)"
    return repr(value) if isinstance(value, str) else str(value)


class ViewerSink:
    """Logs every decoded sample to a recording; holds only buffers and counters.

    Attributes:
        rec: The recording (injected; the caller opens and closes it).
        keys: The key layout (for the prefix).
        times: The timeline mapping.
        joint_names: Arm joint names, in wire order.
        visual: The 3D arm, or None for no 3D.
        received: Key suffix -> samples received.
        undecodable: Key suffix -> samples that failed to decode.
        missed: Key suffix -> messages never seen, from gaps in the senders' ``seq``.
        duplicates: Samples counted but not logged again (``state`` once ``state/raw`` is seen,
            commands, lockstep batches, link duplicates).
    """

    def __init__(
        self,
        rec: rr.RecordingStream,
        keys: Keys,
        times: TimeMapper,
        *,
        joint_names: Sequence[str] = ARM_JOINTS,
        visual: ArmVisual | None = None,
        arm_rate_hz: float = 20.0,
        capacity: int = 256,
    ) -> None:
        """Set up the buffers.

        Args:
            rec: The recording to log to.
            keys: The key layout.
            times: How message stamps map to timelines.
            joint_names: Arm joint names (7), in wire order.
            visual: The loaded 3D arm, or None to log no 3D poses.
            arm_rate_hz: Rate of the 3D arm poses in [Hz] (decimated on ``sim_time``).
            capacity: Rows per buffer before it is flushed on its own.

        Raises:
            ConfigError: if ``arm_rate_hz`` is not positive (with a visual).
        """
        self.rec = rec
        self.keys = keys
        self.times = times
        self.joint_names = tuple(joint_names)
        self.visual = visual
        self._frames = FrameGate(arm_rate_hz) if visual is not None else None
        j = self.joint_names
        self._state = ScalarColumns(
            [paths.joint_q(x) for x in j] + [paths.torque_applied(x) for x in j], capacity
        )
        self._ctrl = ScalarColumns(
            [paths.joint_q_ref(x) for x in j]
            + [paths.torque_commanded(x) for x in j]
            + [
                paths.DELAY_ESTIMATE,
                paths.CONTROLLER_COMPUTE_TIME_MS,
                paths.CONTROLLER_PREDICTION_ERROR,
                paths.CONTROLLER_DEADLINE_MISSES,
            ],
            capacity,
        )
        self._errors = ScalarColumns([paths.error(x) for x in j], capacity)
        self._link = ScalarColumns(
            [paths.DELAY_TRUE, paths.LINK_DELIVERED, paths.LINK_DROPPED], capacity
        )
        self._realized = ScalarColumns([paths.LINK_REALIZED_DELAY_S], capacity)
        counters = [paths.plant_counter(n) for n in PlantStatus.COUNTERS]
        self._plant = ScalarColumns(counters, capacity)
        self._poses = (
            None if visual is None else PoseColumns([g.entity for g in visual.moving], capacity)
        )
        self._buffers: tuple[ScalarColumns | PoseColumns, ...] = (
            self._state, self._ctrl, self._errors, self._link, self._realized, self._plant,
            *(() if self._poses is None else (self._poses,)),
        )  # fmt: skip
        nq = len(j)
        self._q_ring = np.zeros((_PAIRING_WINDOW, nq))
        self._q_seq = np.full(_PAIRING_WINDOW, -1, dtype=np.int64)
        self._q_latest: np.ndarray | None = None
        self._raw_seen = False
        self._mode: str | None = None
        self._reason = ""
        self._delivered = 0
        self._dropped = 0
        self.received: dict[str, int] = {}
        self.undecodable: dict[str, int] = {}
        self.missed: dict[str, int] = {}
        self._last_seq: dict[str, int] = {}
        self._logged_missed: dict[str, int] = {}
        self.duplicates = 0
        self._logged_undecodable: dict[str, int] = {}
        self._logged_received: dict[str, int] = {}

    def log_static(self) -> None:
        """Log the series styles and the 3D arm's meshes (static, once, before any sample)."""
        log_styles(self.rec, self.joint_names)
        if self.visual is not None:
            self.visual.log_static(self.rec)

    # -- samples ----------------------------------------------------------------------------

    def on_sample(self, key: str, payload: bytes) -> Message | None:
        """Decode one sample and log it; never raises for any payload.

        Args:
            key: The sample's full key expression.
            payload: Its bytes.

        Returns:
            The decoded message, or None if it did not decode.
        """
        suffix = key_suffix(self.keys, key)
        self.received[suffix] = self.received.get(suffix, 0) + 1
        try:
            msg = decode(payload)
        except DecodeError:
            self.undecodable[suffix] = self.undecodable.get(suffix, 0) + 1
            return None
        last = self._last_seq.get(suffix)
        if last is not None and msg.seq > last + 1:
            self.missed[suffix] = self.missed.get(suffix, 0) + msg.seq - last - 1
        if last is None or msg.seq > last:
            self._last_seq[suffix] = msg.seq
        self.on_message(suffix, msg)
        return msg

    def on_message(self, suffix: str, msg: Message) -> None:
        """Log one decoded message that arrived on ``<prefix>/<suffix>``."""
        if isinstance(msg, JointState):
            self._on_state(suffix, msg)
        elif isinstance(msg, ControllerTelemetry):
            self._on_controller(msg)
        elif isinstance(msg, LinkTelemetry):
            self._on_link(msg)
        elif isinstance(msg, LinkTelemetryBatch):
            for record in msg.records:
                try:
                    self._on_link(decode(record, LinkTelemetry))
                except DecodeError:
                    self.undecodable[suffix] = self.undecodable.get(suffix, 0) + 1
        elif isinstance(msg, PlantStatus):
            self._on_plant_status(msg)
        elif isinstance(msg, LinkControl) and suffix == LINK_CHANGES_KEY:
            set_timelines(self.rec, *self.times.stamp(msg))
            self.rec.log(LINK_CHANGES, rr.TextLog(settings_text(msg), level="INFO"))
        elif isinstance(msg, CommandBatch):
            self.duplicates += 1  # the commands it carries show up in the controller telemetry
        # TorqueCommand, PlantControl, LinkControl elsewhere: counted in `received` only.

    def _on_state(self, suffix: str, msg: JointState) -> None:
        if suffix == STATE_RAW:
            self._raw_seen = True
        elif suffix == STATE and self._raw_seen:
            self.duplicates += 1  # the link's copy of a state already logged from state/raw
            return
        sim_s, wall_s = self.times.stamp(msg)
        buf = self._state
        if buf.full:
            buf.flush(self.rec)
        row, nq = buf.row(sim_s, wall_s), len(self.joint_names)
        row[:nq] = msg.q
        row[nq:] = msg.tau_applied
        slot = msg.seq % _PAIRING_WINDOW
        self._q_ring[slot] = msg.q
        self._q_seq[slot] = msg.seq
        self._q_latest = self._q_ring[slot]
        if msg.mode != self._mode:
            set_timelines(self.rec, sim_s, wall_s)
            self._log_mode(msg.mode, "")
        if self._poses is not None and self._frames is not None and self._frames.due(sim_s):
            if self._poses.full:
                self._poses.flush(self.rec)
            self._poses.add(sim_s, wall_s, *self.visual.moving_poses(msg.q))  # type: ignore[union-attr]

    def _on_controller(self, msg: ControllerTelemetry) -> None:
        sim_s, wall_s = self.times.stamp(msg)
        buf = self._ctrl
        if buf.full:
            buf.flush(self.rec)
        row, nq = buf.row(sim_s, wall_s), len(self.joint_names)
        row[:nq] = msg.q_ref
        row[nq : 2 * nq] = msg.tau_cmd
        row[2 * nq] = msg.delay_estimate_s
        row[2 * nq + 1] = msg.compute_time_s * 1e3
        row[2 * nq + 2] = msg.prediction_error
        row[2 * nq + 3] = msg.deadline_misses
        q = self._paired_q(msg.state_seq)
        if q is not None:
            if self._errors.full:
                self._errors.flush(self.rec)
            np.subtract(q, msg.q_ref, out=self._errors.row(sim_s, wall_s))

    def _paired_q(self, state_seq: int) -> np.ndarray | None:
        """q of the state with ``seq == state_seq`` if still held, else the latest q."""
        if state_seq >= 0:
            slot = state_seq % _PAIRING_WINDOW
            if self._q_seq[slot] == state_seq:
                return self._q_ring[slot]
        return self._q_latest

    def _on_link(self, msg: LinkTelemetry) -> None:
        if msg.channel != "command":
            return  # the state path's record: counted in `received`
        if msg.fate == "duplicate":
            self.duplicates += 1  # an extra copy: its command's delay is already logged
            return
        if msg.fate == "delivered":
            self._delivered += 1
        else:
            self._dropped += 1
        sim_s, wall_s = self.times.stamp(msg)
        if msg.realized_delay_s is not None:
            # Plot each command's delay at the instant it was sent, as D̂(t) is: a delivered
            # record is published at release, realized_delay_s after the send (a dropped
            # record is published at the send already).
            sim_s, wall_s = sim_s - msg.realized_delay_s, wall_s - msg.realized_delay_s
        if self._link.full:
            self._link.flush(self.rec)
        row = self._link.row(sim_s, wall_s)
        row[0] = msg.chosen_delay_s
        row[1] = self._delivered
        row[2] = self._dropped
        if msg.realized_delay_s is not None:
            if self._realized.full:
                self._realized.flush(self.rec)
            self._realized.row(sim_s, wall_s)[0] = msg.realized_delay_s

    def _on_plant_status(self, msg: PlantStatus) -> None:
        sim_s, wall_s = self.times.stamp(msg)
        if self._plant.full:
            self._plant.flush(self.rec)
        row = self._plant.row(sim_s, wall_s)
        for i, name in enumerate(msg.COUNTERS):
            row[i] = getattr(msg, name)
        # The state reports a change first; the status may add why (a HOLD's reason).
        if msg.mode != self._mode or (msg.hold_reason and msg.hold_reason != self._reason):
            set_timelines(self.rec, sim_s, wall_s)
            self._log_mode(msg.mode, msg.hold_reason)

    def _log_mode(self, mode: str, reason: str) -> None:
        self._mode, self._reason = mode, reason
        text = f"{mode}: {reason}" if reason else mode
        log_plant_mode(self.rec, text, level=_MODE_LEVEL.get(mode, "INFO"))

    # -- flushing ---------------------------------------------------------------------------

    def flush(self, wall_now_s: float, *, counters: bool = True) -> int:
        """Send every buffered row, and the viewer's counters if they changed.

        Args:
            wall_now_s: Unix time now [s] (stamps the counters).
            counters: Also log ``/viewer/received/*`` (``/viewer/undecodable/*`` always is).

        Returns:
            Rows sent.
        """
        rows = sum(buf.flush(self.rec) for buf in self._buffers)
        stamped = False
        for root, counts, logged, enabled in (
            (UNDECODABLE, self.undecodable, self._logged_undecodable, True),
            (MISSED, self.missed, self._logged_missed, True),
            (RECEIVED, self.received, self._logged_received, counters),
        ):
            if not enabled:
                continue
            for suffix, n in counts.items():
                if logged.get(suffix) == n:
                    continue
                if not stamped:
                    set_timelines(self.rec, *self.times.now(wall_now_s))
                    stamped = True
                self.rec.log(viewer_entity(root, suffix), rr.Scalars(float(n)))
                logged[suffix] = n
        return rows
