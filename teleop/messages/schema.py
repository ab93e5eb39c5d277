"""The wire messages: immutable value types that validate themselves on construction.

Every message carries ``seq`` (the sender's counter for that message stream), ``t_s`` (the
sender's clock: simulated time in lockstep mode, the monotonic clock in realtime mode) and
``wall_s`` (the sender's Unix wall time). Construction checks types, shapes, finiteness, ranges
and enums and raises :class:`~teleop.errors.DecodeError` naming the field and the value, so a
message that exists is valid; :func:`teleop.messages.decode` relies on that.

Values are normalized on construction: integers (``int`` or ``np.integer``, never ``bool``)
become ``int``, numbers become ``float``, vectors become read-only float64 copies of shape (7,)
(copy with ``.copy()`` to mutate), :attr:`LinkControl.settings` becomes a read-only mapping, and
:attr:`PlantModel.gravity_compensation` a ``bool``.
Messages compare equal when they have the same type and the same field values; they are not
hashable. The fields and their units are listed in ``teleop/messages/SCHEMA.md``.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import ClassVar, Literal

import numpy as np

from teleop.messages import fields as f
from teleop.messages.fields import SettingValue

MODES: tuple[str, ...] = ("INIT", "ACTIVE", "HOLD", "STOPPED")
"""Plant modes; the plant server defines the transitions between them."""

CHANNELS: tuple[str, ...] = ("command", "state")
FATES: tuple[str, ...] = ("delivered", "dropped", "duplicate")
LINK_OPS: tuple[str, ...] = ("get", "set")
PLANT_OPS: tuple[str, ...] = ("rearm", "hold", "status", "model")
"""PlantControl ops: the first three on ``plant/control``; ``"model"`` on ``plant/model`` only."""

TAU_SANITY_NM = 1000.0
"""Largest |tau| a TorqueCommand may carry, in [N·m]; a sanity bound, far above Baxter's effort
limits (50 / 15 N·m), which the plant enforces by clamping."""

MAX_URDF_BYTES = 258048
"""Longest :attr:`PlantModel.urdf`, in UTF-8 bytes (252 KiB): with the other fields (< 1 KiB) a
PlantModel stays under the 256-KiB payload cap. Baxter's URDF has 48 581."""

Mode = Literal["INIT", "ACTIVE", "HOLD", "STOPPED"]

_JOINT = re.compile(r"[A-Za-z_][A-Za-z0-9_]{0,63}")  # a joint name in PlantModel.joints


def _put(msg: object, name: str, value: object) -> None:
    object.__setattr__(msg, name, value)  # frozen: normalized values are stored once, here


@dataclass(frozen=True, eq=False, kw_only=True)
class Message:
    """Fields every message carries.

    Attributes:
        seq: The sender's sequence number for this stream, in [0, 2**63).
        t_s: Sender's clock at sending (simulated or monotonic), finite, >= 0, in [s].
        wall_s: Sender's Unix wall time at sending, finite, >= 0, in [s].
    """

    TYPE: ClassVar[str] = ""
    """The wire type tag."""
    VECTORS: ClassVar[tuple[str, ...]] = ()
    """Fields that are float64 vectors of shape (7,), raw bytes on the wire."""
    MAX_BYTES: ClassVar[int] = 262144
    """Longest payload of this type; :func:`~teleop.messages.decode` refuses a longer one
    before unpacking it (when it expects this type) or right after reading its type tag."""

    seq: int
    t_s: float
    wall_s: float

    def __post_init__(self) -> None:
        if type(self) is Message:
            raise TypeError("Message is abstract: build one of its subclasses")
        _put(self, "seq", f.seq("seq", self.seq))
        _put(self, "t_s", f.nonneg("t_s", self.t_s))
        _put(self, "wall_s", f.nonneg("wall_s", self.wall_s))

    def __eq__(self, other: object) -> bool:
        if type(other) is not type(self):
            return NotImplemented
        for field in fields(self):
            a, b = getattr(self, field.name), getattr(other, field.name)
            if isinstance(a, np.ndarray):
                if not np.array_equal(a, b):
                    return False
            elif a != b:
                return False
        return True

    __hash__ = None  # type: ignore[assignment]  # holds arrays and mappings


