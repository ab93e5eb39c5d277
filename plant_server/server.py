"""The plant server's loops: :class:`~teleop.sim.core.PlantCore` behind Zenoh.

Both loops are single-threaded: the ``cmd`` (or ``cmd/lockstep``) subscriber and the
``plant/control`` queryable are FIFO channels drained here, never Python callbacks
(docs/architecture.md; api_notes.md §1.9).

* :func:`run_realtime`: the loop sleeps until a command arrives or a state/status is due, then
  integrates the physics (fixed steps of ``1/physics_rate_hz``, split at the arrival) up to the
  present, so plant time tracks the injected clock and each command starts acting when it
  arrives; commands are aged by their ``wall_s`` against ``time.time()``.
* :func:`run_lockstep`: tick k publishes ``JointState(seq=k, t_s=k/rate_hz)``, waits for the
  ``CommandBatch`` with ``seq == k`` and integrates [t_k, t_k+1) with its commands applied at
  their release times: the in-process loop's sequence of operations, bit for bit.

:func:`run` wraps either loop: it waits for the ``--wait-for`` peers, and on every exit (end of
the duration, SIGINT, SIGTERM, lockstep timeout) holds the arm, publishes a final PlantStatus
with mode STOPPED and returns (and optionally writes) the report.
"""

from __future__ import annotations

import json
import math
import time

import zenoh

from plant_server.config import PlantServerConfig
from plant_server.endpoints import (
    TIME_TOL_S,
    LockstepTimeoutError,
    PlantServer,
    declare_endpoints,
)
from teleop.clock import Clock, WallClock, wall_time_s
from teleop.errors import TeleopError
from teleop.messages import Keys
from teleop.robot.arm import ArmModel
from teleop.sim.core import Arrival, PlantCore
from teleop.sim.gate import GateConfig
from teleop.sim.plant import PlantConfig
from teleop.transport.signals import Terminated
from teleop.transport.zenoh_io import wait_for_liveliness


class Schedule:
    """Fires once per ``1/rate_hz`` of plant time; late firings are skipped, not bunched."""

    def __init__(self, rate_hz: float) -> None:
        self.rate_hz = rate_hz
        self.next_s = 0.0

    def due(self, t_s: float) -> bool:
        """True (and schedule the next one) if ``t_s`` reached the next firing time."""
        if t_s < self.next_s - TIME_TOL_S:
            return False
        self.next_s = (math.floor(t_s * self.rate_hz + 1e-6) + 1) / self.rate_hz
        return True


def run_realtime(server: PlantServer, config: PlantServerConfig, clock: Clock) -> None:
    """Follow ``clock`` with the physics until ``config.duration_s`` (or forever).

    Event-driven: the loop blocks until the next command arrives or the next state or status
    is due, then integrates the physics (on its fixed grid of ``1/physics_rate_hz``) up to the
    present and delivers the command at that instant, plant time = clock time. So a command
    takes effect when it arrives, to within the wake-up latency, and the process sleeps
    instead of spinning between events. The clock's t = 0 is plant time 0: start it just
    before calling. A wake-up later than 1 ms after its due time counts as an overrun.
    """
    core = server.core
    end = math.inf if config.duration_s is None else config.duration_s
    states, statuses = Schedule(config.rate_hz), Schedule(config.status_rate_hz)
    states.due(core.t_s)
    server.publish_state(core.t_s)
    while core.t_s < end - TIME_TOL_S:
        due = min(states.next_s, statuses.next_s, end)
        payload = server.wait_command(due - clock.now_s())
        now = min(clock.now_s(), end)
        arrivals = [] if payload is None else [Arrival(now, payload, wall_time_s())]
        arrivals += server.drain_commands(now)
        core.run_until(now, arrivals)
        server.serve_control()
        server.publish_status_if_mode_changed()
        if payload is None:
            lag = now - due
            if lag > 1e-3:
                server.physics_overruns += 1
                server.max_lag_s = max(server.max_lag_s, lag)
        if states.due(core.t_s):
            server.publish_state(core.t_s)
        if statuses.due(core.t_s):
            server.publish_status()


