"""The fault matrix, part 2: processes stalled, killed and restarted, over real Zenoh in realtime.

Plant, link and operator run as processes (``tests/testbed.py``), a watcher session beside
them records every JointState the plant publishes (200 Hz here, so that peaks are seen) and
the operator's telemetry. Faults, in two runs:

* the operator stalled (SIGSTOP for 1 s), then killed (SIGTERM) and restarted: the plant
  latches HOLD within ``max_gap`` of the last command and holds near the latched pose (within
  0.05 rad) while the new operator's commands are held;
* the link killed (SIGTERM) and restarted, then the plant killed (SIGKILL, a crash) and
  restarted.

After each fault the plant holds (its watchdog) until ``teleop plant rearm``, or a restarted
plant starts in INIT; the operator re-enters from the arm's pose. For every re-entry: no
applied torque beyond 1.2 × the largest |τ| of the nominal run (the same scenario without
faults, run in process), no joint faster than its URDF limit. For every process that wrote a
report, every command accounted for: operator sent = link received (+ the few sent while no
link ran), link received = forwarded + dropped + queued at its stop, plant received = the sum
of its fates; and no applied torque ever beyond the effort limits. The lockstep impairment
matrix is ``test_fault_matrix.py``.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from ports import free_block
from procs import Procs, wait_until
from testbed import TRIO_PORTS, Watcher, ep

from teleop.experiment.flags import scenario_from_argv
from teleop.experiment.in_process import run
from teleop.experiment.reference import reference_for
from teleop.transport.zenoh_io import ZenohConfig, open_session

pytestmark = [pytest.mark.integration, pytest.mark.slow]
WAIT_S = 60.0  # generous deadline for events on a loaded machine; waits end when they occur
DELAY = 0.3
SCENARIO = ["--delay", str(DELAY), "--initial-estimate", str(DELAY)]
FATES = ("applied", "stale", "out_of_order", "invalid", "held", "future")
#: The plant's state rate: twice the command rate, so that every command's torque is seen,
#: without loading the 2 cores with states the operator skips.
STATE_RATE_HZ = 200
PEAKS: dict[str, tuple[float, float]] = {}  # fault -> (max |tau| / bound, max |qd_i| / v_i)


@pytest.fixture(scope="module")
def nominal_tau(arm) -> float:
    """The largest |τ| applied in the nominal run: the scenario without faults, in process."""
    s = scenario_from_argv(SCENARIO)
    return float(np.max(np.abs(run(arm, s, reference_for(s)).trace.tau_applied)))


class Rig:
    """The processes of one run and the watcher, with the steps the faults are made of."""

    def __init__(self, procs: Procs, port: int, watcher: Watcher, tmp, states: str = "link"):
        self.procs, self.port, self.w, self.tmp = procs, port, watcher, tmp
        self.n = {"plant": 0, "link": 0, "operator": 0}
        self.states = ("--states", states)  # the link's and the operator's

    def _name(self, role: str) -> str:
        self.n[role] += 1
        return f"{role}{self.n[role]}"

    def report(self, name: str) -> dict:
        return json.loads((self.tmp / f"{name}.json").read_text())

    def plant(self, listen: int, connect: tuple[int, ...]):
        name = self._name("plant")
        return self.procs.start(
            "plant", "--rate", str(STATE_RATE_HZ), "--max-gap", "0.2",
            "--report", str(self.tmp / f"{name}.json"), "--listen", ep(self.port + listen),
            *self._connect(connect), name=name,
        )  # fmt: skip

    def link(self, listen: int, connect: tuple[int, ...]):
        name = self._name("link")
        return self.procs.start(
            "link", *self.states, "--set", f"delay_s={DELAY}",
            "--report", str(self.tmp / f"{name}.json"),
            "--listen", ep(self.port + listen), *self._connect(connect), name=name,
        )  # fmt: skip

    def operator(self, listen: int, connect: tuple[int, ...]):
        name = self._name("operator")
        return self.procs.start(
            "operator", *self.states, *SCENARIO, "--repeat", "5",
            "--stats", str(self.tmp / f"{name}.json"),
            "--listen", ep(self.port + listen), *self._connect(connect), name=name,
        )  # fmt: skip

    def _connect(self, ports: tuple[int, ...]) -> list[str]:
        return [w for p in (*ports, 9) for w in ("--connect", ep(self.port + p))]

    def start(self) -> tuple:
        """Plant, link and operator in a full mesh, then 2 s of the operator's run."""
        started = self.plant(0, ()), self.link(1, (0,)), self.operator(2, (0, 1))
        self.running_for(2.0)
        return started

    def running_for(self, seconds: float) -> None:
        """Wait until the operator has ticked ``seconds`` more of its time."""
        t0 = self.w.telemetry[-1].t_s if self.w.telemetry else 0.0
        wait_until(lambda: self.w.telemetry and self.w.telemetry[-1].t_s >= t0 + seconds,
                   WAIT_S, what=f"{seconds} s more of operator ticks")  # fmt: skip

    def held(self) -> None:
        wait_until(lambda: self.w.plant("status").mode == "HOLD", WAIT_S, what="HOLD")

    def rearm(self, plant_port: int) -> None:
        cmd = [sys.executable, "-m", "teleop.cli", "plant", "rearm", "--connect",
               ep(self.port + plant_port)]  # fmt: skip
        out = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
        assert out.returncode == 0, out.stderr
        assert json.loads(out.stdout)["mode"] in ("INIT", "ACTIVE")

    def reentry_peaks(self, fault: str, since: int, arm, nominal_tau: float) -> None:
        """After a re-arm (or restart): ACTIVE again, then 3 s of states within the bounds,
        from the first state the plant no longer holds in (the HOLD before the re-arm, its
        brake on an arm the stale command sped up, is not the re-entry's doing)."""
        wait_until(lambda: any(s.mode == "ACTIVE" for s in self.w.states[since:]), WAIT_S,
                   what="ACTIVE after the re-arm")  # fmt: skip
        self.running_for(3.0)
        states = self.w.states[since:]
        after = states[next(i for i, s in enumerate(states) if s.mode != "HOLD") :]
        i = max(range(len(after)), key=lambda j: float(np.max(np.abs(after[j].tau_applied))))
        peak = after[i]
        tau = float(np.max(np.abs(peak.tau_applied)))
        speed = max(float(np.max(np.abs(s.qd) / arm.velocity_limit_rad_s)) for s in after)
        PEAKS[fault] = (tau / (1.2 * nominal_tau), speed)
        print(f"{fault}: max |tau| {tau:.1f} N·m (bound {1.2 * nominal_tau:.1f}), "
              f"max |qd_i|/v_i {speed:.3f}")  # fmt: skip
        where = f"state seq {peak.seq} at {peak.t_s:.3f} s, mode {peak.mode}, of {after[0].seq}.."
        if tau > 1.2 * nominal_tau or speed > 1.0:  # the states up to the peak, to see why
            print("  plant:", self.w.plant("status"))  # its hold reason, its counters
            for s in after[max(0, i - 60) : i + 5]:
                print(f"  seq {s.seq} t {s.t_s:.3f} {s.mode} cmd {s.last_cmd_seq} "
                      f"|tau| {np.max(np.abs(s.tau_applied)):.1f} "
                      f"|qd|/v {np.max(np.abs(s.qd) / arm.velocity_limit_rad_s):.3f}")  # fmt: skip
        assert tau <= 1.2 * nominal_tau, (fault, tau, nominal_tau, where, peak.tau_applied)
        assert speed <= 1.0, (fault, speed)


