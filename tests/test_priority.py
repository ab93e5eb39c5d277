"""Real-time priority (``--rt-priority``, ``teleop demo --priority``): its rules, real threads,
real processes.

The scheduling is the kernel's; what these tests hold is that every thread of a process, the
ones it has and the ones it starts later (Zenoh's), goes under SCHED_FIFO at the priority asked,
that bad input is refused in one line, and that the demo asks, and isolates on 2 CPUs, exactly
when it should. Priorities are only ever applied in child processes; in the test's own, only
the probe (:func:`teleop.transport.placement.priority_unavailable`) tries one, on a thread of its
own that ends at once.
"""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
from ports import free_port
from procs import Procs, link_with

from teleop.clock import ClockMode
from teleop.demo.plan import RT_PRIORITIES, Isolation, Priority
from teleop.demo.plan import placement as demo_placement
from teleop.errors import ConfigError, TeleopError
from teleop.transport import placement

REALTIME, LOCKSTEP = ClockMode.REALTIME, ClockMode.LOCKSTEP
CANNOT = {p: placement.priority_unavailable(p) for p in (7, 10)}  # the priorities tried here


def _policies(pid: int) -> dict[int, tuple[int, int]]:
    """tid -> (policy, real-time priority) of every thread of ``pid``, from /proc."""
    got = {}
    for tid in os.listdir(f"/proc/{pid}/task"):
        try:
            stat = Path(f"/proc/{pid}/task/{tid}/stat").read_text()
        except OSError:  # ended meanwhile
            continue
        fields = stat[stat.rindex(")") + 2 :].split()
        got[int(tid)] = (int(fields[38]), int(fields[37]))  # stat fields 41 and 40
    return got


@pytest.mark.parametrize(
    "text", ["", "x", "0", "100", "-1", "1.5", "1e1", " 7", "7 ", "1_0", "+7", "٣"]
)
def test_a_bad_priority_is_refused_naming_the_flag(text):
    with pytest.raises(ConfigError, match="--rt-priority"):
        placement.parse_priority(text)


def test_a_priority_is_plain_digits():
    assert [placement.parse_priority(t) for t in ("1", "10", "99", "07")] == [1, 10, 99, 7]


@pytest.mark.parametrize("bad", [0, 100, 1.5, True, "20"])
def test_apply_refuses_a_bad_priority_before_touching_a_thread(bad, monkeypatch):
    touched: list[tuple[int, int]] = []
    monkeypatch.setattr(placement, "_fifo", lambda tid, p: touched.append((tid, p)))
    with pytest.raises(ConfigError, match="--rt-priority"):
        placement.apply_priority(bad)  # type: ignore[arg-type]
    assert touched == []


def test_the_probe_changes_nothing_in_the_caller():
    before = {t: os.sched_getscheduler(t) for t in map(int, os.listdir("/proc/self/task"))}
    placement.priority_unavailable()
    after = {t: os.sched_getscheduler(t) for t in before if Path(f"/proc/self/task/{t}").exists()}
    assert after == {t: before[t] for t in after}


def test_the_spin_keeps_its_cpu_under_the_normal_policy():
    from teleop.loop.link import spin_pause

    assert os.sched_getscheduler(0) == os.SCHED_OTHER  # the test process
    assert spin_pause() is not os.sched_yield


