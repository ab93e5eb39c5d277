"""Zenoh the way every teleop process uses it: sessions, and the loops' Transport over them.

Peer mode, fixed endpoints and multicast scouting off by default (deterministic on loopback).
Each process listens on its role's endpoint of :data:`ROLE_ENDPOINTS` (loopback, 7447-7450)
unless told otherwise and connects to the others', so that the four find each other on one
machine with no flags; a control client (``teleop plant status``) connects to its server's.
``--config FILE`` loads a full Zenoh JSON5 config instead, and ``--cfg KEY:VALUE`` overrides single
keys, as the zenoh-python examples do (docs/transport.md has the pitfalls handled here).
``--secure DIR`` makes every link mutual TLS with the role's certificate from DIR and turns on
Zenoh's access control (:mod:`teleop.transport.acl`, docs/security.md).
:class:`ZenohTransport` is the :class:`~teleop.transport.base.Transport` the processes hand their
loops.
"""

from __future__ import annotations

import argparse
import contextlib
import datetime as dt
import json
import math
import os
import queue
import re
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple

import zenoh

from teleop.clock import Clock
from teleop.errors import ConfigError, DecodeError, TeleopError
from teleop.messages import ENCODING, Keys, decode, encode
from teleop.messages.keys import DEFAULT_PREFIX
from teleop.settings.one_line import zenoh_error_line
from teleop.transport.acl import (
    ROLES,
    access_control,
    secure_endpoint,
    tls_settings,
)
from teleop.transport.base import Presence, Sample
from teleop.transport.placement import (
    apply_cpus,
    apply_priority,
    check_priority,
    parse_cpus,
    parse_priority,
)
from teleop.transport.wakeup import DEVICE as WAKEUP_DEVICE
from teleop.transport.wakeup import limit_wakeup, parse_limit

#: Environment variables a container (docker-compose.yml) uses to pass endpoints, comma-separated
#: (set but empty: none), in place of ``--connect`` / ``--listen``.
ENV_CONNECT = "TELEOP_ZENOH_CONNECT"
ENV_LISTEN = "TELEOP_ZENOH_LISTEN"
ENV_CONFIG = "TELEOP_ZENOH_CONFIG"
#: ... and the certificate folder of ``--secure`` (docker-compose.secure.yml).
ENV_SECURE = "TELEOP_ZENOH_SECURE"
#: The processes whose subcommand name is their role (``teleop plant`` presents plant.pem), in
#: the order ``teleop demo`` starts them: the i-th listens on ``DEFAULT_BASE_PORT + i``.
PROCESS_ROLES = ("plant", "link", "viewer", "operator")
#: The processes listen on loopback by default: nothing off this machine reaches them.
DEFAULT_HOST = "127.0.0.1"
DEFAULT_BASE_PORT = 7447


def role_endpoints(
    base_port: int = DEFAULT_BASE_PORT, host: str = DEFAULT_HOST, secure: bool = False
) -> dict[str, str]:
    """Role -> the endpoint it listens on: ``tcp/HOST:PORT`` (``tls/`` under ``--secure``) with
    PORT = ``base_port`` + its index in :data:`PROCESS_ROLES` (also ``teleop demo``'s layout)."""
    scheme = "tls" if secure else "tcp"
    return {role: f"{scheme}/{host}:{base_port + i}" for i, role in enumerate(PROCESS_ROLES)}


#: Where each process listens by default: plant tcp/127.0.0.1:7447, link :7448, viewer :7449,
#: operator :7450. Each also connects by default to the other three, and a control client
#: (``teleop plant status``, ``teleop link set``) to its server's.
ROLE_ENDPOINTS = role_endpoints()


def default_endpoints(
    process: str | None, server: str | None = None, secure: bool = False
) -> tuple[tuple[str, ...] | None, tuple[str, ...]]:
    """The (listen, connect) endpoints of a session that no flag, variable or file sets.

    Args:
        process: The role of a process (``teleop plant``): it listens on its own endpoint of
            :func:`role_endpoints` and connects to every other role's (a process given its
            listen endpoints takes no default connects: :func:`zenoh_config_from_args`).
        server: The role a control client asks (``teleop plant status``: plant): it listens on
            nothing and connects to that role's endpoint.
        secure: ``tls/`` endpoints instead of ``tcp/``.

    Returns:
        With neither role: (None, ()), Zenoh's own listen default and no connect.
    """
    eps = role_endpoints(secure=secure)
    if process is not None:
        return (eps[process],), tuple(ep for role, ep in eps.items() if role != process)
    if server is not None:
        return (), (eps[server],)
    return None, ()


