"""The ``teleop link`` process and its ``get``/``set`` clients.

The integration tests start a real link (``tests/procs.py``) and talk to it over real Zenoh on
loopback, each test on its own free port (``tests/ports.py``). A test client plays the operator
(TorqueCommands on ``cmd/raw`` at 100 Hz) and, in lockstep, the plant. The first tests drive
:class:`~teleop.loop.link.LinkNode` directly on an in-memory bus with a simulated clock (no Zenoh).
"""

from __future__ import annotations

import json
import math
import queue
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh
from ports import free_port
from procs import Procs, wait_until

from teleop.cli import main as cli_main
from teleop.clock import ClockMode, SimClock, WallClock
from teleop.link import LinkModel
from teleop.loop.link import (
    COMMAND,
    IDLE_WAIT_S,
    STATE,
    TELEMETRY_BATCH,
    TELEMETRY_RIDE_S,
    ControlRejectedError,
    LinkLoopConfig,
    LinkNode,
    loop_wait_s,
    run_realtime,
)
from teleop.messages import (
    CommandBatch,
    JointState,
    Keys,
    LinkControl,
    LinkTelemetry,
    LinkTelemetryBatch,
    StateBatch,
    TorqueCommand,
    decode,
    encode,
)
from teleop.settings.link import config_from_settings, settings_of, wire_settings
from teleop.transport.base import Sample
from teleop.transport.memory import MemoryBus
from teleop.transport.zenoh_io import ZenohConfig, open_session, wait_for_liveliness

KEYS = Keys()
RATE_HZ = 100.0
WAIT_S = 60.0  # generous deadline for events on a loaded machine; waits end as soon as they occur
TICK_END_TOL_S = 1e-12  # a release this close to a tick's end belongs to the next tick


def command(seq: int, t_s: float, state_seq: int = -1) -> bytes:
    tau = np.linspace(-1.0, 1.0, 7) * (seq % 5)
    return encode(TorqueCommand(seq=seq, t_s=t_s, wall_s=time.time(), tau=tau, state_seq=state_seq))


def joint_state(seq: int, t_s: float) -> bytes:
    z = np.zeros(7)
    return encode(
        JointState(
            seq=seq, t_s=t_s, wall_s=time.time(), q=z, qd=z, tau_applied=z, mode="INIT",
            last_cmd_seq=-1,
        )
    )  # fmt: skip


def records(payloads) -> list[LinkTelemetry]:
    """The LinkTelemetry records of these LinkTelemetryBatch payloads, in order."""
    return [
        decode(r, LinkTelemetry) for p in payloads for r in decode(p, LinkTelemetryBatch).records
    ]


def unexplained_loss(batches: list[tuple[int, list[int]]]) -> list[str]:
    """What (batch seq, its records' seqs) of the telemetry batches received do not account
    for: telemetry is published with CongestionControl.DROP, so a loaded machine may drop a
    whole batch, which its receiver sees as a gap in the batch seq; within a batch and between
    two consecutive batches the records' seqs must run on without a gap."""
    problems, last = [], None
    for seq, recs in sorted(batches):
        if recs != list(range(recs[0], recs[0] + len(recs))):
            problems.append(f"batch {seq}: records {recs} not consecutive")
        if last is not None and seq == last[0] + 1 and recs[0] != last[1] + 1:
            problems.append(f"batch {seq}: records {last[1] + 1}..{recs[0] - 1} missing")
        if last is None and seq == 0 and recs[0] != 0:
            problems.append(f"batch 0 starts at record {recs[0]}")
        last = (seq, recs[-1])
    return problems


def test_telemetry_loss_is_explained_only_by_whole_batches_missing():
    assert unexplained_loss([(0, [0, 1]), (1, [2, 3, 4]), (3, [9])]) == []  # batch 2 lost
    assert unexplained_loss([(1, [5, 6])]) == []  # batch 0 lost, records 0..4 with it
    assert unexplained_loss([(0, [0, 1]), (1, [3])]) == ["batch 1: records 2..2 missing"]
    assert unexplained_loss([(0, [0, 2])]) == ["batch 0: records [0, 2] not consecutive"]
    assert unexplained_loss([(0, [1])]) == ["batch 0 starts at record 1"]


def link_control(op: str, settings: dict) -> bytes:
    return encode(LinkControl(seq=0, t_s=0.0, wall_s=time.time(), op=op, settings=settings))


def expected_batch(model: LinkModel, tick: int):
    """The deliveries a reference model releases in tick ``tick``: before its end (exclusive)."""
    return model.pop_due(float(tick + 1) / RATE_HZ - TICK_END_TOL_S)


# -- the link node without Zenoh -------------------------------------------------------------------


