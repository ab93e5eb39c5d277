"""The in-process closed loop: controller → link (exact delay) → plant, in simulated time.

Deterministic: no wall clock enters the simulated signals (only the per-tick compute time, which
is reported separately). The plant, the controller and the delay line are the components the
networked testbed wires over Zenoh; only the transport and the clock differ there.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from teleop.control.controller import DelayAdaptiveController
from teleop.experiment.reference import run_duration_s, tick_count
from teleop.experiment.scenario import Scenario
from teleop.experiment.trace import RunTrace
from teleop.link.model import LinkModel
from teleop.link.ticks import release_for_tick
from teleop.messages import TorqueCommand, encode
from teleop.robot.arm import NQ, ArmModel
from teleop.sim.core import Arrival, PlantCore
from teleop.trajectory import JointTrajectory

Progress = Callable[[float], None]


@dataclass(frozen=True)
class RunResult:
    """A finished run.

    Attributes:
        scenario: What was run.
        trajectory: The reference that was tracked (with its lead-in).
        trace: Per-tick samples.
        wall_time_s: Wall-clock time the run took, in [s].
    """

    scenario: Scenario
    trajectory: JointTrajectory
    trace: RunTrace
    wall_time_s: float


def run(
    arm: ArmModel,
    scenario: Scenario,
    trajectory: JointTrajectory,
    progress: Progress | None = None,
) -> RunResult:
    """Run one scenario to its end.

    Args:
        arm: The arm model (shared by plant and controller: the model is exact).
        scenario: The settings.
        trajectory: The reference motion (see :func:`teleop.experiment.reference.reference_for`);
            its lead-in is set to D̂0 here (§VII).
        progress: Called with the completed fraction in [0, 1] now and then.

    Returns:
        The trace and the timing.
    """
    ctrl_cfg = scenario.controller
    traj = trajectory.with_lead_in(ctrl_cfg.initial_estimate_s)
    n_ticks = tick_count(run_duration_s(scenario, traj), ctrl_cfg.rate_hz)

    q0 = traj.derivative(0.0, 0)
    plant = PlantCore(arm, q0, scenario.plant, scenario.gate)
    controller = DelayAdaptiveController(arm, traj, ctrl_cfg, plant.hold_torque())
    link = LinkModel(scenario.link_config(), seed=0)

    rows = {k: np.full((n_ticks, NQ), np.nan) for k in ("q", "qd", "q_ref", "cmd", "app")}
    d_hat = np.full(n_ticks, np.nan)
    d_true = np.full(n_ticks, np.nan)
    compute = np.zeros(n_ticks)
    t_grid = np.arange(n_ticks + 1) / ctrl_cfg.rate_hz  # t_k = k / rate, as the plant server

    start = time.perf_counter()
    for k in range(n_ticks):
        t = float(t_grid[k])
        x = plant.x
        c0 = time.perf_counter()
        out = controller.step(t, x)
        compute[k] = time.perf_counter() - c0
        cmd = TorqueCommand(seq=k, t_s=t, wall_s=0.0, tau=out.tau_sent, state_seq=k)
        link.submit(encode(cmd), t, k)
        rows["q"][k], rows["qd"][k] = x[:NQ], x[NQ:]
        rows["q_ref"][k] = traj.derivative(t, 0)
        rows["cmd"][k] = out.tau_cmd
        rows["app"][k] = plant.tau_applied
        d_hat[k], d_true[k] = out.delay_estimate_s, link.config.profile.delay_at(t)
        if not np.all(np.isfinite(x)):
            break
        t_next = float(t_grid[k + 1])
        arrivals = [
            Arrival(d.release_s, d.payload, d.release_s) for d in release_for_tick(link, t_next)
        ]
        plant.run_until(t_next, arrivals)
        if progress is not None and k % 50 == 0:
            progress(k / n_ticks)
    wall = time.perf_counter() - start
    if progress is not None:
        progress(1.0)
    trace = RunTrace(
        t_s=t_grid[:n_ticks],
        q=rows["q"],
        qd=rows["qd"],
        q_ref=rows["q_ref"],
        tau_cmd=rows["cmd"],
        tau_applied=rows["app"],
        delay_estimate_s=d_hat,
        delay_true_s=d_true,
        compute_time_s=compute,
    )
    return RunResult(scenario, traj, trace, wall)
