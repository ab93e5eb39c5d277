"""The operator loop over an in-memory lockstep transport reproduces the in-process run."""

from dataclasses import replace

import numpy as np
import pytest

from teleop.experiment.closed_loop import run
from teleop.experiment.reference import reference_for
from teleop.experiment.scenario import preset
from teleop.link.config import LinkConfig
from teleop.link.model import LinkModel
from teleop.link.profiles import ConstantDelay
from teleop.link.ticks import release_for_tick
from teleop.messages import JointState, TorqueCommand, decode, encode
from teleop.sim.core import Arrival, PlantCore
from teleop_operator.config import OperatorConfig
from teleop_operator.loop import OperatorStats, TraceRecorder, Transport, run_operator


class LockstepBench:
    """Plant and link in memory, stepped exactly as docs/architecture.md's lockstep ticks."""

    def __init__(self, arm, scenario, q0):
        self.plant = PlantCore(arm, q0, scenario.plant, scenario.gate)
        self.link = LinkModel(LinkConfig(profile=ConstantDelay(scenario.delay_s)), seed=0)
        self.rate = scenario.controller.rate_hz
        self.k = 0
        self.pending = self._state()
        self.telemetry = []
        self.garbage_first = False

    def _state(self):
        p = self.plant
        return encode(JointState(seq=self.k, t_s=float(self.k) / self.rate, wall_s=0.0,
                                 q=p.x[:7], qd=p.x[7:], tau_applied=p.tau_applied,
                                 mode=p.gate.mode,
                                 last_cmd_seq=p.gate.state.last_applied_seq))  # fmt: skip

    def recv(self, timeout_s):
        if self.garbage_first:
            self.garbage_first = False
            return b"\x00not a state"
        out, self.pending = self.pending, None
        return out

    def command(self, payload):
        cmd = decode(payload, expected=TorqueCommand)
        self.link.submit(payload, cmd.t_s, cmd.seq)
        t_next = float(cmd.state_seq + 1) / self.rate
        arrivals = [Arrival(d.release_s, d.payload, d.release_s)
                    for d in release_for_tick(self.link, t_next)]  # fmt: skip
        self.plant.run_until(t_next, arrivals)
        self.k += 1
        self.pending = self._state()


@pytest.mark.parametrize("name", ["paper-over", "paper-under"])
def test_lockstep_operator_loop_matches_in_process_bit_for_bit(arm, name):
    scenario = replace(preset(name)[0], duration_s=2.5)
    traj = reference_for(scenario)
    reference = run(arm, scenario, traj).trace
    bench = LockstepBench(arm, scenario, traj.derivative(0.0, 0))
    bench.garbage_first = True
    transport = Transport(bench.recv, lambda: None, bench.command, bench.telemetry.append)
    recorder, stats = TraceRecorder(), OperatorStats()
    run_operator(arm, traj, OperatorConfig(scenario, clock="lockstep"), transport,
                 recorder=recorder, stats=stats)  # fmt: skip
    got = recorder.trace()
    assert stats.invalid_states == 1 and stats.ticks == len(reference)
    for field in ("t_s", "q", "qd", "q_ref", "tau_cmd", "delay_estimate_s"):
        np.testing.assert_array_equal(getattr(got, field), getattr(reference, field), err_msg=field)
    assert len(bench.telemetry) == stats.ticks
