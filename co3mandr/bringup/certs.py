"""``co3mandr certs make``: a certificate authority and one certificate per role of a rig, for
zenoh's TLS transport with mutual authentication (made with the cryptography library).

Roles (:mod:`runtime.security` says what each may do): ``coordinator``, ``sim``,
``operator``, ``observer``, ``router``, ``module-<id>`` per module and ``computer-<name>`` per
module computer of the rig file; each certificate's common name is its role (what access
control matches), valid for client
and server authentication, for ``localhost`` and 127.0.0.1 and any ``hosts`` given. Writes
``ca.pem`` and ``ca.key`` (to sign more later), and ``<role>.pem`` and ``<role>.key``; keys
are readable by their owner only. Nothing is overwritten: a folder that already holds a
certificate or key of these names is refused.
"""

from __future__ import annotations

import datetime
import ipaddress
import os
from collections.abc import Sequence
from pathlib import Path

from runtime.security import roles
from schemas.rig import Rig

DAYS = 825  # the longest validity that common TLS stacks accept for a leaf


def make_certs(rig: Rig, out: Path, hosts: Sequence[str] = (), days: int = DAYS) -> list[Path]:
    """Make the CA and every role's certificate and key in ``out``; the files written.
    FileExistsError naming the first file that is already there (nothing is written then)."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    names = ["ca", *roles(rig)]
    for name in names:
        for suffix in (".pem", ".key"):
            if (out / f"{name}{suffix}").exists():
                raise FileExistsError(f"{out / (name + suffix)} already exists: not overwritten")
    out.mkdir(parents=True, exist_ok=True)
    now = datetime.datetime.now(datetime.UTC)
    start, end = now - datetime.timedelta(minutes=5), now + datetime.timedelta(days=days)
    written: list[Path] = []

    def save(name: str, key: ec.EllipticCurvePrivateKey, cert: x509.Certificate) -> None:
        key_path, cert_path = out / f"{name}.key", out / f"{name}.pem"
        fd = os.open(key_path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        with os.fdopen(fd, "wb") as f:
            f.write(key.private_bytes(serialization.Encoding.PEM,
                                      serialization.PrivateFormat.PKCS8,
                                      serialization.NoEncryption()))
        cert_path.write_bytes(cert.public_bytes(serialization.Encoding.PEM))
        written.extend([cert_path, key_path])

    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca_name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, f"co3mandr {rig.name} CA")])
    ca = (x509.CertificateBuilder().subject_name(ca_name).issuer_name(ca_name)
          .public_key(ca_key.public_key()).serial_number(x509.random_serial_number())
          .not_valid_before(start).not_valid_after(end)
          .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
          .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=True,
                                       crl_sign=True, content_commitment=False,
                                       key_encipherment=False, data_encipherment=False,
                                       key_agreement=False, encipher_only=False,
                                       decipher_only=False), critical=True)
          .add_extension(x509.SubjectKeyIdentifier.from_public_key(ca_key.public_key()),
                         critical=False)
          .sign(ca_key, hashes.SHA256()))
    save("ca", ca_key, ca)
    sans: list[x509.GeneralName] = [x509.DNSName("localhost"),
                                    x509.IPAddress(ipaddress.ip_address("127.0.0.1"))]
    for host in hosts:
        try:
            sans.append(x509.IPAddress(ipaddress.ip_address(host)))
        except ValueError:
            sans.append(x509.DNSName(host))
    for role in names[1:]:
        key = ec.generate_private_key(ec.SECP256R1())
        cert = (x509.CertificateBuilder()
                .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, role)]))
                .issuer_name(ca_name).public_key(key.public_key())
                .serial_number(x509.random_serial_number())
                .not_valid_before(start).not_valid_after(end)
                .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
                .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH,
                                                      ExtendedKeyUsageOID.CLIENT_AUTH]),
                               critical=False)
                .add_extension(x509.SubjectAlternativeName(sans), critical=False)
                .add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(
                    ca_key.public_key()), critical=False)
                .sign(ca_key, hashes.SHA256()))
        save(role, key, cert)
    return written
