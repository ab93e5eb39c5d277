"""The stricter gate and the bounded decoder (issue 8, item 3).

Acceptance, over real Zenoh against a real ``teleop plant``: a command stamped 30 s ahead and
one with a float32 ``wall_s`` are not applied; a normal one sent in the same 50 ms is. Then the
gate's other refusals (a ``seq`` jump, an oversized payload), a flood of 250-KB payloads that
no longer starves the plant's loop, the decoder's bounds in depth and time, and the loop-lag
figures under load.
"""

from __future__ import annotations

import json
import math
import struct
import time

import msgpack
import numpy as np
import pytest
import zenoh
from ports import free_port
from procs import Procs, wait_until
from raw_commands import command, tau_with

from teleop.errors import ConfigError, DecodeError
from teleop.loop.plant import OVERRUN_S, PlantLoopConfig, PlantNode, run_realtime
from teleop.messages import (
    ENCODING,
    MAX_PAYLOAD_BYTES,
    MAX_TELEMETRY_RECORDS,
    MESSAGE_TYPES,
    ControllerTelemetry,
    JointState,
    Keys,
    LinkControl,
    LinkTelemetry,
    LinkTelemetryBatch,
    NoCommand,
    PlantControl,
    PlantStatus,
    TorqueCommand,
    decode,
    encode,
)
from teleop.messages.fields import describe
from teleop.sim.dynamics import PlantConfig
from teleop.sim.gate import SAFETY_LIMIT_S, CommandGate, GateConfig
from teleop.sim.plant import Plant
from teleop.trajectory import pick_and_place
from teleop.transport.memory import MemoryBus
from teleop.transport.zenoh_io import ZenohConfig, open_session

KEYS = Keys("test/gate")
WAIT_S = 30.0
BUG_MARKER = "internal decoder error"
LIMIT = np.array([50.0] * 4 + [15.0] * 3)


def endpoint(port: int) -> str:
    return f"tcp/127.0.0.1:{port}"


class Client:
    """The test's side: a listening session that puts on ``cmd`` and asks ``plant/control``."""

    def __init__(self, session: zenoh.Session) -> None:
        self.session = session
        self.states: list[JointState] = []
        self.state_times: list[float] = []
        self._sub = session.declare_subscriber(KEYS.state_raw, self._on_state)
        block = zenoh.CongestionControl.BLOCK
        self.cmd = session.declare_publisher(KEYS.command, congestion_control=block)

    def _on_state(self, sample: zenoh.Sample) -> None:
        self.states.append(decode(sample.payload.to_bytes(), expected=JointState))
        self.state_times.append(time.monotonic())

    def status(self) -> PlantStatus:
        req = encode(PlantControl(seq=0, t_s=0.0, wall_s=time.time(), op="status"))
        for reply in self.session.get(KEYS.plant_control, payload=req, timeout=5.0):
            if reply.ok is not None:
                return decode(reply.ok.payload.to_bytes(), expected=PlantStatus)
        raise AssertionError("no plant/control reply")

    def until_received(self, n: int) -> PlantStatus:
        return wait_until(lambda: (s := self.status()).received >= n and s, WAIT_S,
                          what=f"the plant to receive {n} commands")  # fmt: skip


def fates(st: PlantStatus) -> dict[str, int]:
    return {name: getattr(st, name) for name in PlantStatus.COUNTERS}


