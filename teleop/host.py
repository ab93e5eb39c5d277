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
import re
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


#: Names in the firmware's (DMI's) vendor or product that only a virtual machine's has, matched
#: as whole words, without regard to case.
VIRTUAL_VENDORS = ("qemu", "kvm", "vmware", "virtualbox", "innotek", "xen", "bochs", "bhyve",
                   "parallels", "amazon ec2", "google compute engine", "openstack", "kubevirt",
                   "alibaba cloud ecs", "hyper-v", "apple virtualization", "virtual machine",
                   "cloud hypervisor", "firecracker")  # fmt: skip
_VIRTUAL = re.compile(r"\b(" + "|".join(map(re.escape, VIRTUAL_VENDORS)) + r")\b")


def _read(path: Path) -> str:
    try:
        return path.read_bytes().decode("utf-8", "replace")
    except OSError:
        return ""


def _exists(path: Path) -> bool:
    try:
        return path.exists()
    except OSError:  # a masked /proc or /sys (a sandbox): cannot tell
        return False


def on_hypervisor(root: Path = Path("/")) -> bool:
    """Whether this system runs on a hypervisor, by the first of these it shows (below ``root``,
    for tests):

    * the x86 CPUs' ``hypervisor`` flag in ``/proc/cpuinfo``;
    * a hypervisor named in ``/sys/hypervisor/type`` (Xen, on any architecture);
    * a virtual machine's firmware: a :data:`VIRTUAL_VENDORS` name in the DMI vendor or product
      name (``/sys/class/dmi/id``: x86 and ARM servers alike), but for EC2's bare-metal
      instances (a product name ending in ``.metal``);
    * a device tree of a virtual machine: a ``hypervisor`` node, or ``linux,dummy-virt`` (QEMU's
      ``virt`` board) among the machine's ``compatible`` names (ARM, RISC-V);
    * steal time on any CPU (``/proc/stat``): only a hypervisor takes any.

    False where none of these tells (bare metal, or a guest that hides itself and has not been
    stolen from yet).
    """
    cpuinfo = _read(root / "proc/cpuinfo")
    if any(line.startswith("flags") and "hypervisor" in line.split(":", 1)[-1].split()
           for line in cpuinfo.splitlines()):  # fmt: skip
        return True
    if _read(root / "sys/hypervisor/type").strip():
        return True
    dmi = root / "sys/class/dmi/id"
    product = _read(dmi / "product_name").strip().lower()
    firmware = f"{_read(dmi / 'sys_vendor')} {product}".lower()
    if _VIRTUAL.search(firmware) and not product.endswith(".metal"):  # EC2's bare metal: no VM
        return True
    tree = root / "proc/device-tree"
    if _exists(tree / "hypervisor") or "linux,dummy-virt" in _read(tree / "compatible"):
        return True
    stat = _read(root / "proc/stat")
    steal = steal_times_s(stat) if stat else None
    return bool(steal) and any(v > 0 for v in steal.values())


__all__ = ["VIRTUAL_VENDORS", "ThreadUsage", "on_hypervisor", "steal_times_s", "thread_usage"]
