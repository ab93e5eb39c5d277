"""The paper's experiments (§VII) as quantitative bounds, on default settings.

Each bound is the acceptance line of the reproduction issue; the runs are cached per session.
"""

import numpy as np
import pytest

from teleop.experiment.metrics import scenario_metrics

pytestmark = pytest.mark.slow


def metrics_of(arm, result):
    return scenario_metrics(result.trace, result.scenario, arm.effort_limit_Nm, result.wall_time_s)


def test_paper_under(arm, paper_run):
    """§VII-B, Figs. 4-7: D = 0.9 s, D̂0 = 0."""
    r = paper_run("paper-under")
    tr, m = r.trace, metrics_of(arm, r)
    early = tr.t_s < 0.9
    # The estimate cannot outrun elapsed time: delays longer than t are indistinguishable.
    assert np.all(tr.delay_estimate_s[early] <= tr.t_s[early] + 0.02)
    assert m["delay_settle_time_s"] is not None and m["delay_settle_time_s"] <= 2.5
    assert abs(m["delay_final_s"] - 0.9) <= 0.005
    assert m["rms_error_last3s_rad"] <= 0.01
    assert np.all(np.array(m["max_abs_torque_nm"]) <= arm.effort_limit_Nm)
    assert m["saturated_fraction"] == 0.0 and not m["diverged"]


def test_paper_over(arm, paper_run):
    """§VII-C, Figs. 8-11: D = 0.4 s, D̂0 = 0.9 s."""
    r = paper_run("paper-over")
    tr, m = r.trace, metrics_of(arm, r)
    early = tr.t_s <= 0.85
    assert np.all(np.abs(tr.delay_estimate_s[early] - 0.9) <= 0.01)
    assert m["delay_settle_time_s"] is not None and m["delay_settle_time_s"] <= 2.5
    assert abs(m["delay_final_s"] - 0.4) <= 0.005
    assert m["rms_error_last3s_rad"] <= 0.01
    assert not m["diverged"]


def test_paper_fixed_ordering(arm, paper_run):
    """§VII-A, Figs. 2-3: no adaptation, D = 0.9 s; error grows as D̂ falls; 0.78 s unstable."""
    ms = [metrics_of(arm, paper_run("paper-fixed", i)) for i in range(4)]
    assert [m["delay_initial_s"] for m in ms] == [0.9, 0.85, 0.8, 0.78]
    errors = [m["max_error_rad"] for m in ms]
    assert errors[0] <= 0.02
    assert errors[0] < errors[1] < errors[2] < errors[3]
    r78 = paper_run("paper-fixed", 3)
    last = r78.trace.t_s >= r78.trace.t_s[-1] - 1.0
    saturating = np.any(np.abs(r78.trace.tau_cmd[last]) >= arm.effort_limit_Nm, axis=1)
    assert ms[3]["diverged"] or saturating.mean() > 0.5
    assert not ms[0]["diverged"] and not ms[1]["diverged"]


@pytest.mark.parametrize("gradient", ["finite-difference", "exact"])
@pytest.mark.parametrize("preset_name, truth", [("paper-under", 0.9), ("paper-over", 0.4)])
def test_every_gradient_mode_settles(arm, paper_run, gradient, preset_name, truth):
    m = metrics_of(arm, paper_run(preset_name, 0, gradient))
    assert m["delay_settle_time_s"] is not None and m["delay_settle_time_s"] <= 2.5
    assert abs(m["delay_final_s"] - truth) <= 0.005
    assert m["rms_error_last3s_rad"] <= 0.01


def test_no_predictor_baseline_is_worse(arm):
    """κ without prediction under a 0.9-s delay: the arm cannot track (the paper's motivation)."""
    from teleop.control.controller import ControllerMode
    from teleop.experiment.in_process import run
    from teleop.experiment.scenario import preset, with_controller
    from teleop.trajectory import pick_and_place

    s = with_controller(preset("paper-fixed")[0], mode=ControllerMode.NONE)
    assert not s.controller.predicts and not s.controller.adapts
    m = metrics_of(arm, run(arm, s, pick_and_place()))
    assert m["diverged"] or m["max_error_rad"] > 0.5