@dataclass(frozen=True, eq=False, kw_only=True)
class JointState(Message):
    """The plant's measured state (plant -> operator).

    Attributes:
        q: Joint positions, shape (7,), in [rad].
        qd: Joint velocities, shape (7,), in [rad/s].
        tau_applied: Torque acting on the arm when the state was sampled, shape (7,), in [N·m].
        mode: Plant mode, one of :data:`MODES`.
        last_cmd_seq: ``seq`` of the last TorqueCommand applied, or -1 if none yet.
    """

    TYPE: ClassVar[str] = "joint_state"
    VECTORS: ClassVar[tuple[str, ...]] = ("q", "qd", "tau_applied")
    MAX_BYTES: ClassVar[int] = 512  # the largest valid one is ~290 bytes

    q: np.ndarray
    qd: np.ndarray
    tau_applied: np.ndarray
    mode: Mode
    last_cmd_seq: int

    def __post_init__(self) -> None:
        super().__post_init__()
        for name in self.VECTORS:
            _put(self, name, f.vector(name, getattr(self, name)))
        _put(self, "mode", f.choice("mode", self.mode, MODES))
        _put(self, "last_cmd_seq", f.seq_ref("last_cmd_seq", self.last_cmd_seq))


@dataclass(frozen=True, eq=False, kw_only=True)
class TorqueCommand(Message):
    """A joint torque command (operator -> plant).

    Attributes:
        tau: Commanded joint torques, shape (7,), finite, every |tau| <= 1000, in [N·m].
        state_seq: ``seq`` of the JointState the command was computed from, or -1.
    """

    TYPE: ClassVar[str] = "torque_command"
    VECTORS: ClassVar[tuple[str, ...]] = ("tau",)
    MAX_BYTES: ClassVar[int] = 256  # the largest valid one is ~150 bytes

    tau: np.ndarray
    state_seq: int

    def __post_init__(self) -> None:
        super().__post_init__()
        _put(self, "tau", f.vector("tau", self.tau, bound=TAU_SANITY_NM))
        _put(self, "state_seq", f.seq_ref("state_seq", self.state_seq))


@dataclass(frozen=True, eq=False, kw_only=True)
class ControllerTelemetry(Message):
    """What the operator's controller did on one tick.

    Attributes:
        delay_estimate_s: The delay estimate D̂, finite, >= 0, in [s].
        prediction_error: Norm of the predictor's replay mismatch, finite, >= 0.
        compute_time_s: Wall-clock compute time of the tick, finite, >= 0, in [s].
        deadline_misses: Ticks that overran their period so far, >= 0.
        q_ref: Reference positions q_R, shape (7,), in [rad].
        tau_cmd: Torque commanded on this tick, shape (7,), in [N·m].
        state_seq: ``seq`` of the JointState the tick used, or -1.
    """

    TYPE: ClassVar[str] = "controller_telemetry"
    VECTORS: ClassVar[tuple[str, ...]] = ("q_ref", "tau_cmd")
    MAX_BYTES: ClassVar[int] = 512

    delay_estimate_s: float
    prediction_error: float
    compute_time_s: float
    deadline_misses: int
    q_ref: np.ndarray
    tau_cmd: np.ndarray
    state_seq: int

    def __post_init__(self) -> None:
        super().__post_init__()
        for name in ("delay_estimate_s", "prediction_error", "compute_time_s"):
            _put(self, name, f.nonneg(name, getattr(self, name)))
        _put(self, "deadline_misses", f.integer("deadline_misses", self.deadline_misses, 0))
        for name in self.VECTORS:
            _put(self, name, f.vector(name, getattr(self, name)))
        _put(self, "state_seq", f.seq_ref("state_seq", self.state_seq))


