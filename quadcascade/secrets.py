"""``quadcascade secrets init [DIR]``: the credentials of one deployment (docs/security.md).

    DIR/mavlink.key                 MAVLink 2 signing key (32 random bytes, hex)   plant, attitude, bridge
    DIR/zenoh/credentials.txt       user:password of every Zenoh identity          the bridge's router
    DIR/zenoh/bridge.json5          router: authentication required + access_control
    DIR/zenoh/position.json5        client: the position stage's user/password
    DIR/zenoh/attitude.json5        client: the attitude stage's user/password
    DIR/zenoh/observer.json5        client: read-only (the fault harness's clock, a ground display)
    DIR/tls/ca.pem                  the set's own certificate authority (its private key is never kept)
    DIR/tls/<identity>.pem, .key    each identity's certificate and private key (mutual TLS): bridge
                                    (the router, server certificate for DNS bridge, localhost,
                                    127.0.0.1, ::1 and any --router-host), position, attitude, observer
    DIR/.gitignore                  "*": the folder is never committed
    DIR/READY                       written last: the set is complete (compose's services wait for it)

Every file is mode 0600 (the folder 0700). Passwords are 32 random hex digits; keys are ECDSA
P-256, certificates valid for :data:`CERT_DAYS` days, made with the ``cryptography`` package. The
CA's private key exists only while ``init`` runs: no service can mint a certificate, and a new
identity needs a new set. A set made before TLS (no ``tls/``) is refused by the services with
one line; ``init --keep`` adds the certificates to it (the key and passwords stay). A set is made
per deployment: ``quadcascade run`` makes a fresh one in each run's results folder; compose
makes one in its ``secrets`` volume on the first ``up`` (``--keep``: use a complete set that is
already there). Nothing here is ever baked into the image: ``DIR`` defaults to
:func:`default_dir` (``~/.config/quadcascade/secrets``, outside any source tree), and the image
build refuses a context that holds credential files (``docker/check-context.sh``).
"""

from __future__ import annotations

import argparse
import datetime
import ipaddress
import json
import os
import secrets as pyrandom
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TextIO

from bridge.keys import DEFAULT_VEHICLE, keys
from bridge.security import write_key
from bridge.session import ZENOH_USERS, access_control
from foundation.errors import UsageError

ROUTER = "bridge"  #: the Zenoh router's own identity
SECRETS_HOME_ENV = "QC_SECRETS_DIR"  #: overrides :func:`default_dir`
CERT_DAYS = 825  #: validity of the CA and every certificate (days)
#: the names the router's certificate is valid for (compose's service name and the loopback layout)
ROUTER_NAMES: tuple[str, ...] = ("bridge", "localhost", "127.0.0.1", "::1")


def default_dir() -> Path:
    """Where ``secrets init`` writes without ``DIR``: ``$QC_SECRETS_DIR``, else
    ``$XDG_CONFIG_HOME/quadcascade/secrets`` (``~/.config/quadcascade/secrets``): the user's
    configuration, never a build context."""
    given = os.environ.get(SECRETS_HOME_ENV)
    if given:
        return Path(given).expanduser()
    config = os.environ.get("XDG_CONFIG_HOME") or str(Path.home() / ".config")
    return Path(config) / "quadcascade" / "secrets"


class SecretsError(UsageError):
    """The secrets folder cannot be made or used (one line, exit 2)."""


