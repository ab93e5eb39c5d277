"""``teleop viewer``: a real viewer process over real Zenoh records what was published, exactly.

A test session publishes a short synthetic lockstep-style run (states, controller and link
telemetry, plant status, a link change, commands, batches and garbage) to a viewer process,
then stops it with a signal and reads the .rrd back.
"""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import time
import urllib.request

import numpy as np
import pytest
import zenoh
from procs import Procs, wait_until

from teleop.messages import (
    CommandBatch,
    ControllerTelemetry,
    JointState,
    Keys,
    LinkControl,
    LinkTelemetry,
    PlantStatus,
    TorqueCommand,
    encode,
)
from teleop.robot import ARM_JOINTS
from teleop.transport.zenoh_io import ZenohConfig, open_session, wait_for_liveliness
from teleop.viewer import FrameGate, TimeMapper
from teleop.viz import entity_paths, has_blueprint, paths, scalar_series
from teleop.viz.readback import component_series
from teleop.viz.recording import decimate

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
WEB_PORT, GRPC_PORT = 7846, 7847  # Rerun's ports for --serve, inside the test's port range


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


def publish_run(session: zenoh.Session, keys: Keys, run: dict[str, np.ndarray]) -> None:
    """Publish the run as the plant, link and operator would, plus duplicates and garbage."""
    pubs: dict[str, zenoh.Publisher] = {}

    def put(suffix: str, payload: bytes) -> None:
        if suffix not in pubs:
            pubs[suffix] = session.declare_publisher(
                f"{keys.prefix}/{suffix}", congestion_control=zenoh.CongestionControl.BLOCK
            )
        pubs[suffix].put(payload)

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
                    configured_delay_s=run["d_true"][k],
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
                configured_delay_s=9.0,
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


def text_series(path, entity: str) -> list[str]:
    _, v = component_series(path, entity, "TextLog:text")
    return [str(x[0]) for x in v]


def last(path, entity: str) -> float:
    return float(scalar_series(path, entity)[1][-1])


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """Run a viewer (lockstep clock, saving and serving), publish the run, SIGINT it."""
    out = tmp_path_factory.mktemp("viewer") / "live.rrd"
    endpoint = "tcp/127.0.0.1:7801"
    keys = Keys(PREFIX)
    run = synthetic_run()
    with Procs() as procs:
        viewer = procs.start(
            "viewer",
            "--listen",
            endpoint,
            "--prefix",
            PREFIX,
            "--clock",
            "lockstep",
            "--save",
            str(out),
            "--recording-id",
            "viewer-test",
            "--serve",
            "--web-port",
            str(WEB_PORT),
            "--grpc-port",
            str(GRPC_PORT),
        )
        with open_session(ZenohConfig(connect=(endpoint,))) as session:
            wait_for_liveliness(session, [keys.viewer_alive], timeout_s=15.0)
            with urllib.request.urlopen(f"http://127.0.0.1:{WEB_PORT}/", timeout=5) as page:
                web_status = page.status
            publish_run(session, keys, run)
            time.sleep(1.0)  # let the viewer drain its queue
        t0 = time.monotonic()
        code = procs.stop(viewer, timeout_s=15.0)
        stop_s = time.monotonic() - t0
        log = viewer.log_text()
    return {"path": out, "run": run, "code": code, "log": log, "web": web_status, "stop_s": stop_s}


@pytest.mark.integration
def test_viewer_exits_cleanly_and_says_where_the_file_is(recorded):
    assert recorded["code"] == 0, recorded["log"]
    assert recorded["stop_s"] < 5.0
    assert f"rerun {recorded['path']}" in recorded["log"]
    assert "Traceback" not in recorded["log"]


@pytest.mark.integration
def test_serve_prints_a_working_url(recorded):
    assert recorded["web"] == 200
    url = f"http://127.0.0.1:{WEB_PORT}/?url=rerun+http://127.0.0.1:{GRPC_PORT}/proxy"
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
    assert "4 undecodable" in recorded["log"]


@pytest.mark.integration
def test_duration_and_sigterm_stop_cleanly(tmp_path):
    """Without the 3D arm (fast start): --duration ends by itself, SIGTERM ends the other."""
    timed, termed = tmp_path / "timed.rrd", tmp_path / "termed.rrd"
    common = ("--arm-rate", "0", "--prefix", PREFIX)
    with Procs() as procs:
        a = procs.start("viewer", "--listen", "tcp/127.0.0.1:7802", "--save", str(timed),
                        "--duration", "1.0", *common)  # fmt: skip
        b = procs.start("viewer", "--listen", "tcp/127.0.0.1:7803", "--save", str(termed), *common)
        wait_until(lambda: "recording" in b.log_text(), 15.0, what="viewer ready")
        assert procs.stop(b, timeout_s=10.0, sig=signal.SIGTERM) == 0, b.log_text()
        assert a.popen.wait(timeout=15.0) == 0, a.log_text()
    for path in (timed, termed):
        assert has_blueprint(path)  # a footer and a layout: the file was closed properly


def test_spawn_without_display_is_one_line_and_fast(tmp_path):
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    t0 = time.monotonic()
    out = subprocess.run(
        [sys.executable, "-m", "teleop.cli", "viewer", "--spawn", "--save", str(tmp_path / "x")],
        capture_output=True,
        text=True,
        env=env,
        timeout=30,
    )
    assert out.returncode != 0
    assert time.monotonic() - t0 < 5.0
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and "display" in lines[0], out.stderr
    assert not (tmp_path / "x").exists()


def test_help():
    out = subprocess.run(
        [sys.executable, "-m", "teleop.cli", "viewer", "--help"],
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert out.returncode == 0
    for flag in ("--save", "--serve", "--spawn", "--clock", "--arm-rate", "--duration"):
        assert flag in out.stdout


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
    import rerun as rr

    from teleop.messages import Keys, PlantStatus, encode
    from teleop.viewer.sink import ViewerSink
    from teleop.viewer.timelines import TimeMapper

    rec = rr.RecordingStream("teleop-test", recording_id="gaps")
    rec.memory_recording()
    keys = Keys()
    sink = ViewerSink(rec, keys, TimeMapper("lockstep", 0.0), visual=None, arm_rate_hz=0.0)
    counters = dict(received=0, applied=0, stale=0, out_of_order=0, invalid=0, held=0, clamped=0)
    for seq in (0, 1, 5, 6, 9, 3):  # 2-4 and 7-8 are gaps; the late 3 opens no new one
        status = PlantStatus(seq=seq, t_s=seq * 0.1, wall_s=1.0, mode="INIT", hold_reason="",
                             last_applied_seq=-1, **counters)  # fmt: skip
        sink.on_sample(keys.plant_status, encode(status))
    assert sink.missed == {"status/plant": 5}