@dataclass(frozen=True)
class Security:
    """``--secure``: mutual TLS on every link, and the access-control rules.

    Attributes:
        directory: The folder ``teleop certs init`` wrote (ca.pem, <role>.pem, <role>.key).
        identity: The role whose certificate this session presents (one of ``ROLES``).
        prefix: The key-expression prefix the rules are written for.
    """

    directory: Path
    identity: str
    prefix: str = DEFAULT_PREFIX

    def __post_init__(self) -> None:
        object.__setattr__(self, "directory", Path(self.directory))
        if self.identity not in ROLES:
            raise ConfigError("--identity", self.identity, f"must be one of {', '.join(ROLES)}")
        Keys(self.prefix)  # validates it

    def apply(self, conf: zenoh.Config, now: dt.datetime) -> None:
        """Put TLS, the TLS-only endpoints and the access control into ``conf``.

        Raises:
            ConfigError: the folder lacks this identity's files, or they are wrong or expired.
            TeleopError: an endpoint of ``conf`` is not TCP or TLS.
        """
        from teleop.transport.certs import check_identity

        identity = check_identity(self.directory, self.identity, now)
        for key, value in tls_settings(identity).items():
            conf.insert_json5(f"transport/link/{key}", json.dumps(value))
        for which in ("listen", "connect"):
            eps = json.loads(conf.get_json(f"{which}/endpoints"))
            try:
                if isinstance(eps, dict):  # per mode: {"router": [...], "peer": [...]}
                    eps = {mode: [secure_endpoint(e) for e in v] for mode, v in eps.items()}
                else:
                    eps = [secure_endpoint(e) for e in eps]
            except ValueError as exc:
                raise TeleopError(f"--secure: {exc}") from None
            conf.insert_json5(f"{which}/endpoints", json.dumps(eps))
        conf.insert_json5("access_control", json.dumps(access_control(Keys(self.prefix))))


@dataclass(frozen=True)
class ZenohConfig:
    """How a process joins the Zenoh network.

    Attributes:
        mode: "peer" or "client".
        listen: Endpoints to listen on, e.g. ("tcp/127.0.0.1:7447",); () for none; None for
            the file's, or else Zenoh's own default (tcp/[::]:0: every interface, a random port).
        connect: Endpoints to connect to (none: the file's, if any).
        config_file: A Zenoh JSON5 configuration file; overrides the defaults above.
        overrides: (key, JSON5 value) pairs applied after the above.
        multicast_scouting: Whether to scout with UDP multicast.
        secure: Mutual TLS and access control, applied last (so nothing overrides them); None
            for plain TCP.
        cpus: The CPUs every thread of the process runs on, applied as the session opens
            (before Zenoh starts its threads, which inherit it: :mod:`teleop.transport.placement`);
            None: wherever the system puts them.
        wakeup_limit_us: Hold a request that idle CPUs wake within this many µs for the
            process's life, made as the session opens (:mod:`teleop.transport.wakeup`); None:
            no request.
        rt_priority: Run every thread of the process under SCHED_FIFO at this priority
            (1-99), applied as the session opens, like ``cpus``
            (:func:`teleop.transport.placement.apply_priority`); None: the normal policy.
    """

    mode: str = "peer"
    listen: tuple[str, ...] | None = None
    connect: tuple[str, ...] = ()
    config_file: str | None = None
    overrides: tuple[tuple[str, str], ...] = field(default_factory=tuple)
    multicast_scouting: bool = False
    secure: Security | None = None
    cpus: frozenset[int] | None = None
    wakeup_limit_us: int | None = None
    rt_priority: int | None = None

    def __post_init__(self) -> None:
        if self.cpus is not None:
            object.__setattr__(self, "cpus", frozenset(self.cpus))
        if self.rt_priority is not None:
            check_priority(self.rt_priority)
        if self.mode not in ("peer", "client"):
            raise ConfigError("--mode", self.mode, "must be peer or client")
        for ep in (*(self.listen or ()), *self.connect):
            if "/" not in ep:
                raise ConfigError("endpoint", ep, "must look like tcp/127.0.0.1:7447")
            if self.secure is not None:
                try:
                    secure_endpoint(ep)
                except ValueError as exc:
                    raise ConfigError("endpoint", ep, str(exc).partition(": ")[2]) from None

    def to_zenoh(self, now: dt.datetime | None = None) -> zenoh.Config:
        """The zenoh.Config this describes.

        Args:
            now: When the certificates must be valid (``secure`` only); default: the wall clock.

        Raises:
            TeleopError: if the file does not load or a key is unknown to Zenoh; under
                ``secure``, if the certificate folder does not serve (ConfigError).
        """
        try:
            conf = zenoh.Config.from_file(self.config_file) if self.config_file else zenoh.Config()
            if not self.config_file:
                conf.insert_json5("mode", json.dumps(self.mode))
                conf.insert_json5("scouting/multicast/enabled", json.dumps(self.multicast_scouting))
                conf.insert_json5("scouting/gossip/enabled", "false")
                conf.insert_json5("connect/retry", CONNECT_RETRY)
            if self.listen is not None:
                conf.insert_json5("listen/endpoints", json.dumps(list(self.listen)))
            if self.connect:
                conf.insert_json5("connect/endpoints", json.dumps(list(self.connect)))
            for key, value in self.overrides:
                conf.insert_json5(key, value)
            if self.secure is not None:
                self.secure.apply(conf, now or dt.datetime.now(dt.UTC))
        except zenoh.ZError as exc:
            raise TeleopError(f"zenoh configuration: {zenoh_error_line(str(exc))}") from None
        return conf


