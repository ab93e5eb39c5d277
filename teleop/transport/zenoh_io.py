"""Opening Zenoh sessions the way every teleop process does.

Peer mode, fixed endpoints and multicast scouting off by default (deterministic on loopback);
``--config FILE`` loads a full Zenoh JSON5 config instead, and ``--cfg KEY:VALUE`` overrides single
keys, as the zenoh-python examples do. See api_notes.md §1 for the pitfalls handled here.
"""

from __future__ import annotations

import argparse
import json
import os
import threading
from collections.abc import Sequence
from dataclasses import dataclass, field

import zenoh

from teleop.errors import ConfigError, TeleopError

#: Environment variables a container (docker-compose.yml) uses to pass endpoints.
ENV_CONNECT = "TELEOP_ZENOH_CONNECT"
ENV_LISTEN = "TELEOP_ZENOH_LISTEN"
ENV_CONFIG = "TELEOP_ZENOH_CONFIG"


@dataclass(frozen=True)
class ZenohConfig:
    """How a process joins the Zenoh network.

    Attributes:
        mode: "peer" or "client".
        listen: Endpoints to listen on, e.g. ("tcp/127.0.0.1:7447",).
        connect: Endpoints to connect to.
        config_file: A Zenoh JSON5 configuration file; overrides the defaults above.
        overrides: (key, JSON5 value) pairs applied last.
        multicast_scouting: Whether to scout with UDP multicast.
    """

    mode: str = "peer"
    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    config_file: str | None = None
    overrides: tuple[tuple[str, str], ...] = field(default_factory=tuple)
    multicast_scouting: bool = False

    def __post_init__(self) -> None:
        if self.mode not in ("peer", "client"):
            raise ConfigError("--mode", self.mode, "must be peer or client")
        for ep in (*self.listen, *self.connect):
            if "/" not in ep:
                raise ConfigError("endpoint", ep, "must look like tcp/127.0.0.1:7447")

    def to_zenoh(self) -> zenoh.Config:
        """The zenoh.Config this describes.

        Raises:
            TeleopError: if the file does not load or a key is unknown to Zenoh.
        """
        try:
            conf = zenoh.Config.from_file(self.config_file) if self.config_file else zenoh.Config()
            if not self.config_file:
                conf.insert_json5("mode", json.dumps(self.mode))
                conf.insert_json5("scouting/multicast/enabled", json.dumps(self.multicast_scouting))
                conf.insert_json5("scouting/gossip/enabled", "false")
            if self.listen:
                conf.insert_json5("listen/endpoints", json.dumps(list(self.listen)))
            if self.connect:
                conf.insert_json5("connect/endpoints", json.dumps(list(self.connect)))
            for key, value in self.overrides:
                conf.insert_json5(key, value)
        except zenoh.ZError as exc:
            raise TeleopError(f"zenoh configuration: {exc}") from None
        return conf


def add_zenoh_flags(parser: argparse.ArgumentParser) -> None:
    """The Zenoh flags every process takes (as in the zenoh-python examples)."""
    g = parser.add_argument_group("zenoh")
    g.add_argument("--mode", choices=("peer", "client"), default="peer", help="zenoh mode")
    g.add_argument(
        "--listen",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="endpoint to listen on, e.g. tcp/127.0.0.1:7447 (repeatable)",
    )
    g.add_argument(
        "--connect",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="endpoint to connect to (repeatable)",
    )
    g.add_argument(
        "--config",
        dest="zenoh_config",
        metavar="FILE",
        help=f"zenoh JSON5 config file (env {ENV_CONFIG})",
    )
    g.add_argument(
        "--cfg",
        action="append",
        default=[],
        metavar="KEY:VALUE",
        help="override one zenoh config key with a JSON5 value (repeatable)",
    )
    g.add_argument("--prefix", default="teleop/baxter", help="key-expression prefix")


def _split_env(name: str) -> tuple[str, ...]:
    value = os.environ.get(name, "")
    return tuple(x.strip() for x in value.split(",") if x.strip())


