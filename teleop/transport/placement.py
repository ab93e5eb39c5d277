"""Where a process's threads run, and how urgently: the CPUs they may use, a CPU of its own for
one thread, and Linux's real-time scheduling policy for all of them.

Linux's CPU affinity (``os.sched_setaffinity``), per thread: a thread starts with its creator's
set, so a set applied to every thread of a process before it starts Zenoh holds for all of its
threads. :func:`isolate_thread` then moves the calling thread (the operator's control loop) onto
one CPU alone and every other thread of the process off it: Zenoh's network threads, which
deliver its states, run beside the other processes instead of taking turns with the control
loop. docs/performance.md tells why the control loop busy-waits there rather than sleeping.

The scheduling policy is per thread and inherited the same way. Under ``SCHED_FIFO``
(:func:`apply_priority`) a thread runs as soon as it is runnable, ahead of every ordinary thread,
until it blocks or a thread of a higher real-time priority wants its CPU: for processes that
sleep between messages and must not wait behind other work when one comes (the plant and the
link on the CPUs an isolated demo leaves them). Linux throttles real-time threads to 95 % of
each second by default (``kernel.sched_rt_runtime_us``), so a busy-waiting loop must not run
under it. Setting it needs root (``CAP_SYS_NICE``) or an ``RLIMIT_RTPRIO`` of the priority.
"""

from __future__ import annotations

import os
import threading
from collections.abc import Iterable

from teleop.errors import ConfigError, TeleopError

MAX_CPU = 4095  # Linux's CONFIG_NR_CPUS ceiling: a larger number is a typo
MIN_PRIORITY, MAX_PRIORITY = 1, 99  # SCHED_FIFO's range on Linux


def parse_cpus(text: str, flag: str = "--cpus") -> frozenset[int]:
    """``"0,2-3"`` -> {0, 2, 3}.

    Raises:
        ConfigError: naming ``flag``, for anything but comma-separated CPU numbers and ranges.
    """
    cpus: set[int] = set()
    for part in str(text).split(","):
        lo, dash, hi = part.strip().partition("-")
        try:
            a = int(lo)
            b = int(hi) if dash else a
        except ValueError:
            raise ConfigError(flag, text, "must be CPU numbers and ranges, e.g. 0,2-3") from None
        if not 0 <= a <= b <= MAX_CPU:
            raise ConfigError(flag, text, f"each range must run upwards within 0..{MAX_CPU}")
        cpus.update(range(a, b + 1))
    return frozenset(cpus)


def format_cpus(cpus: Iterable[int]) -> str:
    """{0, 2, 3} -> ``"0,2,3"`` (what :func:`parse_cpus` reads back)."""
    return ",".join(str(c) for c in sorted(cpus))


def allowed_cpus() -> frozenset[int]:
    """The CPUs this process may run on now."""
    return frozenset(os.sched_getaffinity(0))


def check_cpus(cpus: frozenset[int], allowed: frozenset[int], flag: str = "--cpus") -> None:
    """Raise ConfigError naming ``flag`` unless ``cpus`` is a non-empty subset of ``allowed``."""
    if not cpus:
        raise ConfigError(flag, "", "must name at least one CPU")
    if not cpus <= allowed:
        raise ConfigError(flag, format_cpus(cpus),
                          f"this process may only use CPUs {format_cpus(allowed)}")  # fmt: skip


def _threads() -> list[int]:
    try:
        return [int(t) for t in os.listdir("/proc/self/task")]
    except OSError:  # no /proc: the calling thread alone
        return [0]


def _set(tid: int, cpus: frozenset[int]) -> None:
    try:
        os.sched_setaffinity(tid, cpus)
    except ProcessLookupError:  # the thread has ended meanwhile
        pass
    except OSError as exc:
        raise TeleopError(f"cannot run on CPUs {format_cpus(cpus)}: {exc.strerror}") from None


def apply_cpus(cpus: frozenset[int]) -> None:
    """Run every thread of this process, and every thread it starts from now on, on ``cpus``.

    Raises:
        ConfigError: ``cpus`` is empty or not among the CPUs the process may use.
        TeleopError: the system refused (one line).
    """
    check_cpus(cpus, allowed_cpus())
    for tid in _threads():
        _set(tid, cpus)


