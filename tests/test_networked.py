"""The networked testbed, end to end: real processes over real Zenoh on loopback.

(a) lockstep demos reproduce the in-process experiment bit for bit; (b) a realtime demo
converges and tracks, and its recording reads back; (c) a runtime delay ramp set with
``teleop link set`` is followed by D̂, and a step larger than max_gap sends the plant to HOLD,
which a re-arm leaves; (g) a jittery state path in realtime leaves D̂ on the loop's delay.
(Killing and restarting the operator, the link and the plant:
``test_fault_processes.py``.) Each test takes a block of free ports
(``tests/ports.py``).
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from ports import free_block
from procs import Procs, wait_until
from testbed import TRIO_PORTS, Watcher, ep, start_trio

from teleop.messages import (
    Keys,
)
from teleop.trace import RunTrace
from teleop.transport.placement import parse_cpus
from teleop.transport.zenoh_io import ZenohConfig, open_session

pytestmark = [pytest.mark.integration, pytest.mark.slow]
KEYS = Keys()
DEMO_PORTS = 4  # teleop demo --base-port B listens on B..B+3
WAIT_S = 60.0  # generous deadline for events on a loaded machine; waits end as soon as they occur


def demo(tmp_path, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "teleop.cli", "demo", *args, "--out", str(tmp_path),
         "--base-port", str(free_block(DEMO_PORTS))],
        capture_output=True, text=True, timeout=300, stdin=subprocess.DEVNULL,
    )  # fmt: skip


#: Impairments on both paths at once (the acceptance case of "one loop for every clock"): a
#: ramp with jitter and loss on the command path, a measurement delay on the state path.
BOTH_PATHS = (
    "--duration", "4", "--initial-estimate", "0.3",
    "--link-set", "ramp_to_s=0.6", "--link-set", "ramp_duration_s=2",
    "--link-set", "jitter=uniform", "--link-set", "jitter_half_width_s=0.01",
    "--link-set", "loss=bernoulli", "--link-set", "loss_p=0.03",
    "--state-link-set", "delay_s=0.05",
)  # fmt: skip


def experiment(tmp_path, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "teleop.cli", "experiment", *args, "--out", str(tmp_path),
         "--no-recording", "--no-figures"],
        capture_output=True, text=True, timeout=300, stdin=subprocess.DEVNULL,
    )  # fmt: skip


def assert_same_trace(a: RunTrace, b: RunTrace) -> None:
    """Every column but the compute time identical, bit for bit (NaN where NaN)."""
    assert len(a) == len(b) > 0
    for field in ("t_s", "q", "qd", "q_ref", "tau_cmd", "tau_applied", "delay_estimate_s",
                  "delay_true_s"):  # fmt: skip
        np.testing.assert_array_equal(getattr(a, field), getattr(b, field), err_msg=field)


def test_a_lockstep_demo_writes_the_time_series_of_teleop_experiment(tmp_path):
    """Both paths impaired at once; the paper presets' runs are pinned in tests/test_paper.py."""
    name, args = "custom", BOTH_PATHS
    exp = experiment(tmp_path / "exp", *args)
    assert exp.returncode == 0, exp.stderr
    out = demo(tmp_path / "demo", *args, "--clock", "lockstep", "--no-figures", "--name", "run")
    assert out.returncode == 0, out.stderr + out.stdout
    got = RunTrace.read_csv(tmp_path / "demo" / "run" / "timeseries.csv")
    want = RunTrace.read_csv(tmp_path / "exp" / name / "timeseries.csv")
    assert_same_trace(got, want)
    metrics = json.loads((tmp_path / "demo" / "run" / "metrics.json").read_text())
    plant, cmd = metrics["plant"], metrics["link"]["channels"]["command"]
    assert plant["received"] == cmd["delivered"] + metrics["link"]["channels"]["command"].get(
        "duplicated", 0
    )
    assert cmd["dropped"] > 0  # the loss really happened, in both runs alike
    assert got.delay_true_s[-1] == pytest.approx(0.6 + 0.05)  # ramp end + state delay


