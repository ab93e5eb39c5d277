"""The plant's ``model`` query and its gravity compensation (``--gravity-compensation``).

In memory (teleop/transport/memory.py): the ``plant/model`` reply is the ArmModel the plant
simulates (names, damping, limits, the URDF byte for byte), both loops (realtime and lockstep)
answer it, it changes nothing and refuses other requests. Gravity compensation: with a zero
command the ACTIVE arm at rest stays at rest with it and falls without it, the sum is clamped to
the effort limits, and INIT holding is the same either way. Over real Zenoh (one test): a
``--secure`` ``teleop plant --gravity-compensation`` answers ``teleop plant model --urdf FILE``
and a bare get from the viewer's and the operator's certificates.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import subprocess
import sys

import numpy as np
import pytest
import zenoh
from ports import free_port
from procs import Procs, wait_until

from plant_server.config import PlantServerConfig
from plant_server.control import model_json, run_model
from plant_server.main import add_plant_flags, config_from_args
from teleop.cli import build_parser
from teleop.cli import main as teleop_main
from teleop.clock import SimClock
from teleop.demo.plan import compose_settings, plan
from teleop.errors import ConfigError, DecodeError
from teleop.loop.plant import (
    CATCH_UP_S,
    LockstepTimeoutError,
    PlantLoopConfig,
    PlantNode,
    run_lockstep,
    run_realtime,
)
from teleop.messages import (
    MAX_URDF_BYTES,
    JointState,
    Keys,
    PlantControl,
    PlantModel,
    PlantStatus,
    TorqueCommand,
    decode,
    encode,
)
from teleop.robot.arm import ARM_JOINTS, NQ
from teleop.sim.dynamics import PlantConfig
from teleop.sim.gate import GateConfig
from teleop.sim.plant import Arrival, Plant
from teleop.trajectory import pick_and_place
from teleop.transport.acl import ROLES, access_control
from teleop.transport.base import MAX_QUERIES_PER_PASS, Sample, waiting
from teleop.transport.memory import MemoryBus, MemoryInbox, MemoryQueries, MemoryQuery
from teleop.transport.zenoh_io import (
    Security,
    ZenohConfig,
    add_zenoh_flags,
    identity_of,
    open_session,
)

KEYS = Keys("test/plantmodel")
Q0 = pick_and_place().derivative(0.0, 0)
WAIT_S = 30.0  # deadline for events on a loaded machine; waits end as soon as they occur


def node_for(arm, *, gravity_compensation: bool = False, ticker=None, **loop) -> PlantNode:
    """A PlantNode on an in-memory bus; ``loop`` are PlantLoopConfig fields."""
    clock = ticker or SimClock()
    plant = Plant(arm, Q0, PlantConfig(), GateConfig(), gravity_compensation=gravity_compensation)
    return PlantNode(plant, PlantLoopConfig(**loop), KEYS, MemoryBus(clock), clock)


def ask(op: str) -> bytes:
    return encode(PlantControl(seq=0, t_s=0.0, wall_s=0.0, op=op))


def answer(node: PlantNode, payload: bytes | None):
    """Ask ``plant/model`` on the node's bus and serve it: the decoded reply, or the error."""
    bus = node.transport
    q = bus.query(KEYS.plant_model, payload)
    node.serve_model(bus.queryable(KEYS.plant_model))
    return q.error if q.ok is None else decode(q.ok, expected=PlantModel)


# --- the reply ----------------------------------------------------------------------------------


def test_the_model_reply_is_the_arm_the_plant_simulates(arm):
    node = node_for(arm, rate_hz=50.0)
    for payload in (None, b"", ask("model")):  # a bare get, or a PlantControl "model"
        m = answer(node, payload)
        assert isinstance(m, PlantModel), m
        assert m.joint_names == ARM_JOINTS == arm.joint_names and m.joints.count(" ") == NQ - 1
        for field, want in (
            ("damping", arm.damping_Nms_per_rad),
            ("lower_limit", arm.lower_limit_rad),
            ("upper_limit", arm.upper_limit_rad),
            ("velocity_limit", arm.velocity_limit_rad_s),
            ("effort_limit", arm.effort_limit_Nm),
            ("q0", Q0),
        ):
            assert getattr(m, field).tobytes() == np.asarray(want, float).tobytes(), field
        assert m.urdf.encode("utf-8") == arm.urdf_path.read_bytes()  # the file, byte for byte
        assert (m.physics_rate_hz, m.state_rate_hz, m.gravity_compensation) == (1000.0, 50.0, False)
    assert answer(node_for(arm, gravity_compensation=True), None).gravity_compensation is True
    np.testing.assert_array_equal(arm.effort_limit_Nm, [50.0] * 4 + [15.0] * 3)  # the docs' values


