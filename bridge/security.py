"""The security flags every service shares, and the MAVLink signing they turn into (docs/security.md).

    --mavlink-key FILE   the 32-byte MAVLink 2 signing key, 64 hex digits (env QC_MAVLINK_KEY_FILE)
    --gcs-key FILE       the bridge only: sign the ground-station link with this key (env QC_GCS_KEY_FILE)
    --gcs-trust ADDR     the bridge only: let this address (IP or IP:PORT; repeatable, env QC_GCS_TRUST, comma-
                         separated) steer the vehicle unsigned: a local tool that cannot sign (docs/gcs.md)
    --insecure           no signing, no Zenoh authentication: for debugging only (env QC_INSECURE=1)

The Zenoh half (``--zenoh-config FILE``, env ``QC_ZENOH_CONFIG``) is in :mod:`bridge.session`.
Secure is the default: a service without a key (or Zenoh credentials) and without
``--insecure`` refuses to start, with one line saying what to give. ``quadcascade secrets
init DIR`` makes a key and the Zenoh credentials; ``quadcascade run`` makes a fresh set per run.
"""

from __future__ import annotations

import argparse
import hashlib
import ipaddress
import os
from pathlib import Path

from bridge.mavlink_codec import KEY_BYTES, Signing
from bridge.mavlink_mapping import Component
from foundation.errors import UsageError

KEY_ENV = "QC_MAVLINK_KEY_FILE"
GCS_KEY_ENV = "QC_GCS_KEY_FILE"
GCS_TRUST_ENV = "QC_GCS_TRUST"
INSECURE_ENV = "QC_INSECURE"
#: the link id each component signs with (a receiver tracks timestamps per link id, system and component)
LINK_IDS = {"plant": 1, "attitude_ctrl": 2, "bridge": 3}
GCS_LINK_ID = 4  #: the bridge's link id towards the ground station
NO_KEY_HINT = ("`quadcascade secrets init DIR` makes one (`quadcascade run` makes its own); "
               "--insecure runs without (debugging only)")


class KeyFileError(UsageError):
    """A signing key file is missing or malformed."""


def _truthy(value: str | None) -> bool:
    return (value or "").strip().lower() in ("1", "true", "yes", "on")


def add_security_args(p: argparse.ArgumentParser, *, mavlink: bool = True, gcs: bool = False) -> None:
    """Add ``--mavlink-key`` (if ``mavlink``), ``--gcs-key`` (if ``gcs``) and ``--insecure``."""
    g = p.add_argument_group("security (docs/security.md)")
    if mavlink:
        g.add_argument("--mavlink-key", default=os.environ.get(KEY_ENV) or None, metavar="FILE",
                       help=f"MAVLink 2 signing key file, 64 hex digits (env {KEY_ENV}); required unless --insecure")
    if gcs:
        g.add_argument("--gcs-key", default=os.environ.get(GCS_KEY_ENV) or None, metavar="FILE",
                       help=f"sign the ground-station link with this key (env {GCS_KEY_ENV}); without it the link "
                            "is unsigned and commands that move the vehicle are refused")
        g.add_argument("--gcs-trust", action="append", default=None, metavar="ADDR",
                       help=f"let a ground station at ADDR (an IP address, or IP:PORT) steer the vehicle without "
                            f"signing: a local tool that cannot sign (repeatable; env {GCS_TRUST_ENV}, "
                            "comma-separated); logged at start-up")
    g.add_argument("--insecure", action="store_true", default=_truthy(os.environ.get(INSECURE_ENV)),
                   help=f"no MAVLink signing and no Zenoh authentication: for debugging only (env {INSECURE_ENV}=1)")


