"""The tests' free ports lie below the kernel's ephemeral range, so that no outgoing connection's
source port can take one between its check and its bind."""

from __future__ import annotations

from pathlib import Path

import ports


def test_every_port_drawn_is_free_distinct_and_below_the_ephemeral_range():
    lo, hi = ports.BLOCK_RANGE
    ephemeral = Path("/proc/sys/net/ipv4/ip_local_port_range")
    if ephemeral.exists():
        assert hi <= int(ephemeral.read_text().split()[0])
    drawn = ports.free_ports(16)
    assert len(set(drawn)) == 16 and all(lo <= p < hi for p in drawn)
    base = ports.free_block(4)
    assert lo <= base and base + 3 < hi
    for p in (ports.free_port(), *drawn[:3], base):
        ports._bind("127.0.0.1", p).close()  # free: it binds
