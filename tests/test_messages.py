"""The wire schema: round trips, every validation rule, a seeded fuzz, the documented layout."""

from __future__ import annotations

import dataclasses
import math
import re
from pathlib import Path

import msgpack
import numpy as np
import pytest

import teleop.messages as tm
from teleop.errors import ConfigError, DecodeError
from teleop.messages import (
    CommandBatch,
    ControllerTelemetry,
    JointState,
    Keys,
    LinkControl,
    LinkTelemetry,
    Message,
    PlantControl,
    PlantModel,
    PlantStatus,
    StateBatch,
    TorqueCommand,
    decode,
    decode_seq,
    encode,
)

SCHEMA_MD = Path(tm.__file__).with_name("SCHEMA.md")
BUG_MARKER = "internal decoder error"  # decode's safety net; the checks must never need it


def _vec(rng: np.random.Generator, scale: float = 1.0) -> np.ndarray:
    return rng.normal(scale=scale, size=7)


def sample(cls: type[Message], seed: int = 0) -> Message:
    """One valid message of each type, with random vectors."""
    rng = np.random.default_rng(seed)
    head = {"seq": 41, "t_s": 1.25, "wall_s": 1.7e9 + 0.123456789}
    if cls is JointState:
        return JointState(
            **head, q=_vec(rng), qd=_vec(rng), tau_applied=_vec(rng, 20), mode="ACTIVE",
            last_cmd_seq=40,
        )  # fmt: skip
    if cls is TorqueCommand:
        return TorqueCommand(**head, tau=_vec(rng, 20), state_seq=-1)
    if cls is ControllerTelemetry:
        return ControllerTelemetry(
            **head, delay_estimate_s=0.5, prediction_error=1e-9, compute_time_s=3e-5,
            deadline_misses=2, q_ref=_vec(rng), tau_cmd=_vec(rng, 20), state_seq=7,
        )  # fmt: skip
    if cls is LinkTelemetry:
        return LinkTelemetry(
            **head, channel="command", msg_seq=3, fate="delivered", chosen_delay_s=0.5,
            realized_delay_s=0.5001,
        )  # fmt: skip
    if cls is LinkControl:
        settings = {"delay_s": 0.25, "loss": 0.0, "enabled": True, "seed": -3, "law": "step"}
        return LinkControl(**head, op="set", settings={**settings, "profile": [0.1, 0.2, 1]})
    if cls is PlantControl:
        return PlantControl(**head, op="rearm")
    if cls is tm.NoCommand:
        return tm.NoCommand(**head)
    if cls is PlantStatus:
        counters = dict(
            received=11, applied=8, stale=1, out_of_order=1, invalid=0, held=0, future=1, clamped=3
        )
        return PlantStatus(
            **head, mode="HOLD", hold_reason="command gap", **counters, last_applied_seq=9
        )
    if cls is PlantModel:
        return PlantModel(
            **head, urdf="<robot name='baxter'>\u00e9</robot>",
            joints="right_s0 right_s1 right_e0 right_e1 right_w0 right_w1 right_w2",
            damping=np.full(7, 0.7), lower_limit=-np.abs(_vec(rng)) - 0.1,
            upper_limit=np.abs(_vec(rng)), velocity_limit=np.full(7, 1.5),
            effort_limit=np.array([50.0] * 4 + [15.0] * 3), q0=_vec(rng, 0.01),
            physics_rate_hz=1000.0, state_rate_hz=100.0, gravity_compensation=True,
        )  # fmt: skip
    if cls is CommandBatch:
        cmd = encode(sample(TorqueCommand, seed))
        return CommandBatch(
            **head, up_to_s=1.26, release_s=[1.25, 1.2551], commands=[cmd, b"\x00garbage"]
        )
    if cls is StateBatch:
        state = encode(sample(JointState, seed))
        return StateBatch(**head, states=[state, b"\x00garbage"])
    if cls is tm.LinkTelemetryBatch:
        record = encode(sample(LinkTelemetry, seed))
        return tm.LinkTelemetryBatch(**head, records=[record, b"\x00garbage"])
    raise AssertionError(cls)


def body_of(msg: Message) -> dict:
    return msgpack.unpackb(encode(msg))


def rebuild(msg: Message, **changes: object) -> Message:
    return dataclasses.replace(msg, **changes)


# --- round trips ---------------------------------------------------------------------------


