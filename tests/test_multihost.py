"""Plant, link and operator on three hosts: Linux network namespaces joined by one bridge.

The test makes its own network (``ip netns add``, veth pairs, one bridge in a fourth namespace,
addresses from 198.18.0.0/15, the range set aside for network tests) and removes it at the end,
whatever happens. The root namespace, where pytest runs, is a fifth host on the same bridge: it
can reach every address, but it is none of the three. Every process runs with ``--secure``
(mutual TLS, the access-control rules) and certificates from ``teleop certs init --host`` for the
namespaces' addresses, so the dialled names match the certificates. The command lines are the
demo's (:func:`teleop.demo.plan.plan`), each listening on its own host's address.

(a) A realtime paper-under run with D = 0.3 s: D̂ settles onto the link's delay across the
hosts, with tests/test_networked.py's margins. (b) From outside the namespaces, the plant's port
is reachable, but a peer without a certificate (TLS with the CA only) and one on plain TCP get
no sample, and their commands do not reach the plant, while a certified viewer on the same path
gets states.

Skipped where namespaces cannot be made (not root, no ``ip``, ``ip netns add`` refused).
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass, replace
from pathlib import Path

import pytest
import zenoh
from procs import wait_until
from raw_commands import command

from teleop.cli import main as teleop_main
from teleop.clock import ClockMode
from teleop.demo.plan import DEFAULT_BASE_PORT, DemoSettings, ProcessSpec, endpoints, plan
from teleop.errors import TeleopError
from teleop.experiment.flags import scenario_from_argv
from teleop.experiment.reference import reference_for, run_duration_s
from teleop.messages import JointState, Keys, PlantStatus, decode
from teleop.supervisor import Child
from teleop.trace import RunTrace
from teleop.transport.zenoh_io import Security, ZenohConfig, open_session, wait_for_liveliness

pytestmark = [pytest.mark.integration, pytest.mark.slow]
KEYS = Keys()
HOSTS = ("plant", "link", "operator")  # one namespace each, in the demo's start order
DELAY_S = 0.3  # the link's delay: shorter than paper-under's 0.9 s, so 4 s of run settle D̂
SCENARIO = scenario_from_argv(["paper-under", "--delay", str(DELAY_S), "--duration", "4"])
WAIT_S = 60.0  # deadline for events on a loaded machine; waits end as soon as they occur
QUIET_S = 2.0  # how long an outsider listens
#: 198.18.0.0/15 (RFC 2544): 512 subnets /24, one per run, picked from the pid.
TEST_NET = (198, 18)


# -- the network -------------------------------------------------------------------------------


@dataclass(frozen=True)
class Lan:
    """The test's network.

    Attributes:
        namespaces: role -> its network namespace.
        ips: role -> its address; ``"outside"`` is the root namespace's.
    """

    namespaces: dict[str, str]
    ips: dict[str, str]


def ip(*args: str) -> None:
    """``ip ARGS``; RuntimeError with ip's message if it fails."""
    out = subprocess.run(["ip", *args], capture_output=True, text=True, timeout=10)
    if out.returncode != 0:
        raise RuntimeError(f"ip {' '.join(args)}: {out.stderr.strip()}")


def free_subnet(seed: int) -> str:
    """The first ``a.b.c`` of a /24 in :data:`TEST_NET`, from ``seed`` on, that no interface of
    the root namespace uses (a parallel run's)."""
    used = subprocess.run(["ip", "-4", "-o", "addr"], capture_output=True, text=True).stdout
    for i in range(seed, seed + 512):
        net = f"{TEST_NET[0]}.{TEST_NET[1] + (i % 512) // 256}.{i % 256}"
        if f" {net}." not in used:
            return net
    pytest.skip(f"every /24 of {TEST_NET[0]}.{TEST_NET[1]}.0.0/15 is in use")