@dataclass(frozen=True, eq=False, kw_only=True)
class LinkTelemetry(Message):
    """The link's record of one message it forwarded, duplicated or dropped.

    Attributes:
        channel: ``"command"`` or ``"state"``: the path the message took.
        msg_seq: ``seq`` of the carried message, >= 0.
        fate: ``"delivered"``, ``"dropped"`` or ``"duplicate"`` (an extra copy).
        chosen_delay_s: The delay the impairment model chose (base delay plus jitter, never
            negative), finite, >= 0, in [s].
        realized_delay_s: Forwarding time minus receive time, finite, >= 0, in [s]; ``None``
            (msgpack nil) exactly when ``fate == "dropped"``. NaN is never accepted.
    """

    TYPE: ClassVar[str] = "link_telemetry"
    MAX_BYTES: ClassVar[int] = 256

    channel: Literal["command", "state"]
    msg_seq: int
    fate: Literal["delivered", "dropped", "duplicate"]
    chosen_delay_s: float
    realized_delay_s: float | None

    def __post_init__(self) -> None:
        super().__post_init__()
        _put(self, "channel", f.choice("channel", self.channel, CHANNELS))
        _put(self, "msg_seq", f.seq("msg_seq", self.msg_seq))
        _put(self, "fate", f.choice("fate", self.fate, FATES))
        _put(self, "chosen_delay_s", f.nonneg("chosen_delay_s", self.chosen_delay_s))
        if self.fate == "dropped":
            if self.realized_delay_s is not None:
                raise f.fail("realized_delay_s", self.realized_delay_s, "must be None if dropped")
        else:
            _put(self, "realized_delay_s", f.nonneg("realized_delay_s", self.realized_delay_s))


@dataclass(frozen=True, eq=False, kw_only=True)
class LinkControl(Message):
    """A request to the link's queryable: read or change its impairment settings.

    Attributes:
        op: ``"get"`` or ``"set"``.
        settings: Setting name -> bool | int | float | str | list of floats; names are
            identifiers of <= 64 characters, <= 64 entries, ints fit int64, floats finite,
            strings <= 4096 characters, lists <= 8192 numbers; the whole payload must also
            fit :data:`~teleop.messages.codec.MAX_PAYLOAD_BYTES`. Stored read-only, lists as
            tuples of floats.
            What the names and values mean is the link's to check.
    """

    TYPE: ClassVar[str] = "link_control"

    op: Literal["get", "set"]
    settings: Mapping[str, SettingValue]

    def __post_init__(self) -> None:
        super().__post_init__()
        _put(self, "op", f.choice("op", self.op, LINK_OPS))
        _put(self, "settings", f.settings("settings", self.settings))


@dataclass(frozen=True, eq=False, kw_only=True)
class NoCommand(Message):
    """Lockstep: the operator's answer to a tick on which it sends no command (operator -> link
    on ``cmd/raw``), because the plant holds and the gate would only hold one. ``t_s`` is the
    tick's time; ``seq`` counts these answers. The link goes on to the tick's CommandBatch."""

    TYPE: ClassVar[str] = "no_command"
    MAX_BYTES: ClassVar[int] = 128


@dataclass(frozen=True, eq=False, kw_only=True)
class PlantControl(Message):
    """A request to the plant's queryable.

    Attributes:
        op: On ``plant/control``: ``"rearm"`` (leave HOLD), ``"hold"`` (hold the arm now) or
            ``"status"``; on ``plant/model``: ``"model"`` (ask for the :class:`PlantModel`).
    """

    TYPE: ClassVar[str] = "plant_control"
    MAX_BYTES: ClassVar[int] = 256

    op: Literal["rearm", "hold", "status", "model"]

    def __post_init__(self) -> None:
        super().__post_init__()
        _put(self, "op", f.choice("op", self.op, PLANT_OPS))


