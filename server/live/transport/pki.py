"""Talus's private certificate authority: who may speak on the Zenoh plane.

Every component joins the router over mutual TLS with a certificate this CA issued; the
router's access control (:mod:`server.live.transport.acl`) then says, by the certificate's common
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

The keys are ECDSA P-256 and the certificates X.509 v3, made with the ``cryptography``
package (no command-line tool needed); each certificate names ``localhost`` and
``127.0.0.1`` plus the hosts given (``--host``), since Zenoh checks the router's name. A key
file is written mode 0600 from its first byte (never readable by others, not even briefly).
"""

from __future__ import annotations

import datetime as dt
import ipaddress
import json
import os
import re
from dataclasses import asdict, dataclass
from pathlib import Path

from estimation.errors import TalusInputError

KINDS = ("robot", "bridge", "worker", "api", "router")
#: Kinds whose NAME is a robot id.
ROBOT_KINDS = ("robot", "bridge")
DEFAULT_NAMES = {"worker": "worker", "api": "api", "router": "router"}
CA_CN = "talus-ca"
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


def _write_key(path: Path, key) -> None:
    """The private key as unencrypted PKCS #8 PEM, created mode 0600."""
    from cryptography.hazmat.primitives import serialization
    data = key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                             serialization.NoEncryption())
    path.unlink(missing_ok=True)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(data)


def _write_cert(path: Path, cert) -> None:
    from cryptography.hazmat.primitives import serialization
    path.write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    os.chmod(path, 0o644)


def _certificate(subject_cn: str, public_key, issuer_cn: str, signing_key, days: int,
                 *, ca: bool, san: list | None = None):
    """An X.509 v3 certificate: a CA's (sign certificates only) or an identity's (a TLS
    client and server alike: Zenoh's links are mutual)."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID
    now = dt.datetime.now(dt.UTC)
    b = (x509.CertificateBuilder()
         .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, subject_cn)]))
         .issuer_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, issuer_cn)]))
         .public_key(public_key)
         .serial_number(x509.random_serial_number())
         .not_valid_before(now - dt.timedelta(minutes=5))     # clocks a little apart
         .not_valid_after(now + dt.timedelta(days=days))
         .add_extension(x509.BasicConstraints(ca=ca, path_length=None), critical=True)
         .add_extension(x509.SubjectKeyIdentifier.from_public_key(public_key),
                        critical=False))
    if ca:
        b = b.add_extension(x509.KeyUsage(
            digital_signature=False, content_commitment=False, key_encipherment=False,
            data_encipherment=False, key_agreement=False, key_cert_sign=True, crl_sign=True,
            encipher_only=False, decipher_only=False), critical=True)
    else:
        b = (b.add_extension(x509.KeyUsage(
                digital_signature=True, content_commitment=False, key_encipherment=True,
                data_encipherment=False, key_agreement=False, key_cert_sign=False,
                crl_sign=False, encipher_only=False, decipher_only=False), critical=True)
             .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH,
                                                   ExtendedKeyUsageOID.CLIENT_AUTH]),
                            critical=False)
             .add_extension(x509.SubjectAlternativeName(san or []), critical=False)
             .add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(
                 signing_key.public_key()), critical=False))
    return b.sign(signing_key, hashes.SHA256())


def init(folder: str | os.PathLike) -> Path:
    """Make the CA in ``folder`` (once: an existing CA is kept). Returns the folder."""
    d = Path(folder).expanduser().resolve()
    d.mkdir(parents=True, exist_ok=True)
    os.chmod(d, 0o700)
    if (d / "ca.pem").exists() and (d / "ca.key").exists():
        return d
    from cryptography.hazmat.primitives.asymmetric import ec
    key = ec.generate_private_key(ec.SECP256R1())
    _write_key(d / "ca.key", key)
    _write_cert(d / "ca.pem", _certificate(CA_CN, key.public_key(), CA_CN, key, CA_DAYS,
                                           ca=True))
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
    from cryptography import x509
    from cryptography.hazmat.primitives import serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    san: list = [x509.DNSName("localhost"), x509.IPAddress(ipaddress.ip_address("127.0.0.1"))]
    for h in hosts:
        try:
            entry = x509.IPAddress(ipaddress.ip_address(h))
        except ValueError:
            entry = x509.DNSName(h)
        if entry not in san:
            san.append(entry)
    try:
        ca_key = serialization.load_pem_private_key((d / "ca.key").read_bytes(), None)
    except (OSError, ValueError) as exc:
        raise PkiError(f"{d / 'ca.key'}: cannot read the CA's key ({exc})") from None
    key = ec.generate_private_key(ec.SECP256R1())
    _write_key(d / f"{base}.key", key)
    _write_cert(d / f"{base}.pem", _certificate(identity_cn(kind, name), key.public_key(),
                                                CA_CN, ca_key, CERT_DAYS, ca=False, san=san))
    ident = Identity(kind, name, f"{base}.pem", f"{base}.key")
    rows = [asdict(i) for i in known if not (i.kind == kind and i.name == name)]
    (d / INDEX).write_text(json.dumps([*rows, asdict(ident)], indent=1) + "\n")
    return ident
