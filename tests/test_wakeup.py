"""The CPU wake-up latency request (``--cpu-latency``): its rules, its device, real processes.

The request itself is the kernel's; what these tests hold is that the code writes the one
32-bit value the device takes and keeps the file open for the process's life, refuses bad input
in one line, and that ``teleop demo`` asks exactly when it should.
"""

from __future__ import annotations

import os
import struct
import time

import pytest
from procs import Procs, link_with

from teleop.clock import ClockMode
from teleop.demo.plan import wakeup_limit
from teleop.errors import ConfigError, TeleopError
from teleop.host import on_hypervisor
from teleop.transport import wakeup

REALTIME, LOCKSTEP = ClockMode.REALTIME, ClockMode.LOCKSTEP


def test_a_request_writes_one_int32_and_keeps_the_file_open(tmp_path):
    device = tmp_path / "cpu_dma_latency"
    device.write_bytes(b"")
    before = wakeup.held()
    wakeup.limit_wakeup(25, str(device))
    assert device.read_bytes() == struct.pack("=i", 25)
    assert wakeup.held() == before + 1
    fd = wakeup._held[-1]
    assert os.readlink(f"/proc/self/fd/{fd}") == str(device)  # still open: still in force


@pytest.mark.parametrize("bad", [-1, wakeup.MAX_LIMIT_US + 1, 1.5, True, "0"])
def test_a_bad_limit_is_refused_naming_the_flag(tmp_path, bad):
    with pytest.raises(ConfigError, match="--cpu-latency"):
        wakeup.limit_wakeup(bad, str(tmp_path / "never-opened"))  # type: ignore[arg-type]


@pytest.mark.parametrize("text", ["", "x", "-3", "1e3", str(2**31)])
def test_a_bad_flag_value_is_refused(text):
    with pytest.raises(ConfigError, match="--cpu-latency"):
        wakeup.parse_limit(text)


def test_a_device_that_cannot_be_opened_is_one_line(tmp_path):
    missing = tmp_path / "absent"
    assert "does not exist" in wakeup.unavailable(str(missing))
    with pytest.raises(TeleopError) as err:
        wakeup.limit_wakeup(0, str(missing))
    assert "\n" not in str(err.value) and "wake-up latency" in str(err.value)


@pytest.mark.parametrize("isolated", [False, True])
def test_the_demo_asks_for_zero_where_it_may_and_only_in_realtime(isolated):
    at_100_hz = {"isolated": isolated, "period_s": 0.01, "virtual": True}
    assert wakeup_limit("auto", REALTIME, None, **at_100_hz) == (0, None)
    assert wakeup_limit("auto", REALTIME, "not writable", **at_100_hz) == (None, "not writable")
    assert wakeup_limit("off", REALTIME, None, **at_100_hz) == (None, None)
    assert wakeup_limit("40", REALTIME, "not writable", **at_100_hz) == (40, None)  # tried
    for setting in ("auto", "off", "40"):
        assert wakeup_limit(setting, LOCKSTEP, None, **at_100_hz) == (None, None)
    with pytest.raises(ConfigError):  # checked whatever the clock
        wakeup_limit("soon", LOCKSTEP, None, **at_100_hz)


def test_auto_does_not_ask_on_a_vm_for_an_isolated_loop_at_a_period_shorter_than_10_ms():
    """An isolated loop's CPU never idles; on a virtual machine polling the others costs it
    hypervisor steal, which a tick's slack does not cover at 200 Hz (WAKEUP_MIN_PERIOD_S); auto
    says why. Without a hypervisor there is no steal: auto asks at any rate."""
    vm = {"isolated": True, "virtual": True}
    limit, why = wakeup_limit("auto", REALTIME, None, period_s=0.005, **vm)
    assert limit is None and "at 200 Hz on a virtual machine" in why and "\n" not in why
    assert wakeup_limit("auto", REALTIME, None, period_s=1 / 100.0, **vm) == (0, None)
    assert wakeup_limit("auto", REALTIME, None, period_s=0.02, **vm) == (0, None)
    assert wakeup_limit("0", REALTIME, None, period_s=0.005, **vm) == (0, None)  # asked: held
    assert wakeup_limit("auto", REALTIME, None, isolated=False, period_s=0.005, virtual=True) == (
        0,
        None,
    )
    assert wakeup_limit("auto", REALTIME, None, isolated=True, period_s=0.005, virtual=False) == (
        0,
        None,
    )


