"""Plant, link and operator as real processes in a full mesh, and a watcher session beside them.

Used by the integration tests that steer a running testbed (``test_networked.py``,
``test_fault_processes.py``): :func:`start_trio` starts the three processes on a block of free
ports; :class:`Watcher` records the operator's telemetry and the plant's states and sends
PlantControl queries.
"""

from __future__ import annotations

import time

import zenoh
from procs import Procs

from teleop.messages import (
    ControllerTelemetry,
    JointState,
    Keys,
    PlantControl,
    PlantStatus,
    decode,
    encode,
)

KEYS = Keys()
#: start_trio: B..B+2 for the processes, B+3..B+8 for restarted ones, B+9 for the watcher.
TRIO_PORTS = 10


def ep(port: int) -> str:
    return f"tcp/127.0.0.1:{port}"


class Watcher:
    """A test client: records the operator's telemetry and the plant's states."""

    def __init__(self, session: zenoh.Session) -> None:
        self.telemetry: list[ControllerTelemetry] = []
        self.states: list[JointState] = []
        self._subs = [
            session.declare_subscriber(KEYS.controller_telemetry, self._on_tel),
            session.declare_subscriber(KEYS.state_raw, self._on_state),
        ]
        self.session = session

    def _on_tel(self, s):
        self.telemetry.append(decode(s.payload.to_bytes(), expected=ControllerTelemetry))

    def _on_state(self, s):
        self.states.append(decode(s.payload.to_bytes(), expected=JointState))

    def plant(self, op: str) -> PlantStatus:
        req = encode(PlantControl(seq=0, t_s=0.0, wall_s=time.time(), op=op))
        for reply in self.session.get(KEYS.plant_control, payload=req, timeout=2.0):
            if reply.ok is not None:
                return decode(reply.ok.payload.to_bytes(), expected=PlantStatus)
        raise AssertionError("no plant reply")


def start_trio(procs: Procs, port: int, delay: float, operator_args: list[str],
               plant_args: list[str] = (), link_args: list[str] = ()):  # fmt: skip
    """Plant, link and operator in a full mesh; each also connects to the watcher (port + 9)."""
    watcher = ("--connect", ep(port + 9))
    plant = procs.start("plant", "--listen", ep(port), "--max-gap", "0.2", *plant_args,
                        *watcher, name="plant")  # fmt: skip
    link = procs.start("link", "--listen", ep(port + 1), "--connect", ep(port),
                       "--set", f"delay_s={delay}", *link_args, *watcher,
                       name="link")  # fmt: skip
    operator = procs.start("operator", *operator_args, "--listen", ep(port + 2), "--connect",
                           ep(port), "--connect", ep(port + 1), *watcher,
                           name="operator")  # fmt: skip
    return plant, link, operator