@pytest.mark.integration
def test_future_and_float32_stamps_are_refused_a_normal_command_in_the_same_50_ms_is_applied(
    tmp_path,
):
    report = tmp_path / "plant.json"
    port = free_port()
    with open_session(ZenohConfig(listen=(endpoint(port),))) as session, Procs() as procs:
        c = Client(session)
        plant = procs.start("plant", "--listen", endpoint(free_port()), "--connect",
                            endpoint(port), "--prefix", KEYS.prefix, "--max-gap", "30",
                            "--report", str(report), name="plant")  # fmt: skip
        wait_until(lambda: c.states, WAIT_S, what="the plant's first state")
        wait_until(lambda: c.cmd.matching_status.matching, WAIT_S, what="the plant's cmd sub")

        # The two bad ones carry higher seqs than the good one: had either been applied, the
        # good one would be out_of_order.
        t0 = time.monotonic()
        c.cmd.put(command(100, 0.0, wall_s=time.time() + 30.0), encoding=ENCODING)
        c.cmd.put(command(101, 0.0, wall_s=time.time(), float32=True), encoding=ENCODING)
        c.cmd.put(command(5, 0.0, tau_with(0, 1.0), time.time()), encoding=ENCODING)
        span = time.monotonic() - t0
        assert span < 0.05, span
        st = c.until_received(3)
        assert (st.future, st.invalid, st.applied) == (1, 1, 1), fates(st)
        assert st.stale == st.out_of_order == st.held == 0
        assert st.mode == "ACTIVE" and st.last_applied_seq == 5
        # the second state that shows it applied: the first may be sampled at the instant the
        # command arrived, its tau_applied that of the step before (a fresh-clone run saw it)
        after = lambda: [s for s in c.states if s.last_cmd_seq == 5][1:]  # noqa: E731
        state = wait_until(lambda: after() and after()[0], WAIT_S, what="states after it")
        assert state.tau_applied[0] == 1.0

        # seq jumps: 1000 past the last applied is the most the gate takes
        c.cmd.put(command(5 + 1001, 0.0, wall_s=time.time()), encoding=ENCODING)  # future
        c.cmd.put(command(5 + 1000, 0.0, wall_s=time.time()), encoding=ENCODING)  # applied
        c.cmd.put(command(1006, 0.0, wall_s=time.time(), pad="x" * 200), encoding=ENCODING)
        st = c.until_received(6)
        assert (st.future, st.invalid, st.applied) == (2, 2, 2), fates(st)
        assert st.last_applied_seq == 1005
        assert st.received == st.applied + st.stale + st.out_of_order + st.invalid + st.held + (
            st.future
        )
        assert procs.stop(plant) == 0
    rep = json.loads(report.read_text())
    assert (rep["future"], rep["invalid"], rep["applied"], rep["received"]) == (2, 2, 2, 6)


@pytest.mark.integration
def test_a_flood_of_250_kb_payloads_does_not_starve_the_plant(tmp_path):
    """The issue's attack, shortened: 250-KB payloads at 200 per second on ``cmd``. Before, the
    decoder's repr() of each took ~10 ms and the state rate fell to 3.6 Hz; now each is refused
    by its length (TorqueCommand.MAX_BYTES) and the 100-Hz states go on."""
    report = tmp_path / "plant.json"
    port = free_port()
    big = command(0, 0.0, wall_s=time.time(), tau=[0.123456789] * 27_000)  # a list: ~250 KB
    big = msgpack.packb({**msgpack.unpackb(big), "tau": [0.123456789] * 27_000})
    assert 240_000 < len(big) < 262_144
    n = 100
    with open_session(ZenohConfig(listen=(endpoint(port),))) as session, Procs() as procs:
        c = Client(session)
        plant = procs.start("plant", "--listen", endpoint(free_port()), "--connect",
                            endpoint(port), "--prefix", KEYS.prefix, "--report", str(report),
                            name="plant")  # fmt: skip
        wait_until(lambda: len(c.states) > 20, WAIT_S, what="the plant's states")
        wait_until(lambda: c.cmd.matching_status.matching, WAIT_S, what="the plant's cmd sub")
        t0 = time.monotonic()
        for k in range(n):
            c.cmd.put(big, encoding=ENCODING)
            time.sleep(max(0.0, t0 + (k + 1) / 200.0 - time.monotonic()))
        t1 = time.monotonic()
        st = c.until_received(n)
        during = sum(t0 <= t <= t1 for t in c.state_times) / (t1 - t0)
        print(f"flood: {n} x {len(big)} B in {t1 - t0:.2f} s; states {during:.0f} Hz")
        assert st.invalid == n and st.applied == 0 and st.mode == "INIT"
        assert during >= 30.0, during  # nominal 100 Hz; 3.6 Hz before
        assert procs.stop(plant) == 0
    rep = json.loads(report.read_text())
    print(f"plant: max_lag_s {rep['max_lag_s']:.4f}, overruns {rep['physics_overruns']}")


# --- the gate, pure ---------------------------------------------------------------------------


def offer(gate: CommandGate, payload: bytes, now_s: float = 10.0) -> str:
    return gate.offer(payload, now_s)[0]


def test_stamps_ahead_are_refused_beyond_max_future_only():
    gate = CommandGate(GateConfig(max_future_s=0.05), LIMIT)
    assert offer(gate, command(0, 10.0 + 0.06)) == "future"
    assert offer(gate, command(1, 10.0 + 1e6)) == "future"  # the 10^6 s ahead
    assert offer(gate, command(2, 10.0 + 0.04)) == "applied"  # within the allowance
    zero = CommandGate(GateConfig(max_future_s=0.0), LIMIT)
    assert offer(zero, command(0, 10.0 + 1e-9)) == "future"
    assert offer(zero, command(1, 10.0)) == "applied"
    c = gate.state.counters
    assert c["received"] == 3 and c["future"] == 2


