"""The operator's loop: one controller step per received state, a command and telemetry out.

The transport and the clock are injected (:class:`Transport`), so the same loop runs over Zenoh
(``teleop operator``) and over anything else a test provides. Per state:

1. decode it (a bad payload is counted and skipped: the operator never sends a command computed
   from an invalid state); in realtime only the newest of the queued states is used, and the
   superseded ones are counted as ``skipped_states``;
2. t = the state's ``t_s`` (lockstep) or the operator clock (realtime, t = 0 at the first state);
3. one :class:`~teleop.control.controller.DelayAdaptiveController` step, whose saturated
   output is published as a TorqueCommand, then a ControllerTelemetry;
4. the tick is recorded for the run's ``timeseries.csv``.

A tick misses its deadline when its compute time exceeds the command period.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from teleop.clock import Clock, WallClock, wall_time_s
from teleop.control.controller import DelayAdaptiveController, gravity_hold
from teleop.errors import DecodeError, TeleopError
from teleop.experiment.reference import run_duration_s, tick_count
from teleop.experiment.trace import RunTrace
from teleop.messages import ControllerTelemetry, JointState, TorqueCommand, decode, encode
from teleop.robot.arm import NQ, ArmModel
from teleop.trajectory import JointTrajectory
from teleop_operator.config import OperatorConfig

START_TOLERANCE_RAD = 0.01


@dataclass
class Transport:
    """What the loop needs from the network.

    Attributes:
        recv_state: Blocks up to ``timeout_s`` for the next state payload; None on timeout.
        poll_state: The next queued state payload without blocking, or None.
        send_command: Publishes a TorqueCommand payload.
        send_telemetry: Publishes a ControllerTelemetry payload.
    """

    recv_state: Callable[[float], bytes | None]
    poll_state: Callable[[], bytes | None]
    send_command: Callable[[bytes], None]
    send_telemetry: Callable[[bytes], None]


@dataclass
class OperatorStats:
    """Counters of one run."""

    ticks: int = 0
    invalid_states: int = 0
    skipped_states: int = 0
    deadline_misses: int = 0
    compute_times_s: list[float] = field(default_factory=list)


class TraceRecorder:
    """Accumulates ticks into a :class:`RunTrace`."""

    def __init__(self) -> None:
        self.rows: dict[str, list] = {
            k: [] for k in ("t", "q", "qd", "q_ref", "cmd", "app", "d_hat", "d_true", "cpu")
        }

    def add(self, t, state: JointState, q_ref, tau_cmd, d_hat, d_true, cpu) -> None:
        r = self.rows
        r["t"].append(t)
        r["q"].append(state.q)
        r["qd"].append(state.qd)
        r["q_ref"].append(q_ref)
        r["cmd"].append(tau_cmd)
        r["app"].append(state.tau_applied)
        r["d_hat"].append(d_hat)
        r["d_true"].append(d_true)
        r["cpu"].append(cpu)

    def trace(self) -> RunTrace:
        r = self.rows

        def mat(key: str) -> np.ndarray:
            return np.array(r[key], dtype=float).reshape(-1, NQ)

        return RunTrace(
            t_s=np.array(r["t"], dtype=float),
            q=mat("q"),
            qd=mat("qd"),
            q_ref=mat("q_ref"),
            tau_cmd=mat("cmd"),
            tau_applied=mat("app"),
            delay_estimate_s=np.array(r["d_hat"], dtype=float),
            delay_true_s=np.array(r["d_true"], dtype=float),
            compute_time_s=np.array(r["cpu"], dtype=float),
        )


def with_go_to_start(
    trajectory: JointTrajectory, q_now: np.ndarray, duration_s: float
) -> JointTrajectory:
    """Prepend a C5 move from ``q_now`` to the trajectory's start, if it is not already there."""
    w0 = trajectory.waypoints_rad[0]
    if np.max(np.abs(q_now - w0)) <= START_TOLERANCE_RAD:
        return trajectory
    waypoints = np.vstack((q_now, trajectory.waypoints_rad))
    durations = np.concatenate(([duration_s], trajectory.durations_s))
    return JointTrajectory(waypoints, durations, trajectory.lead_in_s)


def run_operator(
    arm: ArmModel,
    trajectory: JointTrajectory,
    config: OperatorConfig,
    transport: Transport,
    clock: Clock | None = None,
    recorder: TraceRecorder | None = None,
    stats: OperatorStats | None = None,
) -> OperatorStats:
    """Run until the scenario's duration is reached (or KeyboardInterrupt propagates).

    Raises:
        TeleopError: no state for ``state_timeout_s``.
    """
    scenario = config.scenario
    cfg = scenario.controller
    lockstep = config.clock == "lockstep"
    period = cfg.period_s
    stats = stats or OperatorStats()
    recorder = recorder or TraceRecorder()
    controller: DelayAdaptiveController | None = None
    traj = trajectory
    n_ticks = tick_count(run_duration_s(scenario, trajectory), cfg.rate_hz)
    duration = run_duration_s(scenario, trajectory)
    wall_clock = clock or WallClock()
    origin_s = 0.0  # realtime: the operator clock at the first state is t = 0
    seq = 0
    while not (lockstep and stats.ticks >= n_ticks):
        payload = transport.recv_state(config.state_timeout_s)
        if payload is None:
            raise TeleopError(f"no joint state received for {config.state_timeout_s:g} s")
        if not lockstep:  # realtime: act on the newest state, count the ones it supersedes
            while (newer := transport.poll_state()) is not None:
                stats.skipped_states += 1
                payload = newer
        try:
            state = decode(payload, expected=JointState)
        except DecodeError:
            stats.invalid_states += 1
            continue
        x = np.concatenate((state.q, state.qd))
        if controller is None:
            if not lockstep:
                origin_s = wall_clock.now_s()
                traj = with_go_to_start(trajectory, state.q, config.go_to_start_s)
                duration = run_duration_s(scenario, traj)
            controller = DelayAdaptiveController(arm, traj, cfg, gravity_hold(arm, state.q))
        t = state.t_s if lockstep else wall_clock.now_s() - origin_s
        if not lockstep and t > duration:
            break
        c0 = time.perf_counter()
        out = controller.compute(t, x)
        cpu = time.perf_counter() - c0
        # Lockstep: the command leaves at its tick. Realtime: when it actually leaves, after
        # the compute time, so the input history holds true send times.
        sent_at = t if lockstep else max(wall_clock.now_s() - origin_s, t + 1e-9)
        wall_s = wall_time_s()
        transport.send_command(
            encode(TorqueCommand(seq=seq, t_s=sent_at, wall_s=wall_s, tau=out.tau_sent,
                                 state_seq=state.seq))
        )  # fmt: skip
        controller.commit(sent_at, out.tau_sent)
        if cpu > period:
            stats.deadline_misses += 1
        q_ref = traj.derivative(t, 0)
        transport.send_telemetry(
            encode(
                ControllerTelemetry(
                    seq=seq, t_s=t, wall_s=wall_s, delay_estimate_s=out.delay_estimate_s,
                    prediction_error=out.prediction_error, compute_time_s=cpu,
                    deadline_misses=stats.deadline_misses, q_ref=q_ref,
                    tau_cmd=np.nan_to_num(out.tau_cmd, nan=0.0, posinf=0.0, neginf=0.0),
                    state_seq=state.seq,
                )
            )
        )  # fmt: skip
        recorder.add(t, state, q_ref, out.tau_cmd, out.delay_estimate_s, scenario.delay_s, cpu)
        stats.compute_times_s.append(cpu)
        stats.ticks += 1
        seq += 1
    return stats