@pytest.mark.parametrize("cls", tm.MESSAGE_TYPES, ids=lambda c: c.__name__)
def test_round_trip_is_exact(cls: type[Message]) -> None:
    msg = sample(cls)
    back = decode(encode(msg), expected=cls)
    assert type(back) is cls and back == msg
    for name in cls.VECTORS:
        assert getattr(back, name).tobytes() == getattr(msg, name).tobytes()
        assert getattr(back, name).dtype == np.float64
    assert encode(back) == encode(msg)


def test_round_trip_keeps_every_float64_bit() -> None:
    tau = np.array([-0.0, 5e-324, 1000.0, -1000.0, 1 / 3, np.nextafter(0.0, 1.0), 2.2e-308])
    msg = TorqueCommand(seq=2**63 - 1, t_s=1e300, wall_s=0.0, tau=tau, state_seq=2**63 - 1)
    back = decode(encode(msg), TorqueCommand)
    assert back.tau.tobytes() == tau.tobytes()
    assert (back.seq, back.t_s, back.state_seq) == (2**63 - 1, 1e300, 2**63 - 1)


def test_dropped_link_telemetry_round_trips_with_nil_delay() -> None:
    msg = rebuild(sample(LinkTelemetry), fate="dropped", realized_delay_s=None)
    assert body_of(msg)["realized_delay_s"] is None
    assert decode(encode(msg)) == msg


def test_payload_layout_is_the_documented_map() -> None:
    for cls in tm.MESSAGE_TYPES:
        body = body_of(sample(cls))
        names = [f.name for f in dataclasses.fields(cls)]
        assert list(body) == ["v", "type", *names]
        assert body["v"] == tm.SCHEMA_VERSION == 2 and body["type"] == cls.TYPE
        for name in cls.VECTORS:
            assert isinstance(body[name], bytes) and len(body[name]) == 56


def test_decoded_vectors_are_read_only_and_do_not_alias_the_payload() -> None:
    msg = sample(JointState)
    payload = bytearray(encode(msg))
    back = decode(payload)
    payload[:] = b"\xff" * len(payload)
    assert back == msg
    with pytest.raises(ValueError):
        back.q[0] = 1.0


def test_construction_copies_and_normalizes() -> None:
    tau = np.arange(7.0)
    msg = TorqueCommand(seq=np.int64(3), t_s=1, wall_s=np.float32(2.0), tau=tau, state_seq=-1)
    tau[0] = 99.0
    assert msg.tau[0] == 0.0 and not msg.tau.flags.writeable
    assert type(msg.seq) is int and type(msg.t_s) is float and type(msg.wall_s) is float
    listed = TorqueCommand(seq=3, t_s=1.0, wall_s=2.0, tau=list(range(7)), state_seq=-1)
    assert listed == msg
    assert decode(encode(msg)) == msg  # np scalars were made packable


def test_messages_are_frozen_unhashable_values() -> None:
    msg = sample(LinkControl)
    with pytest.raises(dataclasses.FrozenInstanceError):
        msg.seq = 1  # type: ignore[misc]
    with pytest.raises(TypeError):
        msg.settings["delay_s"] = 1.0  # type: ignore[index]
    assert msg.settings["profile"] == (0.1, 0.2, 1.0)
    with pytest.raises(TypeError):
        hash(msg)
    assert msg != rebuild(msg, seq=42) and msg != sample(PlantControl)
    with pytest.raises(TypeError):
        Message(seq=0, t_s=0.0, wall_s=0.0)


def test_joint_count_matches_the_arm_model() -> None:
    from teleop.robot.arm import NQ

    assert tm.NQ == NQ


# --- validation: every rule, by constructor and on the wire ---------------------------------

V7 = np.zeros(7)
NAN = float("nan")
INF = float("inf")