class Bus:
    """A link node in lockstep on an in-memory bus, with a subscription per output key."""

    def __init__(self, config: LinkLoopConfig) -> None:
        self.clock = SimClock()
        self.bus = MemoryBus(self.clock)
        self.command = self.bus.subscribe([KEYS.command_lockstep])
        self.state = self.bus.subscribe([KEYS.state_lockstep])
        self.forwarded = self.bus.subscribe([KEYS.command, KEYS.state])  # realtime keys only
        self.telemetry = self.bus.subscribe([KEYS.link_telemetry])
        self.changes = self.bus.subscribe([KEYS.link_changes])
        self.node = LinkNode(config, KEYS, self.bus, self.clock)

    def send(self, key: str, payload: bytes, t_s: float) -> None:
        self.clock.advance_to(t_s)
        self.node.on_sample(Sample(key, payload, t_s))

    @staticmethod
    def drain(inbox) -> list[bytes]:
        out = []
        while (sample := inbox.get_nowait()) is not None:
            out.append(sample.payload)
        return out


def test_node_lockstep_batches_equal_the_model_and_control_round_trips():
    settings = {"delay_s": 0.03, "jitter": "normal", "jitter_std_s": 0.02, "loss_p": 0.2}
    config = LinkLoopConfig(
        clock=ClockMode.LOCKSTEP, command=config_from_settings(settings), seed=5
    )
    b = Bus(config)
    model = LinkModel(config_from_settings(settings), seed=5)
    for k in range(100):
        t_k = k / RATE_HZ
        state = joint_state(k, t_k)
        b.send(KEYS.state_raw, state, t_k)
        (raw,) = b.drain(b.state)  # step 2: one StateBatch, with this state (no state impairment)
        sb = decode(raw, expected=StateBatch)
        assert (sb.seq, sb.t_s, sb.states) == (k, t_k, (state,))
        assert b.drain(b.command) == []  # the operator holds a state: its command is awaited
        payload = command(k, t_k, state_seq=k)
        b.send(KEYS.command_raw, payload, t_k)
        model.submit(payload, t_k, k)
        expected = expected_batch(model, k)
        (raw,) = b.drain(b.command)  # step 4: one CommandBatch
        batch = decode(raw, expected=CommandBatch)
        assert batch.seq == k and batch.t_s == t_k and batch.up_to_s == float(k + 1) / RATE_HZ
        assert batch.release_s == tuple(d.release_s for d in expected)
        assert batch.commands == tuple(d.payload for d in expected)
    assert b.drain(b.forwarded) == []  # nothing on the realtime keys in lockstep
    b.node.stop()  # publishes the records still held
    telemetry = records(b.drain(b.telemetry))
    assert any(t.fate == "dropped" and t.realized_delay_s is None for t in telemetry)
    assert sum(t.channel == STATE and t.fate == "delivered" for t in telemetry) == 100

    # steps are a nested list in the model's settings: they cross the wire as "t:d,..."
    reply = decode(b.node.control(link_control("set", {"steps": "0:0.1,2:0.4"})), LinkControl)
    assert reply.settings["steps"] == "0.0:0.1,2.0:0.4"
    assert config_from_settings(dict(reply.settings)) == b.node.models[COMMAND].config
    (raw,) = b.drain(b.changes)
    change = decode(raw, expected=LinkControl)
    assert change.op == "set" and change.t_s == b.node.sim_time_s == 0.99
    assert wire_settings(settings_of(b.node.models[COMMAND].config)) == dict(reply.settings)


def test_node_lockstep_impairs_the_state_path():
    """State delay 0.05 s at 100 Hz: StateBatch k holds the state of tick k − 5; before the
    first state reaches the operator each (empty) StateBatch is followed at once by an empty
    CommandBatch, since no command will come."""
    config = LinkLoopConfig(
        clock=ClockMode.LOCKSTEP, state=config_from_settings({"delay_s": 0.05}), seed=1
    )
    b = Bus(config)
    states = []
    for k in range(30):
        t_k = k / RATE_HZ
        states.append(joint_state(k, t_k))
        b.send(KEYS.state_raw, states[k], t_k)
        (raw,) = b.drain(b.state)
        sb = decode(raw, expected=StateBatch)
        assert (sb.seq, sb.t_s) == (k, t_k)
        if k < 5:
            assert sb.states == ()
            (raw,) = b.drain(b.command)  # at once, without a command
            batch = decode(raw, expected=CommandBatch)
            assert (batch.seq, batch.commands, batch.release_s) == (k, (), ())
            continue
        assert sb.states == (states[k - 5],)
        assert b.drain(b.command) == []  # now the operator's command is awaited
        b.send(KEYS.command_raw, command(k, t_k, state_seq=k - 5), t_k)
        (raw,) = b.drain(b.command)
        assert decode(raw, expected=CommandBatch).seq == k
    b.node.stop()  # publishes the records still held
    telemetry = records(b.drain(b.telemetry))
    delivered = [t for t in telemetry if t.channel == STATE and t.fate == "delivered"]
    assert [t.msg_seq for t in delivered] == list(range(25))
    assert all(t.realized_delay_s == pytest.approx(0.05, abs=1e-12) for t in delivered)
    assert b.node.truth(STATE) == pytest.approx({k: 0.05 for k in range(30)})


def test_node_lockstep_refuses_a_command_out_of_turn():
    from teleop.errors import TeleopError

    b = Bus(LinkLoopConfig(clock=ClockMode.LOCKSTEP))
    with pytest.raises(TeleopError, match="none was awaited"):
        b.send(KEYS.command_raw, command(0, 0.0), 0.0)