#: Retry a connect to an endpoint not up yet every 50 ms at first, at most every 0.5 s (Zenoh's
#: default, 1 s doubling to 4 s, makes a peer started after the one connecting wait up to 4 s).
CONNECT_RETRY = '{"period_init_ms": 50, "period_max_ms": 500, "period_increase_factor": 1.5}'

#: What ``--secure`` does, for every command that takes it.
SECURE_HELP = (
    "mutual TLS on every link with the certificates in DIR (teleop certs init DIR) and Zenoh "
    "access control by role (docs/security.md); tcp/ endpoints are read as tls/ (default: off: "
    "plain TCP, where anyone who can reach the ports can command the arm; env "
    f"{ENV_SECURE})"
)


def add_secure_flag(parser: argparse.ArgumentParser | argparse._ArgumentGroup,
                    default: object = None) -> None:  # fmt: skip
    """Add ``--secure DIR`` (also for ``teleop demo``, which passes it to its children)."""
    parser.add_argument("--secure", type=Path, default=default, metavar="DIR", help=SECURE_HELP)


def _endpoint_help(process: str | None, server: str | None) -> tuple[str, str]:
    """The help of ``--listen`` and ``--connect``: the defaults of :func:`default_endpoints`."""
    listen, connect = default_endpoints(process, server)
    tls = "; tls/ under --secure" if process or server else ""
    if process is not None:
        listen_default = f"{listen[0]}, loopback only{tls}"
        connect_default = (
            f"the other processes', {', '.join(connect)}{tls}; none if --listen is given"
        )
    elif server is not None:
        listen_default = "none: a control client only connects"
        connect_default = f"the {server}'s, {connect[0]}{tls}"
    else:
        listen_default, connect_default = "Zenoh's, tcp/[::]:0", "none"
    return (
        f"endpoint to listen on, repeatable (default: {listen_default}; env {ENV_LISTEN}, "
        "comma-separated)",
        "endpoint to connect to, repeatable, retried every <= 0.5 s until it answers "
        f"(default: {connect_default}; env {ENV_CONNECT}, comma-separated)",
    )


