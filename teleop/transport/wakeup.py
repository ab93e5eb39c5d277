"""How fast an idle CPU wakes up: Linux's PM QoS CPU latency request.

An idle CPU rests in one of its idle states; the deeper the state, the longer the CPU takes to
wake when a message arrives for a sleeping thread. In a virtual machine the usual idle state
halts the virtual CPU and hands it back to the host, and every wake-up then pays for a round
trip through the hypervisor: on the 2-vCPU KVM guest this project is measured on, a process
that sleeps between messages spends two to three times the CPU per message it spends back to
back, and each message hop takes a few hundred microseconds longer (docs/performance.md).

Writing a limit in µs to ``/dev/cpu_dma_latency`` and keeping the file open asks the kernel to
use only idle states that wake within it; 0 leaves only the polling idle loop, which never
halts. The request is system-wide and lasts exactly as long as the file stays open: it ends
with the process that holds it, however that process ends (the same request latency-measuring
tools such as cyclictest make while they run). The cost: idle CPUs poll instead of halting,
which draws more power (in a VM: host CPU time); the time is still counted as idle.

Writing the device needs root (or write access granted to it).
"""

from __future__ import annotations

import ctypes
import os
import struct

from teleop.errors import ConfigError, TeleopError

DEVICE = "/dev/cpu_dma_latency"
MAX_LIMIT_US = 2**31 - 1  # the request is one signed 32-bit integer
PR_SET_TIMERSLACK = 29  # prctl option, linux/prctl.h

_held: list[int] = []  # the open requests: the kernel keeps each while its file is open


def parse_limit(text: str, flag: str = "--cpu-latency") -> int:
    """A wake-up limit in [µs] from its flag's text.

    Raises:
        ConfigError: not an integer in 0 .. 2**31 - 1.
    """
    try:
        value = int(text)
    except ValueError:
        raise ConfigError(flag, text, "must be a whole number of µs, e.g. 0") from None
    _check(value, flag)
    return value


def _check(limit_us: object, flag: str = "--cpu-latency") -> None:
    if isinstance(limit_us, bool) or not isinstance(limit_us, int):
        raise ConfigError(flag, limit_us, "must be a whole number of µs, e.g. 0")
    if not 0 <= limit_us <= MAX_LIMIT_US:
        raise ConfigError(flag, limit_us, f"must be in 0..{MAX_LIMIT_US} [µs]")


def unavailable(device: str = DEVICE) -> str | None:
    """Why this process cannot make a request, in a few words, or None if it can."""
    if not os.path.exists(device):
        return f"{device} does not exist (not Linux, or a container without it)"
    if not os.access(device, os.W_OK):
        return f"{device} is not writable (needs root or write access to it)"
    return None


def limit_wakeup(limit_us: int, device: str = DEVICE) -> None:
    """Ask that idle CPUs wake within ``limit_us`` [µs] for the rest of this process's life.

    Raises:
        ConfigError: ``limit_us`` is out of range.
        TeleopError: the request cannot be made (one line).
    """
    _check(limit_us)
    try:
        fd = os.open(device, os.O_WRONLY | os.O_CLOEXEC)
    except OSError as exc:
        raise TeleopError(
            f"cannot limit the CPUs' wake-up latency: {device}: {exc.strerror}"
            " (needs root or write access to it)"
        ) from None
    try:
        os.write(fd, struct.pack("=i", limit_us))
    except OSError as exc:
        os.close(fd)
        raise TeleopError(
            f"cannot limit the CPUs' wake-up latency: {device}: {exc.strerror}"
        ) from None
    _held.append(fd)


def tighten_timer_slack() -> bool:
    """Let the kernel delay the calling thread's timed wake-ups by 1 ns at most, not the 50 µs
    it may add by default to batch them with others (Linux ``PR_SET_TIMERSLACK``); True if set.
    On the test VM this took a 5.7-ms sleep's oversleep from 74-75 µs to 24 µs at the median
    (docs/performance.md). Elsewhere (not Linux), nothing: False."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        return libc.prctl(PR_SET_TIMERSLACK, 1, 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


def held() -> int:
    """How many requests this process holds."""
    return len(_held)


__all__ = [
    "DEVICE",
    "MAX_LIMIT_US",
    "held",
    "limit_wakeup",
    "parse_limit",
    "tighten_timer_slack",
    "unavailable",
]