def test_the_model_changes_nothing_and_refuses_other_requests(arm):
    node = node_for(arm)
    gate = node.plant.gate
    command = encode(TorqueCommand(seq=0, t_s=0.0, wall_s=0.0, tau=np.zeros(7), state_seq=-1))
    for payload in (ask("hold"), ask("status"), b"\x00garbage", command, ask("rearm")):
        if payload == ask("rearm"):
            node.plant.request_hold("test")  # a rearm on plant/model must not leave HOLD
        err = answer(node, payload)
        assert isinstance(err, str) and err.startswith("plant/model: ") and "\n" not in err, err
        assert gate.mode == ("HOLD" if payload == ask("rearm") else "INIT"), payload
    assert gate.state.hold_reason == "test"
    assert gate.state.counters["received"] == 0 and node.queries == 5
    assert isinstance(answer(node, None), PlantModel) and gate.mode == "HOLD"
    # ... and plant/control refuses the "model" op (it belongs to plant/model), changing nothing
    err = node.control(ask("model"))
    assert isinstance(err, str) and KEYS.plant_model in err and gate.mode == "HOLD"
    assert decode(node.control(ask("rearm")), PlantStatus).mode == "INIT"


class BusyClock(SimClock):
    """Each reading costs ``cost_s``: a realtime or lockstep loop on it ends on its own."""

    def __init__(self, cost_s: float = 1e-3) -> None:
        super().__init__()
        self.cost_s = cost_s

    def now_s(self) -> float:
        self.t_s += self.cost_s
        return self.t_s


def test_both_loops_answer_model_queries(arm):
    node = node_for(arm, ticker=BusyClock(), duration_s=0.05)
    bus = node.transport
    q = bus.query(KEYS.plant_model, None)
    run_realtime(node, bus.subscribe([KEYS.command]), bus.queryable(KEYS.plant_control))
    assert decode(q.ok, PlantModel).t_s > 0  # answered during the run, stamped plant time

    for subscribed in (False, True):  # waiting for the link, then waiting for its batches
        node = node_for(arm, ticker=BusyClock(), clock="lockstep", lockstep_timeout_s=0.05)
        bus = node.transport
        if subscribed:
            bus.subscribe([KEYS.state_raw])
        q = bus.query(KEYS.plant_model, ask("model"))
        with pytest.raises(LockstepTimeoutError):
            run_lockstep(node, bus.subscribe([KEYS.command_lockstep]),
                         bus.queryable(KEYS.plant_control))  # fmt: skip
        assert isinstance(decode(q.ok, PlantModel), PlantModel), subscribed
        assert node.queries == 1