def test_node_rejects_bad_control_with_one_line():
    bus = MemoryBus(WallClock())
    node = LinkNode(LinkLoopConfig(), KEYS, bus, WallClock())
    for payload in (b"\x81\xa1v\x01", link_control("set", {"delay_s": -1}), b""):
        with pytest.raises(ControlRejectedError) as info:
            node.control(payload)
        assert "\n" not in str(info.value) and str(info.value)
    assert settings_of(node.models[COMMAND].config)["delay_s"] == 0.0  # nothing changed
    get = decode(node.control(None), expected=LinkControl)
    assert get.op == "get" and get.settings["delay_s"] == 0.0


def test_a_flood_of_control_requests_is_answered_a_pass_at_a_time():
    """40 ``link/control`` gets waiting: a pass answers 16 (MAX_QUERIES_PER_PASS), the oldest
    first, so the releases between passes are not held up; three passes answer them all."""
    bus = MemoryBus(WallClock())
    node = LinkNode(LinkLoopConfig(), KEYS, bus, WallClock())
    qs = [bus.query(KEYS.link_control, None) for _ in range(40)]
    for answered in (16, 32, 40):
        node.serve(bus.queryable(KEYS.link_control))
        assert [q.ok is not None for q in qs] == [True] * answered + [False] * (40 - answered)


def realtime_node(**settings) -> tuple[LinkNode, MemoryBus]:
    """A realtime LinkNode on an in-memory bus and a wall clock; ``settings``: command path."""
    clock = WallClock()
    bus = MemoryBus(clock)
    config = LinkLoopConfig(command=config_from_settings(settings))
    return LinkNode(config, KEYS, bus, clock), bus


def test_an_unimpaired_path_forwards_on_the_arriving_thread_itself():
    """A message due at once goes out inside ``arrive`` (no wait for the loop); a delayed one is
    queued, and the loop is woken only when the next release moves earlier."""
    node, bus = realtime_node(delay_s=0.5)
    states, commands = bus.subscribe([KEYS.state]), bus.subscribe([KEYS.command])
    telemetry = bus.subscribe([KEYS.link_telemetry])
    state = joint_state(0, 0.0)
    node.arrive(STATE, state)
    assert states.get_nowait().payload == state  # forwarded before arrive returned
    assert telemetry.get_nowait() is None  # its record waits for its batch ...
    assert node.wake.is_set()  # ... which the loop is told to flush in time
    node.wake.clear()
    node.arrive(COMMAND, command(0, 0.0))
    assert commands.get_nowait() is None and node.wake.is_set()  # queued: the loop must plan
    node.wake.clear()
    node.arrive(COMMAND, command(1, 0.01))
    assert not node.wake.is_set()  # released after the first: the loop's plan holds
    assert node.models[COMMAND].counters().queued == 2
    node.stop()  # the record held goes out
    (record,) = records([telemetry.get_nowait().payload])
    assert (record.channel, record.msg_seq, record.fate) == (STATE, 0, "delivered")


def test_telemetry_records_go_out_in_batches_by_count_and_by_age():
    """One LinkTelemetryBatch per TELEMETRY_BATCH records, or once the oldest has waited
    TELEMETRY_MAX_AGE_S; every record exactly once, in order, and the batches counted."""
    clock = SimClock()
    bus = MemoryBus(clock)
    node = LinkNode(LinkLoopConfig(), KEYS, bus, clock)
    out = bus.subscribe([KEYS.link_telemetry])
    n = TELEMETRY_BATCH + 5
    for k in range(n):
        node.arrive(STATE, joint_state(k, clock.t_s))
    (first,) = [decode(p.payload, LinkTelemetryBatch) for p in iter(out.get_nowait, None)]
    assert first.seq == 0 and len(first.records) == TELEMETRY_BATCH  # by count, at once
    clock.advance_to(node.telemetry_due_s() - 1e-6)
    node.flush_telemetry()
    assert out.get_nowait() is None  # not old enough yet
    clock.advance_to(node.telemetry_due_s())
    node.flush_telemetry()
    second = decode(out.get_nowait().payload, LinkTelemetryBatch)
    assert second.seq == 1 and node.telemetry_due_s() == math.inf  # by age; nothing held
    got = records([encode(first), encode(second)])
    assert [t.msg_seq for t in got] == list(range(n))
    assert [t.seq for t in got] == list(range(n))  # the records' own count, unbroken