def isolate_thread(cpu: int, flag: str = "--control-cpu") -> frozenset[int]:
    """Run the calling thread on ``cpu`` alone and every other thread of the process off it, the
    calling thread under the normal scheduling policy (it is to busy-wait there).

    Threads started later by the calling thread get ``{cpu}`` too; those started by the others
    get the others' set.

    Returns:
        The CPUs the other threads now run on.

    Raises:
        ConfigError: ``cpu`` is not among the CPUs the process may use, or it is the only one.
        TeleopError: the system refused (one line).
    """
    allowed = allowed_cpus()
    if cpu not in allowed:
        raise ConfigError(flag, cpu, f"this process may only use CPUs {format_cpus(allowed)}")
    rest = allowed - {cpu}
    if not rest:
        raise ConfigError(flag, cpu, "needs a second CPU for the process's other threads")
    me = threading.get_native_id()
    for tid in _threads():
        if tid != me:
            _set(tid, rest)
    _set(0, frozenset({cpu}))
    _normal_policy()
    return rest


def runs_realtime_policy() -> bool:
    """Whether the calling thread runs under a real-time policy (SCHED_FIFO or SCHED_RR)."""
    get = getattr(os, "sched_getscheduler", None)
    return get is not None and get(0) in (os.SCHED_FIFO, os.SCHED_RR)


def _normal_policy() -> None:
    """Put the calling thread under the normal policy if it runs under a real-time one (one
    inherited from whatever started the process): Linux throttles a busy-waiting real-time
    thread (module docstring). Lowering a policy needs no privilege."""
    if runs_realtime_policy():
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))


def parse_priority(text: str, flag: str = "--rt-priority") -> int:
    """A SCHED_FIFO priority from its flag's text.

    Raises:
        ConfigError: naming ``flag``, for anything but a whole number in 1..99.
    """
    # int() would also take " 7", "1_0" and "+7": only plain digits are a priority
    value = int(text) if text.isascii() and text.isdigit() else None
    check_priority(text if value is None else value, flag)
    assert value is not None
    return value


def check_priority(value: object, flag: str = "--rt-priority") -> None:
    """Raise ConfigError naming ``flag`` unless ``value`` is a whole number in 1..99."""
    if isinstance(value, bool) or not isinstance(value, int):
        raise ConfigError(flag, value, f"must be a whole number in {MIN_PRIORITY}..{MAX_PRIORITY}")
    if not MIN_PRIORITY <= value <= MAX_PRIORITY:
        raise ConfigError(flag, value, f"must be in {MIN_PRIORITY}..{MAX_PRIORITY}")


def _fifo(tid: int, priority: int) -> None:
    if not hasattr(os, "sched_setscheduler"):
        raise TeleopError(f"cannot run at real-time priority {priority}: this system has no "
                          "SCHED_FIFO (Linux only)")  # fmt: skip
    try:
        os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(priority))
    except ProcessLookupError:  # the thread has ended meanwhile
        pass
    except OSError as exc:
        raise TeleopError(
            f"cannot run at real-time priority {priority} (SCHED_FIFO): {exc.strerror} (needs "
            f"root, CAP_SYS_NICE or an RLIMIT_RTPRIO of at least {priority})"
        ) from None


def apply_priority(priority: int) -> None:
    """Run every thread of this process, and every thread it starts from now on, under
    SCHED_FIFO at ``priority``.

    Raises:
        ConfigError: ``priority`` is not in 1..99.
        TeleopError: the system refused (one line).
    """
    check_priority(priority)
    for tid in _threads():
        _fifo(tid, priority)


def priority_unavailable(priority: int = MAX_PRIORITY) -> str | None:
    """Why this process cannot run threads at ``priority`` under SCHED_FIFO, in a few words, or
    None if it can. Tried on a thread of its own that ends at once: nothing else changes."""
    why: list[str] = []

    def attempt() -> None:
        try:
            _fifo(0, priority)
        except TeleopError as exc:
            why.append(str(exc).partition(": ")[2] or str(exc))
        except Exception as exc:  # noqa: BLE001 - whatever it is, the answer is "cannot"
            why.append(f"{type(exc).__name__}: {exc}")

    t = threading.Thread(target=attempt, name="priority-probe")
    t.start()
    t.join()
    return why[0] if why else None


def isolation(cpus: frozenset[int]) -> tuple[frozenset[int], int] | None:
    """How a set of CPUs splits for a control thread of its own: (the others', the control's),
    the highest-numbered CPU going to the control thread; None for fewer than 2 CPUs."""
    if len(cpus) < 2:
        return None
    control = max(cpus)
    return cpus - {control}, control


__all__ = [
    "MAX_PRIORITY",
    "MIN_PRIORITY",
    "allowed_cpus",
    "apply_cpus",
    "apply_priority",
    "check_priority",
    "check_cpus",
    "format_cpus",
    "isolate_thread",
    "isolation",
    "parse_cpus",
    "parse_priority",
    "priority_unavailable",
    "runs_realtime_policy",
]
