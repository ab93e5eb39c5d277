"""``--secure``: mutual TLS on every link and Zenoh's access control by certificate CN.

(a) ``teleop certs init`` writes a CA and role certificates that a TLS verifier accepts; (b) the
rules say what docs/security.md says, read with Zenoh's own key-expression matching; (c) against
a real ``--secure`` plant, a peer without a certificate (TLS with no client certificate, plain
TCP, a certificate of another CA named "link") receives nothing, the viewer's certificate can
put 200 commands on ``cmd`` and leave the plant's ``received`` at 0, and only admin can hold
it; (d) against a real ``--secure`` link, only the operator's commands enter ``cmd/raw`` and
the operator's certificate cannot ``teleop link set``; (e) ``teleop certs init`` + ``teleop
demo --secure`` (lockstep) gives ``teleop experiment``'s time series bit for bit, as the plain
demo does. The intruders are raw Zenoh sessions with TLS and no access control of their own.
"""

from __future__ import annotations

import datetime as dt
import json
import os
import stat
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh
from cryptography import x509
from cryptography.x509.oid import ExtendedKeyUsageOID
from cryptography.x509.verification import PolicyBuilder, Store
from ports import free_port
from procs import Procs, wait_until
from raw_commands import command

from teleop.cli import build_parser
from teleop.cli import main as teleop_main
from teleop.demo.plan import (
    COMPOSE_CERTS,
    DemoSettings,
    compose_secure_document,
    compose_settings,
    endpoints,
    plan,
)
from teleop.errors import ConfigError, TeleopError
from teleop.messages import Keys, LinkControl, PlantControl, PlantStatus, decode, encode
from teleop.trace import RunTrace
from teleop.transport.acl import ROLES, Identity, access_control, identity_files, tls_settings
from teleop.transport.certs import CertSpec, check_identity, common_names, issue, write_folder
from teleop.transport.zenoh_io import (
    ENV_SECURE,
    Security,
    ZenohConfig,
    add_zenoh_flags,
    identity_of,
    open_session,
    zenoh_config_from_args,
)

REPO = Path(__file__).resolve().parents[1]
KEYS = Keys()
NOW = dt.datetime(2030, 6, 1, 12, 0, tzinfo=dt.UTC)
WAIT_S = 30.0  # deadline for events on a loaded machine; waits end as soon as they occur
QUIET_S = 2.0  # how long an intruder listens or its puts are given to arrive


@pytest.fixture(scope="module")
def certs(tmp_path_factory) -> Path:
    """One folder of certificates for the module, made by the command itself."""
    d = tmp_path_factory.mktemp("certs") / "certs"
    assert teleop_main(["certs", "init", str(d), "--host", "plant.lab", "--host", "10.1.2.3"]) == 0
    return d


def tls(port: int) -> str:
    return f"tls/127.0.0.1:{port}"


def intruder(endpoint: str, identity: Identity | None, ca: Path | None = None) -> zenoh.Session:
    """A Zenoh peer that is not one of ours: no access control, TLS with ``identity``'s
    certificate (None: none, only ``ca`` to check the server), or plain TCP for a tcp/
    endpoint."""
    c = zenoh.Config()
    c.insert_json5("mode", json.dumps("peer"))
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("scouting/gossip/enabled", "false")
    c.insert_json5("listen/endpoints", "[]")
    c.insert_json5("connect/endpoints", json.dumps([endpoint]))
    if identity is not None:
        for key, value in tls_settings(identity).items():
            if key != "protocols":
                c.insert_json5(f"transport/link/{key}", json.dumps(value))
    elif ca is not None:
        c.insert_json5("transport/link/tls/root_ca_certificate", json.dumps(str(ca)))
    return zenoh.open(c)


def ours(certs: Path, role: str, endpoint: str) -> zenoh.Session:
    """A session as the processes open it under ``--secure`` with ``role``'s certificate."""
    return open_session(ZenohConfig(connect=(endpoint,), secure=Security(certs, role)))


class Counter:
    """Every sample of ``key`` on ``session``, decoded as ``kind`` if given."""

    def __init__(self, session: zenoh.Session, key: str, kind=None) -> None:
        self.items: list = []
        self.kind = kind
        self.sub = session.declare_subscriber(key, self._on)

    def _on(self, s: zenoh.Sample) -> None:
        raw = s.payload.to_bytes()
        self.items.append(decode(raw, expected=self.kind) if self.kind else raw)

    def after(self, t_wall: float) -> list:
        return [m for m in self.items if m.wall_s > t_wall]