def test_the_realtime_loop_wakes_for_a_telemetry_batch_only_when_no_release_comes_soon_after():
    """loop_wait_s: until the release's spin starts; a batch due at most TELEMETRY_RIDE_S before
    that goes out then (no wake-up of its own), one due earlier wakes the loop; IDLE_WAIT_S at
    the most; past due: do not wait."""
    now, spin = 10.0, 1e-4
    release = now + 0.010  # the loop wakes for it at now + 0.0099
    assert loop_wait_s(now, release, spin, math.inf) == pytest.approx(0.0099)
    assert loop_wait_s(now, None, spin, math.inf) == IDLE_WAIT_S
    assert loop_wait_s(now, None, spin, now + 0.003) == pytest.approx(0.003)
    later = now + 0.040  # the loop wakes for it at now + 0.0399
    riding = later - spin - TELEMETRY_RIDE_S + 1e-6  # due just within the ride: waits on
    assert loop_wait_s(now, later, spin, riding) == pytest.approx(0.0399)
    alone = later - spin - TELEMETRY_RIDE_S - 1e-3  # due earlier: wakes for the batch alone
    assert loop_wait_s(now, later, spin, alone) == pytest.approx(alone - now)
    assert loop_wait_s(now, now + 0.5, spin, math.inf) == IDLE_WAIT_S  # a release far off
    assert loop_wait_s(now, release, spin, now - 0.001) == pytest.approx(0.0099)  # rides too
    assert loop_wait_s(now, later, spin, now - 0.03) < 0  # overdue, no release near: at once
    assert loop_wait_s(now, now - 0.001, spin, math.inf) < 0  # a release overdue: at once


def test_arrivals_after_stop_are_not_taken_and_a_failure_reaches_the_loop():
    node, bus = realtime_node()
    node.arrive(STATE, joint_state(0, 0.0))
    node.stop()
    node.arrive(STATE, joint_state(1, 0.01))
    assert node.models[STATE].counters().submitted == 1
    node, bus = realtime_node()

    def broken(key: str, payload: bytes) -> None:
        raise OSError("the session is closed")

    bus.publish = broken  # type: ignore[method-assign]
    node.arrive(STATE, joint_state(0, 0.0))  # must not raise on Zenoh's thread
    assert isinstance(node.failure, OSError) and node.wake.is_set()
    with pytest.raises(OSError, match="session is closed"):
        run_realtime(node, bus.queryable(KEYS.link_control))


def test_concurrent_arrivals_and_releases_account_for_every_message():
    """Two arriving threads (states, commands) and the loop releasing delayed commands at once:
    every message is submitted once, each path forwards in order, none is lost or doubled."""
    node, bus = realtime_node(delay_s=0.002)
    out = bus.subscribe([KEYS.state, KEYS.command])
    n = 300

    def send(channel: str, make) -> None:
        for k in range(n):
            node.arrive(channel, make(k, k * 1e-4))

    loop = threading.Thread(
        target=run_realtime, args=(node, bus.queryable(KEYS.link_control)), daemon=True
    )
    loop.start()
    senders = [
        threading.Thread(target=send, args=(STATE, joint_state)),
        threading.Thread(target=send, args=(COMMAND, command)),
    ]
    for t in senders:
        t.start()
    for t in senders:
        t.join()
    wait_until(lambda: node.models[COMMAND].counters().queued == 0, 10.0, what="the releases")
    node.stop()
    loop.join(timeout=5.0)
    assert not loop.is_alive()  # stop() ends the loop too
    seqs: dict[str, list[int]] = {KEYS.state: [], KEYS.command: []}
    while (sample := out.get_nowait()) is not None:
        seqs[sample.key].append(decode(sample.payload).seq)
    assert seqs[KEYS.state] == list(range(n)) and seqs[KEYS.command] == list(range(n))
    for channel in (STATE, COMMAND):
        c = node.models[channel].counters()
        assert c.submitted == c.delivered == n and node.stats[channel].delivered == n


# -- the command line ------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("argv", "needles"),
    [
        (["link", "--help"], ["--clock", "--state-set", "--lockstep-timeout", "takes effect"]),
        (["link", "set", "--help"], ["KEY=VALUE", "--timeout", "takes effect", "ramp_to_s"]),
        (["link", "get", "--help"], ["--timeout", "--connect"]),
    ],
)
def test_help(capsys, argv, needles):
    with pytest.raises(SystemExit) as info:
        cli_main(argv)
    assert info.value.code == 0
    out = capsys.readouterr().out
    for needle in needles:
        assert needle in " ".join(out.split()), needle


def test_bad_flags_are_one_line_exit_2(capsys):
    assert cli_main(["link", "--set", "delay_s=-1"]) == 2
    assert cli_main(["link", "--state-set", "delay_s=-1"]) == 2
    assert cli_main(["link", "--clock", "lockstep", "--lockstep-timeout", "0"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 3 and "delay_s" in err[0] and "delay_s" in err[1], err
    assert "--lockstep-timeout" in err[2], err


# -- integration -----------------------------------------------------------------------------------


def endpoint(port: int) -> str:
    return f"tcp/127.0.0.1:{port}"


def start_link(procs: Procs, port: int, *args: str):
    proc = procs.start("link", "--listen", endpoint(port), *args, name=f"link-{port}")
    wait_until(lambda: "listening" in proc.log_text() or not proc.alive(), 20, what="link up")
    assert proc.alive(), proc.log_text()
    return proc


def run_cli(*args: str, timeout_s: float = 30.0) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "teleop.cli", *args],
        capture_output=True,
        text=True,
        timeout=timeout_s,
    )


