"""The command line: help for every subcommand, one-line errors, outputs, determinism."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from inproc import teleop as here

from teleop.trace import RunTrace

REPO = Path(__file__).resolve().parents[1]


def teleop(*args, cwd=None, timeout=300):
    return subprocess.run(
        [sys.executable, "-m", "teleop.cli", *args],
        capture_output=True,
        text=True,
        cwd=cwd,
        timeout=timeout,
        stdin=subprocess.DEVNULL,
    )


def test_operator_is_the_standard_library_module_from_the_repo_root():
    out = subprocess.run(
        [sys.executable, "-c", "import operator, numpy; print(operator.__file__)"],
        cwd=REPO,
        capture_output=True,
        text=True,
        check=True,
    )
    path = Path(out.stdout.strip())
    assert path.name == "operator.py" and REPO not in path.parents
    # And nothing importable named `operator` lives at the top of the repo.
    assert not (REPO / "operator" / "__init__.py").exists()
    assert not (REPO / "operator.py").exists()


def test_blas_is_single_threaded_unless_the_user_says_otherwise():
    """main() sets the default before anything imports NumPy (which reads it once, at load):
    the entry module must not import NumPy itself; a value the user set is kept."""
    code = ("import os, sys, teleop.cli\n"
            "assert 'numpy' not in sys.modules\n"
            "try:\n    teleop.cli.main(['link', '--help'])\nexcept SystemExit:\n    pass\n"
            "print(os.environ['OPENBLAS_NUM_THREADS'])")  # fmt: skip
    env = {k: v for k, v in os.environ.items() if k != "OPENBLAS_NUM_THREADS"}
    for given, want in ((None, "1"), ("2", "2")):
        if given is not None:
            env["OPENBLAS_NUM_THREADS"] = given
        out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                             text=True, check=True)  # fmt: skip
        assert out.stdout.splitlines()[-1] == want


def test_console_script_is_installed():
    exe = Path(sys.executable).with_name("teleop")
    out = subprocess.run([str(exe), "--help"], capture_output=True, text=True)
    assert out.returncode == 0 and "experiment" in out.stdout


def test_every_subcommand_has_help():
    top = here("--help")
    assert top.returncode == 0
    for sub in ("experiment", "plant", "link", "operator", "viewer", "demo"):
        assert sub in top.stdout, sub  # the process packages register through entry points
        out = here(sub, "--help")
        assert out.returncode == 0, (sub, out.stderr)
        assert "usage" in out.stdout


def test_experiment_help_names_the_scenario_flags():
    out = here("experiment", "--help")
    assert out.returncode == 0, out.stderr
    text = " ".join(out.stdout.split())
    for needle in ("--controller", "adaptive", "fixed", "none", "--link-set", "--state-link-set",
                   "--delay", "--max-age", "--max-gap"):  # fmt: skip
        assert needle in text, needle
    assert "--no-adapt" not in text and "--no-predictor" not in text  # replaced by --controller


@pytest.mark.parametrize(
    "args, fragment",
    [
        (["--delay", "-0.1"], "--delay=-0.1"),
        (["--delay", "nan"], "--delay=nan"),
        (["--initial-estimate", "2.5"], "--initial-estimate=2.5"),
        (["--initial-estimate", "-1"], "--initial-estimate=-1.0"),
        (["--rate", "0"], "--rate=0.0"),
        (["--rate", "-100"], "--rate=-100.0"),
        (["paper-sideways"], "unknown"),
        (["--gamma", "0"], "--gamma=0.0"),
        (["--beta", "-0.1"], "--beta=-0.1"),
        (["--rate", "fast"], "invalid float value"),
        (["--gradient", "newton"], "invalid choice"),
        (["--waypoints", "/nonexistent/w.toml"], "cannot read waypoint file"),
        (["--controller", "smart"], "invalid choice"),
        (["--no-adapt"], "unrecognized arguments: --no-adapt"),
        (["--no-predictor"], "unrecognized arguments: --no-predictor"),
        (["--link-set", "delay_s=-1"], "--link-set delay_s=-1.0"),
        (["--link-set", "delay_s"], "delay_s"),
        (["--state-link-set", "delay_s=-1"], "--state-link-set delay_s=-1.0"),
        (["--max-age", "0"], "--max-age=0.0"),
        (["--max-gap", "-1"], "--max-gap=-1.0"),
        (["--max-gap", "nan"], "--max-gap=nan"),
    ],
)
def test_bad_input_is_one_line_and_nonzero(args, fragment):
    out = here("experiment", *args, "--no-recording", "--no-figures", "--duration", "0.2")
    assert out.returncode == 2, out
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1, out.stderr
    assert fragment in lines[0]
    assert "Traceback" not in out.stderr


def write_waypoints(path, rows, durations=1.5):
    path.write_text(json.dumps({"waypoints": rows, "durations_s": durations}))
    return path


@pytest.mark.parametrize(
    "rows, fragment",
    [
        ([[0.0] * 6, [0.0] * 6], "6 joint values, need 7"),
        ([[0.0, 0.35, 0.0, 1.2, 0.0, 0.4, 0.0], [0.0, 0.35, 0.0, 3.0, 0.0, 0.4, 0.0]],
         "outside its limits"),
        ([[0.0, 0.35, 0.0, 1.2, 0.0, 0.4, 0.0], [0.0] * 7], "effort limit"),
    ],
)  # fmt: skip
def test_bad_waypoint_files_are_one_line(tmp_path, rows, fragment):
    p = write_waypoints(tmp_path / "w.json", rows)
    out = here("experiment", "--waypoints", str(p), "--no-recording", "--no-figures")
    assert out.returncode == 2
    assert len(out.stderr.strip().splitlines()) == 1 and fragment in out.stderr


@pytest.mark.slow
def test_experiment_writes_outputs_and_is_deterministic(tmp_path, arm, paper_run):
    """The command's run (recording and figures on) is the in-process run of the same preset,
    metrics and time series bit for bit: outputs do not disturb it, and it is deterministic."""
    from teleop.experiment.metrics import scenario_metrics

    out = teleop("experiment", "paper-over", "--out", str(tmp_path))
    assert out.returncode == 0, out.stderr
    a = tmp_path / "paper-over"
    for f in ("metrics.json", "timeseries.csv", "recording.rrd", "joints.png", "errors.png",
              "torques.png", "delay.png"):  # fmt: skip
        assert (a / f).stat().st_size > 0, f
    ma = json.loads((a / "metrics.json").read_text())
    keys = {"delay_true_s", "delay_initial_s", "adaptive", "delay_final_s",
            "delay_settle_time_s", "rms_error_last3s_rad", "max_error_rad",
            "max_abs_torque_nm", "saturated_fraction", "diverged", "sim_time_s",
            "wall_time_s", "rate_hz", "gradient"}  # fmt: skip
    assert keys <= set(ma)
    here = paper_run("paper-over")
    mb = scenario_metrics(here.trace, here.scenario, arm.effort_limit_Nm, here.wall_time_s)
    ma.pop("wall_time_s"), mb.pop("wall_time_s")
    assert {k: ma[k] for k in mb} == json.loads(json.dumps(mb))
    ta, tb = RunTrace.read_csv(a / "timeseries.csv"), here.trace
    for field in ("t_s", "q", "qd", "q_ref", "tau_cmd", "tau_applied", "delay_estimate_s"):
        np.testing.assert_array_equal(getattr(ta, field), getattr(tb, field))
    assert ma["delay_true_s"] == 0.4 and abs(ma["delay_final_s"] - 0.4) < 0.005
    from teleop.recording.readback import entity_paths, has_blueprint, scalar_series

    rrd = a / "recording.rrd"
    assert has_blueprint(rrd)
    paths = set(entity_paths(rrd))
    assert {"/joints/right_s0/q", "/joints/right_s0/q_ref", "/errors/right_e1",
            "/torque/commanded/right_w2", "/torque/applied/right_s1", "/delay/estimate",
            "/delay/true"} <= paths  # fmt: skip
    t, d_hat = scalar_series(rrd, "/delay/estimate")
    np.testing.assert_array_equal(np.ravel(d_hat), ta.delay_estimate_s)


@pytest.mark.parametrize("controller", ["adaptive", "fixed", "none"])
def test_experiment_runs_each_controller_mode(tmp_path, controller):
    """--controller replaces --no-adapt (fixed) and --no-predictor (none)."""
    out = teleop("experiment", "--controller", controller, "--duration", "0.3",
                 "--no-recording", "--no-figures", "--out", str(tmp_path))  # fmt: skip
    assert out.returncode == 0, out.stderr
    m = json.loads((tmp_path / "custom" / "metrics.json").read_text())
    assert m["controller"] == controller
    assert (m["adaptive"], m["predictor"]) == {
        "adaptive": (True, True), "fixed": (False, True), "none": (False, False)
    }[controller]  # fmt: skip


def test_a_ramp_in_link_set_replaces_the_delay_shorthand(tmp_path):
    out = teleop("experiment", "--delay", "0.5", "--link-set", "ramp_to_s=0.6", "--link-set",
                 "ramp_duration_s=1", "--duration", "1.5", "--no-recording", "--no-figures",
                 "--out", str(tmp_path))  # fmt: skip
    assert out.returncode == 0, out.stderr
    assert "given twice" not in out.stderr
    trace = RunTrace.read_csv(tmp_path / "custom" / "timeseries.csv")
    d = dict(zip(np.round(trace.t_s, 6), trace.delay_true_s, strict=True))
    # the ramp starts from the --delay value at t = 0 and reaches 0.6 s after 1 s, then holds
    assert d[0.0] == pytest.approx(0.5) and d[0.5] == pytest.approx(0.55)
    assert d[1.0] == pytest.approx(0.6) and d[1.5] == pytest.approx(0.6)
    assert json.loads((tmp_path / "custom" / "metrics.json").read_text())["delay_true_s"] == (
        pytest.approx(0.6)
    )


def test_state_link_set_impairs_the_measurement_path(tmp_path):
    out = teleop("experiment", "--delay", "0.2", "--state-link-set", "delay_s=0.1",
                 "--duration", "0.5", "--no-recording", "--no-figures", "--out",
                 str(tmp_path))  # fmt: skip
    assert out.returncode == 0, out.stderr
    trace = RunTrace.read_csv(tmp_path / "custom" / "timeseries.csv")
    late = trace.t_s > 0.35  # once the first commands have made the round trip
    assert late.any() and np.allclose(trace.delay_true_s[late], 0.3)  # round trip 0.2 + 0.1


def test_progress_bar_is_quiet_off_terminal():
    out = teleop("experiment", "--duration", "0.3", "--no-recording", "--no-figures")
    assert out.returncode == 0
    assert "[" not in out.stderr and "%" not in out.stderr


def test_trace_csv_round_trips_bit_exactly(tmp_path, paper_run):
    tr = paper_run("paper-over").trace
    tr.write_csv(tmp_path / "t.csv")
    back = RunTrace.read_csv(tmp_path / "t.csv")
    np.testing.assert_array_equal(back.as_table(), tr.as_table())


def test_cli_does_not_need_the_repo_on_sys_path(tmp_path):
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    out = subprocess.run(
        [sys.executable, "-m", "teleop.cli", "--help"], cwd=tmp_path, capture_output=True,
        text=True, env=env,
    )  # fmt: skip
    assert out.returncode == 0


def test_progress_bar_draws_on_a_terminal():
    import pty

    master, slave = pty.openpty()
    try:
        proc = subprocess.run(
            [sys.executable, "-m", "teleop.cli", "experiment", "--duration", "1.0",
             "--no-recording", "--no-figures"],
            stdout=subprocess.PIPE, stderr=slave, stdin=subprocess.DEVNULL, timeout=120,
        )  # fmt: skip
        os.close(slave)
        slave = -1
        chunks = []
        while True:
            try:
                data = os.read(master, 65536)
            except OSError:  # the terminal's other end is closed: all read
                break
            if not data:
                break
            chunks.append(data)
    finally:
        if slave >= 0:
            os.close(slave)
        os.close(master)
    drawn = b"".join(chunks).decode(errors="replace")
    assert proc.returncode == 0
    assert "100%" in drawn and "[" in drawn and "#" in drawn