# (type, field, bad value): each must fail with a DecodeError naming the field.
FIELD_CASES = [
    (TorqueCommand, "seq", -1),
    (TorqueCommand, "seq", 2**63),
    (TorqueCommand, "seq", True),
    (TorqueCommand, "seq", 1.0),
    (TorqueCommand, "seq", "1"),
    (TorqueCommand, "seq", None),
    (PlantControl, "t_s", -1e-9),
    (PlantControl, "t_s", NAN),
    (PlantControl, "t_s", INF),
    (PlantControl, "t_s", False),
    (PlantControl, "t_s", "0"),
    (PlantControl, "wall_s", -INF),
    (PlantControl, "wall_s", -1),
    (PlantControl, "wall_s", b"\x00"),
    (JointState, "q", np.zeros(6)),
    (JointState, "qd", [0.0] * 6 + [NAN]),
    (JointState, "qd", [0.0] * 6 + [True]),
    (JointState, "tau_applied", np.full(7, INF)),
    (JointState, "tau_applied", np.zeros(7, dtype=bool)),
    (JointState, "tau_applied", ["1"] * 7),
    (JointState, "q", "0000000"),
    (JointState, "mode", "RUNNING"),
    (JointState, "mode", "active"),
    (JointState, "mode", 1),
    (JointState, "last_cmd_seq", -2),
    (JointState, "last_cmd_seq", True),
    (TorqueCommand, "tau", [1000.000001] + [0.0] * 6),
    (TorqueCommand, "tau", [0.0] * 6 + [-1e4]),
    (TorqueCommand, "state_seq", -2),
    (TorqueCommand, "state_seq", 2**64 - 1),
    (ControllerTelemetry, "delay_estimate_s", -0.1),
    (ControllerTelemetry, "delay_estimate_s", NAN),
    (ControllerTelemetry, "prediction_error", -1.0),
    (ControllerTelemetry, "prediction_error", INF),
    (ControllerTelemetry, "compute_time_s", NAN),
    (ControllerTelemetry, "deadline_misses", -1),
    (ControllerTelemetry, "deadline_misses", 1.5),
    (ControllerTelemetry, "q_ref", [NAN] * 7),
    (ControllerTelemetry, "tau_cmd", np.zeros(8)),
    (ControllerTelemetry, "state_seq", -5),
    (LinkTelemetry, "channel", "cmd"),
    (LinkTelemetry, "msg_seq", -1),
    (LinkTelemetry, "fate", "lost"),
    (LinkTelemetry, "chosen_delay_s", NAN),
    (LinkTelemetry, "chosen_delay_s", -0.5),
    (LinkTelemetry, "realized_delay_s", NAN),
    (LinkTelemetry, "realized_delay_s", None),  # a delivered message has a delay
    (LinkTelemetry, "realized_delay_s", -0.1),
    (LinkControl, "op", "put"),
    (LinkControl, "settings", [("delay_s", 1.0)]),
    (LinkControl, "settings", None),
    (LinkControl, "settings", {"1delay": 1.0}),
    (LinkControl, "settings", {"delay-s": 1.0}),
    (LinkControl, "settings", {"x" * 65: 1.0}),
    (LinkControl, "settings", {f"k{i}": i for i in range(65)}),
    (LinkControl, "settings", {"delay_s": NAN}),
    (LinkControl, "settings", {"delay_s": None}),
    (LinkControl, "settings", {"delay_s": {"nested": 1}}),
    (LinkControl, "settings", {"profile": [0.1, True]}),
    (LinkControl, "settings", {"profile": [0.1, INF]}),
    (LinkControl, "settings", {"profile": [0.0] * 8193}),
    (LinkControl, "settings", {"law": "x" * 4097}),
    (LinkControl, "settings", {"steps": [[0.0, 0.5], [1.0, 0.7]]}),
    (LinkControl, "settings", {"seed": 2**63}),
    (PlantControl, "op", "reboot"),
    (PlantControl, "op", None),
    (PlantStatus, "mode", "HOLDING"),
    (PlantStatus, "hold_reason", None),
    (PlantStatus, "hold_reason", "x" * 257),
    *[(PlantStatus, name, -1) for name in PlantStatus.COUNTERS],
    *[(PlantStatus, name, True) for name in PlantStatus.COUNTERS],
    (PlantStatus, "last_applied_seq", -2),
    (CommandBatch, "up_to_s", 1.0),  # not after t_s
    (CommandBatch, "commands", [b"\x00"]),  # one payload for two release times
    (StateBatch, "states", None),
    (StateBatch, "states", b"\x00"),
    (StateBatch, "states", ["text"]),
    (StateBatch, "states", [b"\x00" * 4097]),
    (StateBatch, "states", [b"\x00"] * 1025),
]