class Client:
    """A test peer: publishes on cmd/raw and state/raw, records what the link sends."""

    def __init__(self, port: int) -> None:
        self.session = open_session(ZenohConfig(connect=(endpoint(port),)))
        self.cmd: list[tuple[float, bytes]] = []  # (receive time on time.monotonic, payload)
        self.state: queue.Queue[bytes] = queue.Queue()
        self.batches: queue.Queue[bytes] = queue.Queue()
        self.state_batches: queue.Queue[bytes] = queue.Queue()
        self.telemetry: list[LinkTelemetry] = []
        # (batch seq, its records' seqs) of each LinkTelemetryBatch received
        self.telemetry_batches: list[tuple[int, list[int]]] = []
        self.changes: list[LinkControl] = []
        s = self.session
        s.declare_subscriber(
            KEYS.command, lambda x: self.cmd.append((time.monotonic(), x.payload.to_bytes()))
        )
        s.declare_subscriber(KEYS.state, lambda x: self.state.put(x.payload.to_bytes()))
        s.declare_subscriber(
            KEYS.command_lockstep, lambda x: self.batches.put(x.payload.to_bytes())
        )
        s.declare_subscriber(
            KEYS.state_lockstep, lambda x: self.state_batches.put(x.payload.to_bytes())
        )
        s.declare_subscriber(KEYS.link_telemetry, self._on_telemetry)
        s.declare_subscriber(
            KEYS.link_changes,
            lambda x: self.changes.append(decode(x.payload.to_bytes(), LinkControl)),
        )
        block = zenoh.CongestionControl.BLOCK
        self.pub_cmd = s.declare_publisher(KEYS.command_raw, congestion_control=block)
        self.pub_state = s.declare_publisher(KEYS.state_raw, congestion_control=block)
        wait_for_liveliness(s, [KEYS.link_alive], timeout_s=10.0)

    def __enter__(self) -> Client:
        return self

    def __exit__(self, *exc: object) -> None:
        self.session.close()  # ends the callback threads

    def send_commands(self, n: int, first_seq: int = 0, stop: threading.Event | None = None):
        """Publish TorqueCommands at 100 Hz, ``t_s`` = time.monotonic(); the payloads sent."""
        clock, sent = WallClock(), []
        for k in range(n):
            if stop is not None and stop.is_set():
                break
            clock.sleep_until(k / RATE_HZ)
            payload = command(first_seq + k, time.monotonic())
            self.pub_cmd.put(payload)
            sent.append(payload)
        return sent

    def _on_telemetry(self, sample) -> None:
        payload = sample.payload.to_bytes()
        got = records([payload])
        self.telemetry_batches.append((decode(payload, LinkTelemetryBatch).seq,
                                       [t.seq for t in got]))  # fmt: skip
        self.telemetry.extend(got)

    def unexplained_telemetry_loss(self) -> list[str]:
        """:func:`unexplained_loss` of the batches received."""
        return unexplained_loss(self.telemetry_batches)

    def delivered(self, channel: str = "command") -> list[LinkTelemetry]:
        return [t for t in self.telemetry if t.channel == channel and t.fate == "delivered"]


def wait_settled(count, n: int, timeout_s: float = WAIT_S, quiet_s: float = 3.0) -> int:
    """Wait until ``count() >= n`` or it has not grown for ``quiet_s`` [s]; the last count.

    For best-effort streams (telemetry is published with CongestionControl.DROP, so a loaded
    machine may lose some): returns as soon as all arrived, never waits past ``timeout_s``.
    """
    deadline = time.monotonic() + timeout_s
    last, since = count(), time.monotonic()
    while last < n and time.monotonic() < deadline and time.monotonic() - since < quiet_s:
        time.sleep(0.02)
        if (now := count()) != last:
            last, since = now, time.monotonic()
    return last


def seqs(payloads: list[bytes]) -> list[int]:
    return [decode(p, expected=TorqueCommand).seq for p in payloads]


def read_report(path: Path) -> dict:
    return json.loads(path.read_text())


def check_consistent(channel: dict) -> None:
    c = channel
    assert c["submitted"] == c["delivered"] + c["dropped"] + c["queued"], c