def check_plant(report: dict, arm, watcher: Watcher) -> None:
    assert report["received"] == sum(report[f] for f in FATES), report
    assert all(np.all(np.abs(s.tau_applied) <= arm.effort_limit_Nm + 1e-9) for s in watcher.states)


def check_link(report: dict) -> dict:
    c = report["channels"]["command"]
    assert c["submitted"] == c["delivered"] + c["dropped"] + c["queued"], c
    mc = c["model_counters"]
    assert mc["duplicated"] == mc["duplicates_delivered"] + mc["queued_duplicates"]
    return c


def test_operator_stalled_then_killed_and_restarted(tmp_path, arm, nominal_tau):
    port = free_block(TRIO_PORTS)
    with Procs() as procs, open_session(ZenohConfig(listen=(ep(port + 9),))) as session:
        w = Watcher(session)
        bed = Rig(procs, port, w, tmp_path)
        plant, link, op1 = bed.start()

        op1.popen.send_signal(signal.SIGSTOP)  # a 1-s stall: the plant's watchdog holds
        time.sleep(1.0)
        op1.popen.send_signal(signal.SIGCONT)
        bed.held()
        since = len(w.states)
        bed.rearm(0)
        bed.reentry_peaks("operator stalled 1 s", since, arm, nominal_tau)

        seen = len(w.states)
        procs.stop(op1, sig=signal.SIGTERM)  # killed: its stats are written on SIGTERM
        hold = wait_until(lambda: next((s for s in w.states[seen:] if s.mode == "HOLD"), None),
                          WAIT_S, what="HOLD")  # fmt: skip
        before = [s for s in w.states if s.seq < hold.seq]
        first_with_last = next(s for s in before if s.last_cmd_seq == before[-1].last_cmd_seq)
        # the watchdog latches within max_gap of the last command: seen between the first state
        # that shows it and the first HOLD state, so up to two state periods and a physics
        # step more (a fresh-clone run saw 0.209 s at 200 Hz)
        assert hold.t_s - first_with_last.t_s <= 0.2 + 2 / STATE_RATE_HZ + 1e-3
        op2 = bed.operator(3, (0, 1))
        wait_until(lambda: (tmp_path / "operator1.json").exists(), WAIT_S, what="its stats")
        n_tel = len(w.telemetry)
        wait_until(lambda: len(w.telemetry) > n_tel + 20, WAIT_S, what="the new operator")
        held = [s for s in w.states if s.seq >= hold.seq]
        assert all(s.mode == "HOLD" for s in held)  # the new operator's commands are held
        deviation = max(float(np.max(np.abs(s.q - hold.q))) for s in held)
        assert deviation <= 0.05 - 0.003, deviation  # HOLD stays near the latched pose
        since = len(w.states)
        bed.rearm(0)
        bed.reentry_peaks("operator killed, restarted", since, arm, nominal_tau)

        procs.stop(op2)
        procs.stop(link)
        procs.stop(plant)
    sent = sum(bed.report(f"operator{i}")["ticks"] for i in (1, 2))
    c = check_link(bed.report("link1"))
    assert c["submitted"] == sent  # the link ran throughout: it received every command
    p = bed.report("plant1")
    check_plant(p, arm, w)
    assert p["received"] == c["delivered"] + c["model_counters"]["duplicates_delivered"]


