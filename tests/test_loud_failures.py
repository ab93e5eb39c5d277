"""Loud failures (issue 8, item 4): bad settings, invalid runs and stopped processes say so.

Acceptance: each bad setting of the issue's list exits non-zero within seconds with one line on
stderr (no traceback). Also: a run whose plant held for most of it is not a valid experiment
(exit 2, outputs written, ``--allow-hold`` accepts it) while a diverged in-process run is a valid
result (exit 0); the operator writes its trace and statistics when it times out and on SIGTERM.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from ports import free_block, free_port
from procs import Procs, wait_until

from teleop.messages import ENCODING, JointState, Keys, encode
from teleop.settings.one_line import zenoh_error_line
from teleop.trace import RunTrace
from teleop.trajectory import pick_and_place
from teleop.transport.zenoh_io import ZenohConfig, open_session

BOUND_S = 15.0  # "within seconds": python's start and imports take ~1 s of it
MALFORMED = '{ mode: "peer" ,,, \n  listen: { endpoints: ["tcp/127.0.0.1:7447"] } }\n'
UNKNOWN_KEY = '{ mode: "peer", bogus_key: 3 }\n'
#: A Gilbert-Elliott chain that loses long bursts: the plant's watchdog holds most of the run.
BURSTS = ("--link-set", "loss=gilbert_elliott", "--link-set", "ge_p_good_to_bad=0.05",
          "--link-set", "ge_p_bad_to_good=0.02")  # fmt: skip


def teleop(*args: str, timeout_s: float = 120.0) -> tuple[subprocess.CompletedProcess, float]:
    t0 = time.monotonic()
    out = subprocess.run(
        [sys.executable, "-m", "teleop.cli", *args],
        capture_output=True, text=True, timeout=timeout_s, stdin=subprocess.DEVNULL,
    )  # fmt: skip
    return out, time.monotonic() - t0


# --- bad settings: one line, exit 2, within seconds -----------------------------------------

BAD_SETTINGS = [
    (["link", "--seed", "-1"], "--seed"),  # was a traceback
    (["plant", "--physics-rate", "1e9"], "--physics-rate"),  # hung
    (["experiment", "--rate", "1e7"], "--rate"),  # hung
    (["plant", "--max-gap", "1e9"], "--max-gap"),  # disabled the watchdog
    (["plant", "--max-age", "1e12"], "--max-age"),  # disabled the staleness check
    (["link", "--report", "/proc/x/r.json"], "--report"),  # failed at exit, losing the report
    (["plant", "--report", "/proc/r.json"], "--report"),  # a folder that exists, unwritable
    (["demo", "--link-set", "delay_s=-1"], "delay_s"),  # said "is given twice"
    (["plant", "--config", "{malformed}"], "line 1, column 17"),  # six lines, Rust paths
    (["operator", "--config", "{malformed}"], "line 1, column 17"),
    (["plant", "--config", "{unknown_key}"], "bogus_key"),
]


@pytest.fixture(scope="module")
def bad_runs(tmp_path_factory) -> dict[str, tuple[subprocess.CompletedProcess, float]]:
    """Every bad setting's run, all started at once (each is a Python start: ~1 s alone)."""
    folder = tmp_path_factory.mktemp("bad")
    files = {"malformed": MALFORMED, "unknown_key": UNKNOWN_KEY}
    for name, text in files.items():
        (folder / f"{name}.json5").write_text(text)
    paths = {name: str(folder / f"{name}.json5") for name in files}
    runs: dict[str, tuple[subprocess.CompletedProcess, float]] = {}

    def run(argv: list[str]) -> None:
        runs[" ".join(argv)] = teleop(*(a.format(**paths) for a in argv), timeout_s=60.0)

    threads = [threading.Thread(target=run, args=(argv,)) for argv, _ in BAD_SETTINGS]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    return runs


