"""The scenario's flags round-trip: what the demo hands its children rebuilds the scenario."""

from __future__ import annotations

import argparse

import pytest

from teleop.experiment.flags import add_scenario_flags, scenario_argv, scenarios_from_args

CASES = [
    ["paper-under"],
    ["paper-fixed", "--controller", "fixed", "--gamma", "30", "--max-age", "3", "--delay", "2.5"],
    ["--link-set", "steps=0:0.3,1.5:0.6", "--link-set", "jitter=normal",
     "--link-set", "jitter_std_s=0.01", "--link-set", "reorder=true", "--link-seed", "7"],
    ["--link-set", "trace_t_s=0,1,2", "--link-set", "trace_delay_s=0.1,0.5,0.2",
     "--state-link-set", "loss=ge", "--state-link-set", "ge_p_good_to_bad=0.1",
     "--state-link-set", "ge_p_bad_to_good=0.5", "--duration", "4.25"],
    ["--delay", "0.3", "--link-set", "ramp_to_s=0.6", "--link-set", "ramp_duration_s=2",
     "--state-link-set", "delay_s=0.05", "--initial-estimate", "0.1", "--repeat", "2"],
]  # fmt: skip


def parse(argv: list[str]):
    p = argparse.ArgumentParser()
    add_scenario_flags(p)
    return scenarios_from_args(p.parse_args(argv))


@pytest.mark.parametrize("argv", CASES, ids=range(len(CASES)))
def test_scenario_argv_rebuilds_every_setting(argv):
    for s in parse(argv):
        back = parse(scenario_argv(s))[0]
        assert (back.link, back.state_link, back.link_seed) == (s.link, s.state_link, s.link_seed)
        assert (back.controller, back.plant, back.gate) == (s.controller, s.plant, s.gate)
        assert (back.duration_s, back.repeat, back.waypoints_file) == (
            s.duration_s, s.repeat, s.waypoints_file
        )  # fmt: skip


def test_without_links_the_argv_names_no_link_setting():
    s = parse(CASES[4])[0]
    argv = scenario_argv(s, links=False)
    assert not any(a.startswith(("--link-set", "--state-link-set")) for a in argv)
    assert parse(argv)[0].controller == s.controller