def put_all(session: zenoh.Session, key: str, payloads: list[bytes]) -> zenoh.Publisher:
    pub = session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)
    wait_until(lambda: pub.matching_status.matching, WAIT_S, what=f"a subscriber of {key}")
    for p in payloads:
        pub.put(p)
    return pub


def attack(n: int) -> list[bytes]:
    """The issue's attack: seq 2**63 - 1 first, then rising seqs, τ = 0, stamped now."""
    return [command(2**63 - 1 if i == 0 else i, 0.0, wall_s=time.time()) for i in range(n)]


def plant_control(session: zenoh.Session, op: str) -> PlantStatus | None:
    """The plant's answer to ``op``, or None: sent to a queryable this session knows of (the
    plant's; Zenoh reports the match), and not answered."""
    querier = session.declare_querier(KEYS.plant_control, timeout=2.0)
    try:
        wait_until(lambda: querier.matching_status.matching, WAIT_S, what="plant/control")
        req = encode(PlantControl(seq=0, t_s=0.0, wall_s=time.time(), op=op))
        for reply in querier.get(payload=req):
            if reply.ok is not None:
                return decode(reply.ok.payload.to_bytes(), expected=PlantStatus)
        return None
    finally:
        querier.undeclare()


# -- (a) certificates --------------------------------------------------------------------------


def test_certs_init_writes_a_ca_and_one_verifiable_certificate_per_role(certs):
    ca = x509.load_pem_x509_certificate((certs / "ca.pem").read_bytes())
    assert ca.extensions.get_extension_for_class(x509.BasicConstraints).value.ca
    store = Store([ca])
    now = dt.datetime.now(dt.UTC)
    assert sorted(p.name for p in certs.iterdir()) == sorted(
        ["ca.pem", *(f"{r}.{ext}" for r in ROLES for ext in ("pem", "key"))]
    )
    for role in ROLES:
        ident = identity_files(certs, role)
        assert stat.S_IMODE(os.stat(ident.key).st_mode) == 0o600
        cert = x509.load_pem_x509_certificate(ident.cert.read_bytes())
        assert common_names(cert) == [role]
        usage = cert.extensions.get_extension_for_class(x509.KeyUsage).value
        assert usage.digital_signature and not usage.key_cert_sign
        eku = cert.extensions.get_extension_for_class(x509.ExtendedKeyUsage).value
        assert {ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH} <= set(eku)
        san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
        assert set(san.get_values_for_type(x509.DNSName)) == {"localhost", "plant.lab"}
        assert {str(a) for a in san.get_values_for_type(x509.IPAddress)} == {
            "127.0.0.1",
            "10.1.2.3",
        }
        # The chain verifies as a TLS server for each name, and as a TLS client.
        for name in (x509.DNSName("localhost"), x509.DNSName("plant.lab")):
            PolicyBuilder().store(store).time(now).build_server_verifier(name).verify(cert, [])
        PolicyBuilder().store(store).time(now).build_client_verifier().verify(cert, [])
        assert check_identity(certs, role, now) == ident
    with pytest.raises(x509.verification.VerificationError):
        verifier = PolicyBuilder().store(store).time(now)
        verifier.build_server_verifier(x509.DNSName("elsewhere.lab")).verify(cert, [])