@pytest.mark.integration
def test_constant_delay_is_realized_within_a_few_ms(tmp_path):
    report = tmp_path / "link.json"
    with Procs() as procs:
        port = free_port()
        link = start_link(procs, port, "--set", "delay_s=0.2", "--report", str(report))
        with Client(port) as client:
            sent = client.send_commands(150)
            state = joint_state(0, 1.0)
            client.pub_state.put(state)
            assert client.state.get(timeout=WAIT_S) == state  # no state impairment: at once
            wait_until(lambda: len(client.cmd) >= 150, WAIT_S, what="all commands")
            wait_settled(lambda: len(client.delivered()), 150)  # best effort
        assert procs.stop(link, sig=signal.SIGTERM) == 0
    got = [p for _, p in client.cmd]
    assert got == sent  # the exact bytes, in order, none lost or added
    end_to_end = np.array([t - decode(p, TorqueCommand).t_s for t, p in client.cmd])
    # Generous bounds: the exact figures are machine-dependent (a loaded 2-core machine adds
    # milliseconds); what must hold is that the link releases at the delay, not early.
    assert abs(np.median(end_to_end) - 0.2) < 10e-3, np.median(end_to_end)
    assert np.percentile(end_to_end, 95) < 0.2 + 50e-3
    tele = client.delivered()  # telemetry may drop a few under load (DROP), commands never
    assert len(tele) >= 0.9 * 150 and all(t.chosen_delay_s == 0.2 for t in tele), len(tele)
    assert len({t.msg_seq for t in tele}) == len(tele) and {t.msg_seq for t in tele} <= set(
        range(150)
    )
    err = np.array([t.realized_delay_s - t.chosen_delay_s for t in tele])
    assert err.min() >= 0.0 and np.median(err) < 10e-3 and np.percentile(err, 95) < 50e-3
    r = read_report(report)
    cmd = r["channels"]["command"]
    assert (cmd["submitted"], cmd["delivered"], cmd["queued"]) == (150, 150, 0)
    assert abs(cmd["mean_chosen_delay_s"] - 0.2) < 1e-12
    rel = cmd["release_error_s"]  # forward time − scheduled release, every copy
    assert rel["n"] == 150 and 0.0 <= rel["median"] < 10e-3 and rel["p99"] <= rel["max"]
    truth = cmd["truth"]
    assert {k: truth[k] for k in ("seq", "base_delay_s")} == {
        "seq": list(range(150)), "base_delay_s": [0.2] * 150
    }  # fmt: skip
    realized = np.array(truth["realized_delay_s"])  # what each took: its release, late or not
    assert realized.min() >= 0.2 and abs(realized.mean() - cmd["mean_realized_delay_s"]) < 1e-12
    assert 0.2 <= cmd["mean_realized_delay_s"] < 0.2 + 10e-3
    assert r["channels"]["state"]["delivered"] == 1


@pytest.mark.integration
def test_jitter_keeps_fifo_unless_reordering_is_enabled():
    """Acceptance (f): FIFO under jitter never reorders; with reorder=true some overtake."""
    port = free_port()
    with Procs() as procs:
        start_link(procs, port, "--set", "delay_s=0.1", "--set", "jitter_std_s=0.03", "--seed", "1")
        with Client(port) as client:
            fifo = client.send_commands(150)
            wait_until(lambda: len(client.cmd) >= 150, WAIT_S, what="FIFO batch")
            done = run_cli("link", "set", "reorder=true", "--connect", endpoint(port))
            assert done.returncode == 0, done.stderr
            client.send_commands(150, first_seq=1000)
            wait_until(lambda: len(client.cmd) >= 300, WAIT_S, what="reordering batch")
    got = seqs([p for _, p in client.cmd])
    assert got[:150] == seqs(fifo)  # strictly increasing: nothing overtook
    later = got[150:]
    assert sorted(later) == list(range(1000, 1150))
    inversions = sum(b < a for a, b in zip(later, later[1:], strict=False))
    assert inversions > 10, inversions


@pytest.mark.integration
def test_realized_delay_distribution_matches_the_chosen_one():
    """Normal jitter, seed 7, reordering on: chosen delays are the model's exact draws,
    their empirical CDF passes a KS test, and realized − chosen stays small."""
    port = free_port()
    settings = {"delay_s": 0.1, "jitter": "normal", "jitter_std_s": 0.02, "reorder": "true"}
    with Procs() as procs:
        start_link(procs, port, *[f"--set={k}={v}" for k, v in settings.items()], "--seed", "7")
        with Client(port) as client:
            n = 300
            client.send_commands(n)
            wait_until(lambda: len(client.cmd) >= n, WAIT_S, what="every command")  # reliable
            wait_settled(lambda: len(client.delivered()), n)  # best effort
    tele = sorted(client.delivered(), key=lambda t: t.msg_seq)
    assert len(tele) >= 0.9 * n, len(tele)  # telemetry may drop a few under load, not more
    chosen = np.array([t.chosen_delay_s for t in tele])
    model = LinkModel(config_from_settings(settings), seed=7)
    draws = [model.submit(b"", k * 0.01, k)[0].chosen_delay_s for k in range(n)]
    assert chosen.tolist() == [draws[t.msg_seq] for t in tele]  # same seed, same delays

    def cdf(x: float) -> float:  # N(0.1, 0.02²); P(delay < 0) is negligible (5σ)
        return 0.5 * (1.0 + math.erf((x - 0.1) / (0.02 * math.sqrt(2.0))))

    def ks(sample: np.ndarray) -> float:
        x = np.sort(sample)
        f = np.array([cdf(v) for v in x])
        i = np.arange(1, len(x) + 1)
        return float(max(np.max(i / len(x) - f), np.max(f - (i - 1) / len(x))))

    bound = 1.63 / math.sqrt(len(tele))  # KS critical value at alpha = 0.01
    realized = np.array([t.realized_delay_s for t in tele])
    assert ks(chosen) < bound and ks(realized) < bound
    err = realized - chosen
    # p95 under 20 ms: a link woken late by the suite's other workers on the same 2 cores
    # releases late; fresh-clone runs have seen p95 = 10 ms (the median stayed at 0.17 ms).
    # The link's release precision is the benchmark's business (bench_realtime.py).
    assert err.min() >= 0 and np.median(err) < 1e-3 and np.percentile(err, 95) < 20e-3, err