# Rules only the Python constructor can meet: these values have no msgpack form.
CONSTRUCTOR_CASES = [
    (PlantControl, "t_s", 10**400),
    (JointState, "q", np.zeros((7, 1))),
    (JointState, "q", [10**400] * 7),
    (TorqueCommand, "tau", np.zeros(7, dtype=complex)),
    (TorqueCommand, "tau", np.zeros(7, dtype=object)),
]


def _case_id(case: tuple) -> str:
    cls, name, value = case
    return f"{cls.__name__}.{name}={' '.join(repr(value).split())}"[:50]


@pytest.mark.parametrize("case", FIELD_CASES + CONSTRUCTOR_CASES, ids=_case_id)
def test_constructor_rejects(case: tuple) -> None:
    cls, name, value = case
    with pytest.raises(DecodeError, match=re.escape(name)):
        rebuild(sample(cls), **{name: value})


def _wire(value: object) -> object:
    """The msgpack form a careless client would send for ``value``."""
    if isinstance(value, np.ndarray):
        return value.tolist() if value.dtype.kind in "bc" else value.tobytes()
    if isinstance(value, list) and all(isinstance(x, float) for x in value):
        return np.asarray(value, "<f8").tobytes()
    return value


@pytest.mark.parametrize("case", FIELD_CASES, ids=_case_id)
def test_decoder_rejects(case: tuple) -> None:
    cls, name, value = case
    body = body_of(sample(cls))
    body[name] = _wire(value)
    with pytest.raises(DecodeError, match=re.escape(name)):
        decode(msgpack.packb(body))


def test_dropped_link_telemetry_must_not_carry_a_delay() -> None:
    for delay in (0.0, NAN):
        with pytest.raises(DecodeError, match="realized_delay_s"):
            rebuild(sample(LinkTelemetry), fate="dropped", realized_delay_s=delay)


def _with(body: dict, **changes: object) -> bytes:
    return msgpack.packb({**body, **changes})


_TC = body_of(sample(TorqueCommand))
_NO_SEQ = {k: v for k, v in _TC.items() if k != "seq"}

# (payload, text the error must contain)
WIRE_CASES = [
    (b"", "msgpack"),
    (b"\xc1", "msgpack"),
    (encode(sample(TorqueCommand)) + b"\x00", "msgpack"),  # trailing bytes
    (encode(sample(TorqueCommand))[:-1], "msgpack"),  # truncated
    (b"\x82\xa1v\x01\xa1v\x01", "msgpack"),  # duplicate key
    (msgpack.packb([1, "torque_command"]), "payload"),
    (msgpack.packb(b"x" * tm.MAX_PAYLOAD_BYTES), "payload"),  # over the size limit
    (_with(_TC, v=1), "v="),  # the previous version
    (_with(_TC, v=3), "v="),
    (_with(_TC, v=True), "v="),
    (_with(_TC, v=1.0), "v="),
    (_with(_TC, v="1"), "v="),
    (msgpack.packb({k: v for k, v in _TC.items() if k != "v"}), "v="),
    (_with(_TC, type="torque"), "type="),
    (_with(_TC, type=b"torque_command"), "type="),
    (_with(_TC, type=None), "type="),
    (msgpack.packb(_NO_SEQ), "seq"),
    (_with(_TC, extra=1), "extra"),
    (msgpack.packb({**_TC, b"seq": 1}), "seq"),
    (_with(_TC, tau=_TC["tau"][:48]), "tau"),
    (_with(_TC, tau=_TC["tau"] + b"\x00"), "tau"),
    (_with(_TC, tau=np.zeros(7).tolist()), "tau"),  # an array, not bin
    (_with(_TC, tau=np.zeros(7).tobytes().decode("latin-1")), "tau"),  # str, not bin
    (_with(_TC, tau=np.full(7, NAN).tobytes()), "tau"),
    (_with(_TC, seq=msgpack.ExtType(1, b"x")), "seq"),
    (_with(_TC, t_s=msgpack.Timestamp(1, 0)), "t_s"),
]


@pytest.mark.parametrize("payload, needle", WIRE_CASES)
def test_decoder_rejects_malformed_payloads(payload: bytes, needle: str) -> None:
    with pytest.raises(DecodeError, match=re.escape(needle)):
        decode(payload)


@pytest.mark.parametrize("payload", ["text", None, 7, [b"\x80"], np.zeros(3)])
def test_decoder_rejects_non_bytes(payload: object) -> None:
    with pytest.raises(DecodeError, match="payload"):
        decode(payload)  # type: ignore[arg-type]