#: SHA-256 of every column but the compute time (the float64 table of RunTrace.as_table()
#: without its last column) of the paper's runs as the implementation before "one loop for every
#: clock" (commit 4012a68) wrote them on the project's machine. The refactor must not change one
#: bit. A different CPU or numerics library may change the last bits of some float; then this
#: test says so, and the figures of tests above still judge the physics.
REFERENCE_SHA256 = {
    ("paper-under", 0): "40f73e52b8a9b73a3408d6394e1da804182e807e38ee626f5c9fd89cf8e17e4f",
    ("paper-over", 0): "a986e8fd0972d0b8764c3b4313d44fbd70d824eab99e73e3012bbf7e58a2533c",
    ("paper-fixed", 0): "aea99f361da976836e7d45eda03decc02f1e5ee21c829cad3cde1a2971191e4b",
    ("paper-fixed", 1): "b56e168618e285e6be1af1e7419e9855cf77ca663829b0840a7c4af41595a581",
    ("paper-fixed", 2): "f5f88624c69926677141cdcb58d16254f349c3452a78cc4acd8fdebc0fc91e3b",
    ("paper-fixed", 3): "defb61d3e7125ca17e453ff27c47790120c8f2f9c5ef18d666dfec6f270489b8",
}


@pytest.mark.slow
@pytest.mark.parametrize(("preset_name", "index"), list(REFERENCE_SHA256))
def test_paper_runs_are_bit_identical_to_the_previous_implementation(paper_run, preset_name, index):
    import hashlib

    table = np.ascontiguousarray(paper_run(preset_name, index).trace.as_table()[:, :-1])
    digest = hashlib.sha256(table.tobytes()).hexdigest()
    assert digest == REFERENCE_SHA256[(preset_name, index)], (preset_name, index, table.shape)


@pytest.mark.parametrize(("preset_name", "truth"), [("paper-under", 0.9), ("paper-over", 0.4)])
def test_a_jittery_state_path_does_not_run_the_estimate_away(arm, preset_name, truth):
    """The paper's runs with each measurement delayed by max(0, N(0, 40 ms)): the states are
    taken at their measurement instants, so D̂ still settles on the command path's delay (the
    state path's least delay is 0) and the arm tracks. (Taken as measured at their ticks, D̂
    ran to 1.78 s in paper-under and 1.94 s in paper-over here, and both diverged.)"""
    from dataclasses import replace

    from teleop.experiment.in_process import run
    from teleop.experiment.scenario import preset
    from teleop.link.config import LinkConfig
    from teleop.link.jitter import NormalJitter
    from teleop.trajectory import pick_and_place

    s = replace(preset(preset_name)[0], state_link=LinkConfig(jitter=NormalJitter(0.04)))
    m = metrics_of(arm, run(arm, s, pick_and_place()))
    assert not m["diverged"] and not m["delay_at_bound"]
    assert abs(m["delay_final_s"] - truth) <= 0.005
    assert m["delay_settle_time_s"] is not None and m["delay_settle_time_s"] <= 2.5
    assert m["rms_error_last3s_rad"] <= 0.02


