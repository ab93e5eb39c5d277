"""The plant-server process (``teleop plant``) over real Zenoh on loopback, and its flags.

The integration tests start the real process with tests/procs.py; a test client session plays
the link (and the operator, in lockstep). The client listens and the plant connects to it, so
the link is up as soon as the plant starts. Each test listens on its own free port
(``tests/ports.py``).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import zenoh
from ports import free_port
from procs import Procs, wait_until
from raw_commands import broken, command, tau_with

from plant_server.main import add_plant_flags, config_from_args
from teleop.errors import ConfigError
from teleop.loop.plant import PlantLoopConfig
from teleop.messages import (
    ENCODING,
    CommandBatch,
    JointState,
    Keys,
    PlantControl,
    PlantStatus,
    TorqueCommand,
    decode,
    encode,
)
from teleop.sim.dynamics import PlantConfig
from teleop.sim.gate import GateConfig
from teleop.sim.plant import Arrival, Plant
from teleop.trajectory import pick_and_place
from teleop.transport.zenoh_io import ZenohConfig, add_zenoh_flags, open_session

KEYS = Keys("test/plant")
Q0 = pick_and_place().derivative(0.0, 0)
WAIT_S = 60.0  # generous deadline for events on a loaded machine; waits end as soon as they occur


def endpoint(port: int) -> str:
    return f"tcp/127.0.0.1:{port}"


def recv(handler, timeout_s: float = WAIT_S, what: str = "a sample"):
    """The next item of a channel, polling until ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while (item := handler.try_recv()) is None:
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
        time.sleep(1e-4)
    return item


def drain(handler) -> list:
    out = []
    while (item := handler.try_recv()) is not None:
        out.append(item)
    return out


class Client:
    """The test's side of the network: one listening session."""

    def __init__(self, session: zenoh.Session) -> None:
        self.session = session
        fifo = zenoh.handlers.FifoChannel
        self.states = session.declare_subscriber(KEYS.state_raw, fifo(100000))
        self.statuses = session.declare_subscriber(KEYS.plant_status, fifo(10000))
        block = zenoh.CongestionControl.BLOCK
        self.cmd = session.declare_publisher(KEYS.command, congestion_control=block)
        self.batch = session.declare_publisher(KEYS.command_lockstep, congestion_control=block)

    def query(self, payload: bytes | None) -> PlantStatus | str:
        """Ask plant/control: the PlantStatus reply, or the error reply's text."""
        kwargs = {} if payload is None else {"payload": payload}
        replies = list(self.session.get(KEYS.plant_control, timeout=10.0, **kwargs))
        assert len(replies) == 1, replies
        r = replies[0]
        if r.ok is not None:
            return decode(r.ok.payload.to_bytes(), expected=PlantStatus)
        return r.err.payload.to_string()

    def control(self, op: str) -> PlantStatus:
        reply = self.query(encode(PlantControl(seq=0, t_s=0.0, wall_s=time.time(), op=op)))
        assert isinstance(reply, PlantStatus), reply
        return reply

    def new_statuses(self) -> list[PlantStatus]:
        return [decode(s.payload.to_bytes(), PlantStatus) for s in drain(self.statuses)]

    def next_state(self, timeout_s: float = WAIT_S) -> JointState:
        return decode(recv(self.states, timeout_s, "a JointState").payload.to_bytes(), JointState)


def client_session(port: int) -> zenoh.Session:
    return open_session(ZenohConfig(listen=(endpoint(port),)))


def plant_args(port: int, *extra: str) -> list[str]:
    return ["plant", "--listen", endpoint(free_port()), "--connect", endpoint(port), "--prefix",
            KEYS.prefix, *extra]  # fmt: skip


def counters(status: PlantStatus) -> dict[str, int]:
    return {name: getattr(status, name) for name in PlantStatus.COUNTERS}