@dataclass(frozen=True)
class SecretsSet:
    """The paths of one set of credentials."""

    root: Path

    @property
    def mavlink_key(self) -> Path:
        return self.root / "mavlink.key"

    @property
    def credentials(self) -> Path:
        return self.root / "zenoh" / "credentials.txt"

    def zenoh(self, identity: str) -> Path:
        """The Zenoh config of ``identity`` (``bridge``, ``position``, ``attitude``, ``observer``...)."""
        return self.root / "zenoh" / f"{identity}.json5"

    @property
    def ca(self) -> Path:
        """The set's CA certificate (every identity's certificate is signed by it)."""
        return self.root / "tls" / "ca.pem"

    def cert(self, identity: str) -> Path:
        return self.root / "tls" / f"{identity}.pem"

    def key(self, identity: str) -> Path:
        return self.root / "tls" / f"{identity}.key"

    def tls_files(self, insider: bool = False) -> list[Path]:
        users = (ROUTER, *ZENOH_USERS, *(("insider",) if insider else ()))
        return [self.ca, *(f for u in users for f in (self.cert(u), self.key(u)))]

    def files(self, insider: bool = False) -> list[Path]:
        users = (ROUTER, *ZENOH_USERS, *(("insider",) if insider else ()))
        return [self.mavlink_key, self.credentials, *(self.zenoh(u) for u in users), *self.tls_files(insider)]

    @property
    def ready(self) -> Path:
        return self.root / "READY"

    def complete(self) -> bool:
        return self.ready.is_file() and all(p.is_file() for p in self.files())

    def before_tls(self) -> bool:
        """A complete set made before TLS: everything but ``tls/`` (``init --keep`` adds it)."""
        return (self.ready.is_file() and all(p.is_file() for p in self.files() if p not in self.tls_files())
                and not any(p.exists() for p in self.tls_files()))


def _write_private(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(text)
    os.chmod(path, 0o600)


def _pem_key(key: object) -> bytes:
    from cryptography.hazmat.primitives import serialization
    from cryptography.hazmat.primitives.asymmetric import ec

    assert isinstance(key, ec.EllipticCurvePrivateKey)
    return key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                             serialization.NoEncryption())