@pytest.mark.integration
@pytest.mark.parametrize("argv, needle", BAD_SETTINGS, ids=[" ".join(a) for a, _ in BAD_SETTINGS])
def test_a_bad_setting_is_one_line_and_exit_2_within_seconds(bad_runs, argv, needle):
    out, elapsed = bad_runs[" ".join(argv)]  # nothing starts: no ports, no outputs
    lines = out.stderr.strip().splitlines()
    assert out.returncode == 2, out.stderr
    assert len(lines) == 1 and needle in lines[0], out.stderr
    assert "Traceback" not in out.stderr and ".rs:" not in out.stderr, out.stderr
    assert elapsed < BOUND_S, elapsed  # ~1 s alone; these run side by side


def test_zenoh_errors_reduce_to_one_line():
    rust = " at /root/.cargo/git/checkouts/zenoh/commons/zenoh-config/src/lib.rs:1486."
    pest = "zenoh configuration:  --> 1:17\n  |\n1 | { a = 1 ,,,\n  |     ^---\n  |\n  = expected "
    got = zenoh_error_line(pest + "identifier or string" + rust)
    assert got == "zenoh configuration: expected identifier or string (line 1, column 17)"
    serde = 'JSON error: Message { msg: "unknown variant `x`", location: Some(Location { line: '
    got = zenoh_error_line(serde + "2, column: 9 }) }" + rust)
    assert got == "unknown variant `x` (line 2, column 9)"
    nested = "a listener: [addr: Cannot assign (os error 99) at /x/tcp.rs:61.] at /x/unicast.rs:3."
    assert zenoh_error_line(nested) == "a listener: [addr: Cannot assign (os error 99)]"
    assert zenoh_error_line('Str("unknown key")' + rust) == "unknown key"


# --- invalid runs and diverged runs ----------------------------------------------------------


@pytest.mark.integration
def test_an_experiment_that_held_most_of_the_time_is_not_valid_unless_allowed(tmp_path):
    args = ("experiment", "--duration", "2", *BURSTS, "--no-recording", "--no-figures")
    out, _ = teleop(*args, "--out", str(tmp_path / "a"))
    assert out.returncode == 2, out.stderr
    (line,) = out.stderr.strip().splitlines()[-1:]
    assert "held for" in line and "not a valid experiment" in line and "--allow-hold" in line
    assert "held=" in out.stdout and "hold=" in out.stdout  # the summary says it too
    assert (tmp_path / "a" / "custom" / "metrics.json").exists()  # outputs are written first
    allowed, _ = teleop(*args, "--allow-hold", "--json")
    assert allowed.returncode == 0, allowed.stderr
    m = json.loads(allowed.stdout)
    assert m["commands_held"] > 0.5 * m["commands_applied"]


@pytest.mark.integration
def test_a_diverged_experiment_is_a_valid_result():
    out, _ = teleop("experiment", "--controller", "none", "--delay", "0.9", "--duration", "2",
                    "--no-recording", "--no-figures")  # fmt: skip
    assert out.returncode == 0, out.stderr
    assert "diverged=True" in out.stdout and "hold=0.00 s (0.0%)" in out.stdout


@pytest.mark.integration
@pytest.mark.slow
def test_a_demo_that_held_most_of_the_time_exits_2_with_every_report_written(tmp_path):
    out, _ = teleop("demo", "--clock", "lockstep", "--duration", "2", *BURSTS, "--no-figures",
                    "--name", "bursts", "--out", str(tmp_path), "--base-port",
                    str(free_block(4)), timeout_s=240.0)  # fmt: skip
    assert out.returncode == 2, out.stderr + out.stdout
    assert "not a valid experiment" in out.stderr.strip().splitlines()[-1]
    run = tmp_path / "bursts"
    m = json.loads((run / "metrics.json").read_text())
    assert m["valid"] is False and "held for" in m["invalid_reason"]
    assert m["hold_share"] > 0.03 and m["commands_held"] > 0
    for name in ("plant_report.json", "link_report.json", "operator_stats.json", "timeseries.csv"):
        assert (run / name).exists(), name


