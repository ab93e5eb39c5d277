"""The viewer process: a real viewer over real Zenoh records what was published, exactly.

A test session publishes a short synthetic lockstep-style run (states, controller and link
telemetry, plant status, a link change, commands, batches and garbage) to a viewer process
(``python -m teleop_viewer``), waits until the viewer's own counters in its growing .rrd show
every sample received, stops it with a signal and reads the .rrd back. The loop, the columns,
the timelines and the flags are also tested in-process.
"""

from __future__ import annotations

import argparse
import math
import os
import signal
import subprocess
import sys
import time
import urllib.request
import warnings
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
import rerun as rr
import zenoh
from ports import free_ports
from procs import Procs, wait_until
from rerun.chunk import RrdReader

from teleop.errors import ConfigError
from teleop.messages import (
    CommandBatch,
    ControllerTelemetry,
    JointState,
    Keys,
    LinkControl,
    LinkTelemetry,
    LinkTelemetryBatch,
    PlantStatus,
    TorqueCommand,
    encode,
)
from teleop.recording import paths
from teleop.recording.arm3d import ArmVisual
from teleop.recording.live import set_timelines
from teleop.recording.readback import component_series, entity_paths, has_blueprint, scalar_series
from teleop.recording.streams import close_stream, decimate, open_stream
from teleop.recording.traces import send_series
from teleop.robot import ARM_JOINTS, load_arm
from teleop.transport.base import Sample
from teleop.transport.memory import MemoryInbox
from teleop.transport.zenoh_io import ZenohConfig, open_session, wait_for_liveliness
from teleop_viewer.columns import PoseColumns, ScalarColumns
from teleop_viewer.config import LoopConfig, ViewerConfig
from teleop_viewer.loop import run_loop
from teleop_viewer.main import config_from_args, register, run_command
from teleop_viewer.sink import RECEIVED, ViewerSink
from teleop_viewer.timelines import FrameGate, TimeMapper

RATE_HZ = 100.0
N_TICKS = 200  # 2 s of simulated time: 40 arm frames at 20 Hz
WALL0 = 1.7e9  # synthetic Unix time of tick 0
STEP_TICK = 100  # the link's delay steps from 0.3 s to 0.5 s here
HOLD_TICK = 150
GARBAGE = {  # key suffix -> payloads that are not messages
    "state/raw": [b"\x00garbage", b"\x93\x01\x02"],
    "telemetry/controller": [b"\xc1"],
    "junk/key": [b"hello"],
}
PREFIX = "test/viewer"
MOVING = "right_wrist_0"  # a geometry that moves with the right arm
START_S = 60.0  # generous: the viewer loads the Baxter meshes (2-3 s on an idle machine)


def tick_t(k: int) -> float:
    return k / RATE_HZ  # the lockstep tick time, as teleop.experiment computes it


def synthetic_run(n: int = N_TICKS) -> dict[str, np.ndarray]:
    """Seeded per-tick signals of the run the publisher sends."""
    rng = np.random.default_rng(7)
    t = np.array([tick_t(k) for k in range(n)])
    phase = np.arange(7) * 0.3
    q_ref = 0.3 * np.sin(2 * np.pi * 0.5 * t[:, None] + phase)
    return {
        "t": t,
        "q": q_ref + rng.normal(0, 1e-2, (n, 7)),
        "q_ref": q_ref,
        "tau_applied": rng.normal(0, 5, (n, 7)),
        "tau_cmd": rng.normal(0, 5, (n, 7)),
        "d_hat": 0.1 + 0.002 * np.arange(n),
        "d_true": np.where(np.arange(n) < STEP_TICK, 0.3, 0.5),
        "dropped": (np.arange(n) % 10) == 9,
    }


def mode_at(k: int) -> str:
    return "INIT" if k < 5 else ("ACTIVE" if k < HOLD_TICK else "HOLD")