def make_certificates(s: SecretsSet, identities: Sequence[str], router_hosts: Sequence[str] = ()) -> None:
    """A fresh CA and, signed by it, the router's server certificate (``ROUTER``: valid for
    :data:`ROUTER_NAMES` and ``router_hosts``) and each other identity's client certificate
    (common name = the identity, which the router's ACL binds to its user name). The CA's private
    key is dropped when this returns."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    now = datetime.datetime.now(datetime.UTC)
    start, end = now - datetime.timedelta(minutes=5), now + datetime.timedelta(days=CERT_DAYS)

    def usage(ca: bool) -> x509.KeyUsage:
        return x509.KeyUsage(digital_signature=True, content_commitment=False, key_encipherment=False,
                             data_encipherment=False, key_agreement=False, key_cert_sign=ca, crl_sign=ca,
                             encipher_only=False, decipher_only=False)

    def name(cn: str) -> x509.Name:
        return x509.Name([x509.NameAttribute(NameOID.ORGANIZATION_NAME, "quadcascade"),
                          x509.NameAttribute(NameOID.COMMON_NAME, cn)])

    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca_name = name(f"quadcascade CA {pyrandom.token_hex(4)}")
    ca = (x509.CertificateBuilder().subject_name(ca_name).issuer_name(ca_name).public_key(ca_key.public_key())
          .serial_number(x509.random_serial_number()).not_valid_before(start).not_valid_after(end)
          .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
          .add_extension(usage(True), critical=True)
          .add_extension(x509.SubjectKeyIdentifier.from_public_key(ca_key.public_key()), critical=False)
          .sign(ca_key, hashes.SHA256()))
    _write_private(s.ca, ca.public_bytes(serialization.Encoding.PEM).decode())
    for who in identities:
        key = ec.generate_private_key(ec.SECP256R1())
        server = who == ROUTER
        alt: list[x509.GeneralName] = []
        for host in ((*ROUTER_NAMES, *router_hosts) if server else (who,)):
            try:
                alt.append(x509.IPAddress(ipaddress.ip_address(host)))
            except ValueError:
                alt.append(x509.DNSName(host))
        cert = (x509.CertificateBuilder().subject_name(name(who)).issuer_name(ca_name).public_key(key.public_key())
                .serial_number(x509.random_serial_number()).not_valid_before(start).not_valid_after(end)
                .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
                .add_extension(usage(False), critical=True)
                .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH if server
                                                      else ExtendedKeyUsageOID.CLIENT_AUTH]), critical=False)
                .add_extension(x509.SubjectAlternativeName(alt), critical=False)
                .add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()), critical=False)
                .sign(ca_key, hashes.SHA256()))
        _write_private(s.key(who), _pem_key(key).decode())
        _write_private(s.cert(who), cert.public_bytes(serialization.Encoding.PEM).decode())


def tls_section(s: SecretsSet, identity: str) -> dict[str, object]:
    """``transport/link/tls`` of ``identity``'s config: mutual TLS with the set's CA (paths relative
    to the config's folder, resolved by :func:`bridge.session.load_config`)."""
    rel = "../tls/"
    own = ("listen" if identity == ROUTER else "connect")
    return {"root_ca_certificate": rel + s.ca.name, f"{own}_private_key": rel + s.key(identity).name,
            f"{own}_certificate": rel + s.cert(identity).name, "enable_mtls": True, "verify_name_on_connect": True}


def _write_configs(s: SecretsSet, users: Sequence[str], passwords: dict[str, str], vehicle: str,
                   insider: bool) -> None:
    k = keys(vehicle)
    for u in users:
        auth = {"user": u, "password": passwords[u]}
        transport: dict[str, object] = {"auth": {"usrpwd": auth},
                                        "link": {"protocols": ["tls"], "tls": tls_section(s, u)}}
        conf: dict[str, object]
        if u == ROUTER:
            auth["dictionary_file"] = s.credentials.name  # relative: resolved beside this file
            conf = {"mode": "router", "transport": transport, "access_control": access_control(k, insider, tls=True)}
        else:
            conf = {"mode": "client", "transport": transport}
        _write_private(s.zenoh(u), json.dumps(conf, indent=2) + "\n")


def _add_tls(s: SecretsSet, vehicle: str, router_hosts: Sequence[str]) -> SecretsSet:
    """``--keep`` on a set made before TLS: certificates, and the configs rewritten to use them (the
    MAVLink key and the passwords stay)."""
    try:
        passwords = dict(ln.split(":", 1) for ln in s.credentials.read_text().splitlines() if ":" in ln)
    except OSError as exc:
        raise SecretsError(f"cannot read {s.credentials}: {exc}") from None
    users = [u for u in (ROUTER, *ZENOH_USERS) if u in passwords]
    if len(users) != 1 + len(ZENOH_USERS):
        lacking = ", ".join(sorted({ROUTER, *ZENOH_USERS} - set(users)))
        raise SecretsError(f"{s.credentials} lacks identities ({lacking}): use --force to make a new set")
    insider = "insider" in passwords
    users += ["insider"] if insider else []
    try:
        s.ready.unlink(missing_ok=True)
        _private_dir(s.root / "tls")
        _finish(s, users, passwords, vehicle, insider, router_hosts)
    except OSError as exc:
        raise SecretsError(f"cannot write the certificates in {s.root}: {exc}") from None
    return s


def _private_dir(path: Path) -> None:
    path.mkdir(parents=True, exist_ok=True)
    os.chmod(path, 0o700)


def _finish(s: SecretsSet, users: Sequence[str], passwords: dict[str, str], vehicle: str, insider: bool,
            router_hosts: Sequence[str]) -> None:
    """The certificates and the configs of ``users``, then the mark that the set is complete."""
    make_certificates(s, users, router_hosts)
    _write_configs(s, users, passwords, vehicle, insider)
    _write_private(s.ready, "complete\n")


def init(root: Path, *, vehicle: str = DEFAULT_VEHICLE, force: bool = False, keep: bool = False,
         insider: bool = False, router_hosts: Sequence[str] = ()) -> SecretsSet:
    """Make a set in ``root``. An existing set is an error unless ``force`` (replace it) or ``keep``
    (use it if complete; add the certificates to a set made before TLS). ``insider``: also the fault
    harness's identity that may put what the services put (only ``quadcascade run --inject``
    forgeries that test the windows behind the ACL). ``router_hosts``: more names or addresses the
    router's certificate is valid for (beside :data:`ROUTER_NAMES`)."""
    s = SecretsSet(Path(root))
    keys(vehicle)  # a bad vehicle id fails here, one line
    existing = [p for p in (*s.files(insider), s.ready) if p.exists()]
    if existing and not force:
        if keep and s.complete():
            return s
        if keep and s.before_tls():
            return _add_tls(s, vehicle, router_hosts)
        if keep:
            raise SecretsError(f"{s.root} holds an incomplete secrets set ({len(existing)} files): remove it or "
                               "use --force to replace it")
        raise SecretsError(f"{s.root} already holds a secrets set: --force replaces it (every service then needs "
                           "the new one), --keep uses it")
    try:
        s.ready.unlink(missing_ok=True)  # not complete while being (re)written
        for d in (s.root, s.root / "zenoh", s.root / "tls"):
            _private_dir(d)
        _write_private(s.root / ".gitignore", "# quadcascade secrets: never commit\n*\n")
        write_key(s.mavlink_key)
        users = (ROUTER, *ZENOH_USERS, *(("insider",) if insider else ()))
        passwords = {u: pyrandom.token_hex(16) for u in users}
        _write_private(s.credentials, "".join(f"{u}:{pw}\n" for u, pw in passwords.items()))
        _finish(s, users, passwords, vehicle, insider, router_hosts)
    except OSError as exc:
        raise SecretsError(f"cannot write the secrets set in {s.root}: {exc}") from None
    return s


def add_parser(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser("secrets", help="make a deployment's MAVLink key and Zenoh credentials (docs/security.md)")
    ssub = p.add_subparsers(dest="secrets_command", required=True)
    i = ssub.add_parser("init", help="write a fresh set into DIR (never commit it, keep it out of the source tree)")
    i.add_argument("dir", type=Path, metavar="DIR", nargs="?",
                   help=f"default ${SECRETS_HOME_ENV}, else ~/.config/quadcascade/secrets ($XDG_CONFIG_HOME)")
    i.add_argument("--vehicle", default=DEFAULT_VEHICLE,
                   help=f"vehicle id of the ACL's keys (default {DEFAULT_VEHICLE})")
    i.add_argument("--router-host", action="append", default=[], metavar="NAME",
                   help="another DNS name or IP address the router's certificate is valid for (repeatable; "
                        f"always: {', '.join(ROUTER_NAMES)})")
    g = i.add_mutually_exclusive_group()
    g.add_argument("--force", action="store_true", help="replace a set already in DIR")
    g.add_argument("--keep", action="store_true", help="use a complete set already in DIR (compose's first start); "
                   "adds the TLS certificates to a set made before them")


def main(ns: argparse.Namespace, out: TextIO) -> int:
    folder = ns.dir if ns.dir is not None else default_dir()
    before = SecretsSet(folder)
    kept = ns.keep and before.complete()
    added = ns.keep and before.before_tls()
    made = init(folder, vehicle=ns.vehicle, force=ns.force, keep=ns.keep, router_hosts=ns.router_host)
    what = "kept" if kept else "added TLS certificates to" if added else "wrote"
    print(f"secrets: {what} {made.root}: {made.mavlink_key.name}, "
          f"zenoh/ ({ROUTER} router with ACL; {', '.join(ZENOH_USERS)}), tls/ (CA, a certificate per identity); "
          "every file mode 0600, never commit them", file=sys.stderr)
    out.write(str(made.root) + "\n")
    return 0
