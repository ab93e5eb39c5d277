"""The command line: help for every subcommand, one-line errors, outputs, determinism."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from teleop.experiment.trace import RunTrace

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


def test_console_script_is_installed():
    exe = Path(sys.executable).with_name("teleop")
    out = subprocess.run([str(exe), "--help"], capture_output=True, text=True)
    assert out.returncode == 0 and "experiment" in out.stdout


def test_every_subcommand_has_help():
    top = teleop("--help")
    assert top.returncode == 0
    for sub in ("experiment", "plant", "link", "operator", "viewer", "demo"):
        if sub not in top.stdout:
            continue  # registered by its own module when present
        out = teleop(sub, "--help")
        assert out.returncode == 0, (sub, out.stderr)
        assert "usage" in out.stdout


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
    ],
)
def test_bad_input_is_one_line_and_nonzero(args, fragment):
    out = teleop("experiment", *args, "--no-recording", "--no-figures", "--duration", "0.2")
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
    out = teleop("experiment", "--waypoints", str(p), "--no-recording", "--no-figures")
    assert out.returncode == 2
    assert len(out.stderr.strip().splitlines()) == 1 and fragment in out.stderr


@pytest.mark.slow
def test_experiment_writes_outputs_and_is_deterministic(tmp_path):
    runs = []
    for name in ("a", "b"):
        out = teleop("experiment", "paper-over", "--out", str(tmp_path / name))
        assert out.returncode == 0, out.stderr
        runs.append(tmp_path / name / "paper-over")
    a, b = runs
    for f in ("metrics.json", "timeseries.csv", "recording.rrd", "joints.png", "errors.png",
              "torques.png", "delay.png"):  # fmt: skip
        assert (a / f).stat().st_size > 0, f
    ma, mb = (json.loads((d / "metrics.json").read_text()) for d in (a, b))
    keys = {"delay_true_s", "delay_initial_s", "adaptive", "delay_final_s",
            "delay_settle_time_s", "rms_error_last3s_rad", "max_error_rad",
            "max_abs_torque_nm", "saturated_fraction", "diverged", "sim_time_s",
            "wall_time_s", "rate_hz", "gradient"}  # fmt: skip
    assert keys <= set(ma)
    ma.pop("wall_time_s"), mb.pop("wall_time_s")
    assert ma == mb
    ta, tb = RunTrace.read_csv(a / "timeseries.csv"), RunTrace.read_csv(b / "timeseries.csv")
    for field in ("t_s", "q", "qd", "q_ref", "tau_cmd", "tau_applied", "delay_estimate_s"):
        np.testing.assert_array_equal(getattr(ta, field), getattr(tb, field))
    assert ma["delay_true_s"] == 0.4 and abs(ma["delay_final_s"] - 0.4) < 0.005
    from teleop.viz.readback import entity_paths, has_blueprint, scalar_series

    rrd = a / "recording.rrd"
    assert has_blueprint(rrd)
    paths = set(entity_paths(rrd))
    assert {"/joints/right_s0/q", "/joints/right_s0/q_ref", "/errors/right_e1",
            "/torque/commanded/right_w2", "/torque/applied/right_s1", "/delay/estimate",
            "/delay/true"} <= paths  # fmt: skip
    t, d_hat = scalar_series(rrd, "/delay/estimate")
    np.testing.assert_array_equal(np.ravel(d_hat), ta.delay_estimate_s)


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