@pytest.fixture(scope="module")
def lan() -> Iterator[Lan]:
    """Three namespaces and the root namespace on one bridge (in a fourth namespace), each with
    an address of one /24; all removed at the end (deleting a namespace deletes its veths)."""
    if shutil.which("ip") is None:
        pytest.skip("no `ip` command (iproute2): cannot make network namespaces")
    if os.geteuid() != 0:
        pytest.skip("network namespaces need root")
    tag = f"teleop-mh{os.getpid()}"
    hub = f"{tag}-hub"
    namespaces = {role: f"{tag}-{role}" for role in HOSTS}
    net = free_subnet(os.getpid())
    ips = {role: f"{net}.{i + 2}" for i, role in enumerate(HOSTS)} | {"outside": f"{net}.1"}
    made: list[str] = []
    try:
        try:
            ip("netns", "add", hub)
        except RuntimeError as exc:
            pytest.skip(f"cannot make a network namespace ({exc})")
        made.append(hub)
        ip("-n", hub, "link", "add", "br0", "type", "bridge")
        ip("-n", hub, "link", "set", "br0", "up")
        for role, ns in namespaces.items():
            ip("netns", "add", ns)
            made.append(ns)
            ip("link", "add", "eth0", "netns", ns, "type", "veth", "peer", "name", role,
               "netns", hub)  # fmt: skip
            ip("-n", ns, "addr", "add", f"{ips[role]}/24", "dev", "eth0")
            ip("-n", ns, "link", "set", "eth0", "up")
            ip("-n", ns, "link", "set", "lo", "up")
        outside = tag.replace("teleop-", "t")  # the root namespace's end: <= 15 characters
        ip("link", "add", outside, "type", "veth", "peer", "name", "outside", "netns", hub)
        ip("addr", "add", f"{ips['outside']}/24", "dev", outside)
        ip("link", "set", outside, "up")
        for port in (*HOSTS, "outside"):
            ip("-n", hub, "link", "set", "dev", port, "master", "br0")
            ip("-n", hub, "link", "set", "dev", port, "up")
        yield Lan(namespaces, ips)
    finally:
        for ns in reversed(made):
            subprocess.run(["ip", "netns", "del", ns], capture_output=True, timeout=10)


@pytest.fixture(scope="module")
def certs(lan, tmp_path_factory) -> Path:
    """A CA and the role certificates, naming every host's address (``--host``)."""
    d = tmp_path_factory.mktemp("certs") / "certs"
    hosts = [x for addr in lan.ips.values() for x in ("--host", addr)]
    assert teleop_main(["certs", "init", str(d), *hosts]) == 0
    return d


# -- the processes -----------------------------------------------------------------------------


class Hosts:
    """Processes each started in its namespace (``ip netns exec NS python -m teleop.cli ...``);
    every one still running at the end of the block gets SIGINT, then SIGKILL (as in
    :class:`teleop.supervisor.Supervisor`, which starts children in its own namespace only)."""

    def __init__(self, log_dir: Path) -> None:
        self.log_dir = log_dir
        log_dir.mkdir(parents=True, exist_ok=True)
        self.children: dict[str, Child] = {}
        self._logs: list = []

    def __enter__(self) -> Hosts:
        return self

    def __exit__(self, *exc: object) -> None:
        for name in reversed(list(self.children)):
            with contextlib.suppress(AssertionError):
                self.stop(name)
        for fh in self._logs:
            fh.close()

    def start(self, namespace: str | None, name: str, args: tuple[str, ...]) -> Child:
        """``teleop ARGS`` in ``namespace`` (None: this one); its output in ``<name>.log``."""
        log = self.log_dir / f"{name}.log"
        fh = open(log, "wb")  # noqa: SIM115 - kept open for the child's lifetime
        self._logs.append(fh)
        netns = ("ip", "netns", "exec", namespace) if namespace else ()
        popen = subprocess.Popen(  # ip netns exec execs the command: the pid is teleop's
            [*netns, sys.executable, "-m", "teleop.cli", *args],
            stdout=fh,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )
        self.children[name] = child = Child(name, popen, log)
        return child

    def stop(self, name: str, timeout_s: float = 15.0) -> int:
        """SIGINT, wait; AssertionError if it had to be killed."""
        p = self.children[name].popen
        if p.poll() is None:
            p.send_signal(signal.SIGINT)
            try:
                p.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
                raise AssertionError(f"{name} did not exit in {timeout_s:g} s of SIGINT") from None
        return p.returncode


def placed(settings: DemoSettings, ips: dict[str, str]) -> list[ProcessSpec]:
    """The demo's plan for the roles of ``ips``, each listening on its host's address (same
    port) and connecting to the earlier ones there; the viewer is left out."""
    loop = endpoints(settings)
    moved = {loop[r]: loop[r].replace(settings.host, ips[r]) for r in ips if r in loop}
    return [
        replace(s, listen=moved[s.listen], connect=tuple(moved[c] for c in s.connect if c in moved))
        for s in plan(settings)
        if s.listen in moved
    ]