def test_certs_init_refuses_to_overwrite_without_force(certs, tmp_path, capsys):
    d = tmp_path / "c"
    assert teleop_main(["certs", "init", str(d)]) == 0
    before = {p.name: p.read_bytes() for p in d.iterdir()}
    capsys.readouterr()
    assert teleop_main(["certs", "init", str(d)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--force" in err
    assert {p.name: p.read_bytes() for p in d.iterdir()} == before
    assert teleop_main(["certs", "init", str(d), "--force"]) == 0
    after = {p.name: p.read_bytes() for p in d.iterdir()}
    assert set(after) == set(before) and after["ca.pem"] != before["ca.pem"]
    capsys.readouterr()
    assert teleop_main(["certs", "init", str(tmp_path / "x"), "--host", "bad host!"]) == 2
    assert teleop_main(["certs", "init", str(tmp_path / "y"), "--days", "0"]) == 2
    assert capsys.readouterr().err.count("\n") == 2


def test_validity_follows_the_injected_clock_and_a_folder_is_checked(tmp_path):
    d = tmp_path / "c"
    write_folder(d, issue(CertSpec(valid_days=30), NOW))
    cert = x509.load_pem_x509_certificate((d / "plant.pem").read_bytes())
    assert cert.not_valid_before_utc == NOW - dt.timedelta(hours=1)
    assert cert.not_valid_after_utc == NOW + dt.timedelta(days=30)
    check_identity(d, "plant", NOW + dt.timedelta(days=29))
    with pytest.raises(ConfigError, match="valid only from"):
        check_identity(d, "plant", NOW + dt.timedelta(days=31))
    (d / "operator.pem").write_bytes((d / "viewer.pem").read_bytes())  # a viewer posing
    with pytest.raises(ConfigError, match="CN"):
        check_identity(d, "operator", NOW)
    other = tmp_path / "other"
    write_folder(other, issue(CertSpec(), NOW))
    (d / "link.pem").write_bytes((other / "link.pem").read_bytes())
    with pytest.raises(ConfigError, match="not signed by ca.pem"):
        check_identity(d, "link", NOW)
    (d / "admin.key").unlink()
    with pytest.raises(ConfigError, match="has no admin.key"):
        check_identity(d, "admin", NOW)
    with pytest.raises(ConfigError, match="no such folder"):
        check_identity(tmp_path / "missing", "admin", NOW)


# -- (b) the rules, and --secure as every process parses it ------------------------------------


def allowed(acl: dict, role: str, message: str, key: str, flow: str = "ingress") -> bool:
    """Whether ``acl`` lets ``role`` (the far end of a link) do ``message`` on ``key``."""
    rules = {r["id"]: r for r in acl["rules"]}
    for policy in acl["policies"]:
        if role not in policy["subjects"]:
            continue
        for rid in policy["rules"]:
            r = rules[rid]
            applies = message in r["messages"] and flow in r["flows"]
            matches = any(zenoh.KeyExpr(k).includes(zenoh.KeyExpr(key)) for k in r["key_exprs"])
            if applies and matches and r["permission"] == "allow":
                return True
    return acl["default_permission"] == "allow"


def test_only_the_right_role_may_put_query_or_serve_each_key():
    k = Keys("lab/arm2")
    acl = access_control(k)
    assert acl["enabled"] and acl["default_permission"] == "deny"
    assert {s["id"]: s["cert_common_names"] for s in acl["subjects"]} == {r: [r] for r in ROLES}
    puts = {
        k.command_raw: {"operator"},
        k.command: {"link"},
        k.command_lockstep: {"link"},
        k.state: {"link"},
        k.state_lockstep: {"link"},
        k.state_raw: {"plant"},
        k.plant_status: {"plant"},
        k.plant_control: set(),
        k.link_control: set(),
        "lab/arm2/anything/else": set(),
        "elsewhere/cmd": set(),
    }
    for key, who in puts.items():
        assert {r for r in ROLES if allowed(acl, r, "put", key)} == who, key
        assert not any(allowed(acl, r, "delete", key) for r in ROLES)
    for key, server in ((k.plant_control, "plant"), (k.link_control, "link")):
        assert {r for r in ROLES if allowed(acl, r, "query", key)} == {"admin"}
        assert {r for r in ROLES if allowed(acl, r, "declare_queryable", key)} == {server}
        assert {r for r in ROLES if allowed(acl, r, "reply", key)} == {server}
    for role in ROLES:
        assert allowed(acl, role, "declare_subscriber", k.all)  # every role may read, ...
        assert allowed(acl, role, "declare_subscriber", k.plant_status)  # status included
        assert allowed(acl, role, "put", k.plant_status, flow="egress")  # ... and is sent to
        tokens = {key for key in (k.plant_alive, k.link_alive, k.operator_alive, k.viewer_alive)
                  if allowed(acl, role, "liveliness_token", key)}  # fmt: skip
        assert tokens == ({f"lab/arm2/alive/{role}"} if role != "admin" else set())
        # an operator with the states direct reads state/raw and watches the link's token
        assert allowed(acl, role, "declare_subscriber", k.state_raw)
        assert allowed(acl, role, "declare_liveliness_subscriber", k.link_alive)
    viewer = [m for m in ("put", "query", "declare_queryable", "reply", "delete")
              if any(allowed(acl, "viewer", m, key) for key in (*puts, k.all))]  # fmt: skip
    assert viewer == []  # the viewer only subscribes (and says it is alive)
    assert not allowed(acl, "stranger", "declare_subscriber", k.all)


def parse(*argv: str):
    return build_parser().parse_args(list(argv))


def test_every_process_takes_secure_and_presents_its_role(certs, tmp_path, monkeypatch):
    monkeypatch.delenv(ENV_SECURE, raising=False)
    d = str(certs)
    cases = {
        ("plant", "--secure", d): "plant",
        ("link", "--secure", d): "link",
        ("operator", "--secure", d): "operator",
        ("viewer", "--secure", d): "viewer",
        ("link", "--secure", d, "set", "delay_s=1"): "admin",
        ("link", "get", "--secure", d): "admin",
        ("link", "get", "--secure", d, "--identity", "operator"): "operator",
    }
    for argv, role in cases.items():
        args = parse(*argv)
        assert identity_of(args) == role, argv
        zc = zenoh_config_from_args(args)
        assert zc.secure == Security(certs, role), argv
    assert zenoh_config_from_args(parse("plant")).secure is None  # plain TCP stays the default
    monkeypatch.setenv(ENV_SECURE, d)
    assert zenoh_config_from_args(parse("viewer")).secure == Security(certs, "viewer")
    monkeypatch.delenv(ENV_SECURE)

    # A parser of its own (python -m ...) says which role, or --identity must.
    import argparse

    p = argparse.ArgumentParser()
    add_zenoh_flags(p)
    with pytest.raises(TeleopError, match="--identity"):
        zenoh_config_from_args(p.parse_args(["--secure", d]))
    p = argparse.ArgumentParser()
    add_zenoh_flags(p, role="plant")
    conf = zenoh_config_from_args(p.parse_args(["--secure", d, "--listen", "tcp/127.0.0.1:7"]))
    z = json.loads(str(conf.to_zenoh()))
    assert z["listen"]["endpoints"] == ["tls/127.0.0.1:7"]  # tcp/ is read as tls/
    assert z["transport"]["link"]["protocols"] == ["tls"]
    tls_conf = z["transport"]["link"]["tls"]
    assert tls_conf["enable_mtls"] and tls_conf["listen_certificate"].endswith("plant.pem")
    assert z["access_control"]["enabled"]
    with pytest.raises(ConfigError, match="only tls"):
        ZenohConfig(listen=("udp/127.0.0.1:7",), secure=Security(certs, "plant"))
    with pytest.raises(ConfigError, match="no such folder"):
        open_session(ZenohConfig(secure=Security(tmp_path / "none", "plant")))
    # The default peer listen (tcp/[::]:0) becomes TLS too: nothing is left on plain TCP.
    z = json.loads(str(ZenohConfig(secure=Security(certs, "viewer")).to_zenoh()))
    assert all(e.startswith("tls/") for e in z["listen"]["endpoints"]["peer"])


def test_a_bad_secure_folder_is_one_line_and_exit_2(tmp_path):
    out = subprocess.run(
        [sys.executable, "-m", "teleop.cli", "link", "--secure", str(tmp_path / "none"),
         "--listen", tls(free_port())],
        capture_output=True, text=True, timeout=60, stdin=subprocess.DEVNULL,
    )  # fmt: skip
    assert out.returncode == 2
    assert out.stderr.count("\n") == 1 and "teleop certs init" in out.stderr, out.stderr


def test_the_demo_and_compose_pass_secure_to_every_process(certs, tmp_path):
    s = compose_settings()
    plain = DemoSettings(**{**s.__dict__, "out_dir": tmp_path})
    secure = DemoSettings(**{**s.__dict__, "out_dir": tmp_path, "secure": certs})
    assert all("--secure" not in spec.args for spec in plan(plain))
    assert all(e.startswith("tcp/") for e in endpoints(plain).values())
    for spec in plan(secure):
        i = spec.args.index("--secure")
        assert spec.args[i + 1] == str(certs.absolute())
        assert spec.listen.startswith("tls/") and all(c.startswith("tls/") for c in spec.connect)
        args = parse(*spec.args)
        assert zenoh_config_from_args(args).secure == Security(certs.absolute(), spec.role)
    text = (REPO / "docker-compose.secure.yml").read_text()
    assert text == json.dumps(compose_secure_document(), indent=2) + "\n", (
        "regenerate with: python -c 'import json; from teleop.demo.plan import "
        "compose_secure_document as d; print(json.dumps(d(), indent=2))' "
        "> docker-compose.secure.yml"
    )
    plain_services = json.loads((REPO / "docker-compose.yml").read_text())["services"]
    for role, svc in json.loads(text)["services"].items():
        assert role in plain_services
        assert svc["environment"][ENV_SECURE] == COMPOSE_CERTS
        assert svc["environment"]["TELEOP_ZENOH_LISTEN"].startswith("tls/0.0.0.0:")
        assert f"./certs:{COMPOSE_CERTS}:ro" in svc["volumes"]


# -- (c) a --secure plant ----------------------------------------------------------------------


@pytest.mark.integration
def test_a_secure_plant_talks_only_to_certified_roles_and_obeys_only_admin(certs, tmp_path):
    port, report = free_port(), tmp_path / "plant_report.json"
    impostors = tmp_path / "impostors"
    write_folder(impostors, issue(CertSpec(), dt.datetime.now(dt.UTC)))  # another CA's "link"
    with Procs() as procs:
        plant = procs.start("plant", "--listen", tls(port), "--secure", str(certs),
                            "--max-gap", "0.2", "--report", str(report), name="plant")  # fmt: skip
        with ours(certs, "viewer", tls(port)) as viewer:
            states = Counter(viewer, KEYS.state_raw)
            status = Counter(viewer, KEYS.plant_status, PlantStatus)
            wait_until(lambda: len(states.items) > 5, WAIT_S, what="states at the viewer")

            # Without a certificate of this CA, nothing comes (and no command goes in).
            with (
                intruder(tls(port), None, ca=certs / "ca.pem") as no_cert,
                intruder(f"tcp/127.0.0.1:{port}", None) as plain_tcp,
                intruder(tls(port), identity_files(impostors, "link")) as impostor,
            ):
                heard = [Counter(s, key) for s in (no_cert, plain_tcp, impostor)
                         for key in (KEYS.state_raw, KEYS.plant_status)]  # fmt: skip
                pub = impostor.declare_publisher(KEYS.command)
                t_end = time.monotonic() + QUIET_S
                while time.monotonic() < t_end:
                    pub.put(command(1, 0.0, wall_s=time.time()))
                    time.sleep(0.01)
                assert [len(h.items) for h in heard] == [0] * 6
                assert not pub.matching_status.matching
                for s in (no_cert, plain_tcp, impostor):
                    assert list(s.info.peers_zid()) == []

            # The viewer's certificate: linked, sees the plant's subscriber, its commands
            # are dropped by the plant.
            with intruder(tls(port), identity_files(certs, "viewer")) as rogue:
                put_all(rogue, KEYS.command, attack(200))
                t_sent = time.time()
                time.sleep(QUIET_S)
            st = wait_until(lambda: status.after(t_sent), WAIT_S, what="a later status")[-1]
            assert (st.received, st.mode) == (0, "INIT")

            # Hold and re-arm: only admin is answered.
            for role in ("operator", "viewer", "link"):
                with ours(certs, role, tls(port)) as other:
                    assert plant_control(other, "hold") is None, role  # sent, never let in
                    assert plant_control(other, "status") is None, role
            with ours(certs, "admin", tls(port)) as admin:
                assert plant_control(admin, "status").mode == "INIT"  # the others' holds: void
                assert plant_control(admin, "hold").mode == "HOLD"
                assert plant_control(admin, "rearm").mode == "INIT"

            # The link's certificate: its commands arrive (the path the attack used works).
            with intruder(tls(port), identity_files(certs, "link")) as link:
                put_all(link, KEYS.command, [command(i, 0.0, wall_s=time.time())
                                             for i in range(20)])  # fmt: skip
                wait_until(lambda: status.items[-1].received == 20, WAIT_S, what="20 received")
        assert procs.stop(plant) == 0
    got = json.loads(report.read_text())
    assert got["received"] == 20


# -- (d) a --secure link -----------------------------------------------------------------------


def link_settings(certs: Path, port: int) -> dict:
    from teleop_link.main import query_link

    cfg = ZenohConfig(connect=(tls(port),), secure=Security(certs, "admin"))
    request = LinkControl(seq=0, t_s=0.0, wall_s=time.time(), op="get", settings={})
    return dict(query_link(cfg, KEYS, request, timeout_s=WAIT_S).settings)


@pytest.mark.integration
def test_a_secure_link_takes_commands_only_from_the_operator_and_settings_only_from_admin(
    certs, tmp_path
):
    port, report = free_port(), tmp_path / "link_report.json"

    def link_set(value: str, *identity: str) -> subprocess.CompletedProcess:
        return subprocess.run(
            [sys.executable, "-m", "teleop.cli", "link", "set", f"delay_s={value}",
             "--connect", tls(port), "--secure", str(certs), *identity, "--timeout", "1"],
            capture_output=True, text=True, timeout=60, stdin=subprocess.DEVNULL,
        )  # fmt: skip

    with Procs() as procs:
        link = procs.start("link", "--listen", tls(port), "--secure", str(certs),
                           "--report", str(report), name="link")  # fmt: skip
        before = link_settings(certs, port)
        out = link_set("1.9", "--identity", "operator")
        assert out.returncode == 2, out.stderr  # no link answered: the query never got in
        assert out.stderr.count("\n") == 1 and "no link answered" in out.stderr
        assert link_settings(certs, port) == before
        out = link_set("0.5")  # admin, the default for `teleop link set`
        assert out.returncode == 0, out.stderr
        assert link_settings(certs, port)["delay_s"] == 0.5

        payloads = [command(i, 0.0, wall_s=time.time()) for i in range(50)]
        for role, n in (("viewer", 50), ("plant", 50), ("operator", 10)):
            with intruder(tls(port), identity_files(certs, role)) as peer:
                put_all(peer, KEYS.command_raw, payloads[:n])
                time.sleep(0.3)
        time.sleep(0.5)
        assert procs.stop(link) == 0
    channel = json.loads(report.read_text())["channels"]["command"]
    assert channel["submitted"] == 10  # only the operator's


# -- (e) the demo ------------------------------------------------------------------------------


def assert_same_trace(a: RunTrace, b: RunTrace) -> None:
    """Every column but the compute time identical, bit for bit (NaN where NaN)."""
    assert len(a) == len(b) > 0
    for name in ("t_s", "q", "qd", "q_ref", "tau_cmd", "tau_applied", "delay_estimate_s",
                 "delay_true_s"):  # fmt: skip
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)


@pytest.mark.integration
@pytest.mark.slow
def test_certs_init_then_a_secure_lockstep_demo_gives_the_experiments_run(tmp_path):
    from ports import free_block

    run = lambda *a: subprocess.run(  # noqa: E731
        [sys.executable, "-m", "teleop.cli", *a], capture_output=True, text=True, timeout=300,
        stdin=subprocess.DEVNULL,
    )  # fmt: skip
    args = ("--duration", "3")
    assert run("certs", "init", str(tmp_path / "certs")).returncode == 0
    exp = run("experiment", *args, "--out", str(tmp_path / "exp"), "--no-recording",
              "--no-figures")  # fmt: skip
    assert exp.returncode == 0, exp.stderr
    out = run("demo", *args, "--clock", "lockstep", "--secure", str(tmp_path / "certs"),
              "--no-figures", "--name", "run", "--out", str(tmp_path / "demo"),
              "--base-port", str(free_block(4)))  # fmt: skip
    assert out.returncode == 0, out.stderr + out.stdout
    run_dir = tmp_path / "demo" / "run"
    assert_same_trace(
        RunTrace.read_csv(run_dir / "timeseries.csv"),
        RunTrace.read_csv(tmp_path / "exp" / "custom" / "timeseries.csv"),
    )
    m = json.loads((run_dir / "metrics.json").read_text())
    assert not m["diverged"] and abs(m["delay_final_s"] - 0.9) < 1e-3
    assert m["plant"]["received"] == m["link"]["channels"]["command"]["delivered"] > 0
    logs = run_dir / "logs"
    for role in ("plant", "link", "operator", "viewer"):
        assert (logs / f"{role}.log").exists()