def publish_run(session: zenoh.Session, keys: Keys, run: dict[str, np.ndarray]) -> Counter:
    """Publish the run as the plant, link and operator would, plus duplicates and garbage.

    Returns:
        Key suffix -> samples published there.
    """
    pubs: dict[str, zenoh.Publisher] = {}
    published: Counter = Counter()

    def put(suffix: str, payload: bytes) -> None:
        if suffix not in pubs:
            pubs[suffix] = session.declare_publisher(
                f"{keys.prefix}/{suffix}", congestion_control=zenoh.CongestionControl.BLOCK
            )
        pubs[suffix].put(payload)
        published[suffix] += 1

    for k in range(len(run["t"])):
        t, wall = run["t"][k], WALL0 + run["t"][k]
        stamp = {"seq": k, "t_s": t, "wall_s": wall}
        state = {
            "qd": np.zeros(7),
            "tau_applied": run["tau_applied"][k],
            "mode": mode_at(k),
            "last_cmd_seq": k - 1,
        }
        put("state/raw", encode(JointState(**stamp, q=run["q"][k], **state)))
        # The link's copy, made different so that logging it would show in the q series.
        put("state", encode(JointState(**stamp, q=run["q"][k] + 1.0, **state)))
        put(
            "telemetry/controller",
            encode(
                ControllerTelemetry(
                    **stamp,
                    delay_estimate_s=run["d_hat"][k],
                    prediction_error=0.01 * k,
                    compute_time_s=2e-4,
                    deadline_misses=k // 50,
                    q_ref=run["q_ref"][k],
                    tau_cmd=run["tau_cmd"][k],
                    state_seq=k - 1,  # the previous state: pairing by seq, not the latest
                )
            ),
        )
        cmd = encode(TorqueCommand(**stamp, tau=run["tau_cmd"][k], state_seq=k - 1))
        put("cmd/raw", cmd)
        put(
            "cmd/lockstep",
            encode(CommandBatch(**stamp, up_to_s=t + 0.01, release_s=[t], commands=[cmd])),
        )
        dropped = bool(run["dropped"][k])
        # As the link does: a dropped record at the send, a delivered one at its release.
        realized = None if dropped else run["d_true"][k] + 1e-4
        link_stamp = stamp if dropped else {**stamp, "t_s": t + realized, "wall_s": wall + realized}
        put(
            "telemetry/link",
            encode(
                LinkTelemetry(
                    **link_stamp,
                    channel="command",
                    msg_seq=k,
                    fate="dropped" if dropped else "delivered",
                    chosen_delay_s=run["d_true"][k],
                    realized_delay_s=realized,
                )
            ),
        )
        if k % 40 == 0:  # an extra copy: counted, its delay not logged again
            extra = LinkTelemetry(
                **stamp,
                channel="command",
                msg_seq=k,
                fate="duplicate",
                chosen_delay_s=9.0,
                realized_delay_s=9.0,
            )
            put("telemetry/link", encode(extra))
        if k == STEP_TICK:
            change = LinkControl(**stamp, op="set", settings={"delay_s": 0.5, "profile": "step"})
            put("link/changes", encode(change))
        if k % 20 == 0 or k == HOLD_TICK:
            status = PlantStatus(
                **stamp,
                mode=mode_at(k),
                hold_reason="watchdog: no command for 0.2 s" if mode_at(k) == "HOLD" else "",
                received=k,
                applied=k,
                stale=0,
                out_of_order=0,
                invalid=0,
                held=0,
                future=0,
                clamped=k // 3,
                last_applied_seq=k - 1,
            )
            put("status/plant", encode(status))
        if k == 50:
            for suffix, payloads in GARBAGE.items():
                for payload in payloads:
                    put(suffix, payload)
        if k % 10 == 0:
            time.sleep(0.005)  # paced: a burst is not what is being tested
    return published


