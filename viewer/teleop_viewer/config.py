"""The viewer's settings: frozen values, built from the flags at the process edge (``main``).

Every default is written here once, with its flag (:mod:`teleop.settings.flags`): ``--help``
shows it, and an error names the flag the user typed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

from teleop.clock import ClockMode
from teleop.errors import ConfigError
from teleop.settings.flags import flag

CLOCKS: tuple[str, ...] = tuple(mode.value for mode in ClockMode)
"""The ``clock`` values: the processes' clock modes (``realtime``, ``lockstep``)."""


def _positive_s(name: str, value: float) -> None:
    if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
        raise ConfigError(name, value, "must be a positive, finite time in [s]")


def _count(name: str, value: int) -> None:
    if not (isinstance(value, int) and value >= 1):
        raise ConfigError(name, value, "must be an integer >= 1")


def _port(name: str, value: int) -> None:
    if not (isinstance(value, int) and 0 < value < 65536):
        raise ConfigError(name, value, "must be a TCP port in 1..65535")


@dataclass(frozen=True)
class LoopConfig:
    """How the viewer's loop runs.

    Attributes:
        duration_s: Stop after this long (from the subscription) in wall [s]; None = never.
        flush_interval_s: Send the buffered rows at least this often, in [s] (the live lag).
        counters_interval_s: Log ``/viewer/received/*`` this often, in [s].
        poll_interval_s: Longest wait for a sample when the subscription is empty, and the
            subscription's polling step, in [s] (the viewer sends rows every
            ``flush_interval_s`` anyway: waking more often only costs CPU).
        max_drain: Samples handled before the loop checks its timers again.
        queue_capacity: Samples the subscription's ring buffer holds. When the viewer falls that
            far behind the oldest samples are dropped rather than making Zenoh wait, so a slow
            viewer never slows the plant or the operator; the sink counts what it missed from
            ``seq`` gaps (``/viewer/missed/<key>``).
    """

    duration_s: float | None = flag(
        None,
        name="--duration",
        metavar="S",
        help="stop after this many wall seconds",
        show_default="never",
    )
    flush_interval_s: float = 0.25
    counters_interval_s: float = 1.0
    poll_interval_s: float = 0.05
    max_drain: int = 2000
    queue_capacity: int = 65536

    def __post_init__(self) -> None:
        if self.duration_s is not None:
            _positive_s("duration_s", self.duration_s)
        for name in ("flush_interval_s", "counters_interval_s", "poll_interval_s"):
            _positive_s(name, getattr(self, name))
        for name in ("max_drain", "queue_capacity"):
            _count(name, getattr(self, name))


@dataclass(frozen=True)
class ViewerConfig:
    """What the viewer process records, where to, and how it serves it.

    Attributes:
        save_path: The .rrd to write (its folder is created).
        clock: ``"realtime"`` or ``"lockstep"``: how message stamps map to ``sim_time``
            (:mod:`teleop_viewer.timelines`).
        arm_rate_hz: 3D arm frame rate on ``sim_time``, in [Hz]; 0 logs no 3D arm (and skips
            loading the meshes).
        recording_id: Rerun recording id; a fresh UUID if None.
        serve: Also host a gRPC server and a web viewer.
        web_port: The web viewer's HTTP port.
        grpc_port: The hosted gRPC server's port.
        bind_ip: Address the gRPC server binds (``0.0.0.0`` to share it).
        spawn: Also stream to a native viewer (needs a display).
        viewer_port: The native viewer's gRPC port; must differ from ``grpc_port`` when both
            ``serve`` and ``spawn`` are set.
        monitor_all: Subscribe to every key under the prefix (``<prefix>/**``), counting the
            commands and anything a stranger puts there too; False: only the keys it logs
            (:func:`teleop_viewer.sink.subscribed_keys`), which spares the viewer, the
            operator and the link a copy of every command.
        loop: The loop's timers and sizes.
    """

    save_path: Path = flag(
        Path("recordings/live.rrd"), name="--save", metavar="FILE", help="recording to write"
    )
    clock: ClockMode = flag(
        ClockMode.REALTIME,
        help="lockstep: sim_time = the plant's t_s; realtime: sim_time = wall_s - offset of "
        "the operator's clock (learned from its first telemetry)",
    )
    arm_rate_hz: float = flag(
        20.0, name="--arm-rate", metavar="HZ", help="3D arm frame rate on sim_time [Hz] (0: none)"
    )
    recording_id: str | None = flag(
        None, name="--recording-id", help="Rerun recording id", show_default="a fresh UUID"
    )
    serve: bool = flag(
        False, help="also host a gRPC server and a web viewer (headless hosts); prints the URL"
    )
    web_port: int = flag(9090, name="--web-port", help="web viewer port")
    grpc_port: int = flag(9876, name="--grpc-port", help="gRPC server port")
    bind_ip: str = flag(
        "127.0.0.1",
        name="--bind",
        metavar="IP",
        help="address the gRPC server binds (0.0.0.0 to share)",
    )
    spawn: bool = flag(False, help="also stream to a native viewer (needs a display)")
    viewer_port: int = flag(9876, name="--viewer-port", help="native viewer's gRPC port")
    monitor_all: bool = flag(
        False,
        help="subscribe to every key under the prefix (<prefix>/**), counting commands and "
        "strangers' keys too, instead of only the keys it logs (states, telemetry, the plant's "
        "status, link changes)",
    )
    loop: LoopConfig = field(default_factory=LoopConfig)

    def __post_init__(self) -> None:
        if self.clock not in CLOCKS:
            raise ConfigError("clock", self.clock, f"must be one of {', '.join(CLOCKS)}")
        object.__setattr__(self, "clock", ClockMode(self.clock))
        if not (math.isfinite(self.arm_rate_hz) and self.arm_rate_hz >= 0):
            raise ConfigError("arm_rate_hz", self.arm_rate_hz, "must be >= 0 [Hz] (0: no 3D)")
        if self.recording_id is not None and not self.recording_id:
            raise ConfigError("recording_id", self.recording_id, "must not be empty")
        if not self.bind_ip:
            raise ConfigError("bind_ip", self.bind_ip, "must be an IP address")
        for name in ("web_port", "grpc_port", "viewer_port"):
            _port(name, getattr(self, name))
        if self.serve and self.spawn and self.viewer_port == self.grpc_port:
            raise ConfigError(
                "viewer_port", self.viewer_port, f"must differ from grpc_port={self.grpc_port}"
            )