def add_zenoh_flags(
    parser: argparse.ArgumentParser,
    defaults: bool = True,
    role: str | None = None,
    *,
    process: str | None = None,
    server: str | None = None,
) -> None:
    """The Zenoh flags every process takes (as in the zenoh-python examples), and ``--secure``.

    Args:
        parser: Where to add them.
        defaults: False for a sub-action's parser (``teleop link set``): its flags then set
            only what is given after the action, so the same flags given before it survive.
        role: The certificate ``--secure`` presents by default; None: told by the subcommand
            (:func:`identity_of`).
        process: The process role whose default endpoints (:func:`default_endpoints`)
            :func:`zenoh_config_from_args` applies and ``--help`` shows.
        server: For a control client: the role whose default endpoint it connects to.
    """

    def default(value: object) -> object:
        return value if defaults else argparse.SUPPRESS

    # The action's parser overrides these for its own (argparse copies its values over).
    parser.set_defaults(zenoh_process=process, zenoh_server=server)
    listen_help, connect_help = _endpoint_help(process, server)
    g = parser.add_argument_group("zenoh")
    g.add_argument("--mode", choices=("peer", "client"), default=default("peer"),
                   help="zenoh mode (default: peer)")  # fmt: skip
    g.add_argument("--listen", action="append", default=default([]), metavar="ENDPOINT",
                   help=listen_help)  # fmt: skip
    g.add_argument("--connect", action="append", default=default([]), metavar="ENDPOINT",
                   help=connect_help)  # fmt: skip
    g.add_argument("--config", dest="zenoh_config", default=default(None), metavar="FILE",
                   help="zenoh JSON5 config file instead of the built-in settings and "
                   "default endpoints; --listen, --connect and --cfg still apply "
                   f"(default: none; env {ENV_CONFIG})")  # fmt: skip
    g.add_argument("--cfg", action="append", default=default([]), metavar="KEY:VALUE",
                   help="override one zenoh config key, JSON5 value (repeatable)")  # fmt: skip
    g.add_argument("--prefix", default=default(DEFAULT_PREFIX),
                   help=f"key-expression prefix (default: {DEFAULT_PREFIX})")  # fmt: skip
    add_secure_flag(g, default(None))
    if process is not None:
        g.add_argument("--cpus", default=None, metavar="LIST",
                       help="run the process's threads on these CPUs only, e.g. 0 or 0,2-3 "
                       "(default: wherever the system puts them)")  # fmt: skip
        g.add_argument("--cpu-latency", default=None, metavar="US",
                       help="while it runs, ask Linux that idle CPUs wake within US µs (0: "
                       f"never halt) through {WAKEUP_DEVICE}, which needs root; see "
                       "docs/performance.md (default: no request)")  # fmt: skip
        g.add_argument("--rt-priority", default=None, metavar="N",
                       help="run the process's threads under Linux's real-time policy "
                       "(SCHED_FIFO) at priority N, 1-99, which needs root; not for a "
                       "busy-waiting loop (docs/performance.md) "
                       "(default: the normal policy)")  # fmt: skip
    g.add_argument("--identity", choices=ROLES, default=default(role), metavar="ROLE",
                   help="which certificate of --secure DIR to present: "
                   f"{', '.join(ROLES)} (default: the process's role; admin for the control "
                   "actions such as `teleop link set`)")  # fmt: skip


#: How long a control client waits for its server's reply by default, in [s].
QUERY_TIMEOUT_S = 2.0


def add_query_flags(parser: argparse.ArgumentParser, server: str) -> None:
    """A control client's flags (``teleop plant status``, ``teleop link set``, ...): ``--timeout``
    and the Zenoh flags, without defaults so that those given before the action survive
    (argparse copies every default of the action's parser over the values parsed before it).

    Args:
        server: The role it asks ("plant", "link"); without ``--connect`` it connects to that
            role's default endpoint.
    """
    help = f"wait this long for the {server} [s] (default: {QUERY_TIMEOUT_S:g})"
    parser.add_argument("--timeout", type=float, default=QUERY_TIMEOUT_S, metavar="S", help=help)
    add_zenoh_flags(parser, defaults=False, server=server)


def _env_endpoints(name: str) -> tuple[str, ...] | None:
    """The comma-separated endpoints of variable ``name``; () if it is set but empty; None if
    it is not set."""
    value = os.environ.get(name)
    if value is None:
        return None
    return tuple(x.strip() for x in value.split(",") if x.strip())


def identity_of(args: argparse.Namespace) -> str | None:
    """The role a command presents under ``--secure``: ``--identity`` if given; else admin for
    a control action (``teleop link get|set``: ``args.action``); else the subcommand's name if
    it is a process (``teleop plant`` -> plant); else None."""
    if getattr(args, "identity", None):
        return args.identity
    if getattr(args, "action", None):
        return "admin"
    command = getattr(args, "command", None)
    return command if command in PROCESS_ROLES else None


def security_from_args(args: argparse.Namespace) -> Security | None:
    """The Security ``--secure`` and ``--identity`` describe, or None without ``--secure``.

    Raises:
        TeleopError: ``--secure`` without a role to present.
    """
    directory = getattr(args, "secure", None) or os.environ.get(ENV_SECURE) or None
    if directory is None:
        return None
    identity = identity_of(args)
    if identity is None:
        raise TeleopError(f"--secure needs --identity ROLE, one of {', '.join(ROLES)}")
    return Security(Path(directory), identity, getattr(args, "prefix", DEFAULT_PREFIX))


