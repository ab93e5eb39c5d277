"""``--states``: the states through the link, or straight from the plant to the operator.

The demo's ``auto`` sends them directly where the state path has no impairment (realtime only);
the link and the operator are told with the same flag. Each impossible combination is one line
and exit 2. The processes themselves over Zenoh: ``test_fault_processes.py`` (the link killed
and restarted under a direct state path) and ``test_networked.py`` (the realtime demo).
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from teleop.clock import ClockMode
from teleop.demo.plan import DemoSettings, States, plan, state_route
from teleop.errors import ConfigError
from teleop.experiment.scenario import Scenario
from teleop.link import LinkConfig
from teleop.messages import Keys, StateRoute
from teleop.settings.link import config_from_settings

IMPAIRED = config_from_settings({"delay_s": 0.05})


def test_auto_is_direct_in_realtime_without_a_state_impairment():
    rt, ls = ClockMode.REALTIME, ClockMode.LOCKSTEP
    assert state_route(States.AUTO, rt, LinkConfig()) is StateRoute.DIRECT
    assert state_route(States.AUTO, rt, IMPAIRED) is StateRoute.LINK
    assert state_route(States.AUTO, ls, LinkConfig()) is StateRoute.LINK
    assert state_route(States.LINK, rt, LinkConfig()) is StateRoute.LINK
    assert state_route(States.DIRECT, rt, LinkConfig()) is StateRoute.DIRECT


def test_the_plan_tells_the_link_and_the_operator_and_no_one_else(tmp_path: Path):
    def args(states: StateRoute) -> dict[str, tuple[str, ...]]:
        s = DemoSettings(name="x", out_dir=tmp_path, clock=ClockMode.REALTIME,
                         scenario=Scenario(), duration_s=1.0, states=states)  # fmt: skip
        return {spec.role: spec.args for spec in plan(s)}

    direct, link = args(StateRoute.DIRECT), args(StateRoute.LINK)
    for role in ("link", "operator"):
        i = direct[role].index("--states")
        assert direct[role][i + 1] == "direct"
        assert "--states" not in link[role]  # the processes' default: through the link
    for role in ("plant", "viewer"):
        assert "--states" not in direct[role]


def test_the_operator_takes_the_key_of_its_route():
    keys = Keys("p")
    assert keys.operator_states(StateRoute.DIRECT) == "p/state/raw"
    assert keys.operator_states(StateRoute.LINK) == "p/state"


@pytest.mark.parametrize("clock", [ClockMode.LOCKSTEP])
def test_demo_settings_refuse_direct_states_where_they_cannot_be(tmp_path: Path, clock):
    with pytest.raises(ConfigError, match="realtime"):
        DemoSettings(name="x", out_dir=tmp_path, clock=clock, scenario=Scenario(),
                     duration_s=1.0, states=StateRoute.DIRECT)  # fmt: skip
    with pytest.raises(ConfigError, match="no --state-link-set"):
        DemoSettings(name="x", out_dir=tmp_path, clock=ClockMode.REALTIME,
                     scenario=Scenario(state_link=IMPAIRED), duration_s=1.0,
                     states=StateRoute.DIRECT)  # fmt: skip


@pytest.mark.parametrize(
    "args, line",
    [
        (["link", "--states", "direct", "--state-set", "delay_s=0.05"],
         "teleop link: error: --states='direct': leaves the states alone: no --state-set with it"),
        (["link", "--states", "direct", "--clock", "lockstep"],
         "teleop link: error: --states='direct': is for the realtime clock"),
        (["operator", "--states", "direct", "--clock", "lockstep"],
         "teleop operator: error: --states='direct': is for the realtime clock"),
        (["demo", "--states", "direct", "--state-link-set", "delay_s=0.05"],
         "teleop demo: error: --states='direct': leaves the states alone: no --state-link-set "
         "with it"),
        (["demo", "--states", "direct", "--clock", "lockstep"],
         "teleop demo: error: --states='direct': is for the realtime clock"),
        (["operator", "--states", "sideways"], "invalid choice: 'sideways'"),
    ],
)  # fmt: skip
def test_impossible_routes_are_one_line_and_exit_2(tmp_path: Path, args, line):
    r = subprocess.run([sys.executable, "-m", "teleop.cli", *args], capture_output=True,
                       text=True, timeout=60, cwd=tmp_path)  # fmt: skip
    assert r.returncode == 2, r
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and line in lines[0], r.stderr


def test_a_watched_token_comes_and_goes_on_the_in_memory_bus():
    from teleop.clock import SimClock
    from teleop.transport.memory import MemoryBus

    bus = MemoryBus(SimClock())
    link = bus.watch("p/alive/link")
    assert not link.alive and link.losses == 0
    bus.announce("p/alive/link")
    assert link.alive
    bus.withdraw("p/alive/link")
    assert not link.alive and link.losses == 1
    bus.announce("p/alive/plant")
    assert bus.watch("p/alive/plant").alive  # a watcher that comes later sees it at once


def test_the_state_truth_is_each_delivered_originals_delay_by_its_latest_submission():
    """``PathStats``: a dropped message has no realized delay, a duplicate copy does not
    replace its original's, and a seq used again (a restarted plant) takes the newest one."""
    from teleop.link.records import Delivery
    from teleop.loop.link import PathStats

    def delivery(seq: int, fate: str = "delivered") -> Delivery:
        return Delivery(seq=seq, payload=b"", t_send_s=0.0, base_delay_s=0.1, jitter_s=0.0,
                        chosen_delay_s=0.1, release_s=0.1, fate=fate)  # fmt: skip

    st = PathStats()
    st.submitted(0, 0.1)
    st.submitted(1, 0.1)
    st.dropped(1)
    st.forwarded(delivery(0), 0.12, 0.0)
    st.forwarded(delivery(0, "duplicate"), 0.5, 0.0)
    st.submitted(0, 0.2)  # a new plant's seq 0
    st.forwarded(delivery(0), 0.25, 0.0)
    assert list(st.truth_seq) == [0, 1, 0]
    assert np.array_equal(np.array(st.truth_realized_s), [0.12, np.nan, 0.25], equal_nan=True)


