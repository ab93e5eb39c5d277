"""The demo's plan: the exact command lines of the four processes, and docker-compose.yml.

Pure: :func:`plan` turns the demo's settings into command lines (also checked against
docker-compose.yml by the tests, and its ``--secure`` variant docker-compose.secure.yml).
Every setting reaches a child as a flag generated from its config
(:func:`teleop.settings.flags.to_argv`, the link's KEY=VALUE settings from
:func:`teleop.settings.link.settings_of`), so no default is restated here. With ``secure``
every child gets ``--secure DIR`` (mutual TLS, its role's certificate, the access-control
rules) and every endpoint is ``tls/``.
"""

from __future__ import annotations

import enum
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType

from teleop.clock import ClockMode
from teleop.errors import ConfigError, TeleopError
from teleop.experiment.flags import link_set_words, scenario_argv
from teleop.experiment.scenario import Scenario
from teleop.link import LinkConfig
from teleop.loop.link import check_state_route
from teleop.messages.keys import DEFAULT_PREFIX, DEFAULT_STATE_ROUTE, StateRoute
from teleop.settings.flags import flag, to_argv
from teleop.sim.dynamics import PlantConfig
from teleop.sim.gate import GateConfig
from teleop.transport.placement import format_cpus, isolation
from teleop.transport.wakeup import parse_limit
from teleop.transport.zenoh_io import (
    DEFAULT_BASE_PORT,
    DEFAULT_HOST,
    ENV_CONNECT,
    ENV_LISTEN,
    ENV_SECURE,
    PROCESS_ROLES,
    role_endpoints,
)

ROLES = PROCESS_ROLES  # start order; the i-th listens on base_port + i
VIEWER_NICENESS = 10
#: The lockstep plant waits this long for the other three to come up (each loads the arm model)
#: and then for each batch, in wall [s]: generous, for a loaded machine.
LOCKSTEP_WAIT_S = 60.0


class States(enum.StrEnum):
    """How a realtime demo's states reach the operator (:class:`~teleop.messages.StateRoute`)."""

    AUTO = "auto"
    """Direct where the state path has no impairment (in realtime), else through the link."""
    LINK = "link"
    """Through the link, impaired or not."""
    DIRECT = "direct"
    """As the plant puts them (realtime, a state path with no impairment only)."""


def state_route(states: States, clock: ClockMode, state_link: LinkConfig) -> StateRoute:
    """The route ``--states`` gives: ``auto`` is direct in realtime with an unimpaired state
    path (the link's copy of a state would only cost the link's CPU, the viewer's duplicates
    and a hop of age), else through the link, as lockstep always is.

    Raises:
        ConfigError: ``direct`` in lockstep or with a state-path impairment.
    """
    if States(states) is States.AUTO:
        direct = clock is ClockMode.REALTIME and state_link == LinkConfig()
        return StateRoute.DIRECT if direct else StateRoute.LINK
    route = StateRoute(states.value)
    check_state_route(route, clock, state_link, "--state-link-set")
    return route


class Isolation(enum.StrEnum):
    """Whether a realtime demo gives the operator's control loop a CPU of its own."""

    AUTO = "auto"
    """With :data:`AUTO_ISOLATION_CPUS` or more CPUs to use, or with 2 where the plant and the
    link can run at real-time priority (:class:`Priority`, not ``off``)."""
    ON = "on"
    """With 2 or more."""
    OFF = "off"
    """Never: the system places every thread."""


#: ``--isolate auto`` isolates with this many CPUs or more whatever the priorities. With 2, the
#: plant, the link and the viewer share one, and under other load an ordinary-priority plant
#: can starve there (its gate then holds the arm), so on 2 CPUs auto isolates only when the
#: plant and the link run at real-time priority (docs/performance.md).
AUTO_ISOLATION_CPUS = 3


class Priority(enum.StrEnum):
    """Whether a realtime demo runs the plant and the link under SCHED_FIFO
    (:data:`RT_PRIORITIES`), ahead of every ordinary thread on their CPUs."""

    AUTO = "auto"
    """With the control loop isolated, where this process may set it (root); otherwise the
    demo says so and goes on."""
    ON = "on"
    """Always, isolated or not: the demo stops in one line where it cannot."""
    OFF = "off"
    """Never: the normal policy."""


#: The SCHED_FIFO priorities of a prioritized demo: the plant's physics first, then the link's
#: releases; low in 1-99, below the kernel's own real-time threads.
RT_PRIORITIES: Mapping[str, int] = MappingProxyType({"plant": 20, "link": 10})