def test_a_falling_state_delay_is_measured_not_estimated(arm):
    """The state path's delay steps down from 0.4 s to 0.1 s at t = 2 s (the command path's
    0.9 s stays): the first state 0.3 s fresher than any before moves D̂ 0.3 s down on its own
    tick, so D̂ follows the truth (the command path's d(t) + the state path's least so far) with
    no lag, within 1 ms RMS over the run's last 4 s. (Before, D̂ had to find the fall by
    gradient: a lag of 0.03 s and 20 ms RMS over the run.)"""
    from teleop.experiment.flags import scenario_from_argv
    from teleop.experiment.in_process import run
    from teleop.trajectory import pick_and_place

    s = scenario_from_argv(["paper-under", "--initial-estimate", "0.9", "--state-link-set",
                            "steps=0:0.4,2:0.1"])  # fmt: skip
    trace = run(arm, s, pick_and_place()).trace
    truth, d_hat, t = trace.delay_true_s, trace.delay_estimate_s, trace.t_s
    k = int(np.argmax(truth < truth[0] - 0.1))  # the tick of the first fresher state
    assert truth[k - 1] == pytest.approx(1.3) and truth[k] == pytest.approx(1.0)
    assert d_hat[k - 1] - d_hat[k] == pytest.approx(0.3, abs=2e-3)  # at once
    late = t >= t[-1] - 4.0
    assert float(np.sqrt(np.mean((d_hat[late] - truth[late]) ** 2))) <= 1e-3


def test_the_state_paths_truth_is_the_delay_the_states_took(arm):
    """A 0.1-s state delay with N(0, 10 ms) jitter: the trace's true delay is the command
    path's 0.9 s plus the least delay a state took so far, below the base 0.1 s (the link's
    realized delays, not its base d(t)); D̂ ends on it (with the base delay as the truth, it
    had looked 20 ms off). Each row's state part is the least realized delay of the states
    used up to it."""
    from teleop.experiment.flags import scenario_from_argv
    from teleop.experiment.in_process import run
    from teleop.trajectory import pick_and_place

    s = scenario_from_argv(["paper-under", "--state-link-set", "delay_s=0.1", "--state-link-set",
                            "jitter=normal", "--state-link-set", "jitter_std_s=0.01"])  # fmt: skip
    r = run(arm, s, pick_and_place())
    tr, op = r.trace, r.reports["operator"]
    realized = r.reports["link"]["channels"]["state"]["truth"]
    took = dict(zip(realized["seq"], realized["realized_delay_s"], strict=True))
    least = np.minimum.accumulate([took[k] for k in op["state_seq"]])
    np.testing.assert_array_equal(tr.delay_true_s, 0.9 + least)
    assert least[-1] < 0.1 - 0.015  # the freshest states came well under the base delay
    assert abs(tr.delay_estimate_s[-1] - tr.delay_true_s[-1]) <= 2e-3


def test_an_estimate_stopped_at_its_bound_is_flagged(arm, paper_run):
    """``delay_at_bound``: D_max = 0.5 s below the true 0.9 s stops D̂ there; the paper's runs,
    adapting to the truth or not adapting, are not flagged."""
    from teleop.commands.experiment import summary_line
    from teleop.experiment.in_process import run
    from teleop.experiment.scenario import preset, with_estimator
    from teleop.trajectory import pick_and_place

    s = with_estimator(preset("paper-under")[0], d_max_s=0.5)
    r = run(arm, s, pick_and_place())
    m = metrics_of(arm, r)
    assert m["delay_final_s"] == 0.5 and m["delay_at_bound"]
    assert "D̂_final=0.5000 s (at its bound)" in summary_line("capped", m)
    for name in ("paper-under", "paper-fixed"):
        m = metrics_of(arm, paper_run(name, 0))
        assert not m["delay_at_bound"]
        assert "at its bound" not in summary_line(name, m)
    # a true delay of 0 = D_min: D̂ stays there, rightly, and is not flagged
    from dataclasses import replace

    from teleop.link.config import LinkConfig
    from teleop.link.profiles import ConstantDelay

    zero = replace(s, link=LinkConfig(profile=ConstantDelay(0.0)))
    zero = with_estimator(zero, d_max_s=2.0)
    m = metrics_of(arm, run(arm, zero, pick_and_place()))
    assert m["delay_true_s"] == 0.0 and abs(m["delay_final_s"]) <= 0.01
    assert not m["delay_at_bound"]