def test_commands_stamped_before_the_start_or_the_last_rearm_are_stale():
    """A command made for an earlier plant (in flight when it crashed, released by the link
    into its restarted successor) or before a re-arm is refused; max_future_s is the skew room."""
    gate = CommandGate(GateConfig(max_future_s=0.05), LIMIT)
    gate.begin(10.0)
    assert offer(gate, command(0, 10.0 - 0.3)) == "stale"  # the earlier plant's
    assert offer(gate, command(1, 10.0 - 0.04)) == "applied"  # within the skew room
    gate.hold("test")
    assert gate.rearm(12.0)
    assert offer(gate, command(2, 11.9), now_s=12.1) == "stale"  # computed before the re-arm
    assert offer(gate, command(0, 12.1), now_s=12.1) == "applied"
    assert gate.state.counters["stale"] == 2


def test_seq_jumps_are_capped_and_a_rearm_starts_the_tracking_again():
    gate = CommandGate(GateConfig(max_seq_jump=1000), LIMIT)
    assert offer(gate, command(2**63 - 1, 10.0)) == "applied"  # the first one may be anything
    gate.hold("test")
    assert gate.rearm()
    assert offer(gate, command(7, 10.0)) == "applied"
    assert offer(gate, command(7 + 1001, 10.0)) == "future"
    assert offer(gate, command(2**63 - 1, 10.0)) == "future"  # the lock-out packet
    assert offer(gate, command(7 + 1000, 10.0)) == "applied"
    assert offer(gate, command(8, 10.0)) == "out_of_order"


def test_float32_stamps_and_oversized_payloads_are_invalid():
    gate = CommandGate(GateConfig(), LIMIT)
    for t in (0.5, 10.0, 1.5e9):  # exactly representable or not in float32: refused all the same
        assert offer(gate, command(1, t, wall_s=t, float32=True)) == "invalid"
    assert offer(gate, command(1, 10.0, pad="x" * 120)) == "invalid"  # > 256 bytes
    assert gate.state.counters["invalid"] == 4 and gate.state.last_applied_seq == -1


@pytest.mark.parametrize("name", ["max_age_s", "max_gap_s", "max_future_s"])
def test_values_that_disable_a_check_are_refused(name):
    GateConfig(**{name: SAFETY_LIMIT_S})
    for bad in (SAFETY_LIMIT_S * 1.0001, 1e9, math.inf, math.nan, -1.0):
        with pytest.raises(ConfigError, match=name):
            GateConfig(**{name: bad})
    for bad in (0, -3, 1.5, True):
        with pytest.raises(ConfigError, match="max_seq_jump"):
            GateConfig(max_seq_jump=bad)  # type: ignore[arg-type]


# --- the decoder's bounds ---------------------------------------------------------------------


def _nested(depth: int, kind: str = "list") -> bytes:
    """``depth`` lists (or one-entry maps) around a 0, as msgpack bytes (msgpack-python's
    packer stops at 512 levels, so they are written by hand)."""
    return (b"\x91" if kind == "list" else b"\x81\xa1k") * depth + b"\x00"


def _put_value(payload: bytes, key: str, old: bytes, new: bytes) -> bytes:
    """``payload`` with the value of ``key``, packed as ``old``, replaced by the bytes ``new``."""
    at = msgpack.packb(key) + old
    assert payload.count(at) == 1
    return payload.replace(at, msgpack.packb(key) + new)


_BATCH = {"v": 2, "type": "command_batch", "seq": 0, "t_s": 0, "wall_s": 0, "up_to_s": 1,
          "release_s": [0.25, 0.5], "commands": [b"x", b"y"]}  # fmt: skip
_CONTROL = {"v": 2, "type": "link_control", "seq": 0, "t_s": 0, "wall_s": 0, "op": "set"}


def _head() -> dict:
    return {"v": 2, "type": "torque_command", "seq": 1, "t_s": 0.5, "wall_s": 1.7e9,
            "tau": bytes(56), "state_seq": -1}  # fmt: skip


def _link_control(settings: object) -> bytes:
    body = {"v": 2, "type": "link_control", "seq": 0, "t_s": 0.0, "wall_s": 0.0, "op": "set",
            "settings": settings}  # fmt: skip
    return msgpack.packb(body)


