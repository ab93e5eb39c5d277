"""Free TCP ports for the integration tests, so that tests can run in parallel (pytest -n).

Usage::

    from ports import free_block, free_port

    port = free_port()            # one port: ``tcp/127.0.0.1:{port}``
    base = free_block(4)          # base..base+3, e.g. ``teleop demo --base-port {base}``

Race: a port is free when it is checked, and is released before the process under test binds
it, so another process may take it in between. Every port here is drawn below the kernel's
ephemeral range (``/proc/sys/net/ipv4/ip_local_port_range``), from which every outgoing
connection takes its source port: the many Zenoh sessions of a parallel run connect all the
time, and one of them once took a demo's port between the check and the bind. Only another
test's listener can take a port here, and they draw at random too.
"""

from __future__ import annotations

import contextlib
import random
import socket
from pathlib import Path

_rng = random.SystemRandom()  # independent of any test's random.seed(...)
LOWEST = 20000


def _ephemeral_low() -> int:
    try:
        return int(Path("/proc/sys/net/ipv4/ip_local_port_range").read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return 32768  # Linux's default


#: The range the ports are drawn from: [LOWEST, the first ephemeral port).
BLOCK_RANGE = (LOWEST, max(LOWEST + 1000, _ephemeral_low()))


def _bind(host: str, port: int) -> socket.socket:
    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    try:
        sock.bind((host, port))
    except OSError:
        sock.close()
        raise
    return sock


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port that is free on ``host`` now, drawn from :data:`BLOCK_RANGE`."""
    return free_ports(1, host)[0]


def free_ports(n: int, host: str = "127.0.0.1", attempts: int = 200) -> list[int]:
    """``n`` distinct TCP ports free on ``host`` now (all held open together while chosen),
    drawn at random from :data:`BLOCK_RANGE`.

    Raises:
        RuntimeError: not found in ``attempts`` tries.
    """
    lo, hi = BLOCK_RANGE
    with contextlib.ExitStack() as stack:
        ports: list[int] = []
        for _ in range(attempts):
            if len(ports) == n:
                return ports
            port = _rng.randrange(lo, hi)
            if port in ports:
                continue
            try:
                stack.enter_context(_bind(host, port))
            except OSError:
                continue
            ports.append(port)
        if len(ports) == n:
            return ports
    raise RuntimeError(f"no {n} free ports on {host} in {attempts} tries")


def free_block(n: int, host: str = "127.0.0.1", attempts: int = 200) -> int:
    """A base port ``b`` such that ``b .. b+n-1`` are all free on ``host`` now.

    Candidates start at a random port in :data:`BLOCK_RANGE` and each of the ``n`` ports is
    checked by binding it (all held together, then released).

    Raises:
        RuntimeError: no free block found in ``attempts`` tries.
    """
    lo, hi = BLOCK_RANGE
    if not (1 <= n <= hi - lo):
        raise ValueError(f"n={n} must be in 1..{hi - lo}")
    for _ in range(attempts):
        base = _rng.randrange(lo, hi - n + 1)
        with contextlib.ExitStack() as stack:
            try:
                for port in range(base, base + n):
                    stack.enter_context(_bind(host, port))
            except OSError:
                continue
            return base
    raise RuntimeError(f"no block of {n} free ports on {host} in {attempts} tries")