AUTO = "auto"
OFF = "off"


WAKEUP_MIN_PERIOD_S = 0.01
"""On a virtual machine with the control loop isolated, ``--cpu-latency auto`` asks for the limit
only at command periods of at least this [s] (100 Hz and slower). An isolated loop busy-waits,
so its CPU never idles and the limit can only make the other CPUs poll when idle, which makes
the other processes' wake-ups cheaper; but a polling virtual CPU looks busy to the host, which
then takes more time from every virtual CPU, the control loop's included (its steal time was 10
times higher in alternated 200-Hz demos; docs/performance.md). A tick loses the time taken, 3-8
ms at once: at 200 Hz its 3 ms of slack do not cover it; at 100 Hz its 8 ms cover most of it,
and the cheaper wake-ups are worth more there (a trade-off reasoned from the 200-Hz figures)."""


def wakeup_limit(setting: str, clock: ClockMode, why_not: str | None, *, isolated: bool,
                 period_s: float, virtual: bool) -> tuple[int | None, str | None]:  # fmt: skip
    """The wake-up latency limit a demo holds [µs] (:mod:`teleop.transport.wakeup`), or None;
    and, where ``auto`` does not ask in realtime, why (for the demo's line), else None.

    Args:
        setting: ``--cpu-latency``: auto, off or a number of µs.
        clock: A lockstep demo never asks.
        why_not: Why this process cannot ask (``wakeup.unavailable()``); auto then does not.
        isolated: Whether the control loop has a CPU of its own (``--isolate``).
        period_s: The command period [s]; with ``isolated`` and ``virtual``, auto asks only at
            :data:`WAKEUP_MIN_PERIOD_S` or longer.
        virtual: Whether the system runs on a hypervisor (:func:`teleop.host.on_hypervisor`).

    Raises:
        ConfigError: ``setting`` is none of those.
    """
    asked = None if setting in (AUTO, OFF) else parse_limit(setting)  # checked in any clock
    if setting == OFF or clock is not ClockMode.REALTIME:
        return None, None
    if setting != AUTO:
        return asked, None
    if why_not is not None:
        return None, why_not
    if virtual and isolated and period_s < WAKEUP_MIN_PERIOD_S:
        return None, (f"at {1 / period_s:g} Hz on a virtual machine the isolated control loop "
                      "would lose more to the hypervisor than polling CPUs save "
                      "(--cpu-latency 0 asks)")  # fmt: skip
    return 0, None


def isolated_cpus(
    mode: Isolation, clock: ClockMode, cpus: frozenset[int], can_prioritize: bool = False
) -> frozenset[int] | None:
    """The CPUs a demo splits (:attr:`DemoSettings.cpus`), or None for no placement;
    ``can_prioritize``: the plant and the link can run at :data:`RT_PRIORITIES`
    (:func:`placement` decides both)."""
    if clock is not ClockMode.REALTIME or mode is Isolation.OFF:
        return None
    needed = 2 if mode is Isolation.ON or can_prioritize else AUTO_ISOLATION_CPUS
    return cpus if len(cpus) >= needed else None


def placement(
    isolate: Isolation,
    priority: Priority,
    clock: ClockMode,
    cpus: frozenset[int],
    why_not: str | None,
) -> tuple[frozenset[int] | None, bool]:
    """Where a demo runs its threads and how urgently: the CPUs it splits (None: no placement)
    and whether the plant and the link run at :data:`RT_PRIORITIES`.

    ``--priority auto`` prioritizes only with the control loop isolated: beside a control loop
    that sleeps on the same CPUs, a plant and a link under SCHED_FIFO preempt its ticks (at
    200 Hz on 2 CPUs, 173 missed deadlines in 18 s against 34 without; docs/performance.md).
    On 2 CPUs ``--isolate auto`` isolates only where the priorities can be set.

    Args:
        isolate: ``--isolate``.
        priority: ``--priority``.
        clock: Lockstep: neither, ever.
        cpus: The CPUs the demo may use.
        why_not: Why this process cannot set a real-time priority
            (``placement.priority_unavailable()``), or None.

    Raises:
        TeleopError: ``--priority on`` in realtime where it cannot (one line).
    """
    realtime = clock is ClockMode.REALTIME
    if realtime and priority is Priority.ON and why_not is not None:
        raise TeleopError(f"--priority on: cannot run at real-time priority: {why_not}")
    can = realtime and priority is not Priority.OFF and why_not is None
    split = isolated_cpus(isolate, clock, cpus, can)
    return split, can and (split is not None or priority is Priority.ON)