def _deep_payloads() -> dict[str, bytes]:
    out = {}
    head, control = msgpack.packb(_head()), _link_control({"x": 0})
    for depth in (3, 100, 1000, 1024, 5000):
        for kind in ("list", "map"):
            out[f"top {kind} {depth}"] = _nested(depth, kind)
            out[f"field {kind} {depth}"] = _put_value(head, "state_seq", b"\xff", _nested(depth))
            out[f"settings {kind} {depth}"] = _put_value(control, "x", b"\x00",
                                                         _nested(depth, kind))  # fmt: skip
    return out


def _big_payloads() -> dict[str, bytes]:
    floats = [0.1234567891234] * 27_500
    ints = list(range(60_000))
    return {
        "float list in tau": msgpack.packb({**_head(), "tau": floats}),
        "float list at top": msgpack.packb(floats),
        "int list in an unknown key": msgpack.packb({**_head(), "extra": ints}),
        "str in state_seq": msgpack.packb({**_head(), "state_seq": "x" * 250_000}),
        "bin in tau": msgpack.packb({**_head(), "tau": bytes(250_000)}),
        "settings of long lists": _link_control({f"k{i}": floats[:8192] for i in range(3)}),
        "settings of nested lists": _link_control({"x": [[0.5] * 8000] * 3}),
        "release_s of 27 500": msgpack.packb({**_BATCH, "release_s": floats, "commands": []}),
    }


@pytest.mark.parametrize("name, payload", list(_big_payloads().items()))
def test_a_250_kb_payload_is_decoded_or_refused_fast_with_a_short_message(name, payload):
    assert 100_000 < len(payload) <= 262_144, len(payload)
    for expected in (None, TorqueCommand):
        times, outcome = [], ""
        for _ in range(3):
            t0 = time.perf_counter()
            try:
                outcome = type(decode(payload, expected=expected)).__name__
            except DecodeError as err:
                outcome = str(err)
            times.append(time.perf_counter() - t0)
        assert BUG_MARKER not in outcome and len(outcome) < 300, outcome
        print(f"{name} ({len(payload)} B, expected={expected and expected.TYPE}): "
              f"{min(times) * 1e3:.3f} ms: {outcome[:70]}")  # fmt: skip
        # Measured: ~0.003-0.03 ms to refuse one, ~5 ms to check 24 576 settings floats; before,
        # ~10 ms to refuse one (a repr() of the whole value). Loose bounds: not a benchmark.
        assert min(times) < (0.05 if outcome == "LinkControl" else 0.005), min(times)


def test_a_long_delay_trace_still_fits_and_decodes():
    t = np.arange(8192) * 0.01
    msg = LinkControl(seq=0, t_s=0.0, wall_s=0.0, op="set",
                      settings={"trace_t_s": t.tolist(), "trace_delay_s": t.tolist()})  # fmt: skip
    assert decode(encode(msg), LinkControl) == msg


def _one_float32(body: dict, key: str) -> bytes:
    """``body`` packed with the float ``body[key]`` as msgpack float32 (the rest float64)."""
    good = msgpack.packb(body)
    name, v = msgpack.packb(key), body[key]
    f64, f32 = name + b"\xcb" + struct.pack(">d", v), name + b"\xca" + struct.pack(">f", v)
    assert good.count(f64) == 1
    return good.replace(f64, f32)


@pytest.mark.parametrize(
    "case, body",
    [("t_s", _head()), ("wall_s", _head()), ("up_to_s", {**_BATCH, "up_to_s": 1.0}),
     ("release_s", _BATCH), ("settings value", {**_CONTROL, "settings": {"delay_s": 0.5}}),
     ("settings list", {**_CONTROL, "settings": {"trace_t_s": [0.0, 0.5]}})],
)  # fmt: skip
def test_float32_is_refused_wherever_it_is(case, body):
    decode(msgpack.packb(body))  # the same message in float64 is valid
    if case in body and not isinstance(body[case], list):
        payload = _one_float32(body, case)  # this field only
    else:
        payload = msgpack.packb(body, use_single_float=True)  # the nested floats (the only ones)
    with pytest.raises(DecodeError, match="float32"):
        decode(payload)