def test_b_realtime_demo_converges_tracks_and_records(tmp_path):
    from teleop.demo.plan import RT_PRIORITIES
    from teleop.recording.readback import entity_paths, has_blueprint, scalar_series
    from teleop.transport.placement import priority_unavailable

    # Beside the suite's other workers on the same 2 cores, an ordinary-priority plant falls
    # behind its physics and its gate holds the arm (fresh-clone runs: 15-22 % of the run, D̂
    # then 58 ms off once). So the plant and the link run at real-time priority where this user
    # may (they sleep between messages: the other workers lose little), and the control loop is
    # not isolated (a busy-waiting CPU would starve the other workers; isolation has its own
    # test, tests/test_placement.py). --allow-hold: the gate may still hold a little, which is
    # the gate doing its job; the verdict is convergence and tracking, with holds bounded.
    may = priority_unavailable(max(RT_PRIORITIES.values())) is None
    out = demo(tmp_path, "paper-under", "--no-figures", "--isolate", "off", "--allow-hold",
               "--priority", "on" if may else "off")  # fmt: skip
    assert out.returncode == 0, out.stderr + out.stdout
    run_dir = tmp_path / "paper-under-realtime"
    m = json.loads((run_dir / "metrics.json").read_text())
    assert m["rt_priority"] == (dict(RT_PRIORITIES) if may else None)
    assert m["control_cpu"] is None
    # no state impairment: the states go straight from the plant to the operator
    assert m["operator"]["states"] == m["link"]["states"] == "direct"
    assert m["link"]["channels"]["state"]["submitted"] == 0
    assert m["hold_share"] <= 0.3, m["hold_share"]
    d_eff = m["delay_realized_mean_s"]
    assert d_eff is not None and abs(d_eff - 0.9) < 0.005
    assert m["delay_true_s"] == 0.9  # the link's base delay, joined by seq
    # D̂ estimates the loop's whole delay: the link's plus what the processes add (state age,
    # compute, wake-ups), a few ms when idle, up to ~16 ms seen with the other test worker busy
    # on the same 2 cores. The verdict is convergence onto that delay, not its idle-machine size
    # (a benchmark's business).
    assert -0.002 <= m["delay_final_s"] - d_eff <= 0.05
    assert m["rms_error_last3s_rad"] <= 0.02
    assert not m["diverged"]
    assert m["plant"]["invalid"] == 0 and m["plant"]["stale"] == 0
    # each missed deadline is told on or off the CPU; each CPU's steal is measured (Linux)
    op = m["operator"]
    assert 0 <= op["deadline_misses_off_cpu"] <= op["deadline_misses"]
    assert 0 < op["cpu_time_p50_ms"] <= op["compute_time_p50_ms"] * 1.05
    online = Path("/sys/devices/system/cpu/online").read_text().strip()
    assert set(m["steal_share"]) == {str(n) for n in parse_cpus(online)}
    assert all(0 <= v < 1 for v in m["steal_share"].values())
    rrd = run_dir / "recording.rrd"
    paths = set(entity_paths(rrd))
    for entity in ("/joints/right_s0/q", "/joints/right_s0/q_ref", "/delay/estimate",
                   "/delay/true", "/torque/commanded/right_w2", "/torque/applied/right_e1",
                   "/link/realized_delay_s"):  # fmt: skip
        assert entity in paths, entity
    assert any(p.startswith("/world/baxter/") for p in paths)
    assert has_blueprint(rrd)
    _, d_hat = scalar_series(rrd, "/delay/estimate")
    assert abs(float(np.ravel(d_hat)[-1]) - m["delay_final_s"]) < 0.02


