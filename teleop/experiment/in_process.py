"""The in-process run: the plant, link and operator loops of the processes, on one in-memory bus.

``teleop experiment`` composes the very :class:`~teleop.loop.plant.PlantNode`,
:class:`~teleop.loop.link.LinkNode` and :class:`~teleop.loop.operator.OperatorNode` that
``teleop plant``, ``teleop link`` and ``teleop operator`` run, over a
:class:`~teleop.transport.memory.MemoryBus` and a :class:`~teleop.clock.SimClock`, with the
lockstep protocol (:mod:`teleop.loop.lockstep`). A lockstep demo over Zenoh differs only in the
transport, so the two give the same time series bit for bit by construction. Deterministic: no
wall time enters a message; only the per-tick compute time (a stopwatch) varies.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

from teleop.clock import ClockMode, SimClock
from teleop.experiment.reference import run_duration_s
from teleop.experiment.scenario import Scenario
from teleop.loop.link import COMMAND, STATE, LinkLoopConfig, LinkNode
from teleop.loop.lockstep import drive
from teleop.loop.operator import OperatorLoopConfig, OperatorNode
from teleop.loop.plant import PlantLoopConfig, PlantNode
from teleop.loop.recorder import join_truth
from teleop.messages import Keys
from teleop.robot.arm import ArmModel
from teleop.sim.plant import Plant
from teleop.trace import RunTrace
from teleop.trajectory import JointTrajectory
from teleop.transport.base import Sample
from teleop.transport.memory import MemoryBus

Progress = Callable[[float], None]
#: Called with the plant's node after each of its ticks (its next state already out), where the
#: plant's lockstep loop serves ``plant/control`` requests: e.g. to hold or re-arm it.
BetweenTicks = Callable[[PlantNode], None]

#: How often (in plant ticks) the progress callback is called.
PROGRESS_EVERY = 50


@dataclass(frozen=True)
class RunResult:
    """A finished run.

    Attributes:
        scenario: What was run.
        trajectory: The reference that was tracked (with its lead-in).
        trace: Per-tick samples, the link's ground truth joined (``delay_true_s``).
        wall_time_s: Wall-clock time the run took, in [s].
        end_reason: Why the plant stopped: ``"duration"``, or ``"diverged: ..."`` when its
            state stopped being finite.
        reports: The plant's, link's and operator's reports, as their processes write them.
    """

    scenario: Scenario
    trajectory: JointTrajectory
    trace: RunTrace
    wall_time_s: float
    end_reason: str
    reports: dict[str, dict]


def run(
    arm: ArmModel,
    scenario: Scenario,
    trajectory: JointTrajectory,
    progress: Progress | None = None,
    stopwatch: Callable[[], float] = time.perf_counter,
    *,
    between_ticks: BetweenTicks | None = None,
    reenter: bool = True,
) -> RunResult:
    """Run one scenario to its end.

    Args:
        arm: The arm model (shared by plant and controller: the model is exact).
        scenario: The settings.
        trajectory: The reference motion (see :func:`teleop.experiment.reference.reference_for`);
            its lead-in is set to D̂0 here (§VII).
        progress: Called with the completed fraction in [0, 1] now and then.
        stopwatch: Measures the wall time and the per-tick compute time, in [s].
        between_ticks: Called after each plant tick, as the plant's process would serve a
            ``plant/control`` request there (tests: hold and re-arm at chosen ticks).
        reenter: The operator's ``OperatorLoopConfig.reenter`` (False: no re-entry after a
            re-arm, for comparison).
    """
    ctrl = scenario.controller
    traj = trajectory.with_lead_in(ctrl.initial_estimate_s)
    duration_s = run_duration_s(scenario, traj)
    lockstep = ClockMode.LOCKSTEP
    clock = SimClock()
    bus = MemoryBus(clock)
    keys = Keys()
    plant = PlantNode(
        Plant(arm, traj.derivative(0.0, 0), scenario.plant, scenario.gate),
        PlantLoopConfig(clock=lockstep, rate_hz=ctrl.rate_hz, duration_s=duration_s),
        keys,
        bus,
        clock,
    )
    link = LinkNode(
        LinkLoopConfig(
            clock=lockstep,
            rate_hz=ctrl.rate_hz,
            command=scenario.link,
            state=scenario.state_link,
            seed=scenario.link_seed,
        ),
        keys,
        bus,
        clock,
    )
    operator = OperatorNode(
        arm,
        traj,
        OperatorLoopConfig(controller=ctrl, duration_s=duration_s, clock=lockstep, reenter=reenter),
        keys,
        bus,
        clock,
        stopwatch,
    )
    n_ticks = plant.config.lockstep_ticks or 1

    def on_plant(sample: Sample) -> None:
        plant.on_sample(sample)
        clock.advance_to(plant.plant.t_s)
        if between_ticks is not None:
            between_ticks(plant)
        if progress is not None and plant.tick % PROGRESS_EVERY == 0:
            progress(min(plant.tick / n_ticks, 1.0))

    loops = [
        (bus.subscribe([keys.command_lockstep]), on_plant),
        (bus.subscribe([keys.state_raw, keys.command_raw]), link.on_sample),
        (bus.subscribe([keys.state_lockstep, keys.plant_status]), operator.on_sample),
    ]
    start = stopwatch()
    plant.start_lockstep()
    drive(loops, lambda: plant.done)
    wall = stopwatch() - start
    if progress is not None:
        progress(1.0)
    reports = {
        "plant": plant.report(str(plant.end_reason), wall, 0.0),
        "link": link.report(),
        "operator": operator.report(),
    }
    trace = join_truth(
        operator.recorder.trace(),
        reports["operator"],
        link.truth(COMMAND),
        link.truth(STATE, realized=True),
    )
    return RunResult(scenario, traj, trace, wall, str(plant.end_reason), reports)