def _largest(cls: type) -> object:
    big, vec = 2**63 - 1, np.full(7, -123.456789)
    head = {"seq": big, "t_s": 1e300, "wall_s": 1.7e9 + 1 / 3}
    if cls is TorqueCommand:
        return cls(**head, tau=vec, state_seq=big)
    if cls is JointState:
        return cls(**head, q=vec, qd=vec, tau_applied=vec, mode="ACTIVE", last_cmd_seq=big)
    if cls is ControllerTelemetry:
        return cls(**head, delay_estimate_s=1e300, prediction_error=1e300, compute_time_s=1e300,
                   deadline_misses=big, q_ref=vec, tau_cmd=vec, state_seq=big)  # fmt: skip
    if cls is LinkTelemetry:
        return cls(**head, channel="command", msg_seq=big, fate="duplicate",
                   chosen_delay_s=1e300, realized_delay_s=1e300)  # fmt: skip
    if cls is PlantControl:
        return cls(**head, op="status")
    if cls is NoCommand:
        return cls(**head)
    if cls is PlantStatus:
        counts = dict.fromkeys(PlantStatus.COUNTERS, big)
        return cls(**head, mode="STOPPED", hold_reason="\U0001f600" * 256, **counts,
                   last_applied_seq=big)  # fmt: skip
    if cls is LinkTelemetryBatch:
        record = b"\xff" * LinkTelemetry.MAX_BYTES
        return cls(**head, records=[record] * MAX_TELEMETRY_RECORDS)
    raise AssertionError(cls)


CAPPED = [cls for cls in MESSAGE_TYPES if cls.MAX_BYTES < MAX_PAYLOAD_BYTES]


def test_the_capped_types_are_the_fixed_size_ones():
    fixed = {"torque_command", "no_command", "joint_state", "controller_telemetry",
             "link_telemetry", "plant_control", "plant_status", "link_telemetry_batch"}  # fmt: skip
    assert {c.TYPE for c in CAPPED} == fixed


@pytest.mark.parametrize("cls", CAPPED, ids=lambda c: c.__name__)
def test_each_type_s_size_cap_holds_its_largest_valid_message(cls):
    msg = _largest(cls)
    payload = encode(msg)
    assert len(payload) <= cls.MAX_BYTES, (len(payload), cls.MAX_BYTES)
    assert decode(payload, cls) == msg
    print(f"{cls.TYPE}: largest {len(payload)} B, cap {cls.MAX_BYTES} B")


def test_describe_is_short_and_never_recursive():
    deep: list = []
    for _ in range(100_000):
        deep = [deep]
    for value in (deep, [0.5] * 10**6, "x" * 10**6, 10**5000, {"a": deep}, np.zeros(10**6)):
        t0 = time.perf_counter()
        text = describe(value)
        assert time.perf_counter() - t0 < 0.01 and len(text) <= 80, text


# --- the loop's lag under load ---------------------------------------------------------------


class BusyClock:
    """Each reading costs ``cost_s`` of time, as if the loop's work between readings did."""

    def __init__(self, cost_s: float) -> None:
        self.t_s, self.cost_s = 0.0, cost_s

    def now_s(self) -> float:
        self.t_s += self.cost_s
        return self.t_s

    def wall_s(self) -> float:
        return self.now_s()

    def sleep_until(self, t_s: float) -> None:
        self.t_s = max(self.t_s, t_s)


def test_lag_is_measured_while_commands_keep_the_loop_busy(arm):
    """Commands queued faster than the loop drains them: every pass has one, so the loop never
    waits for a timeout (which is all the old figures counted); its states go out late."""
    clock = BusyClock(cost_s=20e-6)  # ~5 ms per pass of 256 commands, 2 readings each
    bus = MemoryBus(clock)
    q0 = pick_and_place().derivative(0.0, 0)
    plant = Plant(arm, q0, PlantConfig(), GateConfig(stamp="wall_s"))
    node = PlantNode(plant, PlantLoopConfig(duration_s=0.1), KEYS, bus, clock)
    inbox = bus.subscribe([KEYS.command])
    for k in range(2000):
        bus.publish(KEYS.command, command(k, 0.0, wall_s=0.0))
    run_realtime(node, inbox, bus.queryable(KEYS.plant_control))
    rep = node.report("duration", 0.0, 0.0)
    print(f"busy loop: max_lag_s {rep['max_lag_s'] * 1e3:.2f} ms, overruns "
          f"{rep['physics_overruns']}, applied {rep['applied']}")  # fmt: skip
    assert rep["applied"] == 2000
    assert rep["physics_overruns"] > 0 and rep["max_lag_s"] > OVERRUN_S

    idle = BusyClock(cost_s=1e-5)  # nothing queued: wake-ups on time
    bus2 = MemoryBus(idle)
    plant2 = Plant(arm, q0, PlantConfig(), GateConfig(stamp="wall_s"))
    node2 = PlantNode(plant2, PlantLoopConfig(duration_s=0.1), KEYS, bus2, idle)
    run_realtime(node2, bus2.subscribe([KEYS.command]), bus2.queryable(KEYS.plant_control))
    assert node2.physics_overruns == 0 and node2.max_lag_s < OVERRUN_S
