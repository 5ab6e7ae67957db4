"""A swarm's credentials: a per-swarm CA, per-process certificates, the router's ACL.

Layout of a credentials directory (every private file mode 0600, written
atomically; made by ``make_credentials``, i.e. ``swarm credentials make`` or
each ``swarm launch``):

- ``ca.pem`` the swarm's CA certificate (public; every process trusts only it),
  ``ca.key`` its key (keep it to add members later; a process never needs it);
- ``{name}.pem`` / ``{name}.key`` one certificate and key per process, the
  certificate's common name being its ACL subject (``swarm.net.acl``): ``router``
  (and ``router-2`` ... for a mesh of several routers), ``agent-{i}``,
  ``plume-server``, ``launcher``, ``viewer``;
- ``acl.json5`` the routers' ``access_control`` section, generated from the
  scenario's graph (``swarm.net.acl.access_control``), the same for every router.

Certificates are ECDSA P-256, valid ``days`` days. A router's carries the host
names and addresses clients and the other routers connect to (``router_hosts``,
plus its own name: compose's ``router-2`` service), which they check (TLS name
verification stays on).
"""

from __future__ import annotations

import datetime as dt
import ipaddress
import json
import os
import stat
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from swarm.core.errors import ConfigError
from swarm.net.acl import LAUNCHER, PLUME_SERVER, VIEWER, agent_name, router_names

CA_CERT, CA_KEY, ACL_FILE = "ca.pem", "ca.key", "acl.json5"
DEFAULT_ROUTER_HOSTS = ("localhost", "127.0.0.1", "router")
"""Names a router certificate answers to by default: this host, and compose's service."""


def write_private(path: Path, data: bytes) -> None:
    """Write data to path with mode 0600 from the first byte (temp file, then rename)."""
    tmp = path.with_name(path.name + ".tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    try:
        os.write(fd, data)
    finally:
        os.close(fd)
    os.replace(tmp, path)


def _name(common_name: str) -> x509.Name:
    return x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, common_name)])


def _san(hosts: Iterable[str]) -> x509.SubjectAlternativeName:
    entries: list[x509.GeneralName] = []
    for h in hosts:
        try:
            entries.append(x509.IPAddress(ipaddress.ip_address(h)))
        except ValueError:
            entries.append(x509.DNSName(h))
    return x509.SubjectAlternativeName(entries)


def _pem_key(key: ec.EllipticCurvePrivateKey) -> bytes:
    return key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                             serialization.NoEncryption())


@dataclass(frozen=True)
class Authority:
    """A CA: its key and certificate."""

    key: ec.EllipticCurvePrivateKey
    cert: x509.Certificate

    @classmethod
    def new(cls, common_name: str, days: int) -> Authority:
        key = ec.generate_private_key(ec.SECP256R1())
        now = dt.datetime.now(dt.UTC)
        cert = (
            x509.CertificateBuilder().subject_name(_name(common_name))
            .issuer_name(_name(common_name)).public_key(key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(now - dt.timedelta(minutes=5))
            .not_valid_after(now + dt.timedelta(days=days))
            .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
            .add_extension(x509.KeyUsage(False, False, False, False, False, True, True, False,
                                         False), critical=True)
            .sign(key, hashes.SHA256())
        )
        return cls(key, cert)

    @classmethod
    def load(cls, directory: Path) -> Authority:
        try:
            key = serialization.load_pem_private_key((directory / CA_KEY).read_bytes(), None)
            cert = x509.load_pem_x509_certificate((directory / CA_CERT).read_bytes())
        except (OSError, ValueError) as err:
            raise ConfigError(f"credentials: cannot load the CA in {directory}: {err}") from None
        if not isinstance(key, ec.EllipticCurvePrivateKey):
            raise ConfigError(f"credentials: {directory / CA_KEY} is not an EC key")
        return cls(key, cert)

    def issue(self, common_name: str, days: int, hosts: Sequence[str] = ()) -> tuple[bytes, bytes]:
        """(certificate PEM, key PEM) for common_name, usable as TLS client and server;
        hosts: the DNS names / IP addresses it answers to (default: its common name)."""
        key = ec.generate_private_key(ec.SECP256R1())
        now = dt.datetime.now(dt.UTC)
        cert = (
            x509.CertificateBuilder().subject_name(_name(common_name))
            .issuer_name(self.cert.subject).public_key(key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(now - dt.timedelta(minutes=5))
            .not_valid_after(now + dt.timedelta(days=days))
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(_san(hosts or [common_name]), critical=False)
            .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH,
                                                  ExtendedKeyUsageOID.CLIENT_AUTH]),
                           critical=False)
            .sign(self.key, hashes.SHA256())
        )
        return cert.public_bytes(serialization.Encoding.PEM), _pem_key(key)