def wait_alive(session: zenoh.Session, role: str, child: Child) -> None:
    """Until ``role``'s liveliness token shows; AssertionError if it exits or overruns."""
    deadline = time.monotonic() + WAIT_S
    while True:
        try:
            wait_for_liveliness(session, [getattr(KEYS, f"{role}_alive")], timeout_s=1.0)
            return
        except TeleopError:
            assert child.alive(), f"the {role} exited at start: {child.log_tail()}"
            assert time.monotonic() < deadline, f"the {role} did not come up in {WAIT_S:g} s"


def netns_of(child: Child) -> str:
    """The network namespace ``child`` runs teleop in, once ``ip netns exec`` has entered it and
    exec'd Python (``net:[inode]``)."""
    proc = Path(f"/proc/{child.popen.pid}")
    wait_until(lambda: (proc / "cmdline").read_bytes().split(b"\0")[0] == sys.executable.encode()
               or not child.alive(), WAIT_S, what=f"{child.name} to exec Python")  # fmt: skip
    assert child.alive(), f"the {child.name} exited at start: {child.log_tail()}"
    return os.readlink(proc / "ns" / "net")


def run_loop(
    out: Path,
    certs: Path,
    ips: dict[str, str],
    namespaces: dict[str, str],
    base_port: int = DEFAULT_BASE_PORT,
) -> dict:
    """The demo's realtime run of :data:`SCENARIO` with plant, link and operator on ``ips`` (each
    in ``namespaces[role]`` if given): started in order, each once its predecessors' tokens show
    (watched as admin from here), stopped after the operator; returns the reports, the
    operator's time series and each process's network namespace."""
    settings = DemoSettings(
        name="run",
        out_dir=out,
        clock=ClockMode.REALTIME,
        scenario=SCENARIO,
        duration_s=run_duration_s(SCENARIO, reference_for(SCENARIO)),
        base_port=base_port,
        secure=certs,
    )
    specs = placed(settings, {r: ips[r] for r in HOSTS})
    eps = {s.role: s.listen for s in specs}
    watch = ZenohConfig(connect=(eps["plant"], eps["link"]), secure=Security(certs, "admin"))
    with Hosts(settings.run_dir / "logs") as hosts:
        t0 = time.monotonic()
        with open_session(watch) as session:
            for spec in specs[:-1]:
                child = hosts.start(namespaces.get(spec.role), spec.role, spec.args)
                wait_alive(session, spec.role, child)
        t_up = time.monotonic() - t0
        op = hosts.start(namespaces.get("operator"), "operator", specs[-1].args)
        netns = {r: netns_of(c) for r, c in hosts.children.items()}
        op.popen.wait(timeout=WAIT_S + 3 * settings.duration_s)
        assert op.popen.returncode == 0, op.log_tail()
        codes = {r: hosts.stop(r) for r in ("link", "plant")}
        assert codes == {"link": 0, "plant": 0}, {r: hosts.children[r].log_tail() for r in codes}
    run = settings.run_dir
    return {
        "startup_s": t_up,
        "netns": netns,
        "plant": json.loads((run / "plant_report.json").read_text()),
        "link": json.loads((run / "link_report.json").read_text()),
        "operator": json.loads((run / "operator_stats.json").read_text()),
        "trace": RunTrace.read_csv(run / "operator_timeseries.csv"),
    }


# -- (a) the loop across hosts -----------------------------------------------------------------


