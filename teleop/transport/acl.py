"""Who may do what on the bus: Zenoh's ``access_control`` rules for the five roles, and the TLS
settings that make every link authenticated (``--secure DIR``).

Pure: :func:`access_control` turns the key names of one arm into the ``access_control`` section
of a Zenoh config, and :func:`tls_settings` an identity's files into the ``transport/link``
keys. docs/security.md explains the design; in short:

* every link is mutual TLS (``transport/link/protocols = ["tls"]``: no plain TCP, no other
  protocol), so a peer without a certificate signed by the folder's CA gets no link at all;
* the subject of a link is the common name of the certificate at its far end (CN = role);
* every process enforces the same rules on what it *receives* (``ingress``): a role may put
  only on the keys it produces, declare only its own queryables and liveliness token, and only
  ``admin`` may query ``plant/control`` and ``link/control``; every role may query
  ``plant/model`` (it changes nothing) and subscribe to everything under the prefix (reading
  is open to an authenticated role);
* what a process *sends* (``egress``) is allowed to every role under the prefix: the process
  itself is trusted, and the receiving side judges.

Anything not allowed (another key, a ``delete``, an unknown certificate) is denied.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

from teleop.messages import Keys

#: One certificate per role: the four processes and the person (or tool) who steers them.
ROLES = ("plant", "link", "operator", "viewer", "admin")
CA_FILE = "ca.pem"

#: Every message kind Zenoh 1.10's access control knows.
MESSAGES = (
    "put",
    "delete",
    "declare_subscriber",
    "query",
    "reply",
    "declare_queryable",
    "liveliness_token",
    "declare_liveliness_subscriber",
    "liveliness_query",
)
#: Each protocol a ``--secure`` endpoint may name (``tcp/`` is read as ``tls/``).
SECURE_PROTOCOL = "tls"


def cert_file(role: str) -> str:
    """The file name of ``role``'s certificate in a ``--secure`` folder."""
    return f"{role}.pem"


def key_file(role: str) -> str:
    """The file name of ``role``'s private key in a ``--secure`` folder."""
    return f"{role}.key"


@dataclass(frozen=True)
class Identity:
    """The files a process presents under ``--secure DIR``.

    Attributes:
        ca: The CA certificate every peer's certificate must chain to.
        cert: This process's certificate (CN = its role).
        key: Its private key.
    """

    ca: Path
    cert: Path
    key: Path


def identity_files(directory: Path, role: str) -> Identity:
    """The paths of ``role``'s files in ``directory`` (absolute; not checked)."""
    d = Path(directory).absolute()
    return Identity(ca=d / CA_FILE, cert=d / cert_file(role), key=d / key_file(role))


@dataclass(frozen=True)
class RoleGrants:
    """What one role may send to another process (beyond reading, which every role may).

    Attributes:
        puts: Key expressions it may put on.
        queryables: Key expressions it may serve (declare a queryable on, and reply on).
        queries: Key expressions it may query.
        token: The liveliness token it may declare, or None.
    """

    puts: tuple[str, ...] = ()
    queryables: tuple[str, ...] = ()
    queries: tuple[str, ...] = ()
    token: str | None = None


def grants(keys: Keys) -> dict[str, RoleGrants]:
    """Role -> what it may send: the policy of docs/security.md, for ``keys``' prefix."""
    return {
        "plant": RoleGrants(
            puts=(keys.state_raw, keys.plant_status),
            queryables=(keys.plant_control, keys.plant_model),
            token=keys.plant_alive,
        ),
        "link": RoleGrants(
            puts=(
                keys.command,
                keys.command_lockstep,
                keys.state,
                keys.state_lockstep,
                keys.link_telemetry,
                keys.link_changes,
            ),
            queryables=(keys.link_control,),
            token=keys.link_alive,
        ),
        "operator": RoleGrants(
            puts=(keys.command_raw, keys.controller_telemetry), token=keys.operator_alive
        ),
        "viewer": RoleGrants(token=keys.viewer_alive),
        "admin": RoleGrants(queries=(keys.plant_control, keys.link_control)),
    }


def _rule(rule_id: str, messages: tuple[str, ...], flow: str, key_exprs: tuple[str, ...]) -> dict:
    return {
        "id": rule_id,
        "messages": list(messages),
        "flows": [flow],
        "permission": "allow",
        "key_exprs": list(key_exprs),
    }


def access_control(keys: Keys, roles: Mapping[str, RoleGrants] | None = None) -> dict:
    """The ``access_control`` section every ``--secure`` process runs with (JSON-able).

    Args:
        keys: The arm's key names (their prefix bounds everything allowed).
        roles: Role -> grants; default :func:`grants`. Each role is the subject whose
            certificate has that common name.
    """
    roles = grants(keys) if roles is None else roles
    alive = f"{keys.prefix}/alive/**"
    rules = [
        _rule("send-anything-to-a-role", MESSAGES, "egress", (keys.all,)),
        _rule("anyone-reads", ("declare_subscriber",), "ingress", (keys.all,)),
        _rule("anyone-asks-the-model", ("query",), "ingress", (keys.plant_model,)),
        _rule(
            "anyone-watches-liveliness",
            ("declare_liveliness_subscriber", "liveliness_query"),
            "ingress",
            (alive,),
        ),
    ]
    policies = [
        {
            "id": "every-role",
            "rules": [r["id"] for r in rules],
            "subjects": list(roles),
        }
    ]
    for role, g in roles.items():
        own = []
        for kind, messages, key_exprs in (
            ("puts", ("put",), g.puts),
            ("serves", ("declare_queryable", "reply"), g.queryables),
            ("queries", ("query",), g.queries),
            ("token", ("liveliness_token",), (g.token,) if g.token else ()),
        ):
            if key_exprs:
                rules.append(_rule(f"{role}-{kind}", messages, "ingress", key_exprs))
                own.append(f"{role}-{kind}")
        if own:
            policies.append({"id": f"{role}-policy", "rules": own, "subjects": [role]})
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": [{"id": role, "cert_common_names": [role]} for role in roles],
        "policies": policies,
    }


def tls_settings(identity: Identity) -> dict[str, object]:
    """``transport/link`` keys (relative to it) -> values: mutual TLS only, with ``identity``.

    The same certificate is presented when listening and when connecting (every process does
    both in the peer mesh), and the peer's name is checked against its certificate.
    """
    cert, key = str(identity.cert), str(identity.key)
    return {
        "protocols": [SECURE_PROTOCOL],
        "tls/root_ca_certificate": str(identity.ca),
        "tls/enable_mtls": True,
        "tls/verify_name_on_connect": True,
        "tls/listen_certificate": cert,
        "tls/listen_private_key": key,
        "tls/connect_certificate": cert,
        "tls/connect_private_key": key,
    }


def secure_endpoint(endpoint: str) -> str:
    """``endpoint`` for a ``--secure`` session: ``tls/...`` as is, ``tcp/H:P`` as ``tls/H:P``.

    Raises:
        ValueError: any other protocol (it could not be authenticated).
    """
    proto, sep, rest = endpoint.partition("/")
    if sep and proto == SECURE_PROTOCOL:
        return endpoint
    if sep and proto == "tcp":
        return f"{SECURE_PROTOCOL}/{rest}"
    raise ValueError(
        f"{endpoint}: only tls/HOST:PORT (or tcp/HOST:PORT, read as tls/) under --secure"
    )


__all__ = [
    "MESSAGES",
    "ROLES",
    "Identity",
    "RoleGrants",
    "access_control",
    "grants",
    "identity_files",
    "secure_endpoint",
    "tls_settings",
]