def test_expected_type_is_enforced() -> None:
    payload = encode(sample(TorqueCommand))
    assert isinstance(decode(payload, TorqueCommand), TorqueCommand)
    with pytest.raises(DecodeError, match="type="):
        decode(payload, expected=JointState)
    with pytest.raises(TypeError):
        decode(payload, expected=dict)  # type: ignore[arg-type]


def test_encode_rejects_non_messages() -> None:
    with pytest.raises(TypeError):
        encode({"v": 2})  # type: ignore[arg-type]


# --- fuzz ------------------------------------------------------------------------------------

JUNK = [
    None, True, False, 0, -1, 1, 2**63 - 1, 2**64 - 1, -(2**63), 0.5, -0.0, NAN, INF, -INF,
    1e308, "", "ACTIVE", "x" * 300, b"", b"\x00" * 56, np.full(7, NAN).tobytes(),
    np.full(7, INF).tobytes(), b"\x00" * 55, [], [1.0] * 7, [[[[]]]], {}, {"a": 1},
    {"delay_s": [NAN]}, msgpack.ExtType(5, b"\x01"), msgpack.Timestamp(0, 1),
]  # fmt: skip


def _check_outcome(payload: bytes) -> bool:
    """Decode; True if a valid message came back. Anything but DecodeError fails the test."""
    try:
        msg = decode(payload)
    except DecodeError as err:
        assert BUG_MARKER not in str(err), str(err)
        return False
    assert decode(encode(msg)) == msg
    return True


def test_fuzz_random_bytes_raise_only_decode_error() -> None:
    rng = np.random.default_rng(20240601)
    valid = 0
    for _ in range(20_000):
        payload = rng.bytes(int(rng.integers(0, 160)))
        if rng.random() < 0.5:  # start like a map so the decoder gets past the first byte
            payload = bytes([0x80 | int(rng.integers(0, 16))]) + payload
        valid += _check_outcome(payload)
    assert valid == 0


def _mutated(seed: int, n: int):
    """(original message, payload) for ``n`` valid payloads mutated in one of four ways."""
    rng = np.random.default_rng(seed)
    samples = [sample(cls, k) for cls in tm.MESSAGE_TYPES for k in range(3)]
    for i in range(n):
        msg = samples[i % len(samples)]
        payload = bytearray(encode(msg))
        kind = i % 4
        if kind == 0:  # flip a few bytes
            for _ in range(int(rng.integers(1, 4))):
                payload[int(rng.integers(len(payload)))] ^= 1 << int(rng.integers(8))
        elif kind == 1:  # truncate, or append junk
            if rng.random() < 0.7:
                payload = payload[: int(rng.integers(len(payload)))]
            else:
                payload += rng.bytes(int(rng.integers(1, 8)))
        elif kind == 2:  # a field's value replaced by another field's or by junk
            body = msgpack.unpackb(bytes(payload))
            keys = list(body)
            key = keys[int(rng.integers(len(keys)))]
            pool = JUNK + [body[k] for k in keys]
            body[key] = pool[int(rng.integers(len(pool)))]
            payload = bytearray(msgpack.packb(body))
        else:  # NaN/inf injected into a float field or a vector element; a key dropped or added
            body = msgpack.unpackb(bytes(payload))
            choice = int(rng.integers(3))
            if choice == 0:
                key = ["t_s", "wall_s", *type(msg).VECTORS][int(rng.integers(2 + len(msg.VECTORS)))]
                bad = [NAN, INF, -INF][int(rng.integers(3))]
                if isinstance(body[key], bytes):
                    v = np.frombuffer(body[key], "<f8").copy()
                    v[int(rng.integers(7))] = bad
                    body[key] = v.tobytes()
                else:
                    body[key] = bad
            elif choice == 1:
                del body[list(body)[int(rng.integers(len(body)))]]
            else:
                body["k" + str(int(rng.integers(3)))] = 0
            payload = bytearray(msgpack.packb(body))
        yield msg, bytes(payload)


def test_fuzz_mutated_valid_payloads_raise_only_decode_error() -> None:
    outcomes = {True: 0, False: 0}
    for _, payload in _mutated(7, 12_000):
        outcomes[_check_outcome(payload)] += 1
    assert outcomes[True] > 0 and outcomes[False] > 0  # the fuzz reached both outcomes