@pytest.mark.integration
def test_runtime_set_ramp_get_and_rejection():
    port = free_port()
    with Procs() as procs:
        start_link(procs, port, "--set", "delay_s=0.1")
        with Client(port) as client:
            stop, sent = threading.Event(), []
            sender = threading.Thread(
                target=lambda: sent.extend(client.send_commands(100_000, 0, stop))
            )
            sender.start()
            try:
                time.sleep(0.5)
                done = run_cli("link", "set", "delay_s=0.5", "--connect", endpoint(port))
                assert done.returncode == 0, done.stderr
                out = json.loads(done.stdout)
                step_s = out["change"]["effective_s"]
                assert out["change"]["changed"]["delay_s"] == [0.1, 0.5]
                assert out["settings"]["delay_s"] == 0.5
                time.sleep(0.3)

                got = run_cli("link", "get", "--connect", endpoint(port))
                assert got.returncode == 0, got.stderr
                assert json.loads(got.stdout) == out["settings"]

                done = run_cli(
                    "link", "set", "ramp_to_s=0.2", "ramp_duration_s=1", "--connect",
                    endpoint(port),
                )  # fmt: skip
                assert done.returncode == 0, done.stderr
                ramp = json.loads(done.stdout)["settings"]
                ramp_s = ramp["ramp_start_s"]
                assert ramp["profile"] == "ramp" and ramp["ramp_from_s"] == 0.5
                assert ramp["ramp_end_s"] == pytest.approx(ramp_s + 1.0)

                bad = run_cli("link", "set", "delay_s=-1", "--connect", endpoint(port))
                assert bad.returncode == 2
                lines = bad.stderr.strip().splitlines()
                assert len(lines) == 1 and "delay_s" in lines[0], bad.stderr
                time.sleep(1.4)  # through the end of the ramp
            finally:
                stop.set()
                sender.join()
            wait_until(lambda: len(client.changes) >= 2, WAIT_S, what="link/changes")
            # the queue drains: every command comes out (reliable), and one delivered telemetry
            # per command, but for whole batches a loaded machine dropped, each of them seen
            # missing (best effort); at least half of them came (the telemetry works at all)
            wait_until(lambda: len(client.cmd) >= len(sent), WAIT_S, what="the queue")
            got_n = wait_settled(lambda: len(client.delivered()), len(sent))
            assert client.unexplained_telemetry_loss() == []
            assert got_n >= 0.5 * len(sent), (got_n, len(sent))
    first, second = client.changes[:2]
    assert first.op == "set" and first.t_s == step_s and first.settings["delay_s"] == 0.5
    assert second.t_s == ramp_s and second.settings["profile"] == "ramp"
    assert len(client.changes) == 2  # the rejected set changed nothing

    def expected_delay(t_recv: float) -> float:
        if t_recv < step_s:
            return 0.1
        if t_recv < ramp_s:
            return 0.5
        return 0.5 + (0.2 - 0.5) * min(1.0, (t_recv - ramp_s) / 1.0)

    tele = client.delivered()
    checked = 0
    for t in tele:
        t_recv = t.t_s - t.realized_delay_s  # forward time − (forward − receive)
        if min(abs(t_recv - step_s), abs(t_recv - ramp_s)) < 1e-3:
            continue  # too close to a change instant to tell from the float arithmetic
        assert t.chosen_delay_s == pytest.approx(expected_delay(t_recv), abs=1e-6), t
        checked += 1
    assert checked > 250
    assert any(t.chosen_delay_s == 0.2 for t in tele)  # past the end of the ramp


@pytest.mark.integration
def test_set_without_a_link_fails_within_the_timeout():
    start = time.monotonic()
    port = free_port()  # nothing listens there
    done = run_cli("link", "set", "delay_s=0.5", "--connect", endpoint(port), "--timeout", "1")
    elapsed = time.monotonic() - start
    assert done.returncode == 2  # as `teleop plant status` with no plant
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and "no link" in lines[0], done.stderr
    assert elapsed < 6.0  # 1 s of timeout plus interpreter start-up


@pytest.mark.integration
def test_lockstep_batches_are_the_in_process_models(tmp_path):
    port = free_port()
    report = tmp_path / "link.json"
    settings = {
        "delay_s": 0.05,
        "jitter_std_s": 0.02,
        "reorder": "true",
        "loss_p": 0.1,
        "dup_p": 0.1,
    }
    flags = [f"--set={k}={v}" for k, v in settings.items()]
    with Procs() as procs:
        link = start_link(procs, port, "--clock", "lockstep", "--seed", "3", *flags, "--report",
                          str(report))  # fmt: skip
        model = LinkModel(config_from_settings(settings), seed=3)
        n = 200
        with Client(port) as client:
            for k in range(n):
                t_k = k / RATE_HZ
                state = joint_state(k, t_k)
                client.pub_state.put(state)
                sb = decode(client.state_batches.get(timeout=WAIT_S), expected=StateBatch)
                assert (sb.seq, sb.t_s, sb.states) == (k, t_k, (state,))  # step 2: same bytes
                payload = command(k, t_k, state_seq=k)
                client.pub_cmd.put(payload)
                batch = decode(client.batches.get(timeout=WAIT_S), expected=CommandBatch)
                model.submit(payload, t_k, k)
                expected = expected_batch(model, k)
                assert (batch.seq, batch.t_s, batch.up_to_s) == (k, t_k, float(k + 1) / RATE_HZ)
                assert batch.release_s == tuple(d.release_s for d in expected)
                assert batch.commands == tuple(d.payload for d in expected)
            assert client.batches.empty() and client.state_batches.empty()
            assert client.state.empty() and client.cmd == []  # no realtime forwarding
        assert procs.stop(link, sig=signal.SIGTERM) == 0
    counters = model.counters()
    cmd = read_report(report)["channels"]["command"]
    check_consistent(cmd)
    assert cmd["model_counters"] == counters.as_dict()
    assert counters.dropped > 0 and counters.duplicated > 0 and counters.queued > 0


