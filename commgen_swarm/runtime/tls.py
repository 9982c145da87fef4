"""A per-run certificate authority and the certificates of a run that spans hosts.

``launch --listen tls/ADDR:PORT`` makes, in ``<run folder>/credentials/tls/`` (0700, keys 0600):

    ca.pem                 the run's CA (self-signed, EC P-256, valid for CERT_DAYS days); its
                           private key is never written: nothing can be signed for this run later
    router.pem router.key  the certificate the launcher's routers present: its subject
                           alternative names are the listen address (IP or DNS name), so a joiner
                           checks it is talking to that address (Zenoh's verify_name_on_connect)
    host<k>.pem host<k>.key  remote host k's client certificate (mutual TLS: the routers refuse a
                           TLS client whose certificate this CA did not sign), common name
                           ``host<k>``

Only the CA certificate and host k's own key and certificate go into host k's join file
(:mod:`world.join`).
"""

from __future__ import annotations

import datetime
import ipaddress
import os
from dataclasses import dataclass
from pathlib import Path

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

CERT_DAYS = 7  # a run's certificates expire after this many days
TLS_DIR = "tls"


@dataclass(frozen=True)
class Issued:
    """One certificate and its private key, PEM-encoded."""

    cert_pem: bytes
    key_pem: bytes


def _key() -> ec.EllipticCurvePrivateKey:
    return ec.generate_private_key(ec.SECP256R1())


def _key_pem(key) -> bytes:
    return key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                             serialization.NoEncryption())


def _name(common_name: str) -> x509.Name:
    return x509.Name([x509.NameAttribute(NameOID.ORGANIZATION_NAME, "commgen-swarm run"),
                      x509.NameAttribute(NameOID.COMMON_NAME, common_name)])


def _validity(builder: x509.CertificateBuilder, days: int) -> x509.CertificateBuilder:
    now = datetime.datetime.now(datetime.timezone.utc)
    return builder.not_valid_before(now - datetime.timedelta(minutes=5)).not_valid_after(
        now + datetime.timedelta(days=days))


def alt_name(host: str) -> x509.GeneralName:
    """The subject alternative name of a listen address: an IP address, or a DNS name."""
    try:
        return x509.IPAddress(ipaddress.ip_address(host))
    except ValueError:
        return x509.DNSName(host)


class RunCA:
    """A run's certificate authority (in memory): issues the routers' and the hosts' certificates."""

    def __init__(self, run_id: str, days: int = CERT_DAYS) -> None:
        self.days = days
        self._key = _key()
        name = _name(f"commgen-swarm CA {run_id}")
        builder = _validity(x509.CertificateBuilder(), days).subject_name(name).issuer_name(name)
        builder = (builder.public_key(self._key.public_key()).serial_number(x509.random_serial_number())
                   .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
                   .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=True, crl_sign=True,
                                                content_commitment=False, key_encipherment=False,
                                                data_encipherment=False, key_agreement=False,
                                                encipher_only=False, decipher_only=False), critical=True))
        self.cert = builder.sign(self._key, hashes.SHA256())
        self.cert_pem = self.cert.public_bytes(serialization.Encoding.PEM)

    def issue(self, common_name: str, hosts: list[str] = (), server: bool = False) -> Issued:
        """A certificate for ``common_name`` signed by this CA: a server certificate naming
        ``hosts`` (IP addresses or DNS names) or a client certificate (mutual TLS)."""
        key = _key()
        usage = [ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH] if server \
            else [ExtendedKeyUsageOID.CLIENT_AUTH]
        builder = (_validity(x509.CertificateBuilder(), self.days).subject_name(_name(common_name))
                   .issuer_name(self.cert.subject).public_key(key.public_key())
                   .serial_number(x509.random_serial_number())
                   .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
                   .add_extension(x509.ExtendedKeyUsage(usage), critical=False))
        names = [alt_name(h) for h in hosts] or [x509.DNSName(common_name)]
        builder = builder.add_extension(x509.SubjectAlternativeName(names), critical=False)
        cert = builder.sign(self._key, hashes.SHA256())
        return Issued(cert.public_bytes(serialization.Encoding.PEM), _key_pem(key))


def private_write(path: Path, data: bytes) -> None:
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(data)
    os.chmod(path, 0o600)


def write_issued(folder: Path, stem: str, issued: Issued) -> tuple[str, str]:
    """``<stem>.pem`` and ``<stem>.key`` in ``folder`` (0600); their paths (certificate, key)."""
    cert, key = folder / f"{stem}.pem", folder / f"{stem}.key"
    private_write(cert, issued.cert_pem)
    private_write(key, issued.key_pem)
    return str(cert), str(key)


@dataclass(frozen=True)
class TlsFiles:
    """Paths of one process's TLS material: the run's CA, and its own certificate and key."""

    ca: str
    cert: str
    key: str

    def as_dict(self) -> dict:
        return {"ca": self.ca, "cert": self.cert, "key": self.key}


def make_run_tls(credentials_dir: str | Path, run_id: str, listen_host: str,
                 remote_hosts: int) -> tuple[TlsFiles, list[Issued], bytes]:
    """The run's CA, the routers' certificate (written to ``credentials/tls/``) and one client
    certificate per remote host (written there too, and returned for the join files).
    Returns (the routers' files, the hosts' certificates, the CA certificate PEM)."""
    folder = Path(credentials_dir) / TLS_DIR
    folder.mkdir(parents=True, exist_ok=True)
    os.chmod(folder, 0o700)
    ca = RunCA(run_id)
    private_write(folder / "ca.pem", ca.cert_pem)
    router = ca.issue("router", hosts=[listen_host], server=True)
    cert, key = write_issued(folder, "router", router)
    hosts = [ca.issue(f"host{k}") for k in range(remote_hosts)]
    for k, issued in enumerate(hosts):
        write_issued(folder, f"host{k}", issued)
    return TlsFiles(str(folder / "ca.pem"), cert, key), hosts, ca.cert_pem