@dataclass(frozen=True, eq=False, kw_only=True)
class PlantStatus(Message):
    """The plant's mode and command counters since start.

    Attributes:
        mode: Plant mode, one of :data:`MODES`.
        hold_reason: Why the plant is holding, "" if it is not; <= 256 characters.
        received: TorqueCommands received.
        applied: TorqueCommands applied.
        stale: Commands discarded as too old.
        out_of_order: Commands discarded because their ``seq`` is <= that of the last applied
            one (duplicates, late or reordered copies).
        invalid: Payloads that failed to decode.
        held: Valid commands discarded because the plant was in HOLD (awaiting re-arm).
        future: Commands refused as ahead of the plant: stamped more than ``max_future_s``
            ahead of its clock, or with a ``seq`` more than ``max_seq_jump`` past the last
            applied one (:mod:`teleop.sim.gate`).
        clamped: Applied commands clamped to the effort limits (also counted in ``applied``).
        last_applied_seq: ``seq`` of the last applied command, or -1.

    Every received command has exactly one fate:
    received == applied + stale + out_of_order + invalid + held + future.
    """

    TYPE: ClassVar[str] = "plant_status"
    MAX_BYTES: ClassVar[int] = 2048  # hold_reason: 256 characters of up to 4 UTF-8 bytes
    COUNTERS: ClassVar[tuple[str, ...]] = (
        "received",
        "applied",
        "stale",
        "out_of_order",
        "invalid",
        "held",
        "future",
        "clamped",
    )

    mode: Mode
    hold_reason: str
    received: int
    applied: int
    stale: int
    out_of_order: int
    invalid: int
    held: int
    future: int
    clamped: int
    last_applied_seq: int

    def __post_init__(self) -> None:
        super().__post_init__()
        _put(self, "mode", f.choice("mode", self.mode, MODES))
        _put(self, "hold_reason", f.text("hold_reason", self.hold_reason))
        for name in self.COUNTERS:
            _put(self, name, f.integer(name, getattr(self, name), 0))
        _put(self, "last_applied_seq", f.seq_ref("last_applied_seq", self.last_applied_seq))


@dataclass(frozen=True, eq=False, kw_only=True)
class PlantModel(Message):
    """What the plant simulates, for third-party operators: the reply to a ``plant/model`` query.

    Fixed for the plant's run; ``seq`` is always 0 (one description, not a stream) and ``t_s``,
    ``wall_s`` stamp the reply.

    Attributes:
        urdf: The full URDF the plant's model is built from, as text; 1 to
            :data:`MAX_URDF_BYTES` bytes in UTF-8.
        joints: The 7 controlled joints in vector order, separated by single spaces (one
            string on the wire); names are identifiers of <= 64 characters, all different.
            :attr:`joint_names` splits it.
        damping: Viscous joint damping d, >= 0, shape (7,), in [N·m·s/rad].
        lower_limit: Lower position limits, shape (7,), in [rad].
        upper_limit: Upper position limits, each >= the lower one, shape (7,), in [rad].
        velocity_limit: Velocity limits, > 0, shape (7,), in [rad/s].
        effort_limit: Effort limits the plant clamps the applied torque to, > 0, (7,), [N·m].
        q0: The initial pose, held in INIT until the first command, shape (7,), in [rad].
        physics_rate_hz: Rate of the plant's physics steps, finite, > 0, in [Hz].
        state_rate_hz: Rate of its JointStates, finite, > 0, in [Hz].
        gravity_compensation: True if the plant adds G(q) to every applied command while
            ACTIVE (``teleop plant --gravity-compensation``).
    """

    TYPE: ClassVar[str] = "plant_model"
    VECTORS: ClassVar[tuple[str, ...]] = (
        "damping",
        "lower_limit",
        "upper_limit",
        "velocity_limit",
        "effort_limit",
        "q0",
    )
    MAX_BYTES: ClassVar[int] = 262144  # the URDF's cap plus 4 KiB for the rest

    urdf: str
    joints: str
    damping: np.ndarray
    lower_limit: np.ndarray
    upper_limit: np.ndarray
    velocity_limit: np.ndarray
    effort_limit: np.ndarray
    q0: np.ndarray
    physics_rate_hz: float
    state_rate_hz: float
    gravity_compensation: bool

    def __post_init__(self) -> None:
        super().__post_init__()
        _put(self, "urdf", _urdf("urdf", self.urdf))
        _put(self, "joints", _joints("joints", self.joints))
        for name in self.VECTORS:
            _put(self, name, f.vector(name, getattr(self, name)))
        for name, v in (("damping", self.damping), ("velocity_limit", self.velocity_limit),
                        ("effort_limit", self.effort_limit)):  # fmt: skip
            if not (v >= 0 if name == "damping" else v > 0).all():
                raise f.fail(name, v, "must be >= 0" if name == "damping" else "must be > 0")
        if not (self.lower_limit <= self.upper_limit).all():
            raise f.fail("upper_limit", self.upper_limit, "must be >= lower_limit")
        for name in ("physics_rate_hz", "state_rate_hz"):
            rate = f.real(name, getattr(self, name))
            if not rate > 0:
                raise f.fail(name, rate, "must be > 0")
            _put(self, name, rate)
        g = self.gravity_compensation
        if not isinstance(g, bool | np.bool_):
            raise f.fail("gravity_compensation", g, "must be a bool")
        _put(self, "gravity_compensation", bool(g))

    @property
    def joint_names(self) -> tuple[str, ...]:
        """The joint names, in vector order."""
        return tuple(self.joints.split(" "))


