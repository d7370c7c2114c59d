"""``co3mandr certs make``: a CA and a certificate per role, each issued by the CA, its
common name the role, for client and server authentication; keys private; nothing
overwritten."""

from __future__ import annotations

import stat
from pathlib import Path

from cryptography import x509
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from runtime.security import roles
from schemas.rig import Rig
from tests.support.commands import cli_here as cli
from tests.support.rigs import PAPER_RIG


def test_certs_make(tmp_path: Path, paper_rig: Rig) -> None:
    out = tmp_path / "tls"
    result = cli("certs", "make", "--rig", str(PAPER_RIG), "--out", str(out), "--host",
                 "10.0.0.5", "--host", "coordinator.lab")
    assert result.returncode == 0, result.stderr
    expected = roles(paper_rig)
    assert expected[:5] == ["coordinator", "sim", "operator", "observer", "router"]
    assert "module-left-up" in expected and len(expected) == 5 + len(paper_rig.modules)
    ca = x509.load_pem_x509_certificate((out / "ca.pem").read_bytes())
    assert ca.extensions.get_extension_for_class(x509.BasicConstraints).value.ca
    for role in expected:
        cert = x509.load_pem_x509_certificate((out / f"{role}.pem").read_bytes())
        cert.verify_directly_issued_by(ca)  # raises if the CA did not sign it
        assert cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value == role
        usage = cert.extensions.get_extension_for_class(x509.ExtendedKeyUsage).value
        assert ExtendedKeyUsageOID.CLIENT_AUTH in usage and ExtendedKeyUsageOID.SERVER_AUTH in usage
        names = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
        assert "coordinator.lab" in names.get_values_for_type(x509.DNSName)
        assert stat.S_IMODE((out / f"{role}.key").stat().st_mode) == 0o600
    again = cli("certs", "make", "--rig", str(PAPER_RIG), "--out", str(out))
    assert again.returncode != 0 and "already exists: not overwritten" in again.stderr
