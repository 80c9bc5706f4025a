"""Talus's private certificate authority: who may speak on the Zenoh plane.

Every component joins the router over mutual TLS with a certificate this CA issued; the
router's access control (:mod:`server.live.acl`) then says, by the certificate's common
name (CN), what each may publish, serve, query and read. An identity is ``KIND:NAME``:

==========  ===================================  =======================================
kind        CN                                   may
==========  ===================================  =======================================
robot       ``robot:ID`` (ID: the robot id)      publish its own ``samples``,
                                                 ``controller`` and ``alive``; serve its
                                                 own ``command``
bridge      ``bridge:ID`` (ID: the robot it      the same as robot ID (it publishes
            relays)                              for that robot's driver)
worker      ``worker:NAME``                      read robots' data; publish estimates,
                                                 status, alerts, its liveliness
api         ``api:NAME``                         read; query every robot's ``command``
router      ``router:NAME``                      the router's own listening certificate
==========  ===================================  =======================================

The folder (``talus pki init --dir D``) holds ``ca.pem`` and ``ca.key`` (mode 0600), and
per identity ``KIND-NAME.pem`` / ``KIND-NAME.key`` (0600) and a line in
``identities.json``, from which the rules are generated. The folder is mode 0700.

The keys are ECDSA P-256 made by the ``openssl`` command-line tool (OpenSSL 3), which the
service image and every supported system carry; each certificate names ``localhost`` and
``127.0.0.1`` plus the hosts given (``--host``), since Zenoh checks the router's name.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import tempfile
from dataclasses import asdict, dataclass
from pathlib import Path

from estimation.errors import TalusInputError

KINDS = ("robot", "bridge", "worker", "api", "router")
#: Kinds whose NAME is a robot id.
ROBOT_KINDS = ("robot", "bridge")
DEFAULT_NAMES = {"worker": "worker", "api": "api", "router": "router"}
CA_DAYS = 3650
CERT_DAYS = 825
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")
INDEX = "identities.json"


class PkiError(TalusInputError):
    """A CA or certificate that cannot be made or used (the message names the file)."""


@dataclass(frozen=True)
class Identity:
    kind: str
    name: str
    cert: str       # file names inside the folder
    key: str

    @property
    def cn(self) -> str:
        return f"{self.kind}:{self.name}"


def identity_cn(kind: str, name: str) -> str:
    return f"{kind}:{name}"


def _openssl(*args: str, cwd: Path) -> None:
    exe = shutil.which("openssl")
    if exe is None:
        raise PkiError("the openssl command is needed to make certificates (install openssl)")
    done = subprocess.run([exe, *args], cwd=cwd, capture_output=True, text=True)
    if done.returncode != 0:
        raise PkiError(f"openssl {args[0]} failed: {done.stderr.strip()[-400:]}")


def _private(path: Path) -> None:
    os.chmod(path, 0o600)


def init(folder: str | os.PathLike) -> Path:
    """Make the CA in ``folder`` (once: an existing CA is kept). Returns the folder."""
    d = Path(folder).expanduser().resolve()
    d.mkdir(parents=True, exist_ok=True)
    os.chmod(d, 0o700)
    if (d / "ca.pem").exists() and (d / "ca.key").exists():
        return d
    old = os.umask(0o077)
    try:
        _openssl("req", "-x509", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:P-256",
                 "-nodes", "-keyout", "ca.key", "-out", "ca.pem", "-days", str(CA_DAYS),
                 "-subj", "/CN=talus-ca", "-addext", "basicConstraints=critical,CA:TRUE",
                 "-addext", "keyUsage=critical,keyCertSign,cRLSign", cwd=d)
    finally:
        os.umask(old)
    _private(d / "ca.key")
    os.chmod(d / "ca.pem", 0o644)
    (d / INDEX).write_text("[]\n")
    return d


def _check(kind: str, name: str) -> None:
    if kind not in KINDS:
        raise PkiError(f"identity kind must be one of {', '.join(KINDS)}, got {kind!r}")
    if not _NAME.match(name or ""):
        raise PkiError(f"identity name {name!r}: 1-64 letters, digits, '.', '_' or '-'")


def identities(folder: str | os.PathLike) -> list[Identity]:
    """The identities issued in ``folder`` (``identities.json``)."""
    path = Path(folder) / INDEX
    try:
        rows = json.loads(path.read_text())
    except FileNotFoundError:
        raise PkiError(f"{path}: no CA here (run talus pki init --dir {folder})") from None
    except ValueError as exc:
        raise PkiError(f"{path}: not JSON ({exc})") from None
    return [Identity(**r) for r in rows]


def find(folder: str | os.PathLike, kind: str, name: str | None = None) -> Identity:
    name = name or DEFAULT_NAMES.get(kind, "")
    for ident in identities(folder):
        if ident.kind == kind and ident.name == name:
            return ident
    raise PkiError(f"no {identity_cn(kind, name)} identity in {folder} "
                   f"(talus pki issue --dir {folder} --{kind} ...)")


def issue(folder: str | os.PathLike, kind: str, name: str | None = None,
          hosts: tuple[str, ...] = ()) -> Identity:
    """A key and certificate for ``kind:name``, signed by the folder's CA (kept if issued)."""
    d = Path(folder).expanduser().resolve()
    name = name or DEFAULT_NAMES.get(kind, "")
    _check(kind, name)
    known = identities(d)
    for ident in known:
        if ident.kind == kind and ident.name == name and (d / ident.cert).exists():
            return ident
    base = f"{kind}-{name}"
    san = ["DNS:localhost", "IP:127.0.0.1"]
    for h in hosts:
        entry = f"IP:{h}" if re.fullmatch(r"[0-9.]+|[0-9a-fA-F:]+:[0-9a-fA-F:]*", h) \
            else f"DNS:{h}"
        if entry not in san:
            san.append(entry)
    old = os.umask(0o077)
    try:
        with tempfile.TemporaryDirectory(dir=d) as tmp:
            ext = Path(tmp) / "ext"
            ext.write_text(f"subjectAltName={','.join(san)}\n"
                           "basicConstraints=critical,CA:FALSE\n"
                           "keyUsage=critical,digitalSignature,keyEncipherment\n"
                           "extendedKeyUsage=serverAuth,clientAuth\n")
            csr = Path(tmp) / "csr"
            _openssl("req", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:P-256", "-nodes",
                     "-keyout", f"{base}.key", "-out", str(csr),
                     "-subj", f"/CN={identity_cn(kind, name)}", cwd=d)
            _openssl("x509", "-req", "-in", str(csr), "-CA", "ca.pem", "-CAkey", "ca.key",
                     "-CAcreateserial", "-out", f"{base}.pem", "-days", str(CERT_DAYS),
                     "-extfile", str(ext), cwd=d)
    finally:
        os.umask(old)
    _private(d / f"{base}.key")
    os.chmod(d / f"{base}.pem", 0o644)
    ident = Identity(kind, name, f"{base}.pem", f"{base}.key")
    rows = [asdict(i) for i in known if not (i.kind == kind and i.name == name)]
    (d / INDEX).write_text(json.dumps([*rows, asdict(ident)], indent=1) + "\n")
    return ident