def placement_lines(
    isolate: Isolation,
    priority: Priority,
    clock: ClockMode,
    cpus: frozenset[int],
    isolated: frozenset[int] | None,
    rt_priority: bool,
    why_not: str | None,
) -> list[str]:
    """What a demo says about :func:`placement`'s choice, one line each: where the control loop
    runs, the priorities, and why not where ``auto`` wanted them and could not have them."""
    lines = []
    if rt_priority:
        where = (
            ""
            if isolated is not None
            else (
                "; beside a control loop that is not isolated they preempt its ticks"
                " (docs/performance.md)"
            )
        )
        lines.append(f"the plant and the link run at real-time priority (SCHED_FIFO "
                     f"{RT_PRIORITIES['plant']} and {RT_PRIORITIES['link']}; --priority off to "
                     f"leave them to the system){where}")  # fmt: skip
    elif clock is ClockMode.REALTIME and priority is Priority.AUTO and why_not is not None:
        if isolated is not None:
            lines.append(f"the plant and the link run at the normal priority: {why_not}")
        elif isolate is Isolation.AUTO and len(cpus) >= 2:
            lines.append(f"the control loop is not isolated on {len(cpus)} CPUs: the plant and "
                         f"the link cannot run at real-time priority ({why_not}); --isolate on "
                         "isolates it anyway")  # fmt: skip
    if isolated is not None:
        parts = isolation(isolated)
        assert parts is not None
        others, control = parts
        lines.append(f"the operator's control loop on CPU {control}, every other thread on "
                     f"{format_cpus(others)} (--isolate off to let the system place "
                     "them)")  # fmt: skip
    return lines


@dataclass(frozen=True)
class DemoOptions:
    """The demo's own flags (the scenario's are ``teleop experiment``'s)."""

    clock: ClockMode = flag(ClockMode.REALTIME, help="realtime or lockstep")
    out_dir: Path = flag(Path("recordings"), name="--out", help="output folder")
    name: str | None = flag(None, help="run folder name", show_default="<preset>-<clock>")
    base_port: int = flag(DEFAULT_BASE_PORT, help="first of 4 TCP ports, one per process")
    prefix: str = flag(DEFAULT_PREFIX, help="key-expression prefix")
    serve: bool = flag(False, help="also serve a web viewer (headless)")
    figures: bool = flag(True, help="write the PNG figures")
    isolate: Isolation = flag(
        Isolation.AUTO,
        help="realtime: on gives the operator's control loop the last CPU to itself, where it "
        "busy-waits, and every other thread of the four the rest (2 or more CPUs); auto does so "
        f"with {AUTO_ISOLATION_CPUS} or more CPUs, or 2 where --priority can run the plant and "
        "the link at real-time priority (docs/performance.md)",
    )
    priority: Priority = flag(
        Priority.AUTO,
        help="realtime: run the plant and the link under Linux's real-time policy (SCHED_FIFO "
        f"{RT_PRIORITIES['plant']} and {RT_PRIORITIES['link']}), ahead of any other work on "
        "their CPUs; auto with the control loop isolated, where this process may (root); on "
        "always, or fail; off never (docs/performance.md)",
    )
    cpu_latency: str = flag(
        "auto",
        metavar="auto|off|US",
        help="realtime: while the demo runs, ask Linux that idle CPUs wake within US µs (0: "
        "never halt: the polling idle loop), through /dev/cpu_dma_latency; auto asks for 0 "
        "where this process may write it (root), but on a virtual machine not for an isolated "
        "control loop faster than 100 Hz; off never asks (docs/performance.md)",
    )
    states: States = flag(
        States.AUTO,
        help="realtime: how the states reach the operator: link (through the link's state "
        "path) or direct (as the plant puts them: the link carries commands only; for a state "
        "path with no impairment); auto: direct unless --state-link-set impairs it",
    )
    print_compose: bool = flag(
        False, help="print docker-compose.yml (the same four processes in containers) and exit"
    )