def received_so_far(path: Path) -> dict[str, int]:
    """The viewer's latest ``/viewer/received/<key>`` counts in its .rrd, still being written."""
    if not path.exists():
        return {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # no footer yet: the reader scans the whole file
        try:
            chunks = list(RrdReader(str(path)).stream())
        except RuntimeError:  # the last message is still half-written
            return {}
    counts: dict[str, int] = {}
    for chunk in chunks:
        if not chunk.entity_path.startswith(RECEIVED + "/"):
            continue
        key = chunk.entity_path[len(RECEIVED) + 1 :]
        batch = chunk.to_record_batch()
        column = next(n for n in batch.schema.names if n.endswith("Scalars:scalars"))
        top = max(float(row[0]) for row in batch.column(column).to_numpy(zero_copy_only=False))
        counts[key] = max(counts.get(key, 0), int(top))
    return counts


def text_series(path, entity: str) -> list[str]:
    _, v = component_series(path, entity, "TextLog:text")
    return [str(x[0]) for x in v]


def last(path, entity: str) -> float:
    return float(scalar_series(path, entity)[1][-1])


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """Run a viewer (lockstep clock, saving and serving), publish the run, SIGINT it."""
    folder = tmp_path_factory.mktemp("viewer")
    out = folder / "live.rrd"
    zenoh_port, web_port, grpc_port = free_ports(3)
    endpoint = f"tcp/127.0.0.1:{zenoh_port}"
    keys = Keys(PREFIX)
    run = synthetic_run()
    # fmt: off
    args = ("--listen", endpoint, "--prefix", PREFIX, "--clock", "lockstep", "--save", str(out),
            "--recording-id", "viewer-test", "--serve", "--web-port", str(web_port),
            "--grpc-port", str(grpc_port), "--monitor-all")
    # fmt: on
    with Procs() as procs:
        viewer = procs.start("viewer", *args, name="viewer")
        with open_session(ZenohConfig(connect=(endpoint,))) as session:
            wait_for_liveliness(session, [keys.viewer_alive], timeout_s=START_S)
            with urllib.request.urlopen(f"http://127.0.0.1:{web_port}/", timeout=30) as page:
                web_status = page.status
            published = publish_run(session, keys, run)
            # The viewer logs its counters after the rows they count: all counted, all logged.
            wait_until(
                lambda: received_so_far(out) == published,
                START_S,
                poll_s=0.2,
                what=f"the viewer's counters to reach {dict(published)}",
            )
        t0 = time.monotonic()
        code = procs.stop(viewer, timeout_s=30.0)
        stop_s = time.monotonic() - t0
        log = viewer.log_text()
    return {
        "path": out,
        "run": run,
        "code": code,
        "log": log,
        "web": web_status,
        "stop_s": stop_s,
        "web_port": web_port,
        "grpc_port": grpc_port,
    }


@pytest.mark.integration
def test_viewer_exits_cleanly_and_says_where_the_file_is(recorded):
    assert recorded["code"] == 0, recorded["log"]
    assert recorded["stop_s"] < 5.0
    assert f"rerun {recorded['path']}" in recorded["log"]
    assert "Traceback" not in recorded["log"]


@pytest.mark.integration
def test_serve_prints_a_working_url(recorded):
    assert recorded["web"] == 200
    web, grpc = recorded["web_port"], recorded["grpc_port"]
    url = f"http://127.0.0.1:{web}/?url=rerun+http://127.0.0.1:{grpc}/proxy"
    assert url in recorded["log"]


@pytest.mark.integration
def test_expected_entities_and_blueprint(recorded):
    path = recorded["path"]
    have = set(entity_paths(path))
    want = {
        paths.DELAY_ESTIMATE,
        paths.DELAY_TRUE,
        paths.CONTROLLER_COMPUTE_TIME_MS,
        paths.CONTROLLER_PREDICTION_ERROR,
        paths.CONTROLLER_DEADLINE_MISSES,
        paths.LINK_REALIZED_DELAY_S,
        paths.LINK_DELIVERED,
        paths.LINK_DROPPED,
        paths.PLANT_MODE,
        "/link/changes",
        paths.geometry(MOVING),
        *(paths.plant_counter(c) for c in PlantStatus.COUNTERS),
        *(f"/viewer/undecodable/{k}" for k in GARBAGE),
    }
    for j in ARM_JOINTS:
        want |= {
            paths.joint_q(j),
            paths.joint_q_ref(j),
            paths.error(j),
            paths.torque_applied(j),
            paths.torque_commanded(j),
        }
    assert want <= have, sorted(want - have)
    assert has_blueprint(path)


@pytest.mark.integration
def test_values_read_back_exactly(recorded):
    path, run = recorded["path"], recorded["run"]
    t_want = np.round(run["t"] * 1e9) / 1e9
    for i, j in enumerate(ARM_JOINTS):
        t, q = scalar_series(path, paths.joint_q(j))
        np.testing.assert_array_equal(t, t_want)
        np.testing.assert_array_equal(q, run["q"][:, i])  # state/raw only, not the link's copy
        np.testing.assert_array_equal(
            scalar_series(path, paths.joint_q_ref(j))[1], run["q_ref"][:, i]
        )
        np.testing.assert_array_equal(
            scalar_series(path, paths.torque_applied(j))[1], run["tau_applied"][:, i]
        )
        np.testing.assert_array_equal(
            scalar_series(path, paths.torque_commanded(j))[1], run["tau_cmd"][:, i]
        )
    t, d_hat = scalar_series(path, paths.DELAY_ESTIMATE)
    np.testing.assert_array_equal(t, t_want)
    np.testing.assert_array_equal(d_hat, run["d_hat"])
    t, d_true = scalar_series(path, paths.DELAY_TRUE)  # duplicates' 9.0 s are not there
    np.testing.assert_array_equal(t, t_want)  # at each command's send time, as D̂
    np.testing.assert_array_equal(d_true, run["d_true"])
    _, realized = scalar_series(path, paths.LINK_REALIZED_DELAY_S)
    np.testing.assert_array_equal(realized, run["d_true"][~run["dropped"]] + 1e-4)
    assert last(path, paths.LINK_DROPPED) == run["dropped"].sum()
    assert last(path, paths.LINK_DELIVERED) == (~run["dropped"]).sum()
    _, compute_ms = scalar_series(path, paths.CONTROLLER_COMPUTE_TIME_MS)
    np.testing.assert_allclose(compute_ms, 0.2)
    last_status = max(k for k in range(N_TICKS) if k % 20 == 0 or k == HOLD_TICK)
    assert last(path, paths.plant_counter("clamped")) == last_status // 3


@pytest.mark.integration
def test_errors_pair_telemetry_with_its_state(recorded):
    path, run = recorded["path"], recorded["run"]
    q_used = np.vstack([run["q"][:1], run["q"][:-1]])  # state_seq = k - 1; none at k = 0
    for i, j in enumerate(ARM_JOINTS):
        _, err = scalar_series(path, paths.error(j))
        np.testing.assert_array_equal(err, q_used[:, i] - run["q_ref"][:, i])


@pytest.mark.integration
def test_wall_timeline_is_the_senders_wall_time(recorded):
    path, run = recorded["path"], recorded["run"]
    t, _ = scalar_series(path, paths.joint_q(ARM_JOINTS[0]), timeline=paths.WALL_TIME)
    np.testing.assert_allclose(t, WALL0 + run["t"], atol=1e-6)


@pytest.mark.integration
def test_arm_is_posed_at_the_arm_rate(recorded):
    path, run = recorded["path"], recorded["run"]
    t, _ = component_series(path, paths.geometry(MOVING), "Transform3D:translation")
    assert len(t) == len(decimate(run["t"], 20.0))


@pytest.mark.integration
def test_modes_and_link_changes_are_logged(recorded):
    path = recorded["path"]
    modes = text_series(path, paths.PLANT_MODE)
    assert modes == ["INIT", "ACTIVE", "HOLD", "HOLD: watchdog: no command for 0.2 s"]
    (change,) = text_series(path, "/link/changes")
    assert "delay_s=0.5" in change and "profile='step'" in change


@pytest.mark.integration
def test_garbage_is_counted_not_fatal(recorded):
    path = recorded["path"]
    for suffix, payloads in GARBAGE.items():
        assert last(path, f"/viewer/undecodable/{suffix}") == len(payloads)
    said = [line for line in recorded["log"].splitlines() if "undecodable" in line]
    assert any("4 undecodable" in line for line in said), said  # its summary line, shown


@pytest.mark.integration
def test_duration_and_sigterm_stop_cleanly(tmp_path):
    """Without the 3D arm (fast start): --duration ends by itself, SIGTERM ends the other."""
    timed, termed = tmp_path / "timed.rrd", tmp_path / "termed.rrd"
    common = ("--arm-rate", "0", "--prefix", PREFIX)
    port_a, port_b = free_ports(2)
    with Procs() as procs:
        a = procs.start("viewer", "--listen", f"tcp/127.0.0.1:{port_a}", "--save", str(timed),
                        "--duration", "1.0", *common, name="a")  # fmt: skip
        b = procs.start("viewer", "--listen", f"tcp/127.0.0.1:{port_b}", "--save", str(termed),
                        *common, name="b")  # fmt: skip
        wait_until(lambda: "recording" in b.log_text(), START_S, what="viewer ready")
        assert procs.stop(b, sig=signal.SIGTERM) == 0, b.log_text()
        assert a.popen.wait(timeout=START_S) == 0, a.log_text()
    for path in (timed, termed):
        assert has_blueprint(path)  # a footer and a layout: the file was closed properly


@pytest.mark.integration
def test_by_default_the_viewer_takes_only_the_keys_it_logs(tmp_path):
    """Without ``--monitor-all`` a command (``cmd/raw``, ``cmd``) or a stranger's key is not
    even received: each would cost the viewer, and its sender, a copy of every message. The
    keys it logs are (``recorded`` above runs with ``--monitor-all``: everything counted)."""
    out = tmp_path / "keys.rrd"
    (port,) = free_ports(1)
    endpoint = f"tcp/127.0.0.1:{port}"
    keys = Keys(PREFIX)
    n = 20
    with Procs() as procs:
        viewer = procs.start("viewer", "--listen", endpoint, "--save", str(out), "--arm-rate",
                             "0", "--prefix", PREFIX, "--clock", "lockstep",
                             name="viewer")  # fmt: skip
        with open_session(ZenohConfig(connect=(endpoint,))) as session:
            wait_for_liveliness(session, [keys.viewer_alive], timeout_s=START_S)
            block = zenoh.CongestionControl.BLOCK
            pubs = {s: session.declare_publisher(f"{PREFIX}/{s}", congestion_control=block)
                    for s in ("cmd/raw", "cmd", "junk/key", "state/raw")}  # fmt: skip
            for k in range(n):
                for s in ("cmd/raw", "cmd", "junk/key"):
                    pubs[s].put(b"\xc1")  # would be counted undecodable, if received
                pubs["state/raw"].put(encode(JointState(
                    seq=k, t_s=k / RATE_HZ, wall_s=WALL0 + k / RATE_HZ, q=np.zeros(7),
                    qd=np.zeros(7), tau_applied=np.zeros(7), mode="ACTIVE",
                    last_cmd_seq=-1)))  # fmt: skip
            wait_until(lambda: received_so_far(out).get("state/raw") == n, START_S, poll_s=0.2,
                       what=f"the viewer to count {n} states")  # fmt: skip
        assert procs.stop(viewer, timeout_s=30.0) == 0, viewer.log_text()
    assert received_so_far(out) == {"state/raw": n}  # the commands came first, on one session


def test_spawn_without_display_is_one_line_and_fast(tmp_path):
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    t0 = time.monotonic()
    out = subprocess.run(
        [sys.executable, "-m", "teleop_viewer", "--spawn", "--save", str(tmp_path / "x")],
        capture_output=True,
        text=True,
        env=env,
        timeout=60,
    )
    assert out.returncode != 0
    # Before loading the meshes (2-3 s) or the SDK's 11 s wait for a viewer that never starts.
    assert time.monotonic() - t0 < 10.0
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and "display" in lines[0], out.stderr
    assert not (tmp_path / "x").exists()


def test_help():
    out = subprocess.run(
        [sys.executable, "-m", "teleop_viewer", "--help"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 0
    for flag in ("--save", "--serve", "--spawn", "--clock", "--arm-rate", "--duration"):
        assert flag in out.stdout


def parse(*argv: str) -> argparse.Namespace:
    """``teleop viewer <argv>`` through :func:`register`, as the ``teleop`` CLI parses it."""
    root = argparse.ArgumentParser()
    register(root.add_subparsers(dest="command", required=True))
    return root.parse_args(["viewer", *argv])


def test_register_adds_viewer_with_the_config_defaults():
    args = parse()
    assert args.func is run_command
    assert config_from_args(args) == ViewerConfig()  # every default written once, in config
    set_ = config_from_args(parse("--clock", "lockstep", "--arm-rate", "0", "--duration", "2"))
    assert set_ == ViewerConfig(clock="lockstep", arm_rate_hz=0.0, loop=LoopConfig(duration_s=2.0))


@pytest.mark.parametrize(
    ("argv", "flag"),
    [
        (("--web-port", "0"), "--web-port"),
        (("--grpc-port", "70000"), "--grpc-port"),
        (("--arm-rate", "nan"), "--arm-rate"),
        (("--arm-rate", "-1"), "--arm-rate"),
        (("--duration", "nan"), "--duration"),
        (("--duration", "0"), "--duration"),
        (("--serve", "--spawn"), "--viewer-port"),  # both on the default port 9876
        (("--recording-id", ""), "--recording-id"),
    ],
)
def test_bad_flags_name_the_flag(argv, flag):
    with pytest.raises(ConfigError) as err:
        config_from_args(parse(*argv))
    assert err.value.field == flag


@pytest.mark.parametrize(
    "bad",
    [
        {"flush_interval_s": 0.0},
        {"poll_interval_s": float("nan")},
        {"counters_interval_s": float("inf")},
        {"max_drain": 0},
        {"queue_capacity": 1.5},
    ],
)
def test_loop_config_rejects_bad_values(bad):
    with pytest.raises(ConfigError) as err:
        LoopConfig(**bad)
    assert err.value.field == next(iter(bad))


class SteppingClock:
    """A clock that moves ``step_s`` forward at every reading (the loop cannot stall it)."""

    def __init__(self, step_s: float) -> None:
        self.step_s = step_s
        self.t_s = 0.0

    def now_s(self) -> float:
        self.t_s += self.step_s
        return self.t_s

    def wall_s(self) -> float:
        return 1000.0 + self.t_s

    def sleep_until(self, t_s: float) -> None:
        raise AssertionError("the loop waits on its inbox, never on the clock")


class RecordingSink:
    """Remembers what the loop gave it, and when."""

    def __init__(self, clock: SteppingClock) -> None:
        self.clock = clock
        self.samples: list[tuple[str, bytes]] = []
        self.flushes: list[tuple[float, bool]] = []  # (clock time, counters)

    def on_sample(self, key: str, payload: bytes) -> None:
        self.samples.append((key, payload))

    def flush(self, wall_now_s: float, *, counters: bool = True) -> int:
        assert wall_now_s == self.clock.wall_s()
        self.flushes.append((self.clock.t_s, counters))
        return 0


def test_loop_feeds_every_sample_in_order_and_flushes_on_its_timers():
    inbox = MemoryInbox()
    sent = [(f"{PREFIX}/k{i % 3}", bytes([i])) for i in range(25)]
    for key, payload in sent:
        inbox.put(Sample(key, payload, 0.0))
    clock = SteppingClock(step_s=0.003)
    sink = RecordingSink(clock)
    config = LoopConfig(duration_s=1.0, flush_interval_s=0.1, counters_interval_s=0.35, max_drain=4)
    assert run_loop(inbox, sink, config, clock) == len(sent)
    assert sink.samples == sent
    assert 1.0 <= clock.t_s < 1.0 + 10 * clock.step_s  # returned once the duration was up
    times = np.array([t for t, _ in sink.flushes])
    assert np.all(np.diff(times) >= config.flush_interval_s)
    assert len(times) >= 9  # one per 0.1 s of the 1 s run, at most a reading late each time
    counted = np.array([t for t, counters in sink.flushes if counters])
    assert counted[0] >= config.counters_interval_s
    assert np.all(np.diff(counted) >= config.counters_interval_s) and len(counted) >= 2


def stored_column(path: Path, entity: str, timeline: str) -> tuple[np.ndarray, np.ndarray]:
    """Raw times (ns) and values of ``entity``'s scalars on ``timeline``."""
    t, v = component_series(path, entity, "Scalars:scalars", timeline)
    return t.astype(np.int64), v[:, 0]


def scalar_metadata(path: Path, entity: str) -> dict[bytes, bytes]:
    """The Arrow field metadata (the component descriptor) of ``entity``'s stored scalars."""
    store = RrdReader(str(path)).store()
    for chunk in store.stream().filter(content=entity, components="Scalars:scalars"):
        if chunk.entity_path == entity:
            schema = chunk.to_record_batch().schema
            name = next(n for n in schema.names if n.endswith("Scalars:scalars"))
            return dict(schema.field(name).metadata)
    raise KeyError(entity)


def test_scalar_columns_store_what_send_columns_stores(tmp_path):
    """Rows buffered and flushed in several batches read back as one ``send_columns`` call."""
    rng = np.random.default_rng(5)
    n, entities = 40, [paths.DELAY_ESTIMATE, paths.LINK_DROPPED, paths.error(ARM_JOINTS[2])]
    t_s = np.cumsum(rng.uniform(1e-4, 3e-3, n))  # off any ns grid: rounding must agree
    wall_s = 1.7e9 + t_s + rng.uniform(0, 1e-3, n)
    values = rng.normal(size=(n, len(entities)))
    bulk, cols = tmp_path / "bulk.rrd", tmp_path / "columns.rrd"
    rec = open_stream("teleop-test", "bulk", save_path=bulk)
    send_series(rec, t_s, dict(zip(entities, values.T, strict=True)), wall_time_s=wall_s)
    close_stream(rec)
    rec = open_stream("teleop-test", "columns", save_path=cols)
    buf = ScalarColumns(entities, capacity=7)  # 40 rows: 5 full flushes and a partial one
    sent = 0
    for k in range(n):
        if buf.full:
            sent += buf.flush(rec)
        buf.row(t_s[k], wall_s[k])[:] = values[k]
    sent += buf.flush(rec)
    close_stream(rec)
    assert sent == n and len(buf) == 0
    for entity in entities:
        for timeline in (paths.SIM_TIME, paths.WALL_TIME):
            tb, vb = stored_column(bulk, entity, timeline)
            tc, vc = stored_column(cols, entity, timeline)
            assert np.array_equal(tc, tb) and np.array_equal(vc, vb), (entity, timeline)
        assert scalar_metadata(cols, entity) == scalar_metadata(bulk, entity)
    np.testing.assert_array_equal(stored_column(cols, entities[0], paths.SIM_TIME)[1], values[:, 0])


def field_metadata(path: Path, entity: str, component: str) -> dict[bytes, bytes]:
    """The Arrow field metadata (the component descriptor) of ``entity``'s stored ``component``."""
    for chunk in RrdReader(str(path)).store().stream().filter(content=entity, components=component):
        if chunk.entity_path == entity:
            schema = chunk.to_record_batch().schema
            return dict(
                schema.field(next(n for n in schema.names if n.endswith(component))).metadata
            )
    raise KeyError(entity)


@pytest.mark.integration
def test_pose_columns_store_what_log_pose_stores(tmp_path):
    """The viewer's buffered 3D frames, flushed in several batches, read back as one
    ``log_pose`` per frame: every moving part, both timelines, the SDK's descriptors."""
    visual = ArmVisual(load_arm())
    rng = np.random.default_rng(8)
    n = 11
    t_s = np.cumsum(rng.uniform(0.01, 0.08, n))
    wall_s = 1.7e9 + t_s + rng.uniform(0, 1e-3, n)
    q = rng.uniform(-0.8, 0.8, (n, 7))
    live, cols = tmp_path / "live.rrd", tmp_path / "columns.rrd"
    rec = open_stream("teleop-test", "live", save_path=live)
    for k in range(n):
        set_timelines(rec, t_s[k], wall_s[k])
        visual.log_pose(rec, q[k])
    close_stream(rec)
    rec = open_stream("teleop-test", "columns", save_path=cols)
    buf = PoseColumns([g.entity for g in visual.moving], capacity=4)  # 3 batches
    sent = 0
    for k in range(n):
        if buf.full:
            sent += buf.flush(rec)
        buf.add(t_s[k], wall_s[k], *visual.moving_poses(q[k]))
    sent += buf.flush(rec)
    close_stream(rec)
    assert sent == n and len(buf) == 0 and len(visual.moving) > 10
    for g in visual.moving:
        for component in ("Transform3D:translation", "Transform3D:mat3x3"):
            for timeline in (paths.SIM_TIME, paths.WALL_TIME):
                tl, vl = component_series(live, g.entity, component, timeline)
                tc, vc = component_series(cols, g.entity, component, timeline)
                assert len(tl) == n and np.array_equal(tc, tl) and np.array_equal(vc, vl)
            assert field_metadata(cols, g.entity, component) == field_metadata(
                live, g.entity, component
            )
    hand = visual.moving[-1]
    _, v = component_series(cols, hand.entity, "Transform3D:translation")
    expected = visual.placements(q[-1])[hand.index].translation
    np.testing.assert_allclose(v[-1, 0], expected, atol=1e-6)  # float32 storage


def _telemetry(t_s: float, wall_s: float) -> ControllerTelemetry:
    z = np.zeros(7)
    return ControllerTelemetry(
        seq=0,
        t_s=t_s,
        wall_s=wall_s,
        delay_estimate_s=0.0,
        prediction_error=0.0,
        compute_time_s=0.0,
        deadline_misses=0,
        q_ref=z,
        tau_cmd=z,
        state_seq=-1,
    )


def _state(t_s: float, wall_s: float) -> JointState:
    z = np.zeros(7)
    return JointState(
        seq=0, t_s=t_s, wall_s=wall_s, q=z, qd=z, tau_applied=z, mode="INIT", last_cmd_seq=-1
    )


def test_realtime_sim_time_is_the_operators_clock():
    times = TimeMapper("realtime", start_wall_s=1000.0)
    assert times.stamp(_state(t_s=55.0, wall_s=1002.0)) == (2.0, 1002.0)  # viewer's start
    assert times.stamp(_telemetry(t_s=0.5, wall_s=1010.0)) == (0.5, 1010.0)  # learns 1009.5
    assert times.stamp(_state(t_s=77.0, wall_s=1011.0)) == (1.5, 1011.0)
    assert times.stamp(_telemetry(t_s=9.0, wall_s=1012.0)) == (2.5, 1012.0)  # learned once


def test_lockstep_sim_time_is_t_s():
    times = TimeMapper("lockstep", start_wall_s=1000.0)
    assert times.stamp(_state(t_s=0.25, wall_s=5.0)) == (0.25, 5.0)
    assert times.now(wall_now_s=7.0) == (0.25, 7.0)


@pytest.mark.parametrize("seed", range(3))
def test_frame_gate_keeps_what_decimate_keeps(seed):
    rng = np.random.default_rng(seed)
    t = np.cumsum(rng.uniform(0.0005, 0.03, 500))
    gate = FrameGate(20.0)
    kept = [i for i, x in enumerate(t) if gate.due(float(x))]
    assert kept == list(decimate(t, 20.0))
    assert not math.isnan(gate.period_s)


def test_sink_counts_messages_it_never_saw_from_seq_gaps():
    """A slow viewer drops the oldest samples (ring channel); the gaps are counted, not hidden."""
    rec = rr.RecordingStream("teleop-test", recording_id="gaps")
    rec.memory_recording()
    keys = Keys()
    sink = ViewerSink(rec, keys, TimeMapper("lockstep", 0.0), visual=None, arm_rate_hz=0.0)
    counters = dict(
        received=0, applied=0, stale=0, out_of_order=0, invalid=0, held=0, future=0, clamped=0
    )
    for seq in (0, 1, 5, 6, 9, 3):  # 2-4 and 7-8 are gaps; the late 3 opens no new one
        status = PlantStatus(seq=seq, t_s=seq * 0.1, wall_s=1.0, mode="INIT", hold_reason="",
                             last_applied_seq=-1, **counters)  # fmt: skip
        sink.on_sample(keys.plant_status, encode(status))
    assert sink.missed == {"status/plant": 5}


def test_a_telemetry_batch_logs_what_its_records_log_one_by_one(tmp_path):
    """The link's LinkTelemetryBatch: each record is logged as if it had come alone; a bad
    record is counted undecodable and the others still logged."""
    keys = Keys()
    records = [
        LinkTelemetry(seq=k, t_s=0.9 + k * 0.01, wall_s=1.7e9 + k * 0.01, channel="command",
                      msg_seq=k, fate="dropped" if k == 2 else "delivered", chosen_delay_s=0.9,
                      realized_delay_s=None if k == 2 else 0.9 + k * 1e-5)
        for k in range(5)
    ]  # fmt: skip
    paths_by = {}
    for how in ("alone", "batched"):
        path = tmp_path / f"{how}.rrd"
        rec = open_stream("teleop-test", how, save_path=path)
        sink = ViewerSink(rec, keys, TimeMapper("lockstep", 0.0), visual=None, arm_rate_hz=0.0)
        if how == "alone":
            for r in records:
                sink.on_sample(keys.link_telemetry, encode(r))
        else:
            payloads = [encode(r) for r in records]
            batch = LinkTelemetryBatch(seq=0, t_s=1.0, wall_s=1.7e9, records=payloads[:3]
                                       + [b"\x00junk"] + payloads[3:])  # fmt: skip
            sink.on_sample(keys.link_telemetry, encode(batch))
            assert sink.undecodable == {"telemetry/link": 1}
        sink.flush(1.7e9 + 1)
        close_stream(rec)
        paths_by[how] = path
    for entity in (paths.LINK_DELIVERED, paths.LINK_DROPPED, paths.DELAY_TRUE,
                   paths.LINK_REALIZED_DELAY_S):  # fmt: skip
        t_a, v_a = scalar_series(paths_by["alone"], entity)
        t_b, v_b = scalar_series(paths_by["batched"], entity)
        assert len(t_a) > 0 and np.array_equal(t_a, t_b) and np.array_equal(v_a, v_b), entity
    assert max(scalar_series(paths_by["batched"], paths.LINK_DELIVERED)[1]) == 4