def test_the_realtime_loop_converges_across_namespaces_over_mutual_tls(lan, certs, tmp_path):
    r = run_loop(tmp_path, certs, lan.ips, lan.namespaces)
    here = os.readlink("/proc/self/ns/net")
    assert len({here, *r["netns"].values()}) == 1 + len(HOSTS), r["netns"]  # four hosts
    cmd = r["link"]["channels"]["command"]
    d_eff = cmd["mean_realized_delay_s"]  # what the link really held each command
    assert d_eff is not None and abs(d_eff - DELAY_S) < 0.005
    trace = r["trace"]
    d_hat = trace.delay_estimate_s
    # D̂ estimates the whole loop's delay: the link's plus what the processes and the network
    # add (state age, compute, wake-ups, three TLS hops over veths): tests/test_networked.py's
    # margins. It has settled: the last second stays in the band, not only the last tick. The
    # band's lower edge allows the estimate's few-ms wander on a loaded machine (a fresh-clone
    # suite run saw the last second's minimum 3.0 ms under the link's delay).
    last_1s = d_hat[trace.t_s >= trace.t_s[-1] - 1.0]
    excess = (float(d_hat[-1]) - d_eff, float(last_1s.min()) - d_eff, float(last_1s.max()) - d_eff)
    assert all(-0.005 <= e <= 0.05 for e in excess), excess
    plant = r["plant"]
    assert plant["invalid"] == 0 and plant["stale"] == 0
    assert plant["received"] == cmd["delivered"] > 0  # every command came through the link
    assert plant["applied"] > 0.9 * r["operator"]["ticks"]
    ms = [f"{e * 1e3:.2f}" for e in (*excess, d_eff - DELAY_S)]
    print(f"\nmultihost: D̂ - realized {ms[0]} ms (last 1 s {ms[1]}..{ms[2]}), realized - D "
          f"{ms[3]} ms, startup {r['startup_s']:.1f} s")  # fmt: skip


# -- (b) outsiders -----------------------------------------------------------------------------


def outsider(endpoint: str, ca: Path | None) -> zenoh.Session:
    """A Zenoh peer that is not one of ours: no certificate of its own (TLS checking the server
    with ``ca``) or plain TCP for a tcp/ endpoint, no access control."""
    c = zenoh.Config()
    c.insert_json5("mode", json.dumps("peer"))
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("listen/endpoints", "[]")
    c.insert_json5("connect/endpoints", json.dumps([endpoint]))
    if ca is not None:
        c.insert_json5("transport/link/tls/root_ca_certificate", json.dumps(str(ca)))
    return zenoh.open(c)


def test_outside_the_namespaces_without_a_certificate_nothing_reaches_the_plant(
    lan, certs, tmp_path
):
    settings = DemoSettings("x", tmp_path, ClockMode.REALTIME, SCENARIO, 4.0, secure=certs)
    spec = placed(settings, {"plant": lan.ips["plant"]})[0]
    host, port = spec.listen.removeprefix("tls/").rsplit(":", 1)
    with Hosts(tmp_path / "logs") as hosts, contextlib.ExitStack() as stack:
        plant = hosts.start(lan.namespaces["plant"], "plant", spec.args)
        viewer = stack.enter_context(
            open_session(ZenohConfig(connect=(spec.listen,), secure=Security(certs, "viewer")))
        )
        states, statuses = [], []
        viewer.declare_subscriber(KEYS.state_raw, lambda s: states.append(s))
        viewer.declare_subscriber(
            KEYS.plant_status,
            lambda s: statuses.append(decode(s.payload.to_bytes(), expected=PlantStatus)),
        )
        deadline = time.monotonic() + WAIT_S
        while not states:  # the path works for a certified peer
            assert plant.alive(), plant.log_tail()
            assert time.monotonic() < deadline, "no state reached the certified viewer"
            time.sleep(0.05)
        with socket.create_connection((host, int(port)), timeout=5.0):
            pass  # the port is reachable from outside: what stops outsiders is mutual TLS
        heard: dict[str, list] = {}
        for name, ca in (("tls, no certificate", certs / "ca.pem"), ("plain tcp", None)):
            ep = spec.listen if ca is not None else spec.listen.replace("tls/", "tcp/")
            s = stack.enter_context(outsider(ep, ca))
            got = heard[name] = []
            # everything under the prefix but its own puts (Zenoh delivers those locally)
            s.declare_subscriber(KEYS.all, lambda x, got=got: str(x.key_expr) != KEYS.command
                                 and got.append(x))  # fmt: skip
            for i in range(20):
                s.put(KEYS.command, command(2**63 - 1 if i == 0 else i, 0.0, wall_s=time.time()))
        n_states = len(states)
        time.sleep(QUIET_S)
        assert {name: len(got) for name, got in heard.items()} == dict.fromkeys(heard, 0)
        assert len(states) > n_states  # the viewer kept receiving meanwhile
        last = decode(states[-1].payload.to_bytes(), expected=JointState)
        assert last.mode == "INIT" and statuses and statuses[-1].received == 0
        assert hosts.stop("plant") == 0