@dataclass(frozen=True)
class DemoSettings:
    """What a demo runs.

    Attributes:
        name: The run's folder name under ``out_dir``.
        out_dir: Where the run folder goes.
        clock: realtime or lockstep.
        scenario: The scenario (controller, both links, plant, gate, reference).
        duration_s: Scenario length (the operator's), in [s].
        base_port: The plant listens on this TCP port, the link on +1, the viewer on +2, the
            operator on +3.
        host: The loopback address to listen on.
        prefix: The key-expression prefix.
        viewer_args: Extra flags for the viewer (e.g. ``--serve``).
        secure: The certificate folder of ``--secure`` (``teleop certs init``), or None for
            plain TCP.
        cpus: The CPUs to split (:func:`teleop.transport.placement.isolation`): the operator's
            control loop gets one to itself (``--control-cpu``: the operator's other threads
            move off it), the plant, the link and the viewer the rest (``--cpus``); None, or
            fewer than 2: no placement.
        rt_priority: The plant and the link run under SCHED_FIFO at :data:`RT_PRIORITIES`
            (``--rt-priority``).
        states: How the states reach the operator (``--states`` of the link and the
            operator).
    """

    name: str
    out_dir: Path
    clock: ClockMode
    scenario: Scenario
    duration_s: float
    base_port: int = DEFAULT_BASE_PORT
    host: str = DEFAULT_HOST
    prefix: str = DEFAULT_PREFIX
    viewer_args: tuple[str, ...] = field(default_factory=tuple)
    secure: Path | None = None
    cpus: frozenset[int] | None = None
    rt_priority: bool = False
    states: StateRoute = DEFAULT_STATE_ROUTE

    def __post_init__(self) -> None:
        object.__setattr__(self, "clock", ClockMode(self.clock))
        object.__setattr__(self, "states", StateRoute(self.states))
        check_state_route(self.states, self.clock, self.scenario.state_link, "--state-link-set")
        if self.cpus is not None:
            object.__setattr__(self, "cpus", frozenset(self.cpus))
        if self.secure is not None:
            object.__setattr__(self, "secure", Path(self.secure).absolute())
        if not (1024 <= self.base_port <= 65535 - len(ROLES)):
            raise ConfigError("--base-port", self.base_port, "must be in 1024..65531")

    @property
    def run_dir(self) -> Path:
        """The run's output folder."""
        return self.out_dir / self.name


@dataclass(frozen=True)
class ProcessSpec:
    """One process of the demo.

    Attributes:
        role: plant, link, viewer or operator.
        role_args: Its ``teleop`` arguments without the Zenoh endpoints.
        listen: The endpoint it listens on.
        connect: The endpoints it connects to (the processes started before it).
        prefix: The key-expression prefix.
        secure: The certificate folder it presents its role's certificate from, or None.
    """

    role: str
    role_args: tuple[str, ...]
    listen: str
    connect: tuple[str, ...] = field(default_factory=tuple)
    prefix: str = DEFAULT_PREFIX
    secure: Path | None = None

    @property
    def args(self) -> tuple[str, ...]:
        """The full ``teleop`` command line, endpoints included."""
        zargs = ("--listen", self.listen, *(x for c in self.connect for x in ("--connect", c)))
        sargs = ("--secure", str(self.secure)) if self.secure is not None else ()
        return (*self.role_args, *zargs, *sargs, "--prefix", self.prefix)


def scheme(secure: bool) -> str:
    """The link protocol of the demo's endpoints: tls under ``--secure``, else tcp."""
    return "tls" if secure else "tcp"


def endpoints(settings: DemoSettings) -> dict[str, str]:
    """Role -> the endpoint it listens on (TCP, or TLS under ``secure``): at the default
    ``base_port`` and ``host``, each process's own default (``ROLE_ENDPOINTS``)."""
    return role_endpoints(settings.base_port, settings.host, settings.secure is not None)