def _tree(root, files: dict[str, str]):
    for name, text in files.items():
        path = root / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    return root


def test_a_hypervisor_is_told_by_any_of_its_signs(tmp_path):
    """The x86 CPU flag, /sys/hypervisor, a virtual machine's firmware (DMI), a virtual device
    tree, or steal time: each alone tells; a bare-metal ARM or x86 tree tells none."""
    arm = {"proc/cpuinfo": "processor\t: 0\nFeatures\t: fp asimd\n",
           "proc/stat": "cpu  1 2 3 4 5 6 7 0 0 0\ncpu0 1 2 3 4 5 6 7 0 0 0\n",
           "sys/class/dmi/id/sys_vendor": "Ampere(R)\n",
           "proc/device-tree/compatible": "ampere,mtjade\x00"}  # fmt: skip
    x86 = {"proc/cpuinfo": "processor\t: 0\nmodel name\t: hypervisor-themed CPU\n"
                           "flags\t\t: fpu vme sse2 lahf_lm\n",
           "proc/stat": "cpu0 1 2 3 4 5 6 7 0 0 0\n",
           "sys/class/dmi/id/sys_vendor": "Dell Inc.\n",
           "sys/class/dmi/id/product_name": "PowerEdge R650\n"}  # fmt: skip
    metal = {"sys/class/dmi/id/sys_vendor": "Amazon EC2\n",
             "sys/class/dmi/id/product_name": "c7g.metal\n"}  # fmt: skip
    xenon = {"sys/class/dmi/id/product_name": "Xenon Systems NITRO A6\n"}  # "xen", not a word
    for n, bare in enumerate((arm, x86, {**arm, **metal}, {**x86, **xenon})):
        assert not on_hypervisor(_tree(tmp_path / f"bare{n}", bare))
    assert not on_hypervisor(tmp_path / "nothing")  # no files at all: cannot tell
    signs = [
        {"proc/cpuinfo": x86["proc/cpuinfo"].replace("sse2", "sse2 hypervisor")},
        {"sys/hypervisor/type": "xen\n"},
        {"sys/class/dmi/id/sys_vendor": "QEMU\n"},
        {"sys/class/dmi/id/sys_vendor": "Amazon EC2\n",
         "sys/class/dmi/id/product_name": "m7g.large\n"},
        {"sys/class/dmi/id/sys_vendor": "Microsoft Corporation\n",
         "sys/class/dmi/id/product_name": "Virtual Machine\n"},
        {"proc/device-tree/compatible": "linux,dummy-virt\x00"},
        {"proc/device-tree/hypervisor/compatible": "xen,xen\x00"},
        {"proc/stat": "cpu  1 2 3 4 5 6 7 9 0 0\ncpu0 1 2 3 4 5 6 7 9 0 0\n"},  # steal 9 ticks
    ]  # fmt: skip
    for n, sign in enumerate(signs):
        for m, bare in enumerate((arm, x86)):
            assert on_hypervisor(_tree(tmp_path / f"vm{n}-{m}", {**bare, **sign})), sign


def test_a_process_holds_its_request_while_it_runs():
    """A real link with ``--cpu-latency 0`` keeps the device open while it runs; where this
    user may not write the device, the same command fails in one line."""
    with Procs() as procs:
        link = link_with(procs, ["--cpu-latency", "0"], wakeup.unavailable(), "wake-up latency")
        if link is None:
            return
        pid = link.popen.pid

        def holds() -> bool:
            fds = os.listdir(f"/proc/{pid}/fd")
            return any(_target(pid, fd) == wakeup.DEVICE for fd in fds)

        assert holds()
        time.sleep(0.2)
        assert holds()  # not a moment's write: held
        procs.stop(link)


def _target(pid: int, fd: str) -> str:
    try:
        return os.readlink(f"/proc/{pid}/fd/{fd}")
    except OSError:
        return ""