def zenoh_config_from_args(args: argparse.Namespace) -> ZenohConfig:
    """Build a ZenohConfig from the shared flags.

    Endpoints: ``--listen`` / ``--connect`` if given, else ``TELEOP_ZENOH_LISTEN`` /
    ``TELEOP_ZENOH_CONNECT`` if set (empty: none), else the config file's (``--config``,
    ``TELEOP_ZENOH_CONFIG``), else :func:`default_endpoints` of the process or the control
    client that added the flags (``tls/`` under ``--secure``). A process told where to listen
    is off the default layout (``teleop demo --base-port``, the tests' free ports): it connects
    only where it is told, never to the default endpoints of the others.
    """
    overrides = []
    for item in args.cfg:
        key, sep, value = item.partition(":")
        if not sep or not key:
            raise ConfigError("--cfg", item, "must be KEY:VALUE with a JSON5 value")
        overrides.append((key, value))
    secure = security_from_args(args)
    config_file = args.zenoh_config or os.environ.get(ENV_CONFIG) or None
    listen = tuple(args.listen) or _env_endpoints(ENV_LISTEN)
    connect = tuple(args.connect) or _env_endpoints(ENV_CONNECT)
    if config_file is None:
        process = getattr(args, "zenoh_process", None)
        server = getattr(args, "zenoh_server", None)
        default_listen, default_connect = default_endpoints(process, server, secure is not None)
        if process is not None and listen is not None:
            default_connect = ()  # placed off the default layout: it connects where told only
        listen = default_listen if listen is None else listen
        connect = default_connect if connect is None else connect
    return ZenohConfig(
        mode=args.mode,
        listen=listen,
        connect=connect or (),
        config_file=config_file,
        overrides=tuple(overrides),
        secure=secure,
        cpus=None if getattr(args, "cpus", None) is None else parse_cpus(args.cpus),
        wakeup_limit_us=(
            None if getattr(args, "cpu_latency", None) is None else parse_limit(args.cpu_latency)
        ),
        rt_priority=(
            None if getattr(args, "rt_priority", None) is None else parse_priority(args.rt_priority)
        ),
    )


def session_endpoints(config: ZenohConfig) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """The endpoints a session of ``config`` listens on and connects to, as Zenoh gets them: a
    config file's, after ``--cfg``, ``tls/`` under ``--secure``.

    Raises:
        TeleopError: as :meth:`ZenohConfig.to_zenoh`.
    """
    conf = config.to_zenoh()
    mode = json.loads(conf.get_json("mode")) or "peer"

    def of(which: str) -> tuple[str, ...]:
        eps = json.loads(conf.get_json(f"{which}/endpoints"))
        return tuple(eps.get(mode, ()) if isinstance(eps, dict) else eps)

    return of("listen"), of("connect")


def start_line(name: str, config: ZenohConfig, prefix: str) -> str:
    """What a process says once its session is open: ``teleop plant: listening on
    tcp/127.0.0.1:7447; connecting to tcp/127.0.0.1:7448, ...; prefix teleop/baxter``."""
    listen, connect = session_endpoints(config)
    return (
        f"{name}: listening on {', '.join(listen) or 'nothing'}; connecting to "
        f"{', '.join(connect) or 'nothing'}; prefix {prefix}"
    )


def say_started(name: str, config: ZenohConfig, prefix: str) -> None:
    """Print :func:`start_line` on stderr."""
    print(start_line(name, config, prefix), file=sys.stderr, flush=True)


#: Zenoh's error when a listener cannot bind (TCP: "... bound to tcp/H:P: [H:P: why]", TLS:
#: "... on H:P: H:P: why"; both end in "(os error N)").
_LISTENER_ERROR = re.compile(
    r"Can not create a new (?P<proto>\w+) listener (?:bound to|on) (?P<endpoint>\S+?): "
    r"\[?(?P<why>.*?)\]?$"
)


def _open_error(text: str) -> str:
    """A Zenoh open error as one line; a listener that cannot bind says which endpoint and how to
    choose another."""
    line = zenoh_error_line(text) if text.strip() else "unknown error"
    m = _LISTENER_ERROR.search(line)
    if m is None:
        return f"cannot open zenoh session: {line}"
    endpoint = m["endpoint"]
    if "/" not in endpoint:
        endpoint = f"{m['proto'].lower()}/{endpoint}"
    why = re.sub(r"^\S+:\d+: | \(os error \d+\)$", "", m["why"].strip())
    why = why[:1].lower() + why[1:]
    return (
        f"cannot listen on {endpoint}: {why}; choose another endpoint with --listen "
        f"ENDPOINT (or {ENV_LISTEN})"
    )