@pytest.mark.integration
@pytest.mark.parametrize(
    ("publish", "message"),
    [
        ("junk-command", "undecodable command"),
        ("one-state", "--lockstep-timeout"),
    ],
)
def test_lockstep_stops_with_one_line(publish, message):
    port = free_port()
    with Procs() as procs:
        link = start_link(procs, port, "--clock", "lockstep", "--lockstep-timeout", "0.5")
        with Client(port) as client:
            if publish == "junk-command":
                client.pub_cmd.put(b"not msgpack")
            else:
                client.pub_state.put(joint_state(0, 0.0))
            wait_until(lambda: not link.alive(), WAIT_S, what="the link to exit")
    assert link.popen.returncode == 2
    errors = [ln for ln in link.log_text().splitlines() if "error" in ln]
    assert len(errors) == 1 and message in errors[0], link.log_text()
    assert "Traceback" not in link.log_text()


@pytest.mark.integration
def test_sigterm_writes_a_consistent_report(tmp_path):
    port = free_port()
    report = tmp_path / "link.json"
    with Procs() as procs:
        # delay 5 s: the 1-s burst is still queued at SIGTERM even if the machine is slow
        flags = ["--set", "delay_s=5.0", "--set", "loss_p=0.3", "--seed", "2"]
        link = start_link(procs, port, *flags, "--report", str(report))
        with Client(port) as client:
            client.pub_cmd.put(b"\x00 not a command")
            sent = client.send_commands(100)
            time.sleep(1.0)  # every command reaches the link; none is due yet
        assert procs.stop(link, sig=signal.SIGTERM) == 0
    assert "Traceback" not in link.log_text()
    r = read_report(report)
    cmd = r["channels"]["command"]
    check_consistent(cmd)
    assert cmd["submitted"] == len(sent) + 1 and cmd["undecodable"] == 1
    assert cmd["dropped"] > 0 and cmd["queued"] > 0
    assert cmd["model_counters"]["submitted"] == cmd["submitted"]
    dropped = [t for t in client.telemetry if t.fate == "dropped"]
    # the junk payload has no seq, so no telemetry, whatever its fate
    assert len(dropped) in (cmd["dropped"], cmd["dropped"] - 1)
    assert all(t.realized_delay_s is None for t in dropped)


def test_the_spin_before_a_release_follows_the_waits_oversleep():
    """The loop polls the clock for the median of its recent timed waits' oversleep (plus a
    safety), within its bounds; until it has measured 32 waits, for the longest."""
    from teleop.loop.link import SPIN_MIN_S, SPIN_S, SPIN_SAFETY_S, SPIN_WINDOW, SpinMargin

    spin = SpinMargin()
    for _ in range(31):
        spin.observe(1e-5)
    assert spin.s == SPIN_S  # not enough waits yet
    spin.observe(1e-5)
    assert spin.s == SPIN_MIN_S  # 32: measured (1e-5 + the safety is under the floor)
    rng = np.random.default_rng(4)
    over = rng.uniform(0.0, 1e-4, SPIN_WINDOW)
    for x in over:
        spin.observe(float(x))
    assert spin.s == pytest.approx(np.quantile(over, 0.5) + SPIN_SAFETY_S)
    for _ in range(SPIN_WINDOW):  # a quiet spell: the window forgets the old waits
        spin.observe(-1e-6)  # woke early: counts as 0
    assert spin.s == SPIN_MIN_S
    for _ in range(SPIN_WINDOW):  # a slow spell: capped
        spin.observe(5e-3)
    assert spin.s == SPIN_S


def test_the_loop_s_timer_slack_is_one_nanosecond():
    import ctypes

    from teleop.transport.wakeup import tighten_timer_slack

    libc = ctypes.CDLL(None)
    got: list[int] = []

    def probe() -> None:  # a thread of its own: the slack is per thread
        libc.prctl(29, 50_000, 0, 0, 0)  # PR_SET_TIMERSLACK: Linux's default, 50 µs
        before = libc.prctl(30, 0, 0, 0, 0)  # PR_GET_TIMERSLACK
        assert tighten_timer_slack()
        got.extend([before, libc.prctl(30, 0, 0, 0, 0)])

    t = threading.Thread(target=probe)
    t.start()
    t.join()
    assert got == [50_000, 1]
