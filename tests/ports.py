"""Free TCP ports for the integration tests, so that tests can run in parallel (pytest -n).

Usage::

    from ports import free_block, free_port

    port = free_port()            # one port: ``tcp/127.0.0.1:{port}``
    base = free_block(4)          # base..base+3, e.g. ``teleop demo --base-port {base}``

Race: a port is free when it is checked, and is released before the process under test binds
it, so another process may take it in between (rare; the test then fails to connect).
"""

from __future__ import annotations

import contextlib
import random
import socket

#: The range :func:`free_block` draws from.
BLOCK_RANGE = (20000, 60000)

_rng = random.SystemRandom()  # independent of any test's random.seed(...)


def _bind(host: str, port: int) -> socket.socket:
    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    try:
        sock.bind((host, port))
    except OSError:
        sock.close()
        raise
    return sock


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port that is free on ``host`` now (the OS picks it: bind port 0, read, close)."""
    with _bind(host, 0) as sock:
        return sock.getsockname()[1]


def free_ports(n: int, host: str = "127.0.0.1") -> list[int]:
    """``n`` distinct TCP ports free on ``host`` now (all held open together while chosen)."""
    with contextlib.ExitStack() as stack:
        socks = [stack.enter_context(_bind(host, 0)) for _ in range(n)]
        return [s.getsockname()[1] for s in socks]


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
