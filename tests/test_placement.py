"""Where the processes' threads run: CPU lists, the demo's split, and the real processes.

``--cpus`` puts every thread of a process on a set of CPUs; ``teleop operator --control-cpu``
puts its control loop on a CPU alone, busy-waiting on Zenoh's own channels
(:class:`~teleop.transport.zenoh_io.PollingInbox`), and its other threads off it. The
processes are started for real and their threads' affinities read from ``/proc`` while they
run; the polling inbox is checked over a real Zenoh session.
"""

from __future__ import annotations

import json
import os
import random
import re
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import pytest
from ports import free_block, free_port
from procs import Procs, wait_until

from teleop.clock import ClockMode, WallClock
from teleop.demo.plan import DemoSettings, Isolation, isolated_cpus, plan
from teleop.errors import ConfigError
from teleop.experiment.scenario import Scenario
from teleop.transport.placement import format_cpus, isolation, parse_cpus
from teleop.transport.zenoh_io import PollingInbox, ZenohConfig, ZenohTransport, open_session

TWO_CPUS = pytest.mark.skipif(
    len(os.sched_getaffinity(0)) < 2, reason="needs 2 CPUs this process may use"
)


def test_cpu_lists_read_back_what_they_write():
    rng = random.Random(7)
    for _ in range(200):
        cpus = frozenset(rng.sample(range(64), rng.randint(1, 12)))
        assert parse_cpus(format_cpus(cpus)) == cpus
    assert parse_cpus("0,2-4, 7") == {0, 2, 3, 4, 7}


@pytest.mark.parametrize("bad", ["", "x", "1-", "3-1", "-1", "0,,1", "99999"])
def test_a_bad_cpu_list_is_one_error_naming_the_flag(bad):
    with pytest.raises(ConfigError, match="--cpus"):
        parse_cpus(bad)


def test_the_split_gives_the_control_loop_the_last_cpu_and_the_rest_to_the_others():
    assert isolation(frozenset({3})) is None
    assert isolation(frozenset()) is None
    rng = random.Random(3)
    for _ in range(100):
        cpus = frozenset(rng.sample(range(32), rng.randint(2, 8)))
        others, control = isolation(cpus)
        assert control == max(cpus) and others == cpus - {control} and others


def settings(tmp_path: Path, cpus, clock: str = "realtime") -> DemoSettings:
    return DemoSettings(name="x", out_dir=tmp_path, clock=clock, scenario=Scenario(),
                        duration_s=1.0, cpus=cpus)  # fmt: skip


def flag_of(args: tuple[str, ...], flag: str) -> str | None:
    return args[args.index(flag) + 1] if flag in args else None


def test_the_demo_plan_places_the_control_loop_alone(tmp_path):
    specs = {s.role: s.args for s in plan(settings(tmp_path, frozenset({0, 1, 2})))}
    assert flag_of(specs["operator"], "--control-cpu") == "2"
    assert flag_of(specs["operator"], "--cpus") is None  # it moves its other threads itself
    for role in ("plant", "link", "viewer"):
        assert flag_of(specs[role], "--cpus") == "0,1"
        assert "--control-cpu" not in specs[role]


def test_auto_isolates_with_three_cpus_on_with_two_and_never_in_lockstep():
    two, three = frozenset({0, 1}), frozenset({0, 1, 2})
    assert isolated_cpus(Isolation.AUTO, ClockMode.REALTIME, two) is None
    assert isolated_cpus(Isolation.AUTO, ClockMode.REALTIME, three) == three
    assert isolated_cpus(Isolation.ON, ClockMode.REALTIME, two) == two
    assert isolated_cpus(Isolation.ON, ClockMode.REALTIME, frozenset({4})) is None
    assert isolated_cpus(Isolation.OFF, ClockMode.REALTIME, three) is None
    for mode in Isolation:
        assert isolated_cpus(mode, ClockMode.LOCKSTEP, three) is None


@pytest.mark.parametrize("cpus", [None, frozenset({5})])
def test_without_two_cpus_the_demo_plan_places_nothing(tmp_path, cpus):
    for spec in plan(settings(tmp_path, cpus)):
        assert "--cpus" not in spec.args and "--control-cpu" not in spec.args


