"""The fault matrix, part 1: impairments in lockstep, every command accounted for end to end.

delay × jitter × loss (Bernoulli, Gilbert–Elliott bursts) × duplication × reordering, in a
covering array (every pair of levels of any two factors appears in some row, which a test below
checks), each row run in process — the very plant, link and operator loops the processes run,
on the in-memory bus (lockstep = in-process bit for bit is pinned elsewhere). For every row:

* operator sent = link received on the command path;
* link: received = forwarded + dropped + queued at the stop, and duplicates made = duplicates
  forwarded + duplicates queued;
* plant: received = forwarded (originals and duplicates) = applied + stale + out_of_order +
  invalid + held + future;
* no applied torque beyond the effort limits.

The process faults (kills, restarts, stalls) need the wall clock: ``test_fault_processes.py``.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from teleop.experiment.flags import scenario_from_argv
from teleop.experiment.in_process import run
from teleop.experiment.reference import reference_for

DELAYS = {
    "constant": ["delay_s=0.3"],
    "ramp": ["ramp_from_s=0.2", "ramp_to_s=0.5", "ramp_start_s=0.2", "ramp_end_s=1.2"],
}
JITTERS = {
    "none": [],
    "normal": ["jitter=normal", "jitter_std_s=0.005"],
    "uniform": ["jitter=uniform", "jitter_half_width_s=0.015"],
}
LOSSES = {
    "none": [],
    "bernoulli": ["loss=bernoulli", "loss_p=0.05"],
    "bursts": ["loss=ge", "ge_p_good_to_bad=0.03", "ge_p_bad_to_good=0.3"],
}
DUPS = {"no": [], "dup": ["dup_p=0.1"]}
REORDERS = {"fifo": [], "reorder": ["reorder=true"]}
FACTORS = (DELAYS, JITTERS, LOSSES, DUPS, REORDERS)

#: (delay, jitter, loss, duplication, order): a covering array of all pairs.
ROWS = (
    ("constant", "none", "none", "no", "fifo"),
    ("constant", "normal", "bernoulli", "dup", "reorder"),
    ("constant", "uniform", "bursts", "no", "reorder"),
    ("ramp", "none", "bernoulli", "no", "reorder"),
    ("ramp", "normal", "bursts", "dup", "fifo"),
    ("ramp", "uniform", "none", "dup", "fifo"),
    ("constant", "none", "bursts", "dup", "fifo"),
    ("ramp", "normal", "none", "no", "reorder"),
    ("constant", "uniform", "bernoulli", "no", "fifo"),
    ("ramp", "uniform", "bursts", "dup", "reorder"),
    ("ramp", "none", "none", "dup", "reorder"),
)


def test_the_rows_cover_every_pair_of_levels():
    for (i, a), (j, b) in itertools.combinations(enumerate(FACTORS), 2):
        want = set(itertools.product(a, b))
        assert {(row[i], row[j]) for row in ROWS} == want, (i, j)


def scenario_of(row: tuple[str, ...], seed: int):
    words = [w for factor, level in zip(FACTORS, row, strict=True) for w in factor[level]]
    argv = ["--duration", "2.5", "--initial-estimate", "0.3", "--link-seed", str(seed)]
    for w in words:
        argv += ["--link-set", w]
    return scenario_from_argv(argv, name="-".join(row))


@pytest.mark.parametrize("row", ROWS, ids=["-".join(r) for r in ROWS])
def test_every_command_is_accounted_for(arm, row):
    s = scenario_of(row, seed=ROWS.index(row))
    res = run(arm, s, reference_for(s))
    plant, op = res.reports["plant"], res.reports["operator"]
    cmd = res.reports["link"]["channels"]["command"]
    sent = op["ticks"]
    assert sent == len(op["command_seq"]) > 200
    assert cmd["submitted"] == sent
    assert cmd["submitted"] == cmd["delivered"] + cmd["dropped"] + cmd["queued"]
    mc = cmd["model_counters"]
    assert mc["duplicated"] == mc["duplicates_delivered"] + mc["queued_duplicates"]
    assert plant["received"] == cmd["delivered"] + mc["duplicates_delivered"]
    fates = ("applied", "stale", "out_of_order", "invalid", "held", "future")
    assert plant["received"] == sum(plant[f] for f in fates)
    # The factors really acted: loss dropped, duplication duplicated, reordering reordered.
    assert (cmd["dropped"] > 0) == (row[2] != "none")
    assert (mc["duplicated"] > 0) == (row[3] == "dup")
    if row[3] == "dup" or row[4] == "reorder" and row[1] != "none":
        assert plant["out_of_order"] > 0
    tau = res.trace.tau_applied
    assert np.all(np.abs(tau) <= arm.effort_limit_Nm + 1e-9)
