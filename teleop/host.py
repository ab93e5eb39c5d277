"""What the machine says about itself: how a thread spent its time, how much a hypervisor took
from each CPU, and whether there is one (Linux's ``/proc`` and ``getrusage``).

These tell a missed deadline's causes apart (docs/performance.md, "Where a missed deadline's
time went"). The split rests on how the kernel accounts time: with
``CONFIG_PARAVIRT_TIME_ACCOUNTING`` (the usual guest kernel) a thread's CPU time leaves out what
the hypervisor took, and without ``CONFIG_IRQ_TIME_ACCOUNTING`` it includes the interrupts
handled while it ran.
"""

from __future__ import annotations

import os
import resource
import time
from collections.abc import Callable
from pathlib import Path
from typing import NamedTuple


class ThreadUsage(NamedTuple):
    """A thread's CPU time [s] and its context switches: involuntary (``preemptions``: the
    scheduler gave its CPU to another thread) and voluntary (``waits``: it blocked, on a lock,
    the GIL, a page). Totals so far, or the difference of two readings."""

    cpu_s: float
    preemptions: int
    waits: int

    def since(self, before: ThreadUsage) -> ThreadUsage:
        """What was used between ``before`` and this reading."""
        return ThreadUsage(self.cpu_s - before.cpu_s, self.preemptions - before.preemptions,
                           self.waits - before.waits)  # fmt: skip


_RUSAGE_THREAD: int | None = getattr(resource, "RUSAGE_THREAD", None)  # Linux only


def _thread_usage() -> ThreadUsage:
    r = resource.getrusage(_RUSAGE_THREAD)
    return ThreadUsage(time.thread_time(), r.ru_nivcsw, r.ru_nvcsw)


thread_usage: Callable[[], ThreadUsage] | None = None if _RUSAGE_THREAD is None else _thread_usage
"""The calling thread's :class:`ThreadUsage` so far (``time.thread_time`` and
``getrusage(RUSAGE_THREAD)``); None where the system does not count a thread's switches."""


def steal_times_s(stat: str | None = None) -> dict[int, float] | None:
    """Each online CPU's steal time so far, in [s]: the time a hypervisor ran something else
    while the CPU (a virtual one) had work (the 8th figure of its ``cpuN`` line in
    ``/proc/stat``).

    Args:
        stat: The text of ``/proc/stat``; None: read it.

    Returns:
        CPU number -> seconds; None where there is no such file or a ``cpuN`` line lacks the
        figure (not Linux, or a kernel before 2.6.11).
    """
    try:
        text = Path("/proc/stat").read_text() if stat is None else stat
        tick_s = 1.0 / os.sysconf("SC_CLK_TCK")
        steal = {}
        for line in text.splitlines():
            name, *figures = line.split()
            if name.startswith("cpu") and name[3:].isdigit():
                steal[int(name[3:])] = int(figures[7]) * tick_s
    except (OSError, ValueError, IndexError):
        return None
    return steal or None


def on_hypervisor(cpuinfo: str | None = None) -> bool:
    """Whether this system runs on a hypervisor, as x86 CPUs report it: the ``hypervisor`` flag
    in ``/proc/cpuinfo`` (``cpuinfo``: its text; None: read it). False where it cannot tell
    (another architecture, or no such file)."""
    try:
        text = Path("/proc/cpuinfo").read_text() if cpuinfo is None else cpuinfo
    except OSError:
        return False
    return any(
        line.startswith("flags") and "hypervisor" in line.split(":", 1)[-1].split()
        for line in text.splitlines()
    )


__all__ = ["ThreadUsage", "on_hypervisor", "steal_times_s", "thread_usage"]
