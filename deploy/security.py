"""Test credentials for a secured deployment: a private CA, one certificate per host, passwords.

``python -m deploy.security DIR`` writes, under ``DIR`` (the layout the shipped configurations
expect under ``/etc/groundling``)::

    certs/ca.pem                the test CA (trusted by every process)
    certs/robot.pem, .key       the robot's router (CN "robot")
    certs/workstation.pem, .key the workstation's router (CN "workstation")
    passwords.txt               "user:password" lines, one user per process (mode 0600)

The certificates name ``localhost`` and ``127.0.0.1`` (plus the addresses given with ``--san``),
so the TLS link can be tried on one machine. They are for tests and trials: a real deployment uses
certificates from its own CA. ``openssl`` does the cryptography; nothing here is hand-rolled.
"""

from __future__ import annotations

import argparse
import ipaddress
import os
import secrets
import shutil
import subprocess
import sys
from collections.abc import Iterable, Sequence
from pathlib import Path

from common.runtime import HelpFormatter

#: Zenoh users of a deployment: the robot driver (or simulator), each service, the workstation's
#: router (which dials the robot's router), and operators' clients.
USERS = ("robot", "perception", "actions", "clustering", "grounding", "workstation", "client")
HOSTS = ("robot", "workstation")


def _openssl(*args: str, cwd: Path) -> None:
    if shutil.which("openssl") is None:
        raise RuntimeError("openssl is needed to make test certificates (apt-get install openssl)")
    subprocess.run(["openssl", *args], cwd=cwd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)


def _san(names: Iterable[str]) -> str:
    out = []
    for n in names:
        try:
            ipaddress.ip_address(n)
            out.append(f"IP:{n}")
        except ValueError:
            out.append(f"DNS:{n}")
    return ",".join(out)


def make_test_pki(directory: str | os.PathLike, hosts: Sequence[str] = HOSTS,
                  san: Sequence[str] = ("localhost", "127.0.0.1"), days: int = 30) -> Path:
    """Write a CA and one certificate per host (CN = host name) under ``directory/certs``.

    Each host certificate serves both ends of a mutual-TLS link (server and client auth), so the
    CN of the peer is what Zenoh's access control matches with ``cert_common_names``.
    Returns the ``certs`` directory.
    """
    certs = Path(directory) / "certs"
    certs.mkdir(parents=True, exist_ok=True)
    _openssl("req", "-x509", "-newkey", "rsa:2048", "-nodes", "-days", str(days), "-subj", "/CN=groundling-test-ca",
             "-keyout", "ca.key", "-out", "ca.pem", cwd=certs)
    for host in hosts:
        _openssl("req", "-newkey", "rsa:2048", "-nodes", "-subj", f"/CN={host}", "-keyout", f"{host}.key",
                 "-out", f"{host}.csr", cwd=certs)
        ext = certs / f"{host}.ext"
        ext.write_text(f"subjectAltName={_san([host, *san])}\nbasicConstraints=CA:FALSE\n"
                       "keyUsage=digitalSignature,keyEncipherment\nextendedKeyUsage=serverAuth,clientAuth\n")
        _openssl("x509", "-req", "-in", f"{host}.csr", "-CA", "ca.pem", "-CAkey", "ca.key", "-CAcreateserial",
                 "-days", str(days), "-extfile", ext.name, "-out", f"{host}.pem", cwd=certs)
        (certs / f"{host}.csr").unlink()
        ext.unlink()
        os.chmod(certs / f"{host}.key", 0o600)
    os.chmod(certs / "ca.key", 0o600)
    return certs


def make_passwords(directory: str | os.PathLike, users: Sequence[str] = USERS) -> Path:
    """Write ``directory/passwords.txt`` with a random password per user; returns its path.

    The format is Zenoh's ``usrpwd`` dictionary (``user:password`` per line): a router reads it
    to check who connects, and the launcher reads it to give each process its own credentials.
    """
    path = Path(directory) / "passwords.txt"
    path.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as f:
        for user in users:
            f.write(f"{user}:{secrets.token_urlsafe(18)}\n")
    return path


def read_passwords(path: str | os.PathLike) -> dict[str, str]:
    """``user -> password`` from a Zenoh ``usrpwd`` dictionary file."""
    out = {}
    for line in Path(path).read_text().splitlines():
        line = line.strip()
        if line and not line.startswith("#"):
            user, sep, password = line.partition(":")
            if not sep:
                raise ValueError(f"{path}: line {line!r} is not user:password")
            out[user] = password
    return out


def make_test_etc(directory: str | os.PathLike, san: Sequence[str] = ("localhost", "127.0.0.1")) -> Path:
    """Certificates and passwords for a trial deployment under ``directory``; returns it."""
    make_test_pki(directory, san=san)
    make_passwords(directory)
    return Path(directory)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m deploy.security", description=__doc__.splitlines()[0],
                                formatter_class=HelpFormatter)
    p.add_argument("directory", help="where to write certs/ and passwords.txt (e.g. /etc/groundling)")
    p.add_argument("--san", action="append", default=[], metavar="NAME",
                   help="extra DNS name or IP address the host certificates are valid for (repeatable)")
    args = p.parse_args(argv)
    out = make_test_etc(args.directory, san=["localhost", "127.0.0.1", *args.san])
    print(f"wrote {out}/certs (ca.pem, robot.pem/.key, workstation.pem/.key) and {out}/passwords.txt")
    return 0


if __name__ == "__main__":
    sys.exit(main())