def test_control_cpu_is_refused_with_the_lockstep_clock():
    r = subprocess.run(
        [sys.executable, "-m", "teleop.cli", "operator", "--clock", "lockstep",
         "--control-cpu", "0"],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert r.returncode == 2
    assert r.stderr.strip().splitlines() == [
        "teleop operator: error: --control-cpu=0: is for the realtime clock"
    ]


def test_a_cpu_the_process_may_not_use_is_one_line_and_exit_2():
    cpu = max(os.sched_getaffinity(0)) + 1
    r = subprocess.run(
        [sys.executable, "-m", "teleop.cli", "link", "--cpus", str(cpu),
         "--listen", f"tcp/127.0.0.1:{free_port()}"],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and f"--cpus='{cpu}'" in lines[0] and "may only use CPUs" in lines[0]


def thread_cpus(pid: int) -> dict[int, str]:
    """Thread id -> its Cpus_allowed_list, read from /proc."""
    out = {}
    for tid in os.listdir(f"/proc/{pid}/task"):
        try:
            status = Path(f"/proc/{pid}/task/{tid}/status").read_text()
        except OSError:
            continue
        line = next(x for x in status.splitlines() if x.startswith("Cpus_allowed_list:"))
        out[int(tid)] = line.split(":", 1)[1].strip()
    return out


@TWO_CPUS
def test_the_processes_threads_run_where_they_are_told():
    """A real link on ``--cpus`` and a real operator on ``--control-cpu``, waiting for states:
    every thread of the link on its CPU; the operator's main thread alone on the control CPU,
    each of its other threads (Zenoh's among them) on the rest."""
    allowed = sorted(os.sched_getaffinity(0))
    control, rest = allowed[-1], format_cpus(allowed[:-1])
    with Procs() as procs:
        link = procs.start("link", "--cpus", str(allowed[0]),
                           "--listen", f"tcp/127.0.0.1:{free_port()}")  # fmt: skip
        operator = procs.start("operator", "--control-cpu", str(control), "--state-timeout", "60",
                               "--listen", f"tcp/127.0.0.1:{free_port()}")  # fmt: skip
        wait_until(lambda: "busy-waiting" in operator.log_text(), 60,
                   what="the operator to place its loop")  # fmt: skip
        assert f"control loop on CPU {control}, busy-waiting; other threads on CPUs {rest}" in (
            operator.log_text()
        )
        wait_until(lambda: "listening on" in link.log_text(), 60, what="the link to start")
        link_threads = thread_cpus(link.popen.pid)
        op_threads = thread_cpus(operator.popen.pid)
        pid = operator.popen.pid
        assert set(link_threads.values()) == {str(allowed[0])}, link_threads
        assert op_threads[pid] == str(control)
        others = {tid: c for tid, c in op_threads.items() if tid != pid}
        assert len(others) >= 3 and set(others.values()) == {rest}, others
        # busy-waiting: the loop is on its CPU all the time it waits
        cpu0 = operator.sample_cpu()
        time.sleep(0.5)
        assert operator.sample_cpu() - cpu0 > 0.12  # a waiting loop that slept: ~0
        for p in (operator, link):
            procs.stop(p)


@TWO_CPUS
def test_isolating_the_only_cpu_left_is_refused(tmp_path):
    """With the process on one CPU there is nowhere for its other threads to go."""
    script = textwrap.dedent(
        """
        import os
        from teleop.transport.placement import isolate_thread
        cpu = min(os.sched_getaffinity(0))
        os.sched_setaffinity(0, {cpu})
        try:
            isolate_thread(cpu)
        except Exception as exc:
            print(type(exc).__name__, exc)
        """
    )
    r = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=60)
    assert r.stdout.startswith("ConfigError --control-cpu=") and "second CPU" in r.stdout


@pytest.mark.parametrize("nap_s", [0.0, 0.002])
def test_a_polling_inbox_loses_nothing_and_keeps_each_keys_order(nap_s):
    """Over a real Zenoh session: two keys, 300 samples each, published by another thread into
    channels of 16 (publishing blocks while they are full), all taken, each key in order, each
    with its key; an empty inbox waits its timeout and returns None."""
    clock = WallClock()
    with open_session(ZenohConfig(listen=(), connect=())) as session:
        transport = ZenohTransport(session, clock)
        inbox = transport.polling_subscribe(["t/a", "t/b"], capacity=16, nap_s=nap_s)

        def publish():
            for i in range(300):
                for key in ("t/a", "t/b"):
                    session.put(key, str(i).encode())

        publisher = threading.Thread(target=publish)
        publisher.start()
        got: list[tuple[str, int]] = []
        while len(got) < 600 and (s := inbox.get(10.0)) is not None:
            got.append((s.key, int(s.payload)))
            if len(got) % 50 == 0:
                time.sleep(0.01)  # fall behind now and then: the channels fill up
        publisher.join(10)
        t0 = time.monotonic()
        assert inbox.get(0.05) is None
        assert time.monotonic() - t0 >= 0.05
    for key in ("t/a", "t/b"):
        assert [n for k, n in got if k == key] == list(range(300))
    assert len(got) == 600


def test_a_polling_inbox_refuses_a_negative_nap():
    with pytest.raises(ValueError, match="nap_s"):
        PollingInbox([], WallClock(), -1.0)


@TWO_CPUS
def test_an_isolated_demo_places_its_processes_and_writes_its_run(tmp_path):
    """``teleop demo --isolate on`` end to end, 2 s in realtime: the control loop on the last
    CPU, the plant, the link and the viewer told the rest, every report written. (Its timing is
    the benchmark's business, and under a loaded test run the plant may hold: not asserted.)
    ``--priority off``: a plant and a link under SCHED_FIFO beside a busy-waiting loop would
    leave the suite's other workers' processes one CPU's scraps (tests/test_priority.py runs a
    real process at real-time priority)."""
    allowed = sorted(os.sched_getaffinity(0))
    r = subprocess.run(
        [sys.executable, "-m", "teleop.cli", "demo", "--isolate", "on", "--priority", "off",
         "--duration", "2",
         "--no-figures", "--allow-hold", "--name", "run", "--out", str(tmp_path),
         "--base-port", str(free_block(4))],
        capture_output=True, text=True, timeout=300, stdin=subprocess.DEVNULL,
    )  # fmt: skip
    assert f"the operator's control loop on CPU {allowed[-1]}" in r.stderr, r.stderr
    logs = tmp_path / "run" / "logs"
    assert f"control loop on CPU {allowed[-1]}, busy-waiting" in (logs / "operator.log").read_text()
    for name in ("metrics.json", "plant_report.json", "link_report.json", "operator_stats.json"):
        assert (tmp_path / "run" / name).is_file(), (name, r.stderr[-800:])
    # 0 converged, 3 diverged, 2 not a valid experiment; a process that failed says so
    failed = re.search(r"exited (at start|early|with errors)|failed \(exit", r.stderr)
    assert r.returncode in (0, 2, 3) and failed is None, r.stderr[-800:]
    metrics = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert (metrics["control_cpu"], metrics["rt_priority"]) == (allowed[-1], None)
    assert "real-time priority" not in r.stderr
