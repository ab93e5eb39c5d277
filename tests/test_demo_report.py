"""What a realtime demo reports about the machine it ran on: each CPU's steal time (read from
/proc/stat) and the operator's missed deadlines, told on or off the CPU."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from teleop.commands.demo import misses_text, steal_text
from teleop.host import steal_times_s
from teleop.transport.placement import parse_cpus

STAT = """cpu  4554957 212319 494724 2697131 51982 0 27061 40413 0 0
cpu0 3323883 253517 402608 4008139 5434 0 22794 20249 0 0
cpu1 4554957 212319 494724 2697131 51982 0 27061 20164 0 0
intr 123 4 5
ctxt 99
"""


def test_steal_is_read_per_cpu_in_seconds_and_the_total_line_is_left_out():
    tick_s = 1.0 / os.sysconf("SC_CLK_TCK")
    assert steal_times_s(STAT) == {
        0: pytest.approx(20249 * tick_s),
        1: pytest.approx(20164 * tick_s),
    }


@pytest.mark.parametrize(
    "text",
    ["", "intr 1 2\n", "cpu0 1 2 3 4 5 6 7\n", "cpu0 1 2 3 4 5 6 7 x 0 0\n"],
    ids=["empty", "no-cpu-lines", "no-steal-figure", "not-a-number"],
)
def test_a_stat_without_steal_figures_gives_none(text):
    assert steal_times_s(text) is None


def online_cpus() -> frozenset[int]:
    return parse_cpus(Path("/sys/devices/system/cpu/online").read_text().strip())


def test_this_machine_reports_every_online_cpu_and_steal_only_grows():
    first = steal_times_s()
    assert first is not None and set(first) == online_cpus()
    second = steal_times_s()
    assert all(second[n] >= first[n] >= 0 for n in first)


def test_the_summary_line_tells_misses_off_the_cpu_and_the_control_cpu_steal():
    op = {"deadline_misses": 8, "deadline_misses_off_cpu": 5, "deadline_misses_switched": 1}
    assert misses_text(op) == "8 (5 off the CPU, 1 of them switched out)"
    assert misses_text({"deadline_misses": 0, "deadline_misses_off_cpu": 0}) == "0"
    assert misses_text({"deadline_misses": 3, "deadline_misses_off_cpu": None}) == "3"  # lockstep
    shares = {"0": 0.01, "1": 0.002}
    assert steal_text({"steal_share": shares, "control_cpu": 1}) == "; the host took 0.2% of CPU 1"
    assert steal_text({"steal_share": shares, "control_cpu": None}) == (
        "; the host took 1.0% of CPU 0, 0.2% of CPU 1"
    )
    assert steal_text({"steal_share": {"0": 0.0, "1": 0.0}, "control_cpu": None}) == ""
    assert steal_text({"steal_share": None, "control_cpu": 1}) == ""
