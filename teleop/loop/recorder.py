"""The one trace recorder: the operator's ticks, and the link's ground truth joined to them.

The operator records what it knows at each tick (the state it used, q_R, the commanded torque,
D̂, its compute time, and which command and state the tick sent and used). The true delay is the
link's knowledge: :func:`join_truth` fills ``delay_true_s`` from what the link kept of each
message by ``seq`` (:meth:`teleop.loop.link.LinkNode.truth`, or the ``truth`` lists of the
link's report): the command path's base delay d(t) of the tick's command plus the delay the
state it used took on the state path (jitter and a FIFO wait included). With no state
impairment that is exactly the command path's d(t_k).

That is the delay a controller has to estimate when it takes each state as measured at its
tick. One that takes the states' measurement instants (the built-in controller,
:mod:`teleop.control.controller`) measures the part of a state's delay beyond the least seen
since the run started, and estimates only the rest: for it the state path's part is the least
delay of the states used so far, from the start or the last plant restart (the operator's
report says which controller it ran and where its least age started again: ``measured_at``,
``least_age_resets_s``). The states' delays are the
ones they took, not their path's base d(t): jitter that can shorten a state's delay lowers
that least, and D̂ with it.
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping
from dataclasses import replace

import numpy as np

from teleop.messages import JointState, StateRoute
from teleop.robot.arm import NQ
from teleop.trace import RunTrace


class TraceRecorder:
    """Accumulates the operator's ticks."""

    def __init__(self) -> None:
        self._t: list[float] = []
        self._vec: dict[str, list[np.ndarray]] = {k: [] for k in ("q", "qd", "q_ref", "cmd", "app")}
        self._d_hat: list[float] = []
        self._cpu: list[float] = []
        self.command_seq: list[int] = []
        self.state_seq: list[int] = []

    def add(
        self,
        t_s: float,
        state: JointState,
        q_ref: np.ndarray,
        tau_cmd: np.ndarray,
        delay_estimate_s: float,
        compute_time_s: float,
        command_seq: int,
    ) -> None:
        """One tick: the state it used, what it commanded, and the command's ``seq``."""
        self._t.append(t_s)
        v = self._vec
        v["q"].append(state.q)
        v["qd"].append(state.qd)
        v["q_ref"].append(q_ref)
        v["cmd"].append(tau_cmd)
        v["app"].append(state.tau_applied)
        self._d_hat.append(delay_estimate_s)
        self._cpu.append(compute_time_s)
        self.command_seq.append(command_seq)
        self.state_seq.append(state.seq)

    def __len__(self) -> int:
        return len(self._t)

    def trace(self) -> RunTrace:
        """The ticks so far; ``delay_true_s`` is NaN until :func:`join_truth` fills it."""

        def mat(key: str) -> np.ndarray:
            return np.array(self._vec[key], dtype=float).reshape(-1, NQ)

        n = len(self._t)
        return RunTrace(
            t_s=np.array(self._t, dtype=float),
            q=mat("q"),
            qd=mat("qd"),
            q_ref=mat("q_ref"),
            tau_cmd=mat("cmd"),
            tau_applied=mat("app"),
            delay_estimate_s=np.array(self._d_hat, dtype=float),
            delay_true_s=np.full(n, np.nan),
            compute_time_s=np.array(self._cpu, dtype=float),
        )


def join_truth(
    trace: RunTrace,
    operator_report: Mapping,
    command_truth: Mapping[int, float],
    state_truth: Mapping[int, float],
) -> RunTrace:
    """``trace`` with ``delay_true_s`` = command-path d(t) + state-path delay, joined by seq.

    ``command_truth`` is the command path's base delay d(t) per command (the delay set: what
    the paper's D is), ``state_truth`` the delay each state took (:meth:`LinkNode.truth` with
    ``realized``: its jitter included, which a measured state really had). The seqs come from
    the operator's report (``command_seq``, ``state_seq``); with its ``measured_at`` true, the
    state path's part is its least delay so far, restarting where the operator's least age did
    (``least_age_resets_s``: the start, a plant restart, a clock jump; the module's text). A
    tick whose command or state the link never saw (a link restarted mid-run) gets NaN. With
    the report's ``states`` "direct" the states did not pass the link: the state path's part
    is 0.
    """
    nan = float("nan")
    command = np.array([command_truth.get(c, nan) for c in operator_report["command_seq"]], float)
    seqs = operator_report["state_seq"]
    if operator_report.get("states") == StateRoute.DIRECT:
        state = np.zeros(len(seqs))
    else:
        state = np.array([state_truth.get(s, nan) for s in seqs], float)
    if not len(command) == len(state) == len(trace.t_s):
        raise ValueError(
            f"{len(trace.t_s)} ticks, {len(command)} command seqs, {len(state)} state seqs"
        )
    if operator_report.get("measured_at") and state.size:
        starts = np.searchsorted(trace.t_s, operator_report.get("least_age_resets_s", []))
        least = state.copy()
        for lo, hi in itertools.pairwise([0, *starts.tolist(), state.size]):
            if hi > lo:
                least[lo:hi] = np.fmin.accumulate(state[lo:hi])
        state = np.where(np.isnan(state), nan, least)
    return replace(trace, delay_true_s=command + state)


def truth_from_report(
    link_report: Mapping, channel: str, column: str = "base_delay_s"
) -> dict[int, float]:
    """seq -> ``column`` (``base_delay_s``, or ``realized_delay_s``: messages never delivered
    left out) from a link report's ``channels.<channel>.truth`` lists ({} if absent)."""
    node = link_report.get("channels", {}).get(channel, {}).get("truth", {})
    pairs = zip(node.get("seq", []), node.get(column, []), strict=True)
    return {seq: value for seq, value in pairs if value is not None}
