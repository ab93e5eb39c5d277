"""``teleop demo``'s orchestration: plan the four processes, start them, stop them, collect.

:func:`plan` is pure: it turns the demo's settings into the exact command lines (also used by
the test that checks docker-compose.yml against the code). :func:`run` starts them as separate
OS processes over Zenoh on loopback (peer mode, fixed endpoints, multicast scouting off, a full
mesh of TCP links made in start order), waits for the operator to finish the scenario, stops the
others with SIGINT, and reads back their reports. On any failure or Ctrl-C every child is
stopped (SIGINT, then SIGKILL after a timeout): no orphans, no hang.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from teleop.errors import ConfigError, TeleopError

ROLES = ("plant", "link", "viewer", "operator")  # start order
VIEWER_NICENESS = 10


@dataclass(frozen=True)
class DemoSettings:
    """What a demo runs.

    Attributes:
        name: The run's folder name under ``out_dir``.
        out_dir: Where the run folder goes.
        clock: "realtime" or "lockstep".
        scenario_args: The scenario flags, passed verbatim to the operator (and the relevant
            ones to the plant).
        delay_s: The link's constant delay, in [s].
        link_settings: Extra ``KEY=VALUE`` impairment settings for the link.
        rate_hz: Command (and lockstep tick) rate, in [Hz].
        duration_s: Scenario length (the operator's), in [s].
        base_port: The plant listens on this TCP port, the link on +1, the viewer on +2, the
            operator on +3.
        host: The loopback address to listen on.
        prefix: The key-expression prefix.
        viewer_args: Extra flags for the viewer (e.g. ``--serve``).
        plant_args: Extra flags for the plant.
        max_gap_s: The plant's watchdog gap, in [s].
        max_age_s: The plant's stale age; must exceed the largest link delay, in [s].
    """

    name: str
    out_dir: Path
    clock: str
    scenario_args: tuple[str, ...]
    delay_s: float
    rate_hz: float
    duration_s: float
    link_settings: tuple[str, ...] = ()
    base_port: int = 7447
    host: str = "127.0.0.1"
    prefix: str = "teleop/baxter"
    viewer_args: tuple[str, ...] = ()
    plant_args: tuple[str, ...] = ()
    max_gap_s: float = 0.2
    max_age_s: float = 2.0

    def __post_init__(self) -> None:
        if self.clock not in ("realtime", "lockstep"):
            raise ConfigError("--clock", self.clock, "must be realtime or lockstep")
        if not (1024 <= self.base_port <= 65535 - len(ROLES)):
            raise ConfigError("--base-port", self.base_port, "must be in 1024..65531")
        if not self.max_age_s > self.delay_s:
            raise ConfigError(
                "--max-age", self.max_age_s, f"must exceed the link delay {self.delay_s} s"
            )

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
    """

    role: str
    role_args: tuple[str, ...]
    listen: str
    connect: tuple[str, ...] = field(default_factory=tuple)
    prefix: str = "teleop/baxter"

    @property
    def args(self) -> tuple[str, ...]:
        """The full ``teleop`` command line, endpoints included."""
        zargs = ("--listen", self.listen, *(x for c in self.connect for x in ("--connect", c)))
        return (*self.role_args, *zargs, "--prefix", self.prefix)


def endpoints(settings: DemoSettings) -> dict[str, str]:
    """Role -> the TCP endpoint it listens on."""
    return {r: f"tcp/{settings.host}:{settings.base_port + i}" for i, r in enumerate(ROLES)}


def plan(settings: DemoSettings) -> list[ProcessSpec]:
    """The command lines of the four processes, in start order."""
    eps = endpoints(settings)
    run = settings.run_dir
    rate = repr(float(settings.rate_hz))
    common_clock = ("--clock", settings.clock)
    role_args: dict[str, tuple[str, ...]] = {
        "plant": (
            "plant", *common_clock, "--rate", rate, "--max-gap", repr(settings.max_gap_s),
            "--max-age", repr(settings.max_age_s), "--report", str(run / "plant_report.json"),
            *_plant_pose_args(settings.scenario_args), *settings.plant_args,
            *(("--duration", repr(settings.duration_s), "--wait-for", "operator,link,viewer")
              if settings.clock == "lockstep" else ()),
        ),
        "link": (
            "link", *common_clock, "--rate", rate, "--set", f"delay_s={settings.delay_s!r}",
            *(x for s in settings.link_settings for x in ("--set", s)),
            "--report", str(run / "link_report.json"),
        ),
        "viewer": (
            "viewer", *common_clock, "--save", str(run / "recording.rrd"),
            *settings.viewer_args,
        ),
        "operator": (
            "operator", *common_clock, *settings.scenario_args,
            "--trace", str(run / "timeseries.csv"), "--stats", str(run / "operator_stats.json"),
        ),
    }  # fmt: skip
    return [
        ProcessSpec(role, role_args[role], eps[role], tuple(eps[r] for r in ROLES[:i]),
                    settings.prefix)
        for i, role in enumerate(ROLES)
    ]  # fmt: skip


#: The demo as docker-compose runs it: realtime paper-under, outputs under /app/recordings.
COMPOSE_PORT = 7447


def compose_settings() -> DemoSettings:
    """The settings docker-compose.yml is generated from (``teleop demo --print-compose``)."""
    from teleop.experiment.reference import reference_for, run_duration_s
    from teleop.experiment.scenario import preset

    s = preset("paper-under")[0]
    return DemoSettings(
        name="paper-under-compose",
        out_dir=Path("/app/recordings"),
        clock="realtime",
        scenario_args=("paper-under",),
        delay_s=s.delay_s,
        rate_hz=s.controller.rate_hz,
        duration_s=run_duration_s(s, reference_for(s)),
    )


def compose_document(settings: DemoSettings | None = None) -> dict[str, object]:
    """docker-compose.yml as a dict: one service per process, endpoints by environment.

    Every container listens on ``tcp/0.0.0.0:7447`` and connects to the services started
    before it by name (``tcp/plant:7447``, ...), through TELEOP_ZENOH_LISTEN and
    TELEOP_ZENOH_CONNECT (read by :func:`teleop.transport.zenoh_io.zenoh_config_from_args`).
    """
    from teleop.transport.zenoh_io import ENV_CONNECT, ENV_LISTEN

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


def _plant_pose_args(scenario_args: tuple[str, ...]) -> tuple[str, ...]:
    """The plant starts at the reference's first pose: pass on --waypoints if the run has one."""
    out: list[str] = []
    for i, a in enumerate(scenario_args):
        if a == "--waypoints" and i + 1 < len(scenario_args):
            out += ["--waypoints", scenario_args[i + 1]]
        elif a.startswith("--waypoints="):
            out.append(a)
    return tuple(out)


class Children:
    """The started processes; stopping them all is idempotent and never leaves orphans."""

    def __init__(self, log_dir: Path) -> None:
        self.log_dir = log_dir
        self.procs: dict[str, subprocess.Popen] = {}
        self._logs = []

    def start(self, spec: ProcessSpec) -> subprocess.Popen:
        log = open(self.log_dir / f"{spec.role}.log", "wb")  # noqa: SIM115 - child's lifetime
        self._logs.append(log)
        popen = subprocess.Popen(
            [sys.executable, "-m", "teleop.cli", *spec.args],
            stdout=log,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
            start_new_session=True,  # Ctrl-C reaches the demo only; it stops them in order
            # The viewer yields the CPU to the control loop: logging never slows control.
            preexec_fn=(lambda: os.nice(VIEWER_NICENESS)) if spec.role == "viewer" else None,
        )
        self.procs[spec.role] = popen
        return popen

    def stop(self, role: str, timeout_s: float = 15.0) -> int | None:
        """SIGINT, wait, SIGKILL after ``timeout_s``; returns the exit code."""
        p = self.procs.get(role)
        if p is None:
            return None
        if p.poll() is None:
            p.send_signal(signal.SIGINT)
            try:
                p.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        return p.returncode

    def stop_all(self) -> None:
        for role in reversed(list(self.procs)):
            self.stop(role)
        for log in self._logs:
            log.close()

    def log_tail(self, role: str, lines: int = 3) -> str:
        path = self.log_dir / f"{role}.log"
        text = path.read_text(errors="replace").strip().splitlines() if path.exists() else []
        return " | ".join(text[-lines:])


def run(settings: DemoSettings, startup_timeout_s: float = 30.0) -> dict[str, object]:
    """Start the processes, run the scenario, stop everything, return the reports.

    Raises:
        TeleopError: a process failed to start or exited with an error, or the run overran.
    """
    from teleop.messages import Keys
    from teleop.transport.zenoh_io import ZenohConfig, open_session, wait_for_liveliness

    run_dir = settings.run_dir
    (run_dir / "logs").mkdir(parents=True, exist_ok=True)
    specs = plan(settings)
    keys = Keys(settings.prefix)
    alive = {"plant": keys.plant_alive, "link": keys.link_alive, "viewer": keys.viewer_alive,
             "operator": keys.operator_alive}  # fmt: skip
    children = Children(run_dir / "logs")
    eps = endpoints(settings)
    t_start = time.monotonic()
    try:
        with open_session(ZenohConfig(connect=tuple(eps[r] for r in ROLES[:3]))) as session:
            for spec in specs[:-1]:
                children.start(spec)
                _wait_alive(session, children, spec.role, alive[spec.role], startup_timeout_s,
                            wait_for_liveliness)  # fmt: skip
            operator = children.start(specs[-1])
            budget = (
                startup_timeout_s
                + 20.0
                + (3.0 * settings.duration_s if settings.clock == "realtime" else 60.0 * 10)
            )
            deadline = time.monotonic() + budget
            while operator.poll() is None:
                for role in ("plant", "link", "viewer"):
                    code = children.procs[role].poll()
                    # In lockstep the plant ends by itself after its last tick (exit 0).
                    if code is not None and (code != 0 or role != "plant"):
                        raise TeleopError(f"the {role} exited early: {children.log_tail(role)}")
                if time.monotonic() > deadline:
                    raise TeleopError(f"the operator did not finish within {budget:.0f} s")
                time.sleep(0.05)
            if operator.returncode != 0:
                raise TeleopError(
                    f"the operator failed (exit {operator.returncode}): "
                    f"{children.log_tail('operator')}"
                )
    finally:
        children.stop_all()
    codes = {r: p.returncode for r, p in children.procs.items()}
    bad = {r: c for r, c in codes.items() if c not in (0, None)}
    if bad:
        raise TeleopError(f"processes exited with errors {bad}: see {run_dir / 'logs'}")
    return {
        "exit_codes": codes,
        "elapsed_s": time.monotonic() - t_start,
        "plant": _read_json(run_dir / "plant_report.json"),
        "link": _read_json(run_dir / "link_report.json"),
        "operator": _read_json(run_dir / "operator_stats.json"),
    }


def _wait_alive(session, children, role, key, timeout_s, wait_for_liveliness) -> None:
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            wait_for_liveliness(session, [key], timeout_s=1.0)
            return
        except TeleopError:
            if children.procs[role].poll() is not None:
                raise TeleopError(
                    f"the {role} exited at start: {children.log_tail(role)}"
                ) from None
            if time.monotonic() > deadline:
                raise TeleopError(f"the {role} did not come up within {timeout_s:g} s") from None


def _read_json(path: Path) -> dict:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return {}