def zenoh_config_from_args(args: argparse.Namespace) -> ZenohConfig:
    """Build a ZenohConfig from the shared flags, with the TELEOP_ZENOH_* environment as default."""
    overrides = []
    for item in args.cfg:
        key, sep, value = item.partition(":")
        if not sep or not key:
            raise ConfigError("--cfg", item, "must be KEY:VALUE with a JSON5 value")
        overrides.append((key, value))
    return ZenohConfig(
        mode=args.mode,
        listen=tuple(args.listen) or _split_env(ENV_LISTEN),
        connect=tuple(args.connect) or _split_env(ENV_CONNECT),
        config_file=args.zenoh_config or os.environ.get(ENV_CONFIG) or None,
        overrides=tuple(overrides),
    )


def open_session(config: ZenohConfig) -> zenoh.Session:
    """Open a session; use it as a context manager so that it always closes.

    Closing matters: a process with a callback subscriber never exits otherwise
    (api_notes.md §1.9); the session is also registered to close before the interpreter joins
    its threads, so that even an unexpected exit does not hang.

    Raises:
        TeleopError: if Zenoh refuses the configuration or cannot open.
    """
    try:
        session = zenoh.open(config.to_zenoh())
    except zenoh.ZError as exc:
        raise TeleopError(f"cannot open zenoh session: {exc}") from None
    # threading._register_atexit runs before non-daemon threads are joined (api_notes §1.9).
    register = getattr(threading, "_register_atexit", None)
    if register is not None:
        register(_close_quietly, session)
    return session


def _close_quietly(session: zenoh.Session) -> None:
    try:
        if not session.is_closed():
            session.close()
    except Exception:  # noqa: BLE001 - closing at exit must never raise
        pass


def wait_for_liveliness(
    session: zenoh.Session, keys: Sequence[str], timeout_s: float, poll_s: float = 0.05
) -> None:
    """Block until a liveliness token exists for every key, or raise TeleopError on timeout."""
    import time

    deadline = time.monotonic() + timeout_s
    missing = list(keys)
    while missing:
        present = set()
        for key in missing:
            for reply in session.liveliness().get(key, timeout=min(1.0, timeout_s)):
                if reply.ok is not None:
                    present.add(key)
        missing = [k for k in missing if k not in present]
        if not missing:
            return
        if time.monotonic() > deadline:
            raise TeleopError(f"timed out after {timeout_s:g} s waiting for {', '.join(missing)}")
        time.sleep(poll_s)


class QueueSubscriber:
    """A subscriber whose samples wait in a ``queue.Queue`` for the process's own loop.

    The Zenoh callback only enqueues ``(payload bytes, key)``, so the loop can block with a
    timeout (Zenoh's FIFO channels cannot) and stays single-threaded. The callback thread ends
    when the session closes (open sessions with ``with``; api_notes.md §1.9).

    Args:
        session: An open session.
        key: The key expression to subscribe to.
        maxsize: Queue bound; when full the callback blocks, which back-pressures Zenoh
            instead of dropping silently.
    """

    def __init__(self, session: zenoh.Session, key: str, maxsize: int = 4096) -> None:
        import queue

        self._queue: queue.Queue[tuple[bytes, str]] = queue.Queue(maxsize)
        self._empty = queue.Empty
        self._sub = session.declare_subscriber(key, self._on_sample)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        self._queue.put((sample.payload.to_bytes(), str(sample.key_expr)))

    def get(self, timeout_s: float | None) -> tuple[bytes, str] | None:
        """The next (payload, key), waiting up to ``timeout_s`` (None: forever); None on timeout."""
        try:
            return self._queue.get(timeout=timeout_s)
        except self._empty:
            return None

    def get_nowait(self) -> tuple[bytes, str] | None:
        """The next (payload, key) if one is queued, else None."""
        try:
            return self._queue.get_nowait()
        except self._empty:
            return None

    def undeclare(self) -> None:
        """Stop receiving."""
        self._sub.undeclare()
