"""A throw-away PKI for the security tests, generated with the openssl CLI at test time (never
committed), and the TLS client configs the tests build from it (the `pki` fixture: conftest.py)."""

from __future__ import annotations

import subprocess
from pathlib import Path

from common.security import TlsConfig
from common.session import SessionConfig

NAMES = ("router", "cloud0", "robot1", "robot2")


def _openssl(*args: str) -> None:
    subprocess.run(["openssl", *args], check=True, capture_output=True, timeout=30)


def _make_ca(directory: Path, name: str) -> None:
    _openssl("req", "-x509", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:P-256", "-nodes", "-days", "1",
             "-keyout", str(directory / f"{name}.key"), "-out", str(directory / f"{name}.pem"), "-subj", f"/CN={name}")


def _make_cert(directory: Path, ca: str, name: str) -> None:
    ext = directory / f"{name}.ext"
    ext.write_text("subjectAltName=DNS:localhost,IP:127.0.0.1\nextendedKeyUsage=serverAuth,clientAuth\n"
                   "basicConstraints=CA:FALSE\n")
    _openssl("req", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:P-256", "-nodes",
             "-keyout", str(directory / f"{name}.key"), "-out", str(directory / f"{name}.csr"), "-subj", f"/CN={name}")
    _openssl("x509", "-req", "-in", str(directory / f"{name}.csr"), "-CA", str(directory / f"{ca}.pem"),
             "-CAkey", str(directory / f"{ca}.key"), "-CAcreateserial", "-days", "1",
             "-out", str(directory / f"{name}.pem"), "-extfile", str(ext))


def tls(pki: Path, name: str, *, mutual: bool = True) -> TlsConfig:
    """The TLS identity of `name` (its certificate and key from the test CA)."""
    return TlsConfig(ca_path=str(pki / "ca.pem"), cert_path=str(pki / f"{name}.pem"), key_path=str(pki / f"{name}.key"),
                     mutual=mutual)


def client(pki: Path, endpoint: str, tls_config: TlsConfig) -> SessionConfig:
    """A zenoh client of the router at `endpoint` with that TLS identity."""
    return SessionConfig(mode="client", connect=(endpoint,), extra=tls_config.extra())


def make_pki(directory: Path) -> None:
    """A CA, certificates for the router, a cloud server and two robots (CN = name, SAN = localhost
    and 127.0.0.1), and an impostor robot1 signed by a CA nobody trusts."""
    _make_ca(directory, "ca")
    for name in NAMES:
        _make_cert(directory, "ca", name)
    _make_ca(directory, "rogue-ca")
    _make_cert(directory, "rogue-ca", "impostor")