def _urdf(name: str, value: object) -> str:
    if not isinstance(value, str):
        raise f.fail(name, value, "must be a string")
    try:
        size = len(value.encode("utf-8"))
    except UnicodeEncodeError:
        raise f.fail(name, value, "must be encodable as UTF-8") from None
    if not 0 < size <= MAX_URDF_BYTES:
        raise f.fail(name, value, f"must have 1 to {MAX_URDF_BYTES} bytes in UTF-8, not {size}")
    return value


def _joints(name: str, value: object) -> str:
    if not isinstance(value, str):
        raise f.fail(name, value, "must be a string")
    names = value.split(" ")
    if len(names) != f.NQ or len(set(names)) != f.NQ:
        raise f.fail(name, value, f"must be {f.NQ} different names separated by single spaces")
    for joint in names:
        if _JOINT.fullmatch(joint) is None:
            raise f.fail(name, value, f"{joint!r} must be an identifier of <= 64 characters")
    return value


MAX_BATCH = 1024
"""Most commands one :class:`CommandBatch` may carry."""


@dataclass(frozen=True, eq=False, kw_only=True)
class CommandBatch(Message):
    """Lockstep only: the commands the link releases during one plant tick (link -> plant).

    In lockstep the plant's simulated clock drives every process. For the tick that starts at
    ``t_s`` the link sends exactly one batch holding every command whose release time falls in
    [t_s, up_to_s), each with that release time, so the plant can apply it at the exact
    simulated instant. ``seq`` is the tick index. The carried payloads are TorqueCommand
    payloads exactly as the operator sent them; the plant decodes and checks each one as it would
    a command that arrived on its own, so a bad one is counted, not fatal.

    Attributes:
        up_to_s: End of the tick, > ``t_s``, in [s]; releases are < up_to_s.
        release_s: Release time of each command, finite, in [t_s, up_to_s), in [s].
        commands: The raw payloads, as many as ``release_s``, at most 1024, each <= 4096 bytes.
    """

    TYPE: ClassVar[str] = "command_batch"

    up_to_s: float
    release_s: tuple[float, ...]
    commands: tuple[bytes, ...]

    def __post_init__(self) -> None:
        super().__post_init__()
        up_to = f.nonneg("up_to_s", self.up_to_s)
        if not up_to > self.t_s:
            raise f.fail("up_to_s", up_to, f"must be > t_s={self.t_s}")
        _put(self, "up_to_s", up_to)
        if not isinstance(self.release_s, list | tuple) or len(self.release_s) > MAX_BATCH:
            raise f.fail("release_s", self.release_s, f"must be a list of <= {MAX_BATCH} times")
        rel = tuple(f.real(f"release_s[{i}]", r) for i, r in enumerate(self.release_s))
        for i, r in enumerate(rel):
            if not (self.t_s - 1e-9 <= r < up_to):
                raise f.fail(f"release_s[{i}]", r, f"must lie in [{self.t_s}, {up_to})")
        _put(self, "release_s", rel)
        if not isinstance(self.commands, list | tuple) or len(self.commands) != len(rel):
            raise f.fail("commands", self.commands, f"must be a list of {len(rel)} payloads")
        for i, c in enumerate(self.commands):
            if not isinstance(c, bytes) or len(c) > 4096:
                raise f.fail(f"commands[{i}]", c, "must be bytes of <= 4096")
        _put(self, "commands", tuple(self.commands))


