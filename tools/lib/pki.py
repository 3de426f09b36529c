"""A test certificate authority and one certificate per identity for the secure mode, made with the
`openssl` command line tool (Python's ssl module cannot issue certificates); used by `mason certs`
and by `mason up --secure` where certificates are missing. What rustls and Zenoh insist on in them:
README, Secure mode.
"""

from __future__ import annotations

import ipaddress
import secrets
import shutil
import subprocess
import tempfile
from pathlib import Path

from shared.config import ROOT
from shared.security import IDENTITIES

DEFAULT_DIR = ROOT / "certs"
DEFAULT_ROUTER_HOSTS = ("localhost", "127.0.0.1")
CA_NAME = "mason test CA"


def san(names: list[str]) -> str:
    """subjectAltName value: IP entries for addresses, DNS entries for the rest."""
    out = []
    for n in names:
        try:
            ipaddress.ip_address(n)
            out.append(f"IP:{n}")
        except ValueError:
            out.append(f"DNS:{n}")
    return ",".join(out)


def leaf_extensions(identity: str, router_hosts: list[str]) -> str:
    """The openssl extension section of an identity's certificate."""
    names = [identity] + (list(router_hosts) if identity == "router" else [])
    return ("[leaf]\n"
            "basicConstraints = critical, CA:FALSE\n"
            "keyUsage = critical, digitalSignature\n"
            "extendedKeyUsage = serverAuth, clientAuth\n"
            f"subjectAltName = {san(names)}\n"
            "subjectKeyIdentifier = hash\n"
            "authorityKeyIdentifier = keyid, issuer\n")


def _openssl(*args: str) -> None:
    out = subprocess.run(["openssl", *args], capture_output=True, text=True)
    if out.returncode != 0:
        raise RuntimeError(f"openssl {' '.join(args[:2])} failed ({out.returncode}): {out.stderr.strip()}")


def _key(path: Path) -> None:
    _openssl("genpkey", "-algorithm", "EC", "-pkeyopt", "ec_paramgen_curve:P-256", "-out", str(path))
    path.chmod(0o600)


def generate(directory: Path, identities: tuple[str, ...] = IDENTITIES,
             router_hosts: tuple[str, ...] | list[str] = DEFAULT_ROUTER_HOSTS, days: int = 365,
             force: bool = False) -> list[Path]:
    """Issue a CA (unless the directory has one, or `force`) and a certificate and key per identity.
    Returns the files written."""
    if shutil.which("openssl") is None:
        raise RuntimeError("the openssl command is not installed (apt-get install openssl)")
    directory.mkdir(parents=True, exist_ok=True)
    ca_pem, ca_key = directory / "ca.pem", directory / "ca.key"
    written: list[Path] = []
    if force or not (ca_pem.is_file() and ca_key.is_file()):
        _key(ca_key)
        _openssl("req", "-x509", "-new", "-key", str(ca_key), "-sha256", "-days", str(days), "-subj", f"/CN={CA_NAME}",
                 "-addext", "basicConstraints=critical,CA:TRUE", "-addext", "keyUsage=critical,keyCertSign,cRLSign",
                 "-addext", "subjectKeyIdentifier=hash", "-out", str(ca_pem))
        written += [ca_pem, ca_key]
    with tempfile.TemporaryDirectory() as tmp:
        for identity in identities:
            pem, key = directory / f"{identity}.pem", directory / f"{identity}.key"
            csr, ext = Path(tmp) / f"{identity}.csr", Path(tmp) / f"{identity}.cnf"
            ext.write_text(leaf_extensions(identity, list(router_hosts)))
            _key(key)
            _openssl("req", "-new", "-key", str(key), "-subj", f"/CN={identity}", "-out", str(csr))
            _openssl("x509", "-req", "-in", str(csr), "-CA", str(ca_pem), "-CAkey", str(ca_key), "-sha256",
                     "-days", str(days), "-set_serial", str(secrets.randbits(63)), "-extfile", str(ext),
                     "-extensions", "leaf", "-out", str(pem))
            written += [pem, key]
    return written
