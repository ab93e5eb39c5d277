"""The in-process closed loop: controller → exact transport delay → plant, in simulated time.

Deterministic: no wall clock enters the simulated signals (only the per-tick compute time, which
is reported separately). The plant, the controller and the delay line are the components the
networked testbed wires over Zenoh; only the transport and the clock differ there.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from teleop.control.controller import DelayAdaptiveController, gravity_hold
from teleop.experiment.scenario import Scenario
from teleop.experiment.trace import RunTrace
from teleop.robot.arm import NQ, ArmModel
from teleop.sim.delay_line import TransportDelay
from teleop.sim.plant import PlantDynamics, advance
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
        saturated_ticks: Ticks at which some commanded torque exceeded its limit.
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
        trajectory: The reference motion; its lead-in is set to D̂0 here (§VII).
        progress: Called with the completed fraction in [0, 1] now and then.

    Returns:
        The trace and the timing.
    """
    ctrl_cfg = scenario.controller
    traj = trajectory.with_lead_in(ctrl_cfg.initial_estimate_s)
    duration = scenario.duration_s if scenario.duration_s is not None else traj.duration_s
    n_ticks = int(round(duration * ctrl_cfg.rate_hz)) + 1
    period = ctrl_cfg.period_s

    q0 = traj.derivative(0.0, 0)
    x = np.concatenate((q0, np.zeros(NQ)))
    u0 = gravity_hold(arm, q0)
    controller = DelayAdaptiveController(arm, traj, ctrl_cfg, u0)
    link = TransportDelay(scenario.delay_s)
    plant = PlantDynamics(arm, scenario.plant)
    applied = plant.saturate(u0)

    rows = {k: np.full((n_ticks, NQ), np.nan) for k in ("q", "qd", "q_ref", "cmd", "app")}
    d_hat = np.full(n_ticks, np.nan)
    d_true = np.full(n_ticks, np.nan)
    compute = np.zeros(n_ticks)
    t_grid = np.arange(n_ticks) / ctrl_cfg.rate_hz

    start = time.perf_counter()
    for k in range(n_ticks):
        t = float(t_grid[k])
        c0 = time.perf_counter()
        out = controller.step(t, x)
        compute[k] = time.perf_counter() - c0
        link.send(t, out.tau_sent)
        rows["q"][k], rows["qd"][k] = x[:NQ], x[NQ:]
        rows["q_ref"][k] = traj.derivative(t, 0)
        rows["cmd"][k] = out.tau_cmd
        d_hat[k], d_true[k] = out.delay_estimate_s, link.delay_at(t)
        arrivals = link.arrivals_before(t + period)
        # The torque acting right after t (an arrival exactly at t counts).
        rows["app"][k] = next((u for a, u in reversed(arrivals) if a <= t + 1e-12), applied)
        x, applied = advance(
            plant, x, t, t + period, applied, [(a, plant.saturate(u)) for a, u in arrivals]
        )
        rows["app"][k] = plant.saturate(rows["app"][k])
        if not np.all(np.isfinite(x)):
            break
        if progress is not None and k % 50 == 0:
            progress(k / n_ticks)
    wall = time.perf_counter() - start
    if progress is not None:
        progress(1.0)
    trace = RunTrace(
        t_s=t_grid,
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