@dataclass(frozen=True, eq=False, kw_only=True)
class StateBatch(Message):
    """Lockstep only: the states the link releases by the start of one tick (link -> operator).

    For the tick that starts at ``t_s`` the link sends exactly one batch, holding every JointState
    whose release time on the state path is at or before ``t_s`` and that was not in an earlier
    batch, in release order. ``seq`` is the tick index. The batch is the operator's tick signal:
    it ticks at ``t_s`` on the newest state it holds, even when the batch is empty (a delayed or
    lost state). Before the first state reaches it the operator does not answer.

    Attributes:
        states: The raw JointState payloads, at most 1024, each <= 4096 bytes.
    """

    TYPE: ClassVar[str] = "state_batch"

    states: tuple[bytes, ...]

    def __post_init__(self) -> None:
        super().__post_init__()
        if not isinstance(self.states, list | tuple) or len(self.states) > MAX_BATCH:
            raise f.fail("states", self.states, f"must be a list of <= {MAX_BATCH} payloads")
        for i, c in enumerate(self.states):
            if not isinstance(c, bytes) or len(c) > 4096:
                raise f.fail(f"states[{i}]", c, "must be bytes of <= 4096")
        _put(self, "states", tuple(self.states))


#: Most records one LinkTelemetryBatch carries.
MAX_TELEMETRY_RECORDS = 64


@dataclass(frozen=True, eq=False, kw_only=True)
class LinkTelemetryBatch(Message):
    """The link's ``link_telemetry`` records of a short while, in the order it made them.

    One sample for many records, so that neither the link nor its listeners pay a publication
    and a wake-up per forwarded message. ``seq`` counts the batches; ``t_s`` and ``wall_s`` stamp
    the batch when it is sent. The records are carried encoded, exactly as a ``link_telemetry``
    message would be sent on its own: decode each with ``decode(record, LinkTelemetry)``.

    Attributes:
        records: The encoded LinkTelemetry records, 1 to :data:`MAX_TELEMETRY_RECORDS`, each
            at most ``LinkTelemetry.MAX_BYTES`` bytes.
    """

    TYPE: ClassVar[str] = "link_telemetry_batch"
    MAX_BYTES: ClassVar[int] = MAX_TELEMETRY_RECORDS * (LinkTelemetry.MAX_BYTES + 3) + 256

    records: tuple[bytes, ...]

    def __post_init__(self) -> None:
        super().__post_init__()
        n = MAX_TELEMETRY_RECORDS
        if not isinstance(self.records, list | tuple) or not 1 <= len(self.records) <= n:
            raise f.fail("records", self.records, f"must be a list of 1 to {n} payloads")
        cap = LinkTelemetry.MAX_BYTES
        for i, r in enumerate(self.records):
            if not isinstance(r, bytes) or len(r) > cap:
                raise f.fail(f"records[{i}]", r, f"must be bytes of <= {cap}")
        _put(self, "records", tuple(self.records))


MESSAGE_TYPES: tuple[type[Message], ...] = (
    JointState,
    TorqueCommand,
    NoCommand,
    ControllerTelemetry,
    LinkTelemetry,
    LinkTelemetryBatch,
    LinkControl,
    PlantControl,
    PlantStatus,
    PlantModel,
    CommandBatch,
    StateBatch,
)
"""Every message type of the schema (version :data:`~teleop.messages.SCHEMA_VERSION`)."""