# --- the operator writes what it has whatever stops it ---------------------------------------


@pytest.mark.integration
def test_the_operator_writes_its_trace_and_stats_on_a_timeout_and_on_sigterm(tmp_path):
    """The test plays the link: JointStates on ``state`` for a while, then nothing (the link
    killed). One operator times out (exit 2), the other gets SIGTERM (exit 0); both write."""
    keys = Keys("test/loud")
    port = free_port()
    q0, zero = pick_and_place().derivative(0.0, 0), np.zeros(7)
    stop = threading.Event()
    with open_session(ZenohConfig(listen=(f"tcp/127.0.0.1:{port}",))) as session, Procs() as p:
        pub = session.declare_publisher(keys.state)
        ops = {}
        for name, extra in (("timeout", ["--state-timeout", "1"]), ("sigterm", [])):
            ops[name] = p.start("operator", "--listen", f"tcp/127.0.0.1:{free_port()}",
                                "--connect", f"tcp/127.0.0.1:{port}", "--prefix", keys.prefix,
                                "--trace", str(tmp_path / f"{name}.csv"), "--stats",
                                str(tmp_path / f"{name}.json"), *extra, name=name)  # fmt: skip

        def publish() -> None:
            k = 0
            while not stop.is_set():
                msg = JointState(seq=k, t_s=k * 0.01, wall_s=time.time(), q=q0, qd=zero,
                                 tau_applied=zero, mode="ACTIVE", last_cmd_seq=-1)  # fmt: skip
                pub.put(encode(msg), encoding=ENCODING)
                k += 1
                time.sleep(0.01)

        sub_ticks = session.declare_subscriber(keys.command_raw, lambda s: ticks.append(1))
        ticks: list[int] = []
        thread = threading.Thread(target=publish, daemon=True)
        thread.start()
        try:
            wait_until(lambda: len(ticks) > 200, 60.0, what="both operators ticking")
            assert p.stop(ops["sigterm"], sig=signal.SIGTERM) == 0
        finally:
            stop.set()
            thread.join()
        code = ops["timeout"].popen.wait(timeout=30.0)
        log = ops["timeout"].log_text()
        del sub_ticks
    assert code == 2, log
    assert "no joint state received for 1 s" in log.strip().splitlines()[-1]
    for name, reason in (("timeout", "error: no joint state received"), ("sigterm", "SIGTERM")):
        stats = json.loads(Path(tmp_path / f"{name}.json").read_text())
        assert stats["end_reason"].startswith(reason), stats["end_reason"]
        trace = RunTrace.read_csv(tmp_path / f"{name}.csv")
        assert len(trace) == stats["ticks"] > 50


def test_the_physics_cost_probe_ignores_a_moment_of_load(arm):
    """The start-up probe takes the fastest batch: one preempted batch (a busy machine, as
    in the test suite) must not make the plant refuse its default rate."""
    from teleop.loop.plant import check_physics_rate, step_cost_s
    from teleop.sim.gate import GateConfig
    from teleop.sim.plant import Plant

    # (start, end) of each batch in [ms]: the warm-up, then four, the second one stalled 50 ms
    reads = iter(t * 1e-3 for t in [0, 5, 5, 6, 6, 57, 57, 58, 58, 59])

    def stopwatch() -> float:
        return next(reads)

    from teleop.sim.dynamics import PlantConfig

    plant = Plant(arm, pick_and_place().derivative(0.0, 0), PlantConfig(), GateConfig())
    cost = step_cost_s(plant, stopwatch, steps=20, batches=4)
    assert cost == pytest.approx(1e-3 / 20)  # each batch reads 1 ms; the stalled one is ignored
    check_physics_rate(1000.0, cost)  # 50 µs per step: 1 kHz fits
    with pytest.raises(Exception, match="--physics-rate"):
        check_physics_rate(1000.0, 0.05 / 20)  # what the stalled batch alone would say
