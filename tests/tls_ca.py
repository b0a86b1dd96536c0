"""A throw-away certificate authority for the TLS tests, made with the openssl command.

Nothing here is checked in: every test run makes its own CA, router and client
certificates in a temporary directory (docs/security.md shows the same commands).
"""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path


def _openssl(*args: str, cwd: Path) -> None:
    subprocess.run(["openssl", *args], cwd=cwd, check=True, capture_output=True, timeout=60)


def have_openssl() -> bool:
    return shutil.which("openssl") is not None


def make_ca(directory: Path, name: str = "test-ca") -> tuple[Path, Path]:
    directory.mkdir(parents=True, exist_ok=True)
    key, cert = directory / f"{name}.key", directory / f"{name}.pem"
    _openssl("req", "-x509", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1",
             "-nodes", "-keyout", key.name, "-out", cert.name, "-days", "2",
             "-subj", f"/CN={name}", "-addext", "basicConstraints=critical,CA:TRUE",
             "-addext", "keyUsage=critical,keyCertSign", cwd=directory)
    return cert, key


def issue(directory: Path, ca: tuple[Path, Path], name: str,
          san: str = "IP:127.0.0.1,DNS:localhost") -> tuple[Path, Path]:
    """A certificate for ``name`` signed by ``ca`` (both server and client use)."""
    key, csr, cert = (directory / f"{name}.key", directory / f"{name}.csr",
                      directory / f"{name}.pem")
    _openssl("req", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes",
             "-keyout", key.name, "-out", csr.name, "-subj", f"/CN={name}", cwd=directory)
    ext = directory / f"{name}.ext"
    ext.write_text(f"subjectAltName={san}\nbasicConstraints=CA:FALSE\n"
                   "keyUsage=digitalSignature\nextendedKeyUsage=serverAuth,clientAuth\n")
    _openssl("x509", "-req", "-in", csr.name, "-CA", str(ca[0]), "-CAkey", str(ca[1]),
             "-CAcreateserial", "-out", cert.name, "-days", "2", "-extfile", ext.name,
             cwd=directory)
    return cert, key


def tls_table(directory: Path) -> dict[str, str]:
    """A [bus.tls] table with a fresh CA, router and client certificates."""
    ca = make_ca(directory)
    router = issue(directory, ca, "router")
    client = issue(directory, ca, "client")
    return {"ca": str(ca[0]), "router_certificate": str(router[0]), "router_key": str(router[1]),
            "client_certificate": str(client[0]), "client_key": str(client[1])}
