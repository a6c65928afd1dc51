"""A throwaway certificate authority for loopback tests and demos of Zenoh's mutual TLS.

Generates, at run time, a CA and end-entity certificates signed by it (EC P-256, valid for a
day), written as PEM files the way an operator's PKI would hand them over: ``ca.pem``, and per
name ``<name>.pem`` + ``<name>.key`` (the key readable by its owner only). Each certificate's
subject common name is the name Zenoh's access control matches (``cert_common_names``); every
certificate carries ``localhost`` and ``127.0.0.1`` as subject alternative names, so a router's
certificate passes the connecting side's name check on loopback. Both TLS roles (server and
client authentication) are allowed, so one certificate serves a router that listens and a
client that connects.

Never for a real vehicle: the CA's key sits in a temporary directory next to everything else.
Real deployments issue certificates from their own CA (README, "Threat model").
"""

from __future__ import annotations

import datetime as dt
import ipaddress
import os
from dataclasses import dataclass
from pathlib import Path

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

__all__ = ["CertPair", "TestCA"]

_VALIDITY = dt.timedelta(days=1)


@dataclass(frozen=True, slots=True)
class CertPair:
    """An end-entity certificate and its private key, as PEM files.

    Attributes:
        name: The subject common name.
        cert: Path of the certificate (PEM).
        key: Path of the private key (PKCS#8 PEM, mode 0600).
    """

    name: str
    cert: Path
    key: Path


def _key_usage(*, ca: bool) -> x509.KeyUsage:
    """A CA signs certificates; an end entity signs its TLS handshakes (ECDSA)."""
    return x509.KeyUsage(
        digital_signature=not ca,
        content_commitment=False,
        key_encipherment=False,
        data_encipherment=False,
        key_agreement=False,
        key_cert_sign=ca,
        crl_sign=ca,
        encipher_only=False,
        decipher_only=False,
    )


def _write(path: Path, data: bytes, mode: int) -> None:
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, mode)
    with os.fdopen(fd, "wb") as f:
        f.write(data)


class TestCA:
    """A CA whose certificate and key live in ``directory`` (created if missing).

    Args:
        directory: Where ``ca.pem`` and every issued pair are written.
        name: The CA's common name (two CAs with different keys but one name are still
            different CAs: verification checks the signature, not the name).
    """

    __test__ = False  # not a pytest test class, despite the name

    def __init__(self, directory: Path, name: str = "blf-test-ca") -> None:
        self.directory = directory
        directory.mkdir(parents=True, exist_ok=True)
        self._key = ec.generate_private_key(ec.SECP256R1())
        self._name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, name)])
        now = dt.datetime.now(dt.UTC)
        public = self._key.public_key()
        cert = (
            x509.CertificateBuilder()
            .subject_name(self._name)
            .issuer_name(self._name)
            .public_key(public)
            .serial_number(x509.random_serial_number())
            .not_valid_before(now - dt.timedelta(minutes=5))
            .not_valid_after(now + _VALIDITY)
            .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
            .add_extension(_key_usage(ca=True), critical=True)
            .add_extension(x509.SubjectKeyIdentifier.from_public_key(public), critical=False)
            .sign(self._key, hashes.SHA256())
        )
        self._cert = cert
        self.cert = directory / "ca.pem"
        """The CA certificate (what every side lists as ``root_ca_certificate``)."""
        _write(self.cert, cert.public_bytes(serialization.Encoding.PEM), 0o644)

    def issue(self, name: str) -> CertPair:
        """Issue a certificate with common name ``name``; write ``<name>.pem`` and ``.key``."""
        key = ec.generate_private_key(ec.SECP256R1())
        now = dt.datetime.now(dt.UTC)
        ca_public = self._key.public_key()
        cert = (
            x509.CertificateBuilder()
            .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, name)]))
            .issuer_name(self._name)
            .public_key(key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(now - dt.timedelta(minutes=5))
            .not_valid_after(now + _VALIDITY)
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(_key_usage(ca=False), critical=True)
            .add_extension(
                x509.ExtendedKeyUsage(
                    [ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]
                ),
                critical=False,
            )
            .add_extension(
                x509.SubjectAlternativeName(
                    [x509.DNSName("localhost"), x509.IPAddress(ipaddress.ip_address("127.0.0.1"))]
                ),
                critical=False,
            )
            .add_extension(
                x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_public), critical=False
            )
            .sign(self._key, hashes.SHA256())
        )
        pair = CertPair(name, self.directory / f"{name}.pem", self.directory / f"{name}.key")
        _write(pair.cert, cert.public_bytes(serialization.Encoding.PEM), 0o644)
        key_pem = key.private_bytes(
            serialization.Encoding.PEM,
            serialization.PrivateFormat.PKCS8,
            serialization.NoEncryption(),
        )
        _write(pair.key, key_pem, 0o600)
        return pair
