"""The operator's link is encrypted: the certificate the web front serves HTTPS and ``wss://`` with.

* ``--tls-cert FILE --tls-key FILE`` (``PLIANT_TLS_CERT``/``PLIANT_TLS_KEY``): a certificate of your
  own (e.g. from your lab's CA); checked at start (a bad path or a key that does not match the
  certificate is a one-line error naming the file).
* Listening beyond loopback without one: a self-signed certificate for this machine's names and
  addresses is created on first start in ``--tls-dir`` (``PLIANT_TLS_DIR``, default
  ``~/.local/state/pliant/tls``) and kept there, so its fingerprint stays the same across restarts;
  the SHA-256 fingerprint is printed beside the URL for the operator to compare with what the
  browser shows before accepting it.
* Loopback stays plain HTTP (``make serve`` on a laptop); beyond loopback, plain HTTP needs
  ``--insecure-http`` and says so at every start.
"""

from __future__ import annotations

import base64
import datetime
import hashlib
import ipaddress
import os
import socket
import ssl
from dataclasses import dataclass
from pathlib import Path

LOOPBACK = ("127.0.0.1", "localhost", "::1")


class TlsError(ValueError):
    """A certificate or key that cannot be used; the message names the file."""


@dataclass(frozen=True)
class TlsFiles:
    cert: Path
    key: Path
    fingerprint: str  # SHA-256 of the certificate (DER), colon-separated upper-case hex
    spki_sha256_b64: (
        str  # base64 SHA-256 of the public key (for chromium's --ignore-certificate-errors-spki-list)
    )
    generated: bool


def is_loopback(host: str) -> bool:
    if host in LOOPBACK:
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def fingerprint_of(cert_pem: bytes) -> tuple[str, str]:
    from cryptography import x509
    from cryptography.hazmat.primitives import serialization

    cert = x509.load_pem_x509_certificate(cert_pem)
    der = cert.public_bytes(serialization.Encoding.DER)
    fp = hashlib.sha256(der).hexdigest().upper()
    spki = cert.public_key().public_bytes(
        serialization.Encoding.DER, serialization.PublicFormat.SubjectPublicKeyInfo
    )
    return ":".join(fp[i : i + 2] for i in range(0, len(fp), 2)), base64.b64encode(
        hashlib.sha256(spki).digest()
    ).decode()


def check(cert: str | Path, key: str | Path) -> TlsFiles:
    """The user's certificate and key: readable, PEM, and matching each other."""
    cert, key = Path(cert).expanduser(), Path(key).expanduser()
    for what, p in (("certificate", cert), ("key", key)):
        if not p.is_file():
            raise TlsError(f"TLS {what} {p}: no such file")
        if not os.access(p, os.R_OK):
            raise TlsError(f"TLS {what} {p}: not readable")
    ctx = ssl.create_default_context(ssl.Purpose.CLIENT_AUTH)
    try:
        ctx.load_cert_chain(str(cert), str(key))
    except ssl.SSLError as exc:
        raise TlsError(
            f"TLS certificate {cert} / key {key}: cannot be used together ({exc.reason or exc})"
        ) from None
    try:
        fp, spki = fingerprint_of(cert.read_bytes())
    except ValueError as exc:
        raise TlsError(f"TLS certificate {cert}: not a PEM certificate ({exc})") from None
    return TlsFiles(cert, key, fp, spki, generated=False)


def local_names_and_addresses(bind_host: str) -> tuple[list[str], list[str]]:
    """DNS names and IP addresses this machine answers to (for the certificate's SANs)."""
    names = {"localhost", socket.gethostname()}
    fq = socket.getfqdn()
    if fq and fq != "localhost":
        names.add(fq)
    names.add(f"{socket.gethostname()}.local")
    addrs = {"127.0.0.1", "::1"}
    if bind_host not in ("0.0.0.0", "::", ""):
        try:
            addrs.add(str(ipaddress.ip_address(bind_host)))
        except ValueError:
            names.add(bind_host)
    try:  # IPv4 addresses of every interface (Linux)
        lines = Path("/proc/net/fib_trie").read_text().splitlines()
        for i, line in enumerate(lines):
            if "/32 host LOCAL" in line and i > 0:
                ip = lines[i - 1].strip().split()[-1]
                addrs.add(ip)
    except OSError:
        pass
    try:  # IPv6 (Linux)
        for line in Path("/proc/net/if_inet6").read_text().splitlines():
            h = line.split()[0]
            ip6 = ipaddress.ip_address(bytes.fromhex(h))
            if not ip6.is_link_local:
                addrs.add(str(ip6))
    except OSError:
        pass
    try:
        for info in socket.getaddrinfo(socket.gethostname(), None):
            addrs.add(str(info[4][0]))
    except OSError:
        pass
    return sorted(n for n in names if n), sorted(addrs)


def self_signed(directory: str | Path, bind_host: str) -> TlsFiles:
    """The certificate in ``directory`` (created on first use, then kept)."""
    d = Path(directory).expanduser()
    cert_p, key_p = d / "pliant.crt", d / "pliant.key"
    if cert_p.is_file() and key_p.is_file():
        files = check(cert_p, key_p)
        return files
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    names, addrs = local_names_and_addresses(bind_host)
    key = ec.generate_private_key(ec.SECP256R1())
    subject = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, f"pliant on {socket.gethostname()}"[:64])])
    now = datetime.datetime.now(datetime.UTC)
    san = [x509.DNSName(n) for n in names] + [x509.IPAddress(ipaddress.ip_address(a)) for a in addrs]
    cert = (
        x509.CertificateBuilder()
        .subject_name(subject)
        .issuer_name(subject)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - datetime.timedelta(minutes=5))
        .not_valid_after(now + datetime.timedelta(days=825))
        .add_extension(x509.SubjectAlternativeName(san), critical=False)
        .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
        .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH]), critical=False)
        .sign(key, hashes.SHA256())
    )
    d.mkdir(parents=True, exist_ok=True)
    os.chmod(d, 0o700)
    pem_key = key.private_bytes(
        serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.NoEncryption()
    )
    fd = os.open(key_p, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(pem_key)
    cert_p.write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    files = check(cert_p, key_p)
    return TlsFiles(files.cert, files.key, files.fingerprint, files.spki_sha256_b64, generated=True)