def test_every_thread_and_every_later_thread_goes_under_fifo():
    """In a child: two threads before, one started after; all at SCHED_FIFO 7. Where this user
    may not, the same call fails in one line."""
    code = textwrap.dedent(
        """
        import os, sys, threading
        from teleop.errors import TeleopError
        from teleop.transport.placement import apply_priority
        stop = threading.Event()
        early = threading.Thread(target=stop.wait); early.start()
        try:
            apply_priority(7)
        except TeleopError as exc:
            stop.set(); print("refused", exc); sys.exit(0)
        late = threading.Thread(target=stop.wait); late.start()
        tids = [threading.get_native_id(), early.native_id, late.native_id]
        print(" ".join(f"{os.sched_getscheduler(t)}:{os.sched_getparam(t).sched_priority}"
                       for t in tids))
        stop.set()
        """
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    out = r.stdout.strip()
    if CANNOT[7] is not None:
        assert out.startswith("refused") and "\n" not in out and "real-time priority" in out
        return
    assert out.split() == [f"{os.SCHED_FIFO}:7"] * 3


TWO, THREE = frozenset({0, 1}), frozenset({0, 1, 2})
NO = "not permitted"


@pytest.mark.parametrize(
    ("isolate", "priority", "cpus", "why_not", "expected"),
    [
        # auto, auto: on 2 CPUs both or neither; with 3, isolation either way
        (Isolation.AUTO, Priority.AUTO, TWO, None, (TWO, True)),
        (Isolation.AUTO, Priority.AUTO, TWO, NO, (None, False)),
        (Isolation.AUTO, Priority.AUTO, THREE, None, (THREE, True)),
        (Isolation.AUTO, Priority.AUTO, THREE, NO, (THREE, False)),
        # auto priority only beside an isolated control loop
        (Isolation.OFF, Priority.AUTO, TWO, None, (None, False)),
        (Isolation.ON, Priority.AUTO, TWO, NO, (TWO, False)),
        # on: always, isolated or not
        (Isolation.OFF, Priority.ON, TWO, None, (None, True)),
        (Isolation.AUTO, Priority.ON, TWO, None, (TWO, True)),
        # off: never; then auto isolation on 2 CPUs does not happen either
        (Isolation.AUTO, Priority.OFF, TWO, None, (None, False)),
        (Isolation.ON, Priority.OFF, TWO, None, (TWO, False)),
        (Isolation.AUTO, Priority.AUTO, frozenset({3}), None, (None, False)),  # 1 CPU
    ],
)
def test_the_demo_places_and_prioritizes_by_its_flags(isolate, priority, cpus, why_not, expected):
    assert demo_placement(isolate, priority, REALTIME, cpus, why_not) == expected


def test_priority_on_where_it_cannot_is_one_line_and_lockstep_never_asks():
    with pytest.raises(TeleopError, match=NO) as err:
        demo_placement(Isolation.AUTO, Priority.ON, REALTIME, TWO, NO)
    assert "\n" not in str(err.value)
    for isolate in Isolation:
        for priority in Priority:
            assert demo_placement(isolate, priority, LOCKSTEP, THREE, NO) == (None, False)
    assert RT_PRIORITIES["plant"] > RT_PRIORITIES["link"] >= placement.MIN_PRIORITY


def test_a_process_runs_every_thread_at_its_priority():
    """A real link with ``--rt-priority 10``: each of its threads, Zenoh's included, under
    SCHED_FIFO 10 while it runs; where this user may not, the command fails in one line."""
    with Procs() as procs:
        link = link_with(procs, ["--rt-priority", "10"], CANNOT[10], "real-time priority")
        if link is None:
            return
        got = _policies(link.popen.pid)
        procs.stop(link)
    assert len(got) >= 4, got  # Python's thread and Zenoh's runtime threads
    assert set(got.values()) == {(os.SCHED_FIFO, 10)}, got


def test_a_busy_waiting_operator_refuses_a_priority():
    r = subprocess.run(
        [sys.executable, "-m", "teleop.cli", "operator", "--control-cpu", "0",
         "--rt-priority", "10", "--listen", f"tcp/127.0.0.1:{free_port()}"],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2 and len(lines) == 1, r.stderr
    assert "--rt-priority" in lines[0] and "--control-cpu" in lines[0]


def test_the_demo_plan_gives_the_plant_and_the_link_their_priorities(tmp_path):
    from teleop.demo.plan import DemoSettings, plan
    from teleop.experiment.scenario import Scenario

    def specs(rt_priority: bool) -> dict[str, tuple[str, ...]]:
        cpus = frozenset({0, 1})
        s = DemoSettings(name="x", out_dir=tmp_path, clock=REALTIME, scenario=Scenario(),
                         duration_s=1.0, cpus=cpus, rt_priority=rt_priority)  # fmt: skip
        return {p.role: p.args for p in plan(s)}

    def flag_of(args: tuple[str, ...]) -> str | None:
        return args[args.index("--rt-priority") + 1] if "--rt-priority" in args else None

    on, off = specs(True), specs(False)
    assert {r: flag_of(a) for r, a in on.items()} == {
        "plant": str(RT_PRIORITIES["plant"]), "link": str(RT_PRIORITIES["link"]),
        "viewer": None, "operator": None,  # the operator busy-waits: never under SCHED_FIFO
    }  # fmt: skip
    assert all(flag_of(a) is None for a in off.values())
    assert on["operator"] == off["operator"]


def test_the_link_s_spin_lets_a_thread_of_its_priority_run():
    """Under SCHED_FIFO on one CPU, a thread of the same priority that wakes while the link's
    loop polls the clock before a release (``wait_until`` with :func:`spin_pause`) runs at
    once, not after the spin: ``time.sleep(0)`` would hold the CPU for all 6 ms of it. (Short:
    while it spins, nothing of a lower priority runs on that CPU, other tests' processes
    included.)"""
    if placement.priority_unavailable(1) is not None:
        pytest.skip("needs the right to run at real-time priority 1")
    code = textwrap.dedent(
        """
        import os, threading, time
        from teleop.clock import WallClock
        from teleop.loop.link import spin_pause, wait_until
        from teleop.transport.placement import apply_priority
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
        apply_priority(1)
        clock, woke = WallClock(), []
        t0 = clock.now_s()
        def sleeper():
            time.sleep(0.001)
            woke.append(clock.now_s() - t0)
        th = threading.Thread(target=sleeper); th.start()
        wait_until(clock, t0 + 0.006, spin_pause())  # the link's loop picks it so, at its start
        th.join()
        print(woke[0])
        """
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert float(r.stdout) < 0.004  # woke during the 6-ms spin (~1 ms), not after it


def test_the_demo_says_what_it_chose_and_why_not():
    from teleop.demo.plan import placement_lines

    def said(isolate, priority, cpus, why_not):
        got = demo_placement(isolate, priority, REALTIME, cpus, why_not)
        return placement_lines(isolate, priority, REALTIME, cpus, *got, why_not)

    both = said(Isolation.AUTO, Priority.AUTO, TWO, None)
    assert len(both) == 2 and "SCHED_FIFO 20 and 10" in both[0] and "CPU 1" in both[1]
    (why,) = said(Isolation.AUTO, Priority.AUTO, TWO, NO)  # auto wanted both, could not
    assert "not isolated on 2 CPUs" in why and NO in why and "--isolate on" in why
    (forced,) = said(Isolation.OFF, Priority.ON, TWO, None)  # on, beside a sleeping loop
    assert "preempt its ticks" in forced
    assert said(Isolation.OFF, Priority.AUTO, TWO, None) == []  # nothing wanted, nothing said
    assert said(Isolation.OFF, Priority.OFF, TWO, None) == []
    (normal, isolated) = said(Isolation.ON, Priority.AUTO, TWO, NO)
    assert "normal priority" in normal and NO in normal and "CPU 1" in isolated


def test_an_isolated_control_thread_leaves_an_inherited_real_time_policy():
    """``isolate_thread`` (the operator's ``--control-cpu``) puts the busy-waiting thread under
    the normal policy even when the process was started under SCHED_FIFO; the others keep it."""
    if CANNOT[7] is not None or len(os.sched_getaffinity(0)) < 2:
        pytest.skip("needs real-time priority 7 and 2 CPUs")
    code = textwrap.dedent(
        """
        import os, threading
        from teleop.transport.placement import apply_priority, isolate_thread
        stop = threading.Event()
        other = threading.Thread(target=stop.wait); other.start()
        apply_priority(7)
        isolate_thread(max(os.sched_getaffinity(0)))
        print(os.sched_getscheduler(0), os.sched_getscheduler(other.native_id))
        stop.set()
        """
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == [str(os.SCHED_OTHER), str(os.SCHED_FIFO)]