def plan(settings: DemoSettings) -> list[ProcessSpec]:
    """The command lines of the four processes, in start order."""
    eps = endpoints(settings)
    run = settings.run_dir
    s = settings.scenario
    clock = ("--clock", settings.clock.value)
    rate = ("--rate", repr(float(s.controller.rate_hz)))
    lockstep = settings.clock is ClockMode.LOCKSTEP
    waypoints = ("--waypoints", str(s.waypoints_file)) if s.waypoints_file else ()
    role_args: dict[str, tuple[str, ...]] = {
        "plant": (
            "plant", *clock, *rate, *to_argv(PlantConfig, s.plant, every=True),
            *to_argv(GateConfig, s.gate, skip=("stamp",), every=True),
            "--report", str(run / "plant_report.json"), *waypoints,
            *(("--duration", repr(settings.duration_s), "--wait-for", "operator,link,viewer",
               "--lockstep-timeout", repr(LOCKSTEP_WAIT_S)) if lockstep else ()),
        ),
        "link": (
            "link", *clock, *rate, "--seed", str(s.link_seed),
            *link_set_words("--set", s.link), *link_set_words("--state-set", s.state_link),
            "--report", str(run / "link_report.json"),
        ),
        "viewer": ("viewer", *clock, "--save", str(run / "recording.rrd"), *settings.viewer_args),
        "operator": (
            "operator", *clock, *scenario_argv(s, links=False),
            "--trace", str(run / "operator_timeseries.csv"),
            "--stats", str(run / "operator_stats.json"),
        ),
    }  # fmt: skip
    split = None if settings.cpus is None else isolation(settings.cpus)
    if split is not None:
        others, control = split
        for role in ROLES:  # the operator moves its other threads off the control CPU itself
            if role != "operator":
                role_args[role] += ("--cpus", format_cpus(others))
        role_args["operator"] += ("--control-cpu", str(control))
    if settings.states is StateRoute.DIRECT:
        for role in ("link", "operator"):
            role_args[role] += ("--states", settings.states.value)
    if settings.rt_priority:
        for role, priority in RT_PRIORITIES.items():
            role_args[role] += ("--rt-priority", str(priority))
    return [
        ProcessSpec(role, role_args[role], eps[role], tuple(eps[r] for r in ROLES[:i]),
                    settings.prefix, settings.secure)
        for i, role in enumerate(ROLES)
    ]  # fmt: skip


#: The demo as docker-compose runs it: realtime paper-under, outputs under /app/recordings.
COMPOSE_PORT = DEFAULT_BASE_PORT


def compose_settings() -> DemoSettings:
    """The settings docker-compose.yml is generated from (``teleop demo --print-compose``)."""
    from teleop.experiment.reference import reference_for, run_duration_s
    from teleop.experiment.scenario import preset

    s = preset("paper-under")[0]
    return DemoSettings(
        name="paper-under-compose",
        out_dir=Path("/app/recordings"),
        clock=ClockMode.REALTIME,
        scenario=s,
        duration_s=run_duration_s(s, reference_for(s)),
        states=state_route(States.AUTO, ClockMode.REALTIME, s.state_link),
    )


def compose_document(settings: DemoSettings | None = None) -> dict[str, object]:
    """docker-compose.yml as a dict: one service per process, endpoints by environment.

    Every container listens on ``tcp/0.0.0.0:7447`` and connects to the services started
    before it by name (``tcp/plant:7447``, ...), through TELEOP_ZENOH_LISTEN and
    TELEOP_ZENOH_CONNECT (read by :func:`teleop.transport.zenoh_io.zenoh_config_from_args`;
    the plant's is empty: it connects to none).
    """
    settings = settings or compose_settings()
    services: dict[str, object] = {}
    for i, spec in enumerate(plan(settings)):
        earlier = ROLES[:i]
        services[spec.role] = {
            "build": ".",
            "image": "teleop:latest",
            "command": ["teleop", *spec.role_args, "--prefix", settings.prefix],
            "environment": {
                ENV_LISTEN: f"tcp/0.0.0.0:{COMPOSE_PORT}",
                ENV_CONNECT: ",".join(f"tcp/{r}:{COMPOSE_PORT}" for r in earlier),
            },
            "volumes": ["./recordings:/app/recordings"],
            "depends_on": list(earlier),
            "restart": "no",
        }
    return {"name": "teleop", "services": services}


#: Where the secure compose variant mounts the host's ``./certs`` (``teleop certs init certs``).
COMPOSE_CERTS = "/app/certs"


def compose_secure_document(settings: DemoSettings | None = None) -> dict[str, object]:
    """docker-compose.secure.yml as a dict: the ``--secure`` override of docker-compose.yml.

    Used as ``docker compose -f docker-compose.yml -f docker-compose.secure.yml up``: every
    service gets the host's ``./certs`` read-only at ``/app/certs``, ``TELEOP_ZENOH_SECURE``
    pointing there (the same as ``--secure /app/certs``: each presents its role's certificate)
    and ``tls/`` endpoints; the commands are the plain file's.
    """
    settings = settings or compose_settings()
    proto = scheme(True)
    services: dict[str, object] = {}
    for i, spec in enumerate(plan(settings)):
        services[spec.role] = {
            "environment": {
                ENV_SECURE: COMPOSE_CERTS,
                ENV_LISTEN: f"{proto}/0.0.0.0:{COMPOSE_PORT}",
                ENV_CONNECT: ",".join(f"{proto}/{r}:{COMPOSE_PORT}" for r in ROLES[:i]),
            },
            "volumes": [f"./certs:{COMPOSE_CERTS}:ro"],
        }
    return {"services": services}