@pytest.mark.integration
def test_a_replacement_links_token_declared_before_the_old_one_goes_keeps_it_present():
    """Over Zenoh: a second link's token appears before the first one's session closes; the
    first one's going does not leave the watcher thinking no link is there (here Zenoh keeps the
    key alive and says nothing; were a DELETE to come, the watcher asks whether another token
    is still declared). Once the second goes too, no link is there."""
    import time

    from ports import free_port
    from procs import wait_until

    from teleop.clock import WallClock
    from teleop.transport.zenoh_io import ZenohConfig, ZenohTransport, open_session

    keys = Keys("test/route")
    ep = f"tcp/127.0.0.1:{free_port()}"
    with open_session(ZenohConfig(listen=(ep,))) as watcher:
        link = ZenohTransport(watcher, WallClock()).watch(keys.link_alive)
        with open_session(ZenohConfig(connect=(ep,))) as first:
            token = first.liveliness().declare_token(keys.link_alive)  # kept: dropped, it goes
            wait_until(lambda: link.alive, 10.0, what="the first link's token")
            second_session = open_session(ZenohConfig(connect=(ep,)))
            second = second_session.liveliness().declare_token(keys.link_alive)
            time.sleep(0.2)  # the second token is known before the first one goes
            del token  # goes with its session, just below
        t_end = time.monotonic() + 1.0  # its session closed: the key is still alive
        while time.monotonic() < t_end:
            assert link.alive
            time.sleep(0.01)
        second.undeclare()
        second_session.close()
        wait_until(lambda: not link.alive, 10.0, what="no token")
        assert link.losses == 1


@pytest.mark.integration
def test_an_operator_with_direct_states_beside_a_link_that_forwards_them_stops_in_one_line():
    """A hand-started mismatch: the link carries the state path (its default), the operator
    was told ``--states direct``. Taking the plant's states would bypass the link's state
    impairment, so the operator stops at the first forwarded state, in one line, exit 2."""
    from ports import free_block
    from procs import Procs
    from testbed import TRIO_PORTS, start_trio

    port = free_block(TRIO_PORTS)
    with Procs() as procs:
        plant, link, operator = start_trio(procs, port, 0.2, ["--states", "direct"])
        assert operator.popen.wait(timeout=60) == 2, operator.log_text()
        errors = [line for line in operator.log_text().splitlines()
                  if line.startswith("teleop operator: error")]  # fmt: skip
        procs.stop(link)
        procs.stop(plant)
    assert len(errors) == 1 and "the link forwards the states" in errors[0], errors
    assert "Traceback" not in operator.log_text()


@pytest.mark.integration
def test_an_operator_expecting_forwarded_states_beside_a_link_that_forwards_none_says_so():
    """The reverse mismatch: the link was started with ``--states direct``, the operator with
    its default (the states through the link). No state comes; at its state timeout the
    operator stops in one line that says the link is up but forwarded none, exit 2."""
    from ports import free_block
    from procs import Procs
    from testbed import TRIO_PORTS, start_trio

    port = free_block(TRIO_PORTS)
    with Procs() as procs:
        # 5 s: the link's token is surely known by then, even on a loaded machine
        plant, link, operator = start_trio(procs, port, 0.2, ["--state-timeout", "5"],
                                           link_args=["--states", "direct"])  # fmt: skip
        assert operator.popen.wait(timeout=60) == 2, operator.log_text()
        errors = [line for line in operator.log_text().splitlines()
                  if line.startswith("teleop operator: error")]  # fmt: skip
        procs.stop(link)
        procs.stop(plant)
    assert len(errors) == 1, errors
    assert "no joint state received for 5 s: the link is up but forwarded none" in errors[0]
    assert "Traceback" not in operator.log_text()