def test_g_a_jittery_state_path_in_realtime_does_not_run_the_estimate_away(tmp_path):
    """Realtime, each measurement delayed by max(0, N(0, 40 ms)): the states are taken at their
    measurement instants (the plant's stamps), and while none comes the loop coasts on the one
    it holds, so the commands keep their rate, D̂ stays on the loop's delay and the arm tracks.
    (Before both, this run diverged: max error 2.0-3.4 rad.)"""
    from teleop.demo.plan import RT_PRIORITIES
    from teleop.transport.placement import priority_unavailable

    may = priority_unavailable(max(RT_PRIORITIES.values())) is None  # as test_b, for the load
    out = demo(tmp_path, "paper-under", "--no-figures", "--isolate", "off", "--allow-hold",
               "--priority", "on" if may else "off", "--state-link-set", "jitter=normal",
               "--state-link-set", "jitter_std_s=0.04")  # fmt: skip
    assert out.returncode == 0, out.stderr + out.stdout
    m = json.loads((tmp_path / "paper-under-realtime" / "metrics.json").read_text())
    assert not m["diverged"] and not m["delay_at_bound"]
    assert m["hold_share"] <= 0.3, m["hold_share"]
    assert m["rms_error_last3s_rad"] <= 0.05
    assert m["operator"]["coast_ticks"] > 0
    assert m["operator"]["states"] == m["link"]["states"] == "link"  # the link impairs them
    # the link's 0.9 s plus what the processes add (see test_b)
    assert -0.002 <= m["delay_final_s"] - m["delay_realized_mean_s"] <= 0.05


def test_c_runtime_ramp_is_followed_and_a_large_step_sends_the_plant_to_hold():
    port = free_block(TRIO_PORTS)
    with Procs() as procs, open_session(ZenohConfig(listen=(ep(port + 9),))) as session:
        watcher = Watcher(session)
        start_trio(procs, port, 0.4, ["--delay", "0.4", "--initial-estimate", "0.4",
                                      "--repeat", "3"])  # fmt: skip
        wait_until(lambda: len(watcher.telemetry) > 300, WAIT_S, what="3 s of operator ticks")
        link_set = [sys.executable, "-m", "teleop.cli", "link", "set", "ramp_to_s=0.7",
                    "ramp_duration_s=3", "--connect", ep(port + 1)]  # fmt: skip
        out = subprocess.run(link_set, capture_output=True, text=True, timeout=30)
        assert out.returncode == 0, out.stderr
        ramp_end_wall = time.time() + 3.0

        def on_new_delay(d: float) -> bool:
            # at most 0.02 s under it, and over it by at most what the loop adds to the link's
            # delay, as in test_b: a few ms idle, but under the suite's load up to 27 ms and once
            # 51 ms seen (a loaded run's states were up to 81 ms old at p99); 0.08 s still tells
            # the new delay (0.7 s) from the old (0.4 s) and from an overshoot
            return -0.02 <= d - 0.7 <= 0.08

        # After the ramp, D̂ settles on the new delay: how soon depends on the motion's phase
        # (at rest the replay carries no gradient) and on the load, so the wait is for the event
        # (generous); once on it, D̂ must stay there for a second.
        wait_until(lambda: time.time() > ramp_end_wall + 1.0, 10, what="ramp end + 1 s")
        wait_until(lambda: on_new_delay(watcher.telemetry[-1].delay_estimate_s), 10.0,
                   what="D̂ on the new delay")  # fmt: skip
        t_check = time.time()
        time.sleep(1.0)
        after = [m.delay_estimate_s for m in watcher.telemetry if m.wall_s >= t_check]
        assert after and all(map(on_new_delay, after)), (min(after), max(after))
        print(f"D̂ on the new delay {t_check - ramp_end_wall:.2f} s after the ramp's end")
        during = [m.delay_estimate_s for m in watcher.telemetry
                  if ramp_end_wall - 3.0 < m.wall_s < ramp_end_wall]  # fmt: skip
        assert max(during) - min(during) > 0.15  # it really followed the ramp, not a jump

        # A sudden step up of 0.5 s > max_gap = 0.2 s: no command arrives for 0.5 s -> HOLD.
        step = [sys.executable, "-m", "teleop.cli", "link", "set", "delay_s=1.2",
                "--connect", ep(port + 1)]  # fmt: skip
        assert subprocess.run(step, capture_output=True, timeout=30).returncode == 0
        status = wait_until(lambda: (st := watcher.plant("status")).mode == "HOLD" and st,
                            WAIT_S, what="HOLD")  # fmt: skip
        assert "watchdog" in status.hold_reason
        time.sleep(1.5)  # the delayed commands arrive again: late packets never leave HOLD
        held = watcher.plant("status")
        assert held.mode == "HOLD" and held.held > 0
        assert watcher.plant("rearm").mode in ("INIT", "ACTIVE")
        wait_until(lambda: watcher.plant("status").mode == "ACTIVE", WAIT_S, what="ACTIVE again")
        st = watcher.plant("status")
        assert st.received == st.applied + st.stale + st.out_of_order + st.invalid + st.held


