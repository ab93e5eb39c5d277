"""The testbed's certificates: one CA and one certificate per role, for Zenoh's mutual TLS.

Pure where it can be: :func:`issue` turns the role names, host names and an injected time into
the PEM texts of a folder (the keys are fresh ECDSA P-256 keys, from the OS's random source);
:func:`write_folder` writes them (keys 0600) and refuses to overwrite unless told to;
:func:`check_identity` reads a folder back and says in one line what is wrong with it.

Every role certificate has CN = the role (the subject Zenoh's access control matches, see
:mod:`teleop.transport.acl`), both TLS key usages (each process both listens and connects), and
subject alternative names for ``localhost``, ``127.0.0.1`` and any extra ``hosts``: Zenoh checks
the name a peer dials (``tls/HOST:PORT``) against them.
"""

from __future__ import annotations

import datetime as dt
import ipaddress
import os
import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from cryptography import x509
from cryptography.exceptions import InvalidSignature
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from teleop.errors import ConfigError, TeleopError
from teleop.transport.acl import CA_FILE, ROLES, Identity, cert_file, identity_files, key_file

#: The names every certificate answers to, besides ``CertSpec.hosts``.
LOOPBACK_HOSTS = ("localhost", "127.0.0.1")
CA_NAME = "teleop testbed CA"
#: Validity starts this long before "now", so that a peer whose clock is a little behind
#: accepts a certificate made a moment ago.
BACKDATE = dt.timedelta(hours=1)

_DNS_LABEL = re.compile(r"^(?!-)[A-Za-z0-9-]{1,63}(?<!-)$")


def _host_name(host: str) -> x509.GeneralName:
    try:
        return x509.IPAddress(ipaddress.ip_address(host))
    except ValueError:
        pass
    labels = host.split(".")
    if len(host) > 253 or not all(_DNS_LABEL.match(label) for label in labels):
        raise ConfigError("--host", host, "must be a DNS name or an IP address")
    return x509.DNSName(host)


@dataclass(frozen=True)
class CertSpec:
    """What :func:`issue` makes.

    Attributes:
        hosts: Extra DNS names or IP addresses every role certificate answers to (besides
            localhost and 127.0.0.1), e.g. the hosts of a multi-host run.
        valid_days: Validity of every certificate from its making, in days.
        roles: The role certificates to make (CN = role).
    """

    hosts: tuple[str, ...] = field(default_factory=tuple)
    valid_days: int = 365
    roles: tuple[str, ...] = ROLES

    def __post_init__(self) -> None:
        object.__setattr__(self, "hosts", tuple(dict.fromkeys(self.hosts)))
        for host in self.hosts:
            _host_name(host)
        if not (isinstance(self.valid_days, int) and 1 <= self.valid_days <= 3650):
            raise ConfigError("--days", self.valid_days, "must be a whole number in 1..3650")
        if not self.roles or len(set(self.roles)) != len(self.roles):
            raise ConfigError("roles", self.roles, "must be distinct and at least one")

    @property
    def names(self) -> tuple[str, ...]:
        """Every subject alternative name, loopback first."""
        return tuple(dict.fromkeys((*LOOPBACK_HOSTS, *self.hosts)))


def _key_pem(key: ec.EllipticCurvePrivateKey) -> bytes:
    return key.private_bytes(
        serialization.Encoding.PEM,
        serialization.PrivateFormat.PKCS8,
        serialization.NoEncryption(),
    )


def _cert_pem(cert: x509.Certificate) -> bytes:
    return cert.public_bytes(serialization.Encoding.PEM)


def _name(common_name: str) -> x509.Name:
    return x509.Name(
        [
            x509.NameAttribute(NameOID.ORGANIZATION_NAME, "teleop"),
            x509.NameAttribute(NameOID.COMMON_NAME, common_name),
        ]
    )


def _ca(now: dt.datetime, days: int) -> tuple[ec.EllipticCurvePrivateKey, x509.Certificate]:
    key = ec.generate_private_key(ec.SECP256R1())
    name = _name(CA_NAME)
    ski = x509.SubjectKeyIdentifier.from_public_key(key.public_key())
    cert = (
        x509.CertificateBuilder()
        .subject_name(name)
        .issuer_name(name)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - BACKDATE)
        .not_valid_after(now + dt.timedelta(days=days))
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(
            x509.KeyUsage(
                digital_signature=False,
                content_commitment=False,
                key_encipherment=False,
                data_encipherment=False,
                key_agreement=False,
                key_cert_sign=True,
                crl_sign=True,
                encipher_only=False,
                decipher_only=False,
            ),
            critical=True,
        )
        .add_extension(ski, critical=False)
        .sign(key, hashes.SHA256())
    )
    return key, cert