def open_session(config: ZenohConfig) -> zenoh.Session:
    """Open a session; use it as a context manager (``with``) so that it always closes.

    Closing matters: a process with a callback subscriber never exits otherwise (its callback
    thread keeps the interpreter alive; docs/transport.md), which is why every process opens its
    session in a ``with`` block of its ``main()``.

    With ``config.cpus`` the process's threads move onto those CPUs first, with
    ``config.rt_priority`` they go under SCHED_FIFO, and with ``config.wakeup_limit_us`` the
    process holds its wake-up latency request from then on.

    Raises:
        TeleopError: if Zenoh refuses the configuration or cannot open, the CPUs cannot be
            used, the priority cannot be set, or the wake-up latency request cannot be made
            (one line).
    """
    if config.cpus is not None:
        apply_cpus(config.cpus)
    if config.rt_priority is not None:
        apply_priority(config.rt_priority)
    if config.wakeup_limit_us is not None:
        limit_wakeup(config.wakeup_limit_us)
    try:
        return zenoh.open(config.to_zenoh())
    except zenoh.ZError as exc:
        raise TeleopError(_open_error(str(exc))) from None


def wait_for_liveliness(
    session: zenoh.Session, keys: Sequence[str], timeout_s: float, poll_s: float = 0.05
) -> None:
    """Block until a liveliness token exists for every key, or raise TeleopError on timeout."""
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


class QueueInbox:
    """Samples of several keys in one ``queue.Queue``, stamped on arrival with the clock.

    The Zenoh callbacks only enqueue, so the loop can block with a timeout (Zenoh's FIFO
    channels cannot) and stays single-threaded. When the queue is full the callback blocks,
    which back-pressures Zenoh instead of dropping silently.
    """

    def __init__(self, capacity: int) -> None:
        self._queue: queue.Queue[Sample] = queue.Queue(capacity)
        self.subscribers: list[zenoh.Subscriber] = []

    def put(self, sample: Sample) -> None:
        """Enqueue (from a Zenoh callback thread)."""
        self._queue.put(sample)

    def get(self, timeout_s: float | None) -> Sample | None:
        """The next sample, waiting up to ``timeout_s`` (None: forever); None on timeout."""
        try:
            return self._queue.get(timeout=timeout_s)
        except queue.Empty:
            return None

    def get_nowait(self) -> Sample | None:
        """The next sample if one is queued, else None."""
        try:
            return self._queue.get_nowait()
        except queue.Empty:
            return None


class PollingInbox:
    """Samples of one or more subscribers declared with a Zenoh channel handler, polled.

    No Python callback runs on Zenoh's threads: they fill the channels and the loop takes from
    them. A ``FifoChannel`` blocks Zenoh when full (back-pressure, nothing lost, as
    :class:`QueueInbox`); a ``RingChannel`` drops its oldest samples instead (the viewer: a slow
    viewer never slows the loop). Each sample keeps the key it was published on (a wildcard
    subscription gets the sample's own key) and is stamped as it is taken. Deletions are skipped.

    ``get`` polls every ``nap_s`` while it waits. With ``nap_s=0`` it never sleeps: for a thread
    with a CPU of its own (``teleop operator --control-cpu``), which then starts each tick with
    its caches warm and takes a sample as soon as Zenoh has put it in the channel
    (docs/performance.md).

    Args:
        subscribers: The subscribers, polled in this order.
        clock: Stamps each sample as it is taken (``Sample.t_recv_s``).
        nap_s: The polling step of ``get`` [s]; 0: busy-wait.
    """

    def __init__(self, subscribers: Sequence[zenoh.Subscriber], clock: Clock,
                 nap_s: float) -> None:  # fmt: skip
        if not (math.isfinite(nap_s) and nap_s >= 0):
            raise ValueError(f"nap_s={nap_s!r}: must be >= 0")
        self.subscribers = list(subscribers)
        self._clock = clock
        self._nap_s = float(nap_s)
        self._delete = zenoh.SampleKind.DELETE

    def get_nowait(self) -> Sample | None:
        """The next put sample, or None."""
        for sub in self.subscribers:
            while (s := sub.try_recv()) is not None:
                if s.kind != self._delete:
                    return Sample(str(s.key_expr), s.payload.to_bytes(), self._clock.now_s())
        return None

    def get(self, timeout_s: float | None) -> Sample | None:
        """The next sample, polling for up to ``timeout_s`` [s] (None: forever); None if none."""
        deadline = math.inf if timeout_s is None else time.monotonic() + timeout_s
        nap = self._nap_s
        while (sample := self.get_nowait()) is None:
            left = deadline - time.monotonic()
            if left <= 0:
                return None
            if nap:
                time.sleep(min(nap, left))
        return sample


