"""Rerun recordings: what is written reads back exactly, the layout and the 3D arm are there."""

from __future__ import annotations

import time

import numpy as np
import pytest
import rerun as rr

from teleop.errors import ConfigError, TeleopError
from teleop.recording import paths
from teleop.recording.arm3d import ArmVisual
from teleop.recording.blueprint import dashboard
from teleop.recording.live import set_timelines
from teleop.recording.readback import component_series, entity_paths, has_blueprint, scalar_series
from teleop.recording.streams import close_stream, decimate, open_stream, write_run_recording
from teleop.recording.traces import send_series, trace_series
from teleop.trace import RunTrace

DT_S = 1e-3
N = 1500  # 1.5 s at 1 kHz: long enough for several arm frames, short enough to stay fast
RIGHT_HAND = "right_wrist_0"
LEFT_HAND = "left_wrist_0"


def synthetic_trace(n: int = N, seed: int = 0) -> RunTrace:
    """Sinusoids with per-joint phases plus seeded noise, at 1 kHz."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) * DT_S
    phase = np.arange(7) * 0.4
    q_ref = 0.4 * np.sin(2 * np.pi * 0.5 * t[:, None] + phase)
    q = q_ref + 0.02 * np.cos(2 * np.pi * 1.3 * t[:, None] + phase) + rng.normal(0, 1e-3, (n, 7))
    tau = 20.0 * np.sin(2 * np.pi * 0.7 * t[:, None] + phase)
    return RunTrace(
        t_s=t,
        q=q,
        qd=np.gradient(q, DT_S, axis=0),
        q_ref=q_ref,
        tau_cmd=tau,
        tau_applied=np.roll(tau, 100, axis=0),
        delay_estimate_s=0.1 + 0.01 * np.sin(t),
        delay_true_s=np.full(n, 0.1),
        compute_time_s=rng.uniform(1e-4, 3e-4, n),
    )


@pytest.fixture(scope="module")
def visual(arm):
    """The Baxter visual geometry, loaded once."""
    return ArmVisual(arm)


@pytest.fixture(scope="module")
def trace():
    return synthetic_trace()


@pytest.fixture(scope="module")
def run_rrd(tmp_path_factory, trace, arm, visual):
    path = tmp_path_factory.mktemp("recording") / "run.rrd"
    return write_run_recording(
        path, trace, arm, recording_id="run-test", visual=visual, properties={"delay_s": 0.1}
    )


def stored_ns(path, entity, timeline=paths.SIM_TIME):
    t, _ = component_series(path, entity, "Scalars:scalars", timeline)
    return t.astype("timedelta64[ns]").astype(np.int64)


def test_every_series_reads_back_exactly(run_rrd, trace, arm):
    expected_ns = np.round(trace.t_s * 1e9).astype(np.int64)
    for entity, values in trace_series(trace, arm.joint_names).items():
        t_s, read = scalar_series(run_rrd, entity)
        assert np.array_equal(read, values), entity
        assert np.array_equal(stored_ns(run_rrd, entity), expected_ns), entity
        assert np.allclose(t_s, trace.t_s, rtol=0, atol=1e-9)


def test_error_series_is_q_minus_q_ref(run_rrd, trace, arm):
    j = arm.joint_names[3]
    _, err = scalar_series(run_rrd, paths.error(j))
    _, q = scalar_series(run_rrd, paths.joint_q(j))
    _, q_ref = scalar_series(run_rrd, paths.joint_q_ref(j))
    assert np.array_equal(err, q - q_ref)


def test_expected_entity_paths_present(run_rrd, arm, visual):
    found = set(entity_paths(run_rrd))
    for j in arm.joint_names:
        for p in (
            paths.joint_q(j),
            paths.joint_q_ref(j),
            paths.error(j),
            paths.torque_commanded(j),
            paths.torque_applied(j),
        ):
            assert p in found
    assert {paths.DELAY_ESTIMATE, paths.DELAY_TRUE, paths.CONTROLLER_COMPUTE_TIME_MS} <= found
    assert {g.entity for g in visual.geometries} <= found
    # q and q_ref share a parent, so one view per joint shows both.
    assert paths.joint_root(j) == paths.joint_q(j).rsplit("/", 1)[0]


def test_blueprint_is_stored(run_rrd, tmp_path):
    assert has_blueprint(run_rrd)
    bare = tmp_path / "bare.rrd"
    rec = open_stream("teleop-test", "bare", save_path=bare)
    rec.log("/x", rr.Scalars(1.0))
    close_stream(rec)
    assert not has_blueprint(bare)


def test_dashboard_variants_save(tmp_path, arm):
    for with_3d in (True, False):
        for with_link in (True, False):
            bp = dashboard(arm.joint_names, with_3d=with_3d, with_link=with_link)
            path = tmp_path / f"bp_{with_3d}_{with_link}.rrd"
            rec = open_stream(
                "teleop-test", f"bp-{with_3d}-{with_link}", save_path=path, blueprint=bp
            )
            rec.log("/x", rr.Scalars(0.0))
            close_stream(rec)
            assert has_blueprint(path)


def test_arm_frames_are_decimated(run_rrd, visual, trace):
    t, v = component_series(run_rrd, paths.geometry(RIGHT_HAND), "Transform3D:translation")
    assert len(t) == len(decimate(trace.t_s, 20.0)) == 30
    assert v.shape == (30, 1, 3)


def test_moving_set_is_the_right_arm(visual):
    names = {g.name for g in visual.moving}
    assert RIGHT_HAND in names and LEFT_HAND not in names
    assert all(n.startswith(("right_", "r_gripper_")) for n in names)
    everything_right = {
        g.name for g in visual.geometries if g.name.startswith(("right_", "r_gripper_"))
    }
    assert names == everything_right


def test_right_hand_moves_left_hand_does_not(tmp_path, visual):
    q_a, q_b = np.zeros(7), np.array([0.5, -0.4, 0.3, 1.0, -0.5, 0.6, 0.2])
    path = tmp_path / "poses.rrd"
    rec = open_stream("teleop-test", "poses", save_path=path)
    visual.log_static(rec)
    for k, q in enumerate((q_a, q_b)):
        set_timelines(rec, float(k))
        visual.log_pose(rec, q)
    close_stream(rec)

    _, right = component_series(path, paths.geometry(RIGHT_HAND), "Transform3D:translation")
    assert right.shape == (2, 1, 3)
    assert np.linalg.norm(right[1] - right[0]) > 0.05  # [m]
    index = {g.name: g.index for g in visual.geometries}
    expected = visual.placements(q_b)[index[RIGHT_HAND]].translation
    assert np.allclose(right[1, 0], expected, atol=1e-6)
    # The left hand is not re-logged per frame, and its pose does not depend on q7.
    with pytest.raises(KeyError):
        component_series(path, paths.geometry(LEFT_HAND), "Transform3D:translation")
    left_a = visual.placements(q_a)[index[LEFT_HAND]]
    left_b = visual.placements(q_b)[index[LEFT_HAND]]
    assert np.array_equal(left_a.homogeneous, left_b.homogeneous)


def test_send_poses_equals_log_pose(tmp_path, visual):
    rng = np.random.default_rng(1)
    t_s, Q = np.array([0.0, 0.05, 0.1]), rng.uniform(-0.5, 0.5, (3, 7))
    bulk, live = tmp_path / "bulk.rrd", tmp_path / "live.rrd"
    rec = open_stream("teleop-test", "bulk", save_path=bulk)
    visual.send_poses(rec, t_s, Q)
    close_stream(rec)
    rec = open_stream("teleop-test", "live", save_path=live)
    for t, q in zip(t_s, Q, strict=True):
        set_timelines(rec, t)
        visual.log_pose(rec, q)
    close_stream(rec)
    for component in ("Transform3D:translation", "Transform3D:mat3x3"):
        tb, vb = component_series(bulk, paths.geometry(RIGHT_HAND), component)
        tl, vl = component_series(live, paths.geometry(RIGHT_HAND), component)
        assert np.array_equal(tb, tl) and np.array_equal(vb, vl)


def test_live_timelines_match_bulk(tmp_path):
    """set_timelines + rec.log stores the times send_series stores, on both timelines."""
    rng = np.random.default_rng(3)
    t_s = np.cumsum(rng.uniform(1e-4, 3e-3, 120))  # off any ns grid: rounding must agree
    wall_s = 1.7e9 + t_s
    values = rng.normal(size=120)
    bulk, live = tmp_path / "bulk.rrd", tmp_path / "live.rrd"
    rec = open_stream("teleop-test", "bulk", save_path=bulk)
    send_series(rec, t_s, {paths.DELAY_ESTIMATE: values}, wall_time_s=wall_s)
    close_stream(rec)
    rec = open_stream("teleop-test", "live", save_path=live)
    for k in range(len(t_s)):
        set_timelines(rec, t_s[k], wall_s[k])
        rec.log(paths.DELAY_ESTIMATE, rr.Scalars(values[k]))
    close_stream(rec)
    for timeline in (paths.SIM_TIME, paths.WALL_TIME):
        tb, vb = component_series(bulk, paths.DELAY_ESTIMATE, "Scalars:scalars", timeline)
        tl, vl = component_series(live, paths.DELAY_ESTIMATE, "Scalars:scalars", timeline)
        assert np.array_equal(tl, tb), timeline
        assert np.array_equal(vl, vb) and np.array_equal(vb[:, 0], values)
    assert np.array_equal(stored_ns(live, paths.DELAY_ESTIMATE), np.round(t_s * 1e9))


def test_two_recordings_coexist(tmp_path):
    a = open_stream("teleop-test", "rec-a", save_path=tmp_path / "a.rrd")
    b = open_stream("teleop-test", "rec-b", save_path=tmp_path / "b.rrd")
    for k in range(5):
        set_timelines(a, k * 0.1)
        set_timelines(b, k * 0.1)
        a.log(paths.DELAY_ESTIMATE, rr.Scalars(float(k)))
        b.log(paths.DELAY_TRUE, rr.Scalars(-float(k)))
    close_stream(a)
    close_stream(b)
    assert paths.DELAY_TRUE not in entity_paths(tmp_path / "a.rrd")
    assert paths.DELAY_ESTIMATE not in entity_paths(tmp_path / "b.rrd")
    _, v = scalar_series(tmp_path / "b.rrd", paths.DELAY_TRUE)
    assert np.array_equal(v, -np.arange(5.0))


def test_spawn_without_display_fails_fast():
    start = time.monotonic()
    with pytest.raises(TeleopError, match="DISPLAY"):
        open_stream("teleop-test", "spawn", spawn=True, env={})
    assert time.monotonic() - start < 1.0  # [s], instead of the SDK's 11 s hang


def test_open_stream_needs_a_sink():
    with pytest.raises(ConfigError):
        open_stream("teleop-test", "nothing")


@pytest.mark.parametrize("rate_hz", [0.0, -1.0, float("nan")])
def test_decimate_rejects_bad_rates(rate_hz):
    with pytest.raises(ConfigError):
        decimate(np.arange(10) * DT_S, rate_hz)


def test_decimate_picks_every_period():
    t = np.arange(1000) * DT_S
    assert np.array_equal(decimate(t, 20.0), np.arange(0, 1000, 50))