def wait_exit(proc, timeout_s: float) -> int:
    try:
        return proc.popen.wait(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        raise AssertionError(f"{proc.name} still running {timeout_s} s later") from None


# --- command line --------------------------------------------------------------------------------


@pytest.mark.integration
@pytest.mark.parametrize("argv", [["-m", "plant_server"], ["-m", "teleop.cli", "plant"]])
def test_help(argv):
    out = subprocess.run([sys.executable, *argv, "--help"], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    for flag in ("--clock", "--rate", "--max-gap", "--initial-pose", "--wait-for", "--connect"):
        assert flag in out.stdout
    assert "HOLD" in out.stdout


@pytest.mark.integration
@pytest.mark.parametrize(
    "flags, needle",
    [
        (["--rate", "0"], "--rate"),
        (["--max-gap", "-1"], "--max-gap"),
        (["--physics-rate", "nan"], "--physics-rate"),
        (["--initial-pose", "0,0.3,0,1.2,0,0.4"], "--initial-pose"),
        (["--initial-pose", "0,0.3,0,1.2,0,0.4,4"], "right_w2"),
        (["--initial-pose", "0,0.3,0,1.2,0,x,0"], "--initial-pose"),
        (["--wait-for", "operator,nobody"], "--wait-for"),
        (["--clock", "sometimes"], "--clock"),
        (["--duration", "-2"], "--duration"),
    ],
)
def test_bad_flag_is_one_line_and_exit_2(flags, needle):
    out = subprocess.run(
        [sys.executable, "-m", "teleop.cli", "plant", *flags], capture_output=True, text=True
    )
    assert out.returncode == 2
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0], out.stderr
    assert "Traceback" not in out.stderr


# --- realtime ------------------------------------------------------------------------------------


@pytest.mark.integration
def test_bad_commands_are_counted_and_rejected_while_the_plant_runs(tmp_path):
    """Acceptance (e): every kind of bad command is counted exactly; states and queries go on."""
    report = tmp_path / "plant.json"
    port = free_port()
    with client_session(port) as session, Procs() as procs:
        c = Client(session)
        plant = procs.start(*plant_args(port, "--max-gap", "30", "--report", str(report)))
        first = c.next_state()
        assert first.mode == "INIT" and first.last_cmd_seq == -1
        np.testing.assert_allclose(first.q, Q0, atol=1e-9)

        now = time.time
        sent = {name: 0 for name in PlantStatus.COUNTERS}
        sent["received"] = 0

        def put(payload: bytes, fate: str) -> None:
            c.cmd.put(payload, encoding=ENCODING)
            sent["received"] += 1
            sent["applied" if fate == "clamped" else fate] += 1
            sent["clamped"] += fate == "clamped"

        put(command(0, 0.0, wall_s=now()), "applied")
        put(command(0, 0.0, wall_s=now()), "out_of_order")  # duplicate
        for s, fate in ((1, "applied"), (4, "applied"), (2, "out_of_order"), (3, "out_of_order")):
            put(command(s, 0.0, tau_with(0, 0.1 * s), now()), fate)
        put(command(10, 0.0, wall_s=now() - 5.0), "stale")  # older than --max-age 2
        for payload in broken(0.0, now()).values():
            put(payload, "invalid")
        put(command(5, 0.0, tau_with(1, 123.0), now()), "clamped")
        put(command(5, 0.0, wall_s=now()), "out_of_order")

        status = wait_until(
            lambda: (s := c.control("status")).received == sent["received"] and s,
            timeout_s=WAIT_S,
            what="the plant to receive every command",
        )
        assert counters(status) == sent
        assert status.mode == "ACTIVE" and status.last_applied_seq == 5

        # it keeps running: fresh states, the queryable answers bad requests with one line
        drain(c.states)
        states = [c.next_state() for _ in range(5)]
        assert [s.seq for s in states] == list(range(states[0].seq, states[0].seq + 5))
        assert all(s.mode == "ACTIVE" and s.last_cmd_seq == 5 for s in states)
        np.testing.assert_array_equal(states[-1].tau_applied[:2], [0.0, 50.0])  # clamped
        for bad in (b"\x00garbage", encode(states[0]), None):
            err = c.query(bad)
            assert isinstance(err, str) and "\n" not in err and err.startswith("plant/control")
        assert counters(c.control("status")) == sent  # queries are not commands
        assert plant.alive()

        t0 = time.monotonic()
        assert procs.stop(plant, timeout_s=5.0, sig=signal.SIGTERM) == 0
        assert time.monotonic() - t0 < 3.0
        final = c.new_statuses()[-1]
    assert final.mode == "STOPPED" and counters(final) == sent
    rep = json.loads(report.read_text())
    assert rep["mode"] == "STOPPED" and rep["exit_reason"] == "SIGTERM"
    assert {k: rep[k] for k in sent} == sent and rep["last_applied_seq"] == 5
    assert rep["t_s"] > 0 and rep["physics_overruns"] >= 0
    assert "Traceback" not in plant.log_text()


@pytest.mark.integration
def test_watchdog_holds_when_commands_stop_and_rearm_leaves_hold(arm, tmp_path):
    report = tmp_path / "plant.json"
    tau_g = arm.gravity(Q0)
    port = free_port()
    with client_session(port) as session, Procs() as procs:
        c = Client(session)
        plant = procs.start(*plant_args(port, "--report", str(report)))
        c.next_state()
        for k in range(30):  # 0.3 s of 100-Hz commands, then silence
            c.cmd.put(command(k, 0.0, tau_g, time.time()))
            t_last = time.monotonic()
            time.sleep(0.01)
        hold = wait_until(
            lambda: next((s for s in c.new_statuses() if s.mode == "HOLD"), None),
            timeout_s=WAIT_S,
            what="a HOLD status",
        )
        latency = time.monotonic() - t_last
        assert 0.15 < latency < 0.6, latency  # max_gap 0.2 s (+ delivery and scheduling)
        assert hold.hold_reason.startswith("watchdog") and hold.applied == 30

        c.cmd.put(command(30, 0.0, tau_g, time.time()))  # a late packet does not leave HOLD
        wait_until(lambda: c.control("status").held == 1, WAIT_S, what="the held command")
        drain(c.states)
        assert c.next_state().mode == "HOLD"

        rearmed = c.control("rearm")
        assert rearmed.mode == "INIT" and rearmed.last_applied_seq == -1
        c.cmd.put(command(0, 0.0, tau_g, time.time()))  # a restarted operator, from seq 0
        active = wait_until(
            lambda: (s := c.control("status")).mode == "ACTIVE" and s, WAIT_S, what="ACTIVE"
        )
        assert active.applied == 31 and active.last_applied_seq == 0
        held = c.control("hold")
        assert held.mode == "HOLD" and "requested" in held.hold_reason

        assert procs.stop(plant, timeout_s=5.0, sig=signal.SIGINT) == 0
    rep = json.loads(report.read_text())
    assert rep["mode"] == "STOPPED" and rep["exit_reason"] == "SIGINT"
    assert (rep["applied"], rep["held"], rep["received"]) == (31, 1, 32)


# --- lockstep ------------------------------------------------------------------------------------


def operator_torque(arm, state: JointState) -> np.ndarray:
    """A deterministic state feedback for the lockstep test, (7,), [N·m]."""
    target = Q0 + np.array([0.3, -0.2, 0.2, 0.3, 0.1, -0.3, 0.2])
    return arm.gravity(state.q) + 40.0 * (target - state.q) - 4.0 * state.qd


def lockstep_plan(k: int) -> tuple[list[float], str]:
    """Tick k's release offsets within the tick [s], and what else happens on that tick."""
    if 40 <= k < 65:
        return [], "silent"  # > 20 empty ticks: the watchdog latches HOLD
    if k == 70:
        return [0.0], "rearm"  # rearm before the batch, then a restarted operator
    if k % 10 == 3:
        return [], ""
    if k == 20:
        return [0.0031], "noise"  # stray batches first: another seq, garbage
    if k == 25:
        return [0.0, 0.0042], "bad-command"
    return [0.0037], ""


@pytest.mark.integration
def test_lockstep_states_equal_an_in_process_plant_bit_for_bit(arm, tmp_path):
    rate, duration = 100.0, 1.2
    n_ticks = int(round(duration * rate)) + 1
    report = tmp_path / "plant.json"
    port = free_port()
    with client_session(port) as session, Procs() as procs:
        c = Client(session)
        live = session.liveliness()
        tokens = [live.declare_token(k) for k in (KEYS.operator_alive, KEYS.link_alive)]
        flags = ["--clock", "lockstep", "--wait-for", "operator,link", "--duration", str(duration)]
        plant = procs.start(*plant_args(port, *flags, "--report", str(report)))
        ref = Plant(arm, Q0)  # what teleop experiment builds: default physics and gate
        got, want = [], []
        seq_cmd = 0
        for k in range(n_ticks):
            state = c.next_state()
            t_k, t_next = k / rate, (k + 1) / rate
            got.append(state)
            want.append((ref.x.copy(), ref.tau_applied.copy(), ref.gate.mode))
            assert (state.seq, state.t_s) == (k, t_k)
            offsets, event = lockstep_plan(k)
            if event == "rearm":
                assert c.control("rearm").mode == "INIT"
                ref.rearm()
                seq_cmd = 0
            payloads = []
            for j, _ in enumerate(offsets):
                tau = operator_torque(arm, state) * (1.0 + 0.1 * j)
                cmd = TorqueCommand(seq=seq_cmd, t_s=t_k, wall_s=0.0, tau=tau, state_seq=k)
                payloads.append(encode(cmd))
                seq_cmd += 1
            if event == "bad-command":
                payloads[1] = b"\xc1 not a command"
            releases = [t_k + dt for dt in offsets]
            batch = CommandBatch(
                seq=k, t_s=t_k, wall_s=0.0, up_to_s=t_next, release_s=releases, commands=payloads
            )
            if event == "noise":
                stray = CommandBatch(
                    seq=k + 5, t_s=t_k, wall_s=0.0, up_to_s=t_next, release_s=(), commands=()
                )
                c.batch.put(encode(stray))
                c.batch.put(b"\x00 garbage batch")
            c.batch.put(encode(batch))
            ref.run_until(
                t_next, [Arrival(r, p, r) for r, p in zip(releases, payloads, strict=True)]
            )
        assert wait_exit(plant, WAIT_S) == 0
        del tokens
    for k, (state, (x, tau, mode)) in enumerate(zip(got, want, strict=True)):
        assert np.array_equal(state.q, x[:7]) and np.array_equal(state.qd, x[7:]), k
        assert np.array_equal(state.tau_applied, tau), k
        assert state.mode == mode, k
    modes = [s.mode for s in got]
    assert "HOLD" in modes and modes[-1] == "ACTIVE"  # the plan exercised the watchdog and rearm
    rep = json.loads(report.read_text())
    assert rep["exit_reason"] == "duration" and rep["mode"] == "STOPPED"
    assert (rep["batches_other_seq"], rep["batches_invalid"]) == (1, 1)
    c_ref = ref.gate.state.counters
    assert {k: rep[k] for k in c_ref} == c_ref and c_ref["invalid"] == 1
    assert rep["t_s"] == ref.t_s


@pytest.mark.integration
def test_lockstep_without_batches_is_a_one_line_error(tmp_path):
    port = free_port()
    with client_session(port) as session, Procs() as procs:
        c = Client(session)
        plant = procs.start(*plant_args(port, "--clock", "lockstep", "--lockstep-timeout", "1"))
        assert c.next_state().seq == 0
        assert wait_exit(plant, WAIT_S) == 2
        status = c.new_statuses()[-1]
    started, *lines = plant.log_text().strip().splitlines()
    assert started.startswith("teleop plant: listening on "), started  # then the error alone
    assert len(lines) == 1 and "no command batch for tick 0" in lines[0], lines
    assert status.mode == "STOPPED"


# --- flags → config (pure) -----------------------------------------------------------------------


def parse(*argv: str) -> argparse.Namespace:
    p = argparse.ArgumentParser()
    add_plant_flags(p)
    add_zenoh_flags(p)
    return p.parse_args(argv)


def test_config_defaults_follow_the_default_run(arm):
    cfg = config_from_args(parse(), arm)
    np.testing.assert_array_equal(cfg.q0, Q0)
    loop, gate = cfg.loop, cfg.gate
    assert (loop.clock, loop.rate_hz, cfg.physics.physics_rate_hz) == ("realtime", 100.0, 1000.0)
    assert (gate.max_age_s, gate.max_gap_s, loop.status_rate_hz) == (2.0, 0.2, 10.0)
    assert gate.stamp == "wall_s"  # realtime ages commands by their wall_s stamp
    assert (loop.duration_s, cfg.wait_for, cfg.report_path) == (None, (), None)
    slow = config_from_args(parse("--rate", "50", "--wait-for", "link,viewer"), arm)
    assert slow.loop.rate_hz == 50.0 and slow.wait_for == ("link", "viewer")
    assert slow.gate.max_gap_s == 0.2  # a fixed default, whatever the rate
    assert config_from_args(parse("--clock", "lockstep"), arm).gate.stamp == "t_s"


def test_wait_for_tolerates_spaces_after_commas(arm):
    cfg = config_from_args(parse("--wait-for", "link, viewer"), arm)
    assert cfg.wait_for == ("link", "viewer")


def help_text(*argv: str) -> str:
    """The --help of a command, unwrapped (one line per flag)."""
    env = {**os.environ, "COLUMNS": "1000"}
    out = subprocess.run(
        [sys.executable, "-m", "teleop.cli", *argv, "--help"],
        capture_output=True,
        text=True,
        env=env,
    )
    assert out.returncode == 0, out.stderr
    return out.stdout


@pytest.mark.integration
def test_help_shows_each_default_from_the_config_dataclasses():
    """The defaults --help shows are the dataclasses' (written once), not copies in the CLI."""
    entries: dict[str, str] = {}  # flag -> its help entry (a long flag's help is on the next line)
    for ln in help_text("plant").splitlines():
        if ln.startswith("  --"):
            flag = ln.split()[0]
            entries[flag] = ln
        elif ln.startswith("   ") and entries:
            entries[flag] += " " + ln.strip()
    want = {
        "--max-gap": GateConfig().max_gap_s,
        "--max-age": GateConfig().max_age_s,
        "--physics-rate": PlantConfig().physics_rate_hz,
        "--rate": PlantLoopConfig().rate_hz,
        "--status-rate": PlantLoopConfig().status_rate_hz,
        "--lockstep-timeout": PlantLoopConfig().lockstep_timeout_s,
    }
    assert (want["--max-gap"], want["--max-age"], want["--physics-rate"]) == (0.2, 2.0, 1000.0)
    for name, value in want.items():
        assert f"(default: {value})" in entries[name], entries[name]


@pytest.mark.parametrize("rate", ["250", "40"])
def test_an_explicit_max_gap_wins_whatever_the_rate(arm, rate):
    cfg = config_from_args(parse("--rate", rate), arm)
    assert cfg.loop.rate_hz == float(rate) and cfg.gate.max_gap_s == GateConfig().max_gap_s
    assert config_from_args(parse("--rate", rate, "--max-gap", "0.3"), arm).gate.max_gap_s == 0.3
    assert config_from_args(parse("--max-gap", "0.3", "--rate", rate), arm).gate.max_gap_s == 0.3


def test_initial_pose_from_a_waypoint_file_or_the_flag(arm, tmp_path):
    f = tmp_path / "w.toml"
    f.write_text(
        "waypoints = [[0.1, 0.2, 0.3, 1.0, 0.0, 0.5, 0.1], [0, 0.35, 0, 1.2, 0, 0.4, 0]]\n"
    )
    cfg = config_from_args(parse("--waypoints", str(f)), arm)
    assert cfg.initial_pose_rad == (0.1, 0.2, 0.3, 1.0, 0.0, 0.5, 0.1)
    cfg = config_from_args(parse("--initial-pose", "0,0.3,0,1.1,0,0.5,0"), arm)
    assert cfg.initial_pose_rad == (0.0, 0.3, 0.0, 1.1, 0.0, 0.5, 0.0)
    with pytest.raises(ConfigError, match="right_e1"):
        config_from_args(parse("--initial-pose", "0,0.3,0,-1,0,0.5,0"), arm)
    config_from_args(parse("--report", str(tmp_path / "new" / "r.json")), arm)
    assert (tmp_path / "new").is_dir()  # the report's folder is created at start
    (tmp_path / "a_file").write_text("")
    with pytest.raises(ConfigError, match="--report"):
        config_from_args(parse("--report", str(tmp_path / "a_file" / "r.json")), arm)