def test_f_reordering_link_never_makes_the_plant_apply_out_of_order():
    """Jitter larger than the command period with reordering on: the plant drops the late ones."""
    port = free_block(TRIO_PORTS)
    with Procs() as procs, open_session(ZenohConfig(listen=(ep(port + 9),))) as session:
        watcher = Watcher(session)
        procs.start("plant", "--listen", ep(port), "--max-gap", "0.5", "--connect",
                    ep(port + 9), name="plant")  # fmt: skip
        procs.start("link", "--listen", ep(port + 1), "--connect", ep(port), "--set",
                    "delay_s=0.2", "--set", "jitter=normal", "--set", "jitter_std_s=0.02",
                    "--set", "reorder=true", "--seed", "7", name="link")  # fmt: skip
        procs.start("operator", "--delay", "0.2", "--initial-estimate", "0.2",
                    "--controller", "fixed", "--listen", ep(port + 2), "--connect", ep(port),
                    "--connect", ep(port + 1),
                    "--connect", ep(port + 9), name="operator")  # fmt: skip
        wait_until(lambda: len(watcher.telemetry) > 300, WAIT_S, what="3 s of operator ticks")
        st = watcher.plant("status")
        assert st.out_of_order > 10  # reordering really happened, and was rejected
        assert st.received == st.applied + st.stale + st.out_of_order + st.invalid + st.held
        seqs = [s.last_cmd_seq for s in watcher.states if s.last_cmd_seq >= 0]
        assert seqs and bool(np.all(np.diff(seqs) >= 0))  # never applied backwards


def _processes_mentioning(text: str) -> list[int]:
    from pathlib import Path

    pids = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                if text in (d / "cmdline").read_bytes().replace(b"\0", b" ").decode(
                    errors="replace"
                ):
                    pids.append(int(d.name))
            except OSError:
                continue
    return pids


@pytest.mark.parametrize("sig", ["SIGINT", "SIGTERM"])
def test_demo_interrupted_stops_every_process(tmp_path, sig):
    import signal

    port = free_block(DEMO_PORTS)
    with Procs() as procs:
        # --isolate off (and so no real-time priority): see test_b
        d = procs.start("demo", "--out", str(tmp_path), "--base-port", str(port),
                        "--isolate", "off", name="demo")  # fmt: skip
        marker = f"127.0.0.1:{port + 3}"  # the operator's endpoint: every child mentions it...
        wait_until(lambda: _processes_mentioning(f"--listen tcp/{marker}"), WAIT_S,
                   what="the operator to start")  # fmt: skip
        time.sleep(1.0)
        assert procs.stop(d, timeout_s=30, sig=getattr(signal, sig)) == 130
    # ... or its own: no child survives the demo
    assert _processes_mentioning(f"tcp/127.0.0.1:{port}") == []