def member_names(agent_ids: Iterable[int], routers: int = 1) -> list[str]:
    """Every process name a swarm of agent_ids needs credentials for (routers first)."""
    return [*router_names(routers), LAUNCHER, PLUME_SERVER, VIEWER,
            *(agent_name(i) for i in agent_ids)]


def router_hosts_of(name: str, router_hosts: Sequence[str]) -> list[str]:
    """The names and addresses router name's certificate answers to: router_hosts and
    name itself (the host name of a router service called so), each once."""
    return list(dict.fromkeys([*router_hosts, name]))


def issue_member(directory: Path, name: str, days: int = 30,
                 hosts: Sequence[str] = ()) -> None:
    """Issue {name}.pem / {name}.key in directory from its CA (e.g. a member that joins)."""
    ca = Authority.load(directory)
    cert, key = ca.issue(name, days, hosts)
    (directory / f"{name}.pem").write_bytes(cert)
    write_private(directory / f"{name}.key", key)


def make_credentials(
    directory: Path,
    agent_ids: Sequence[int],
    access_control: dict,
    *,
    router_hosts: Sequence[str] = DEFAULT_ROUTER_HOSTS,
    days: int = 30,
    routers: int = 1,
) -> Path:
    """Write a fresh CA, every member's certificate and key, and acl.json5 into directory.

    agent_ids: the agents' ids; access_control: ``swarm.net.acl.access_control(...)``
    (for a mesh, made with the same routers); routers: how many router certificates
    (``router``, ``router-2`` ...). Returns directory. Raises ConfigError if it cannot
    be written.
    """
    routing = router_names(routers)
    try:
        directory.mkdir(parents=True, exist_ok=True)
        os.chmod(directory, 0o700)
        ca = Authority.new("odor-swarm CA", days)
        (directory / CA_CERT).write_bytes(ca.cert.public_bytes(serialization.Encoding.PEM))
        write_private(directory / CA_KEY, _pem_key(ca.key))
        for name in member_names(agent_ids, routers):
            hosts = router_hosts_of(name, router_hosts) if name in routing else ()
            cert, key = ca.issue(name, days, hosts)
            (directory / f"{name}.pem").write_bytes(cert)
            write_private(directory / f"{name}.key", key)
        write_private(directory / ACL_FILE, json.dumps(access_control, indent=1).encode())
    except OSError as err:
        raise ConfigError(f"credentials: cannot write {directory}: {err}") from None
    return directory


def credential_files(directory: Path, name: str) -> tuple[Path, Path, Path]:
    """(CA certificate, {name}.pem, {name}.key) in directory; ConfigError naming what is
    missing, or a key that others can read."""
    ca, cert, key = directory / CA_CERT, directory / f"{name}.pem", directory / f"{name}.key"
    for path in (ca, cert, key):
        if not path.is_file():
            raise ConfigError(f"credentials: {path} not found (make them with "
                              "`swarm credentials make`)")
    if key.stat().st_mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise ConfigError(f"credentials: {key} is readable by others; chmod 600 it")
    return ca, cert, key


def load_access_control(directory: Path) -> dict:
    """The router's access_control section from directory/acl.json5."""
    path = directory / ACL_FILE
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError) as err:
        raise ConfigError(f"credentials: cannot read {path}: {err}") from None


__all__ = [
    "ACL_FILE",
    "CA_CERT",
    "CA_KEY",
    "DEFAULT_ROUTER_HOSTS",
    "Authority",
    "credential_files",
    "issue_member",
    "load_access_control",
    "make_credentials",
    "member_names",
    "router_hosts_of",
    "write_private",
]