class Qos(NamedTuple):
    """How one key is published."""

    congestion_control: zenoh.CongestionControl = zenoh.CongestionControl.BLOCK
    priority: zenoh.Priority = zenoh.Priority.DATA
    express: bool = True


#: Telemetry may be dropped under congestion rather than slow the control path.
LOSSY = Qos(congestion_control=zenoh.CongestionControl.DROP, express=False)


class ZenohTransport:
    """The loops' :class:`~teleop.transport.base.Transport` over an open Zenoh session.

    Args:
        session: The open session (the caller's ``with`` block closes it).
        clock: Stamps each received sample (``Sample.t_recv_s``).
        qos: Key -> how to publish it; other keys get :class:`Qos` defaults (reliable, block).
    """

    def __init__(
        self, session: zenoh.Session, clock: Clock, qos: Mapping[str, Qos] | None = None
    ) -> None:
        self.session = session
        self.clock = clock
        self.qos = dict(qos or {})
        self._publishers: dict[str, zenoh.Publisher] = {}
        self._keep: list[object] = []  # declared entities live as long as the transport
        self._tokens: dict[str, zenoh.LivelinessToken] = {}  # by key, until withdrawn

    def publisher(self, key: str) -> zenoh.Publisher:
        """The publisher of ``key``, declared on first use with its QoS."""
        pub = self._publishers.get(key)
        if pub is None:
            q = self.qos.get(key, Qos())
            pub = self.session.declare_publisher(
                key,
                encoding=ENCODING,
                congestion_control=q.congestion_control,
                priority=q.priority,
                express=q.express,
            )
            self._publishers[key] = pub
        return pub

    def publish(self, key: str, payload: bytes) -> None:
        """Put ``payload`` on ``key``."""
        self.publisher(key).put(payload)

    def polling_subscribe(self, keys: Sequence[str], capacity: int = 4096,
                          nap_s: float = 0.0) -> PollingInbox:  # fmt: skip
        """A :class:`PollingInbox` of ``keys`` over FIFO channels of ``capacity`` each
        (busy-waiting by default); undeclared with the session."""
        subs = [
            self.session.declare_subscriber(key, zenoh.handlers.FifoChannel(capacity))
            for key in keys
        ]
        return PollingInbox(subs, self.clock, nap_s)

    def subscribe(self, keys: Sequence[str], capacity: int = 4096) -> QueueInbox:
        """One inbox for every sample of ``keys``, in arrival order."""
        inbox = QueueInbox(capacity)
        stamp = self.clock.now_s
        inbox.subscribers += self.listen(
            keys, lambda key, payload: inbox.put(Sample(key, payload, stamp()))
        )
        return inbox

    def listen(
        self, keys: Sequence[str], handler: Callable[[str, bytes], None]
    ) -> list[zenoh.Subscriber]:
        """Call ``handler(key, payload)`` for each sample of ``keys``, on the subscriber's
        callback thread (zenoh-python runs each subscriber's callbacks on a Python thread of
        its own, not on the loop's): for work that must not wait for a loop to wake up (the
        link's unimpaired path), or that only hands the sample on (:meth:`subscribe`). The
        handler does its own locking and must not raise. The subscribers live as long as the
        transport and are undeclared with the session; they are returned too."""
        subs = []
        for key in keys:

            def on(sample: zenoh.Sample, key: str = key) -> None:
                handler(key, sample.payload.to_bytes())

            subs.append(self.session.declare_subscriber(key, on))
        self._keep.extend(subs)
        return subs

    def queryable(self, key: str) -> ZenohQueries:
        """A FIFO channel of requests on ``key``, drained by the loop."""
        q = self.session.declare_queryable(key, zenoh.handlers.FifoChannel(1024))
        self._keep.append(q)
        return ZenohQueries(q, key)

    def subscriber_count(self, key: str) -> int:
        """1 if a subscriber of ``key`` is known to this session's publisher, else 0."""
        return int(bool(self.publisher(key).matching_status.matching))

    def announce(self, key: str) -> None:
        """Declare a liveliness token on ``key``."""
        self._tokens[key] = self.session.liveliness().declare_token(key)

    def withdraw(self, key: str) -> None:
        """Undeclare the liveliness token on ``key``, if this transport declared one."""
        token = self._tokens.pop(key, None)
        if token is not None:
            token.undeclare()

    def watch(self, key: str) -> Presence:
        """Follow the liveliness token on ``key`` (one already declared is reported at once:
        ``history``); a killed process's token goes within milliseconds, a stalled one's when
        its session's lease expires (docs/transport.md). When one goes, the watcher asks
        whether another is still declared (a restarted process whose token came first): the
        presence is away only for that question's time then."""
        presence = Presence()
        liveliness = self.session.liveliness()

        def on(sample: zenoh.Sample) -> None:
            if sample.kind == zenoh.SampleKind.PUT:
                presence.declared()
                return
            presence.undeclared()
            with contextlib.suppress(zenoh.ZError):
                if any(r.ok is not None for r in liveliness.get(key, timeout=1.0)):
                    presence.declared()

        self._keep.append(liveliness.declare_subscriber(key, on, history=True))
        return presence