# --- the documented schema, used without teleop's encoder -----------------------------------


def test_decode_seq_reads_the_seq_of_what_decode_accepts_and_checks_no_less_framing() -> None:
    """``decode_seq`` (the link's read) gives the seq of every payload ``decode`` accepts, and
    refuses only what ``decode`` refuses too: it checks the bytes, the map, the version, the
    type and the set of fields, and the seq, not the other fields' values."""
    reads = {"same": 0, "content only": 0, "refused": 0}
    for msg, payload in _mutated(11, 6_000):
        cls = type(msg)
        try:
            decoded = decode(payload, expected=cls)
        except DecodeError:
            decoded = None
        try:
            seq = decode_seq(payload, cls)
        except DecodeError as err:
            assert BUG_MARKER not in str(err), str(err)
            assert decoded is None, payload  # a subset of decode's checks
            reads["refused"] += 1
            continue
        if decoded is not None:
            assert seq == decoded.seq
            reads["same"] += 1
        else:  # decode refused a field's value, not the framing, the header or the seq
            with pytest.raises(DecodeError) as info:
                decode(payload, expected=cls)
            refusal = str(info.value)
            assert not refusal.startswith(("payload", "v=", "type=", "seq=", cls.TYPE)), refusal
            assert "float32" not in refusal, refusal
            reads["content only"] += 1
    assert all(reads.values()), reads  # the fuzz reached each outcome
    tc = sample(TorqueCommand)
    nan_tau = _with(body_of(tc), tau=np.full(7, NAN).tobytes())
    with pytest.raises(DecodeError, match="tau"):
        decode(nan_tau, expected=TorqueCommand)
    assert decode_seq(nan_tau, TorqueCommand) == tc.seq  # the content is the receiver's
    refused = [
        _with(body_of(tc), seq=-1),
        _with(body_of(tc), seq=True),
        _with(_NO_SEQ),
        _with(body_of(tc), extra=0),
        _with(body_of(tc), v=1),
        encode(sample(JointState)),
        b"\x00 not a command",
        encode(tc) + b"\x00",
        _with(body_of(tc), t_s=msgpack.ExtType(1, b"")),
        msgpack.packb({**body_of(tc), "t_s": 1.5}, use_single_float=True),  # float32
        _with(body_of(tc), tau=b"\x00" * 300),  # framed, over the type's 256 bytes
    ]
    for payload in refused:
        with pytest.raises(DecodeError):
            decode(payload, expected=TorqueCommand)
        with pytest.raises(DecodeError):
            decode_seq(payload, TorqueCommand)
    with pytest.raises(TypeError):
        decode_seq(encode(tc), None)


def _doc_block(marker: str) -> str:
    blocks = re.findall(r"```python\n(.*?)```", SCHEMA_MD.read_text(), flags=re.S)
    (block,) = [b for b in blocks if marker in b]
    return block


def test_schema_doc_example_builds_a_valid_command() -> None:
    scope: dict = {}
    exec(_doc_block("# example: build-command"), scope)
    cmd = decode(scope["payload"], expected=TorqueCommand)
    assert cmd.seq == 0 and cmd.state_seq == -1 and not cmd.tau.any()


def test_plain_msgpack_joint_state_decodes() -> None:
    q = np.linspace(-1.0, 1.0, 7)
    payload = msgpack.packb(
        {
            "type": "joint_state",
            "v": 2,  # order of keys is free
            "seq": 5,
            "t_s": 0,  # an int is accepted for a float field
            "wall_s": 1.7e9,
            "q": q.astype("<f8").tobytes(),
            "qd": bytes(56),
            "tau_applied": np.ones(7, "<f4").astype("<f8").tobytes(),
            "mode": "INIT",
            "last_cmd_seq": -1,
        }
    )
    state = decode(payload, JointState)
    assert state.q.tobytes() == q.tobytes() and state.tau_applied.sum() == 7.0
    assert state.t_s == 0.0 and type(state.t_s) is float


