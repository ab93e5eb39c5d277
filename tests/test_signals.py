"""SIGTERM and SIGINT: raised in the main thread, deferred to the end of a shielded block."""

from __future__ import annotations

import os
import signal

import pytest

from teleop.transport.signals import Terminated, install_termination_handlers, shielded


@pytest.fixture
def handlers():
    old = {s: signal.getsignal(s) for s in (signal.SIGTERM, signal.SIGINT)}
    install_termination_handlers()
    yield
    for s, h in old.items():
        signal.signal(s, h)


@pytest.mark.parametrize(("sig", "exc"), [(signal.SIGTERM, Terminated),
                                          (signal.SIGINT, KeyboardInterrupt)])  # fmt: skip
def test_a_signal_in_a_shielded_block_takes_effect_when_it_ends(handlers, sig, exc):
    done = []
    with pytest.raises(exc), shielded():
        with shielded():  # nested: only the outermost block's end raises
            os.kill(os.getpid(), sig)
            done.append("inner")
        done.append("outer")  # the message in hand is still handled and counted
    assert done == ["inner", "outer"]
    with pytest.raises(exc):
        os.kill(os.getpid(), sig)  # outside a block: at once
        signal.pause()  # not reached: the handler raises first