def run_lockstep(server: PlantServer, config: PlantServerConfig) -> None:
    """Run ticks k = 0, 1, ... (to ``round(duration_s * rate_hz)`` inclusive, if set).

    Raises:
        LockstepTimeoutError: no subscriber of ``state/raw``, or no batch for a tick, in time.
    """
    core = server.core
    rate = config.rate_hz
    n_ticks = None if config.duration_s is None else int(round(config.duration_s * rate)) + 1
    _await_subscriber(server, config.lockstep_timeout_s)
    statuses = Schedule(config.status_rate_hz)
    k = 0
    while n_ticks is None or k < n_ticks:
        # float(k) / rate: the same floats as np.arange(n + 1) / rate in the in-process loop
        t_k, t_next = float(k) / rate, float(k + 1) / rate
        server.publish_state(t_k)
        if statuses.due(t_k):
            server.publish_status()
        batch = server.await_batch(k, t_k, t_next, config.lockstep_timeout_s)
        arrivals = [Arrival(r, p, r) for r, p in zip(batch.release_s, batch.commands, strict=True)]
        core.run_until(t_next, arrivals)
        server.publish_status_if_mode_changed()
        k += 1


def _await_subscriber(server: PlantServer, timeout_s: float) -> None:
    # The first state must not be lost: it is the only message that starts the lockstep chain.
    deadline = time.monotonic() + timeout_s
    while not server.ep.state.matching_status:
        server.serve_control()
        if time.monotonic() > deadline:
            raise LockstepTimeoutError(
                f"lockstep: nobody subscribed to {server.keys.state_raw} within {timeout_s:g} s"
            )
        time.sleep(0.01)


def build_core(arm: ArmModel, config: PlantServerConfig) -> PlantCore:
    """The PlantCore the server runs: the configured pose, physics rate and gate."""
    stamp = "t_s" if config.clock == "lockstep" else "wall_s"
    return PlantCore(
        arm,
        config.q0,
        PlantConfig(physics_rate_hz=config.physics_rate_hz),
        GateConfig(max_age_s=config.max_age_s, max_gap_s=config.max_gap_s, stamp=stamp),
    )


def run(
    session: zenoh.Session,
    keys: Keys,
    arm: ArmModel,
    config: PlantServerConfig,
    clock: Clock | None = None,
) -> dict[str, object]:
    """Serve the plant until the duration ends, SIGINT or SIGTERM; then stop and report.

    Args:
        session: An open Zenoh session (the caller closes it).
        keys: The key expressions.
        arm: The arm model.
        config: The settings.
        clock: Realtime only: the clock plant time follows; default a WallClock started when
            the loop starts.

    Returns:
        The report (also written to ``config.report_path`` if set).

    Raises:
        TeleopError: the ``--wait-for`` peers or a lockstep batch did not come in time (after
            stopping and writing the report).
        OSError: the report cannot be written.
    """
    wall0, cpu0 = time.monotonic(), time.process_time()
    server = PlantServer(
        build_core(arm, config), declare_endpoints(session, keys, config.clock), keys
    )
    error: TeleopError | None = None
    try:
        server.publish_status()
        if config.wait_for:
            peers = [getattr(keys, f"{name}_alive") for name in config.wait_for]
            wait_for_liveliness(session, peers, config.lockstep_timeout_s)
        if config.clock == "lockstep":
            run_lockstep(server, config)
        else:
            run_realtime(server, config, clock or WallClock())
        reason = "duration"
    except Terminated:
        reason = "SIGTERM"
    except KeyboardInterrupt:
        reason = "SIGINT"
    except TeleopError as exc:
        error, reason = exc, f"error: {exc}"
    server.stop(reason)
    report = server.report(reason, time.monotonic() - wall0, time.process_time() - cpu0)
    if config.report_path is not None:
        config.report_path.write_text(json.dumps(report, indent=2) + "\n")
    if error is not None:
        raise error
    return report


__all__ = ["Schedule", "build_core", "run", "run_lockstep", "run_realtime"]