class ZenohQuery:
    """One Zenoh query, answered once (which finalizes it for the caller)."""

    def __init__(self, query: zenoh.Query, key: str) -> None:
        self._query = query
        self._key = key

    @property
    def payload(self) -> bytes | None:
        """The request payload, or None for a bare get."""
        p = self._query.payload
        return None if p is None else p.to_bytes()

    def reply(self, payload: bytes) -> None:
        """Answer with a payload (a caller that already left is not an error)."""
        with self._query, contextlib.suppress(zenoh.ZError):
            self._query.reply(self._key, payload, encoding=ENCODING)

    def reply_err(self, message: str) -> None:
        """Answer with a one-line error."""
        with self._query, contextlib.suppress(zenoh.ZError):
            self._query.reply_err(message)


class ZenohQueries:
    """The requests waiting at one queryable."""

    def __init__(self, queryable: zenoh.Queryable, key: str) -> None:
        self._queryable = queryable
        self._key = key

    def try_recv(self) -> ZenohQuery | None:
        """The next request, or None."""
        q = self._queryable.try_recv()
        return None if q is None else ZenohQuery(q, self._key)


class NoAnswerError(TeleopError):
    """Nothing answered a control query within its timeout."""


class RejectedError(TeleopError):
    """The queryable answered a control query with an error (its reason, on one line)."""


class UnreadableReplyError(TeleopError):
    """A control query's reply does not decode as the expected message."""


def control_query(zenoh_config: ZenohConfig, key: str, request: object, expected: type,
                  timeout_s: float, what: str) -> object:  # fmt: skip
    """Send one control request to ``key`` and return the decoded reply.

    Retries while no queryable is known yet (a fresh session learns the server's declarations
    a moment after it connects); a query without replies reached no server, so a retry never
    applies a request twice.

    Args:
        request: The message to send (encoded with :func:`teleop.messages.encode`).
        expected: The reply's message class.
        what: The server's name in error messages ("the link", "the plant").

    Raises:
        NoAnswerError: nothing answered within ``timeout_s`` [s].
        RejectedError: the server refused the request.
        UnreadableReplyError: its reply does not decode.
        TeleopError: the session cannot open (one line).
    """
    from teleop.settings.one_line import one_line_errors

    deadline = time.monotonic() + timeout_s
    payload = encode(request)
    with one_line_errors():
        session = open_session(zenoh_config)
    with session:
        while (left := deadline - time.monotonic()) > 0:
            for r in session.get(key, payload=payload, encoding=ENCODING, timeout=left):
                if r.ok is not None:
                    try:
                        return decode(r.ok.payload.to_bytes(), expected=expected)
                    except DecodeError as e:
                        raise UnreadableReplyError(f"unreadable reply from {what}: {e}") from None
                reason = " ".join(r.err.payload.to_string().split())
                if reason == "Timeout":  # Zenoh's own error when the queryable stays silent
                    raise NoAnswerError(f"no answer from {what} on {key}")
                raise RejectedError(reason)
            time.sleep(min(0.05, max(0.0, deadline - time.monotonic())))
    raise NoAnswerError(f"no answer from {what} on {key}")