def test_link_then_plant_killed_and_restarted(tmp_path, arm, nominal_tau):
    port = free_block(TRIO_PORTS)
    with Procs() as procs, open_session(ZenohConfig(listen=(ep(port + 9),))) as session:
        w = Watcher(session)
        bed = Rig(procs, port, w, tmp_path)
        plant1, link1, op = bed.start()

        procs.stop(link1, sig=signal.SIGTERM)  # no commands reach the plant: it holds
        bed.held()
        link2 = bed.link(4, (0, 2))
        since = len(w.states)
        bed.running_for(0.3)  # states flow again (the operator sees HOLD, sends nothing)
        bed.rearm(0)
        bed.reentry_peaks("link killed, restarted", since, arm, nominal_tau)

        procs.kill(plant1)  # a crash: its counters die with it
        since = len(w.states)
        bed.plant(5, (2, 4))  # a new plant, INIT at its initial pose: no re-arm needed
        bed.reentry_peaks("plant crashed, restarted", since, arm, nominal_tau)

        procs.stop(op)
        procs.stop(link2)
        procs.stop(procs.sup.children["plant2"])
    report = bed.report("operator1")
    sent = report["ticks"]
    links = [check_link(bed.report(f"link{i}")) for i in (1, 2)]
    lost = sent - sum(c["submitted"] for c in links)
    # only the commands sent while the first link was stopping, or while no link ran: the
    # operator coasts on the state it holds for up to COAST_LIMIT_PERIODS (no new state)
    assert 0 <= lost <= 3 + report["coast_ticks"], (lost, report["coast_ticks"])
    check_plant(bed.report("plant2"), arm, w)


def test_link_killed_and_restarted_under_direct_states(tmp_path, arm, nominal_tau):
    """The states straight from the plant (``--states direct``): they keep coming while the
    link is away, and the operator, which sees the link's token go, stops sending at once
    (not only once the plant holds); with the new link it runs again after the re-arm. Every
    command is accounted for: the link withdraws its token, and takes commands for
    STOP_GRACE_S more before it stops."""
    port = free_block(TRIO_PORTS)
    with Procs() as procs, open_session(ZenohConfig(listen=(ep(port + 9),))) as session:
        w = Watcher(session)
        bed = Rig(procs, port, w, tmp_path, states="direct")
        _, link1, op = bed.start()
        procs.stop(link1, sig=signal.SIGTERM)
        bed.held()
        link2 = bed.link(4, (0, 2))
        since = len(w.states)
        bed.running_for(0.3)
        bed.rearm(0)
        bed.reentry_peaks("link killed, restarted (states direct)", since, arm, nominal_tau)
        procs.stop(op)
        procs.stop(link2)
        procs.stop(procs.sup.children["plant1"])
    report = bed.report("operator1")
    assert report["states"] == "direct" and report["link_losses"] == 1
    assert report["link_wait_states"] > 0  # states came while no link ran
    links = [check_link(bed.report(f"link{i}")) for i in (1, 2)]
    for i in (1, 2):
        assert bed.report(f"link{i}")["channels"]["state"]["submitted"] == 0
    lost = report["ticks"] - sum(c["submitted"] for c in links)
    print(f"direct states: {lost} commands lost, {report['link_wait_states']} states waited")
    assert lost == 0, (lost, report["coast_ticks"])  # the link took what came after its token
    check_plant(bed.report("plant1"), arm, w)