@pytest.mark.parametrize(
    "change, needle",
    [
        ({"joints": "right_s0 right_s1"}, "joints"),
        ({"joints": "a b c d e f a"}, "joints"),
        ({"joints": "a  b c d e f g"}, "joints"),
        ({"urdf": ""}, "urdf"),
        ({"urdf": "x" * (MAX_URDF_BYTES + 1)}, "urdf"),
        ({"urdf": "é" * (MAX_URDF_BYTES // 2 + 1)}, "urdf"),  # 2 bytes each in UTF-8
        ({"urdf": "\ud800"}, "urdf"),
        ({"damping": -np.ones(7)}, "damping"),
        ({"effort_limit": np.zeros(7)}, "effort_limit"),
        ({"upper_limit": -np.ones(7) * 9}, "upper_limit"),
        ({"state_rate_hz": 0.0}, "state_rate_hz"),
        ({"physics_rate_hz": float("nan")}, "physics_rate_hz"),
        ({"gravity_compensation": 1}, "gravity_compensation"),
    ],
)
def test_a_bad_model_is_refused_naming_the_field(arm, change, needle):
    good = node_for(arm).plant.model(100.0, 0.0, 0.0)
    with pytest.raises(DecodeError, match=needle):
        dataclasses.replace(good, **change)


def test_the_largest_model_fits_its_cap(arm):
    good = node_for(arm).plant.model(100.0, 1e9, 1.7e9)
    big = dataclasses.replace(good, urdf="x" * MAX_URDF_BYTES)
    payload = encode(big)
    assert len(payload) <= PlantModel.MAX_BYTES and decode(payload, PlantModel) == big


# --- gravity compensation ------------------------------------------------------------------------


def zero_commands(t0_s: float, t1_s: float, period_s: float = 0.01) -> list[Arrival]:
    """A zero-torque command every ``period_s`` from ``t0_s``, stamped and aged on plant time."""
    out = []
    for k, t in enumerate(np.arange(t0_s, t1_s, period_s)):
        cmd = TorqueCommand(seq=k, t_s=float(t), wall_s=0.0, tau=np.zeros(NQ), state_seq=-1)
        out.append(Arrival(float(t), encode(cmd), float(t)))
    return out


@pytest.mark.parametrize("compensated", [True, False])
def test_a_zero_command_keeps_the_arm_still_only_with_gravity_compensation(arm, compensated):
    plant = Plant(arm, Q0, gravity_compensation=compensated)
    plant.run_until(0.5, zero_commands(0.0, 0.5))
    assert plant.gate.mode == "ACTIVE" and plant.gate.state.counters["applied"] == 50
    drift = float(np.max(np.abs(plant.x[:NQ] - Q0)))
    if compensated:
        assert drift < 1e-6 and float(np.max(np.abs(plant.x[NQ:]))) < 1e-5
        np.testing.assert_allclose(plant.tau_applied, arm.gravity(plant.x[:NQ]), atol=1e-6)
    else:  # the paper's plant applies the command alone: the arm falls
        assert drift > 0.05 and not plant.tau_applied.any()


def test_the_compensated_torque_is_clamped_to_the_effort_limits(arm):
    lim = arm.effort_limit_Nm
    g = arm.gravity(Q0)
    u = np.where(np.abs(g) > 1.0, 0.99 * lim * np.sign(g), 0.0)  # u + G beyond the limits there
    u[0] = 100.0  # over the limit: the gate clamps it first (counted), then the sum again
    cmd = TorqueCommand(seq=0, t_s=0.0, wall_s=0.0, tau=u, state_seq=-1)
    for compensated in (True, False):
        plant = Plant(arm, Q0, gravity_compensation=compensated)
        x0 = plant.x.copy()
        plant.run_until(plant.dynamics.config.dt_s, [Arrival(0.0, encode(cmd), 0.0)])
        u_gate = np.clip(u, -lim, lim)
        want = np.clip(u_gate + arm.gravity(x0[:NQ]), -lim, lim) if compensated else u_gate
        np.testing.assert_array_equal(plant.tau_applied, want)
        assert plant.gate.state.counters["clamped"] == 1
        assert np.all(np.abs(plant.tau_applied) <= lim)
        if compensated:
            over = np.abs(u_gate + g) > lim
            assert over.sum() == 3 and np.array_equal(np.abs(plant.tau_applied[over]), lim[over])


def test_holding_is_the_same_with_or_without_gravity_compensation(arm):
    plants = [Plant(arm, Q0 + 0.05, gravity_compensation=c) for c in (False, True)]
    for p in plants:
        p.run_until(0.3)  # INIT: holding the initial pose
        p.request_hold("test")
        p.run_until(0.4)  # HOLD
    a, b = plants
    assert np.array_equal(a.x, b.x) and np.array_equal(a.tau_applied, b.tau_applied)


def parse(*argv: str) -> argparse.Namespace:
    p = argparse.ArgumentParser()
    add_plant_flags(p)
    add_zenoh_flags(p)
    return p.parse_args(argv)


def test_the_flag_is_off_by_default_and_the_demo_never_passes_it(arm, tmp_path):
    assert PlantServerConfig().gravity_compensation is False
    assert config_from_args(parse(), arm).gravity_compensation is False
    assert config_from_args(parse("--gravity-compensation"), arm).gravity_compensation is True
    s = compose_settings()
    for secure in (None, tmp_path):
        specs = plan(dataclasses.replace(s, out_dir=tmp_path, secure=secure))
        assert [sp.role for sp in specs if sp.role == "plant"] == ["plant"]
        assert not any("gravity" in arg for sp in specs for arg in sp.args)


# --- access control and the client --------------------------------------------------------------


def test_every_role_may_ask_the_model_and_only_the_plant_serves_it():
    acl = access_control(KEYS)
    rules = {r["id"]: r for r in acl["rules"]}

    def allowed(role: str, message: str) -> bool:
        return any(
            message in rules[rid]["messages"]
            and "ingress" in rules[rid]["flows"]
            and any(
                zenoh.KeyExpr(k).includes(zenoh.KeyExpr(KEYS.plant_model))
                for k in rules[rid]["key_exprs"]
            )  # fmt: skip
            for p in acl["policies"]
            if role in p["subjects"]
            for rid in p["rules"]
        )

    assert {r for r in ROLES if allowed(r, "query")} == set(ROLES)
    assert {r for r in ROLES if allowed(r, "declare_queryable")} == {"plant"}
    assert {r for r in ROLES if allowed(r, "reply")} == {"plant"}
    assert not any(allowed(r, m) for r in ROLES for m in ("put", "delete"))


def test_model_action_checks_its_file_first_and_presents_admin(tmp_path):
    parser = build_parser()
    args = parser.parse_args(["plant", "model", "--urdf", str(tmp_path), "--timeout", "0.1"])
    assert args.action == "model" and identity_of(args) == "admin"
    with pytest.raises(ConfigError, match="--urdf"):  # a folder: refused before any query
        run_model(args)
    args = parser.parse_args(["plant", "model", "--timeout", "nan"])
    with pytest.raises(ConfigError, match="--timeout"):
        run_model(args)


@pytest.mark.integration
def test_teleop_plant_model_against_a_secure_compensating_plant(arm, tmp_path):
    certs = tmp_path / "certs"
    assert teleop_main(["certs", "init", str(certs)]) == 0
    port, urdf = free_port(), tmp_path / "out" / "baxter.urdf"
    endpoint = f"tls/127.0.0.1:{port}"
    with Procs() as procs:
        plant = procs.start("plant", "--listen", endpoint, "--prefix", KEYS.prefix, "--secure",
                            str(certs), "--gravity-compensation", "--rate", "50")  # fmt: skip
        argv = [sys.executable, "-m", "teleop.cli", "plant", "model", "--urdf", str(urdf),
                "--timeout", str(WAIT_S), "--connect", endpoint, "--prefix", KEYS.prefix,
                "--secure", str(certs)]  # fmt: skip
        out = subprocess.run(argv, capture_output=True, text=True, timeout=WAIT_S + 30.0)
        assert out.returncode == 0, out.stderr
        got = json.loads(out.stdout)
        assert list(got) == [f.name for f in dataclasses.fields(PlantModel) if f.name != "urdf"]
        assert got["joints"] == list(ARM_JOINTS) and got["gravity_compensation"] is True
        assert (got["state_rate_hz"], got["physics_rate_hz"]) == (50.0, 1000.0)
        assert got["effort_limit"] == arm.effort_limit_Nm.tolist()
        assert got["q0"] == Q0.tolist() and got["damping"] == arm.damping_Nms_per_rad.tolist()
        assert urdf.read_bytes() == arm.urdf_path.read_bytes()

        for role in ("viewer", "operator"):  # a bare get, as a third-party client would
            zc = ZenohConfig(connect=(endpoint,), secure=Security(certs, role, KEYS.prefix))
            with open_session(zc) as session:
                querier = session.declare_querier(KEYS.plant_model, timeout=WAIT_S)
                wait_until(lambda q=querier: q.matching_status.matching, WAIT_S, what="model")
                replies = [r.ok for r in querier.get() if r.ok is not None]
                assert len(replies) == 1, role
                m = decode(replies[0].payload.to_bytes(), PlantModel)
                assert m.gravity_compensation and model_json(m) == {**got, "t_s": m.t_s,
                                                                    "wall_s": m.wall_s}  # fmt: skip
        assert plant.alive()
        assert procs.stop(plant) == 0
    assert "Traceback" not in plant.log_text()


def test_a_flood_of_queries_is_answered_a_pass_at_a_time(arm):
    """100 model queries and 100 control queries waiting: each pass answers the 16 oldest of
    each (MAX_QUERIES_PER_PASS), so a flood delays the answers, not the loop's physics and
    states; after 7 passes every one is answered, exactly once, in order."""
    node = node_for(arm, rate_hz=50.0)
    bus = node.transport
    models = [bus.query(KEYS.plant_model, None) for _ in range(100)]
    controls = [bus.query(KEYS.plant_control, ask("status")) for _ in range(100)]
    for n in range(1, 8):
        node.serve_model(bus.queryable(KEYS.plant_model))
        node.serve(bus.queryable(KEYS.plant_control))
        answered = min(100, n * MAX_QUERIES_PER_PASS)
        for qs in (models, controls):
            done = [q.ok is not None or q.error is not None for q in qs]
            assert done == [True] * answered + [False] * (100 - answered)
    assert all(q.ok is not None for q in models + controls)
    assert node.queries == 200


def test_waiting_takes_at_most_the_limit_oldest_first():
    qs = MemoryQueries()
    qs.waiting.extend(MemoryQuery(bytes([i])) for i in range(5))
    assert [q.payload for q in waiting(qs, 3)] == [b"\x00", b"\x01", b"\x02"]
    assert [q.payload for q in waiting(qs, 3)] == [b"\x03", b"\x04"]
    assert list(waiting(qs, 3)) == []


def test_a_command_arrives_when_it_was_received_not_when_the_loop_took_it(arm):
    """Realtime: each command acts from its transport's receive stamp, in queue order, within
    [the plant's time, the present]: the loop's own wake-up adds no delay to the arm's."""
    node = node_for(arm)
    node.plant.run_until(0.010)
    inbox = MemoryInbox()
    stamps = (0.0123, 0.0120, 0.0150, 0.005, 0.5)  # out of order, before the plant, ahead
    samples = [Sample(KEYS.command, bytes([i]), t) for i, t in enumerate(stamps)]
    for sample in samples[1:]:
        inbox.put(sample)
    arrivals = node.arrivals(inbox, samples[0], 0.020)
    assert [a.payload for a in arrivals] == [s.payload for s in samples]  # queue order kept
    assert [a.t_s for a in arrivals] == [0.0123, 0.0123, 0.0150, 0.0150, 0.020]
    assert len(inbox) == 0 and node.arrivals(MemoryInbox(), None, 0.020) == []


class SleepingInbox(MemoryInbox):
    """No command ever comes: each wait sleeps its whole timeout on the clock, plus an
    oversleep, as a timed wait does on a real machine."""

    def __init__(self, clock: SimClock, oversleep_s: float) -> None:
        super().__init__()
        self.clock, self.oversleep_s = clock, oversleep_s

    def get(self, timeout_s: float | None = None) -> Sample | None:
        self.clock.advance_to(self.clock.t_s + (timeout_s or 0.0) + self.oversleep_s)
        return None


def test_the_realtime_plant_catches_up_before_a_state_is_due(arm):
    """Between commands the loop integrates up to CATCH_UP_S before each due state, so a state
    goes out after at most that (plus one oversleep) of physics, not a whole period of it."""
    oversleep = 2e-4
    node = node_for(arm, duration_s=0.2, rate_hz=100.0)
    clock = node.clock
    spans: list[tuple[float, float]] = []
    run_until = node.plant.run_until

    def recorded(t1_s: float, arrivals=()) -> None:
        spans.append((node.plant.t_s, t1_s))
        run_until(t1_s, arrivals)

    node.plant.run_until = recorded  # type: ignore[method-assign]
    states = node.transport.subscribe([KEYS.state_raw])
    run_realtime(
        node, SleepingInbox(clock, oversleep), node.transport.queryable(KEYS.plant_control)
    )
    sampled = []
    while (sample := states.get_nowait()) is not None:
        sampled.append(decode(sample.payload, JointState).t_s)
    assert len(sampled) >= 20
    for t in sampled[1:]:  # the first is published before the loop starts
        start = next(a for a, b in spans if b == t)
        assert t - start <= CATCH_UP_S + oversleep + 1e-9, (t, start)