def _role_cert(
    role: str,
    names: Sequence[str],
    ca_key: ec.EllipticCurvePrivateKey,
    ca_cert: x509.Certificate,
    now: dt.datetime,
    days: int,
) -> tuple[ec.EllipticCurvePrivateKey, x509.Certificate]:
    key = ec.generate_private_key(ec.SECP256R1())
    ca_ski = ca_cert.extensions.get_extension_for_class(x509.SubjectKeyIdentifier).value
    cert = (
        x509.CertificateBuilder()
        .subject_name(_name(role))
        .issuer_name(ca_cert.subject)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - BACKDATE)
        .not_valid_after(now + dt.timedelta(days=days))
        .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
        .add_extension(
            x509.KeyUsage(
                digital_signature=True,
                content_commitment=False,
                key_encipherment=False,
                data_encipherment=False,
                key_agreement=True,
                key_cert_sign=False,
                crl_sign=False,
                encipher_only=False,
                decipher_only=False,
            ),
            critical=True,
        )
        .add_extension(
            x509.ExtendedKeyUsage(
                [ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]
            ),
            critical=False,
        )
        .add_extension(x509.SubjectAlternativeName([_host_name(n) for n in names]), critical=False)
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
        .add_extension(
            x509.AuthorityKeyIdentifier.from_issuer_subject_key_identifier(ca_ski), critical=False
        )
        .sign(ca_key, hashes.SHA256())
    )
    return key, cert


def issue(spec: CertSpec, now: dt.datetime) -> dict[str, bytes]:
    """The files of a certificate folder: file name -> PEM bytes.

    ``ca.pem`` (the CA's certificate) and for every role ``<role>.pem`` (its certificate,
    signed by the CA) and ``<role>.key`` (its PKCS#8 key). The CA's key is not kept: nobody can
    issue another certificate this CA signs (make a new folder instead, ``--force``).

    Args:
        spec: Which roles and names.
        now: The time validity starts from (timezone-aware).
    """
    if now.tzinfo is None:
        raise ValueError("now must be timezone-aware")
    ca_key, ca_cert = _ca(now, spec.valid_days)
    files = {CA_FILE: _cert_pem(ca_cert)}
    for role in spec.roles:
        key, cert = _role_cert(role, spec.names, ca_key, ca_cert, now, spec.valid_days)
        files[cert_file(role)] = _cert_pem(cert)
        files[key_file(role)] = _key_pem(key)
    return files


def is_secret(name: str) -> bool:
    """Whether the file ``name`` of a folder holds a private key (written 0600)."""
    return name.endswith(".key")


def write_folder(directory: Path, files: dict[str, bytes], force: bool = False) -> list[Path]:
    """Write ``files`` into ``directory`` (made if missing); keys are 0600, certificates 0644.

    Raises:
        TeleopError: a file exists and ``force`` is False (nothing is written then).
    """
    directory = Path(directory)
    if directory.exists() and not directory.is_dir():
        raise TeleopError(f"{directory} exists and is not a folder")
    existing = [name for name in files if (directory / name).exists()]
    if existing and not force:
        raise TeleopError(
            f"{directory} already holds {', '.join(sorted(existing))}; "
            "give --force to replace them (every certificate signed by the old CA stops working)"
        )
    directory.mkdir(parents=True, exist_ok=True)
    written = []
    for name, data in files.items():
        path = directory / name
        mode = 0o600 if is_secret(name) else 0o644
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, mode)
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.chmod(path, mode)  # also when the file was there before, with other bits
        written.append(path)
    return written


def check_identity(directory: Path, role: str, now: dt.datetime) -> Identity:
    """``role``'s files in ``directory``, checked: present, readable, CN = role, valid at ``now``,
    signed by the folder's CA.

    Raises:
        ConfigError: naming ``--secure`` and what is wrong, in one line.
    """
    ident = identity_files(directory, role)
    hint = f"(make them with: teleop certs init {directory})"
    if not Path(directory).is_dir():
        raise ConfigError("--secure", str(directory), f"no such folder {hint}")
    for path in (ident.ca, ident.cert, ident.key):
        if not path.is_file():
            raise ConfigError("--secure", str(directory), f"has no {path.name} {hint}")
    try:
        ca = x509.load_pem_x509_certificate(ident.ca.read_bytes())
        cert = x509.load_pem_x509_certificate(ident.cert.read_bytes())
        key = serialization.load_pem_private_key(ident.key.read_bytes(), password=None)
    except (OSError, ValueError, TypeError) as exc:
        raise ConfigError(
            "--secure", str(directory), f"unreadable certificate or key: {exc}"
        ) from None
    names = common_names(cert)
    if names != [role]:
        raise ConfigError(
            "--secure", str(directory), f"{ident.cert.name} has CN {names}, not {role!r}"
        )
    if not (cert.not_valid_before_utc <= now <= cert.not_valid_after_utc):
        raise ConfigError(
            "--secure",
            str(directory),
            f"{ident.cert.name} is valid only from {cert.not_valid_before_utc:%Y-%m-%d %H:%M} to "
            f"{cert.not_valid_after_utc:%Y-%m-%d %H:%M} UTC",
        )
    try:
        cert.verify_directly_issued_by(ca)
    except (ValueError, TypeError, InvalidSignature) as exc:
        raise ConfigError(
            "--secure", str(directory), f"{ident.cert.name} is not signed by {CA_FILE} ({exc})"
        ) from None
    if key.public_key().public_bytes(
        serialization.Encoding.DER, serialization.PublicFormat.SubjectPublicKeyInfo
    ) != cert.public_key().public_bytes(
        serialization.Encoding.DER, serialization.PublicFormat.SubjectPublicKeyInfo
    ):
        raise ConfigError(
            "--secure", str(directory), f"{ident.key.name} is not {ident.cert.name}'s key"
        )
    return ident


def common_names(cert: x509.Certificate) -> list[str]:
    """The subject's common names (one for every certificate :func:`issue` makes)."""
    return [str(a.value) for a in cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)]
