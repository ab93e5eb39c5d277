"""teleop sweep on real Dask clusters: worker counts, a killed sweep resumed, dask scheduler CLI.

Every test compares whole tables (timing columns aside): the same sweep must give the same
table whatever runs it and however often it was interrupted.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pyarrow.parquet as pq
import pytest
from ports import free_port

from teleop.sweep.table import TIMING_COLUMNS

pytestmark = pytest.mark.integration

# 8 runs of ~0.3-0.6 s each: long enough to kill midway, short enough for the suite.
GRID = ["--grid", "delay_s=0.2,0.4", "--grid", "initial_estimate_s=0,0.3",
        "--grid", "controller=adaptive,fixed", "--duration", "1.0"]  # fmt: skip
N_RUNS = 8


def sweep(out: Path, *extra: str, timeout: float = 300) -> subprocess.CompletedProcess:
    cmd = [sys.executable, "-m", "teleop.cli", "sweep", *GRID, "--out", str(out), *extra]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
    assert r.returncode == 0, r.stderr
    return r


def table(out: Path):
    return pq.read_table(out / "results.parquet").drop(list(TIMING_COLUMNS))


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The sweep in this process (no Dask): the table every cluster run must give."""
    out = tmp_path_factory.mktemp("ref") / "s"
    sweep(out, "--workers", "0")
    t = table(out)
    assert t.num_rows == N_RUNS
    return t


def test_one_and_two_local_workers_give_the_same_table(tmp_path, reference):
    for n in ("1", "2"):
        r = sweep(tmp_path / n, "--workers", n)
        assert f"{n} Dask worker" in r.stderr
        assert table(tmp_path / n).equals(reference), f"--workers {n}"


def _rows(path: Path) -> int:
    try:
        return pq.read_table(path).num_rows
    except (OSError, ValueError):
        return 0


def _signalled_sweep(out: Path, sig: int) -> tuple[int, str, int]:
    """Start the sweep, signal its process group once its table shows 3 rows; (exit status,
    stderr, rows in the table after it ended)."""
    cmd = [sys.executable, "-m", "teleop.cli", "sweep", *GRID, "--out", str(out),
           "--workers", "1", "--batch", "1"]  # fmt: skip
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)  # fmt: skip
    try:
        deadline = time.monotonic() + 120
        while _rows(out / "results.parquet") < 3 and proc.poll() is None:
            assert time.monotonic() < deadline, "no rows after 120 s"
            time.sleep(0.05)
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, sig)  # the sweep and its cluster's processes, as a terminal does
        _, err = proc.communicate(timeout=60)
    return proc.returncode, err, _rows(out / "results.parquet")


@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGINT], ids=["SIGKILL", "Ctrl-C"])
def test_a_sweep_killed_midway_finishes_only_the_missing_runs(tmp_path, reference, sig):
    # The table is saved at most once a second, and on a loaded machine the poll can lag by
    # more: a sweep may finish every run before the signal lands. That run shows nothing, so
    # it is made again (a fresh table), up to three times.
    for attempt in range(3):
        out = tmp_path / f"s{attempt}"
        code, err, done = _signalled_sweep(out, sig)
        if done < N_RUNS:
            break
    else:
        pytest.fail("the sweep finished before the signal reached it, three times")
    if sig == signal.SIGINT:
        assert code == 130 and "interrupted" in err and "Traceback" not in err
    assert 3 <= done < N_RUNS
    # Resumed in this process: what is resumed is the table (the session's work, whatever the
    # executor); the cluster's part, being killed midway, is over.
    r = sweep(out, "--workers", "0")
    assert f"{N_RUNS - done} run now, {done} skipped" in r.stdout
    assert table(out).equals(reference)
    full = pq.read_table(out / "results.parquet").column_names
    assert full[-3:] == [*TIMING_COLUMNS, "argv"]  # a resumed table has the columns in order


def test_a_sweep_through_a_running_dask_scheduler_gives_the_local_table(tmp_path, reference):
    dask = str(Path(sys.executable).parent / "dask")
    port = free_port()
    address = f"tcp://127.0.0.1:{port}"
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    logs = tmp_path / "logs"
    logs.mkdir()
    procs = []
    try:
        with open(logs / "scheduler.log", "wb") as log:
            procs.append(subprocess.Popen(
                [dask, "scheduler", "--host", "127.0.0.1", "--port", str(port),
                 "--no-dashboard"], stdout=log, stderr=subprocess.STDOUT, env=env))  # fmt: skip
        with open(logs / "worker.log", "wb") as log:
            procs.append(subprocess.Popen(
                [dask, "worker", address, "--nworkers", "2", "--nthreads", "1",
                 "--no-dashboard", "--host", "127.0.0.1"],
                stdout=log, stderr=subprocess.STDOUT, env=env))  # fmt: skip
        r = sweep(tmp_path / "s", "--scheduler", address, timeout=300)
        assert address in r.stderr
        assert table(tmp_path / "s").equals(reference)
    finally:
        for p in reversed(procs):
            p.send_signal(signal.SIGTERM)  # SIGINT may be ignored (inherited by a background job)
        for p in reversed(procs):
            try:
                p.wait(timeout=15)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


def test_an_unreachable_scheduler_is_one_line_and_exit_2(tmp_path):
    port = free_port()
    cmd = [sys.executable, "-m", "teleop.cli", "sweep", *GRID, "--out", str(tmp_path / "s"),
           "--scheduler", f"tcp://127.0.0.1:{port}", "--scheduler-timeout", "1.5"]  # fmt: skip
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "cannot connect" in lines[0]