def read_key(path: str | Path) -> bytes:
    """The 32-byte key in ``path`` (64 hex digits, surrounding whitespace ignored)."""
    p = Path(path)
    try:
        text = p.read_text().strip()
    except FileNotFoundError:
        raise KeyFileError(f"MAVLink key file {str(p)!r} does not exist; {NO_KEY_HINT}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise KeyFileError(f"cannot read MAVLink key file {str(p)!r}: {exc}") from None
    try:
        key = bytes.fromhex(text)
    except ValueError:
        raise KeyFileError(f"MAVLink key file {str(p)!r} must hold {2 * KEY_BYTES} hex digits") from None
    if len(key) != KEY_BYTES:
        raise KeyFileError(f"MAVLink key file {str(p)!r} holds {len(key)} bytes; a signing key is {KEY_BYTES} "
                           f"({2 * KEY_BYTES} hex digits)")
    return key


def write_key(path: Path) -> None:
    """A fresh random key in ``path`` (mode 0600)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(os.urandom(KEY_BYTES).hex() + "\n")
    os.chmod(path, 0o600)


def fingerprint(key: bytes) -> str:
    """A short public name of a key for logs (never the key)."""
    return "sha256:" + hashlib.sha256(b"quadcascade mavlink key" + key).hexdigest()[:12]


def signing(ns: argparse.Namespace, component: Component) -> Signing | None:
    """The signing of ``component``'s links from the flags: None with ``--insecure``; else the key
    of ``--mavlink-key`` (a one-line error without one)."""
    if getattr(ns, "insecure", False):
        return None
    path = getattr(ns, "mavlink_key", None)
    if not path:
        raise KeyFileError(f"no MAVLink signing key: give --mavlink-key FILE (or {KEY_ENV}); {NO_KEY_HINT}")
    return Signing(read_key(path), LINK_IDS[component.name])


def gcs_signing(ns: argparse.Namespace) -> Signing | None:
    """The ground-station link's signing: ``--gcs-key`` if given (the GCS's own key), else None."""
    path = getattr(ns, "gcs_key", None)
    return Signing(read_key(path), GCS_LINK_ID) if path else None


class TrustError(UsageError):
    """A ``--gcs-trust`` address is not an IP address (or IP:PORT)."""


def parse_trust(text: str) -> tuple[str, int | None]:
    """``(ip, port or None)`` of a ``--gcs-trust`` address: ``127.0.0.1``, ``127.0.0.1:14550``, ``::1``,
    ``[::1]:14550``; a :class:`TrustError` otherwise (a host name is refused: trust is by address)."""
    t = text.strip()
    host, port = t, None
    if t.startswith("["):
        host, _, rest = t[1:].partition("]")
        if rest:
            if not rest.startswith(":"):
                raise TrustError(f"--gcs-trust {text!r}: expected [IPv6]:PORT")
            port = rest[1:]
    elif t.count(":") == 1:
        host, port = t.split(":")
    try:
        ip = str(ipaddress.ip_address(host))
    except ValueError:
        raise TrustError(f"--gcs-trust {text!r}: not an IP address (give e.g. 127.0.0.1 or 127.0.0.1:14550; "
                         "trust is by address, never by name)") from None
    if port is None:
        return ip, None
    if not port.isdigit() or not 0 < int(port) < 65536:
        raise TrustError(f"--gcs-trust {text!r}: port {port!r} is not in 1-65535")
    return ip, int(port)


def gcs_trust(ns: argparse.Namespace) -> tuple[tuple[str, int | None], ...]:
    """The addresses of ``--gcs-trust`` (or, without any, of ``QC_GCS_TRUST``), parsed."""
    given = getattr(ns, "gcs_trust", None)
    if given is None:
        given = [a for a in os.environ.get(GCS_TRUST_ENV, "").replace(" ", ",").split(",") if a]
    return tuple(dict.fromkeys(parse_trust(a) for a in given))


def trust_text(addr: tuple[str, int | None]) -> str:
    """``ip`` or ``ip:port`` (``[ip]:port`` for IPv6) of a trusted address."""
    ip, port = addr
    if port is None:
        return ip
    return f"[{ip}]:{port}" if ":" in ip else f"{ip}:{port}"


def describe(sg: Signing | None, senders: tuple[Component, ...] = ()) -> str:
    """One start-up line: is the MAVLink side signed, and whom does it accept."""
    who = f"; accepting only {', '.join(f'{c.name} ({c.system_id}/{c.component_id})' for c in senders)}" \
        if senders else ""
    if sg is None:
        return "MAVLink UNSIGNED (--insecure: debugging only)" + who
    return f"MAVLink signed (key {fingerprint(sg.key)}, link id {sg.link_id}){who}"


def ids(*components: Component) -> set[tuple[int, int]]:
    """The (system id, component id) allowlist of ``components``."""
    return {(c.system_id, c.component_id) for c in components}