def test_schema_doc_lists_every_field_of_every_type() -> None:
    doc = SCHEMA_MD.read_text()
    sections = dict(re.findall(r"### `(\w+)`.*?\n(.*?)(?=\n### |\n## )", doc, flags=re.S))
    assert set(sections) == {cls.TYPE for cls in tm.MESSAGE_TYPES}
    common = {"seq", "t_s", "wall_s"}
    for cls in tm.MESSAGE_TYPES:
        documented = set(re.findall(r"^\| `(\w+)`", sections[cls.TYPE], flags=re.M))
        assert documented | common == {f.name for f in dataclasses.fields(cls)}, cls.TYPE
    for prop in ("state_raw", "command", "link_control", "operator_alive", "all"):
        key = getattr(Keys(), prop).replace("teleop/baxter", "<prefix>")
        assert f"`{key}`" in doc


# --- keys ------------------------------------------------------------------------------------


def test_default_key_layout() -> None:
    k = Keys()
    assert {
        "state_raw": k.state_raw,
        "state": k.state,
        "state_lockstep": k.state_lockstep,
        "command_raw": k.command_raw,
        "command": k.command,
        "command_lockstep": k.command_lockstep,
        "controller_telemetry": k.controller_telemetry,
        "link_telemetry": k.link_telemetry,
        "plant_status": k.plant_status,
        "link_control": k.link_control,
        "link_changes": k.link_changes,
        "plant_control": k.plant_control,
        "plant_model": k.plant_model,
        "plant_alive": k.plant_alive,
        "link_alive": k.link_alive,
        "operator_alive": k.operator_alive,
        "viewer_alive": k.viewer_alive,
        "all": k.all,
    } == {
        "state_raw": "teleop/baxter/state/raw",
        "state": "teleop/baxter/state",
        "state_lockstep": "teleop/baxter/state/lockstep",
        "command_raw": "teleop/baxter/cmd/raw",
        "command": "teleop/baxter/cmd",
        "command_lockstep": "teleop/baxter/cmd/lockstep",
        "controller_telemetry": "teleop/baxter/telemetry/controller",
        "link_telemetry": "teleop/baxter/telemetry/link",
        "plant_status": "teleop/baxter/status/plant",
        "link_control": "teleop/baxter/link/control",
        "link_changes": "teleop/baxter/link/changes",
        "plant_control": "teleop/baxter/plant/control",
        "plant_model": "teleop/baxter/plant/model",
        "plant_alive": "teleop/baxter/alive/plant",
        "link_alive": "teleop/baxter/alive/link",
        "operator_alive": "teleop/baxter/alive/operator",
        "viewer_alive": "teleop/baxter/alive/viewer",
        "all": "teleop/baxter/**",
    }


def test_keys_follow_the_prefix_and_are_distinct() -> None:
    k = Keys("lab2/arm_right")
    props = [name for name, v in vars(Keys).items() if isinstance(v, property)]
    values = [getattr(k, name) for name in props]
    assert len(props) == 18 and len(set(values)) == 18
    assert all(v.startswith("lab2/arm_right/") for v in values)
    assert Keys("solo").state == "solo/state"
    with pytest.raises(dataclasses.FrozenInstanceError):
        k.prefix = "x"  # type: ignore[misc]


@pytest.mark.parametrize(
    "prefix",
    ["", "/teleop", "teleop/", "teleop//baxter", "teleop/*", "teleop/**", "a$b", "a?x=1", "a#b",
     "tele op", "a\nb", None, 3],
)  # fmt: skip
def test_keys_reject_bad_prefixes(prefix: object) -> None:
    with pytest.raises(ConfigError, match="prefix"):
        Keys(prefix)  # type: ignore[arg-type]


def test_nan_never_passes_a_range_check() -> None:
    # The guard style `if not (lo <= x <= hi)` is what rejects NaN; spot-check the consequence.
    for value in (NAN, -NAN, math.copysign(NAN, -1.0)):
        with pytest.raises(DecodeError):
            PlantControl(seq=0, t_s=value, wall_s=0.0, op="status")


def test_a_long_delay_trace_fits_one_link_control() -> None:
    t = np.arange(8192) * 0.01
    settings = {"trace_t_s": t.tolist(), "trace_delay_s": (0.5 + 0.1 * np.sin(t)).tolist()}
    msg = LinkControl(seq=0, t_s=0.0, wall_s=0.0, op="set", settings=settings)
    payload = encode(msg)
    assert len(payload) <= tm.MAX_PAYLOAD_BYTES
    assert decode(payload, LinkControl).settings["trace_t_s"] == tuple(t.tolist())
