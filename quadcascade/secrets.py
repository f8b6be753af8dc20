"""``quadcascade secrets init [DIR]``: the credentials of one deployment (docs/security.md).

    DIR/mavlink.key                 MAVLink 2 signing key (32 random bytes, hex)   plant, attitude, bridge
    DIR/zenoh/credentials.txt       user:password of every Zenoh identity          the bridge's router
    DIR/zenoh/bridge.json5          router: authentication required + access_control
    DIR/zenoh/position.json5        client: the position stage's user/password
    DIR/zenoh/attitude.json5        client: the attitude stage's user/password
    DIR/zenoh/observer.json5        client: read-only (the fault harness's clock, a ground display)
    DIR/.gitignore                  "*": the folder is never committed
    DIR/READY                       written last: the set is complete (compose's services wait for it)

Every file is mode 0600 (the folder 0700). Passwords are 32 random hex digits. A set is made
per deployment: ``quadcascade run`` makes a fresh one in each run's results folder; compose
makes one in its ``secrets`` volume on the first ``up`` (``--keep``: use a complete set that is
already there). Nothing here is ever baked into the image: ``DIR`` defaults to
:func:`default_dir` (``~/.config/quadcascade/secrets``, outside any source tree), and the image
build refuses a context that holds credential files (``docker/check-context.sh``).
"""

from __future__ import annotations

import argparse
import json
import os
import secrets as pyrandom
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import TextIO

from bridge.keys import DEFAULT_VEHICLE, keys
from bridge.security import write_key
from bridge.session import ZENOH_USERS, access_control
from foundation.errors import UsageError

ROUTER = "bridge"  #: the Zenoh router's own identity
SECRETS_HOME_ENV = "QC_SECRETS_DIR"  #: overrides :func:`default_dir`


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

    def files(self, insider: bool = False) -> list[Path]:
        users = (ROUTER, *ZENOH_USERS, *(("insider",) if insider else ()))
        return [self.mavlink_key, self.credentials, *(self.zenoh(u) for u in users)]

    @property
    def ready(self) -> Path:
        return self.root / "READY"

    def complete(self) -> bool:
        return self.ready.is_file() and all(p.is_file() for p in self.files())


def _write_private(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(text)
    os.chmod(path, 0o600)


def init(root: Path, *, vehicle: str = DEFAULT_VEHICLE, force: bool = False, keep: bool = False,
         insider: bool = False) -> SecretsSet:
    """Make a set in ``root``. An existing set is an error unless ``force`` (replace it) or ``keep``
    (use it if complete). ``insider``: also the fault harness's identity that may put what the
    services put (only ``quadcascade run --inject`` forgeries that test the windows behind the ACL)."""
    s = SecretsSet(Path(root))
    k = keys(vehicle)  # a bad vehicle id fails here, one line
    existing = [p for p in (*s.files(insider), s.ready) if p.exists()]
    if existing and not force:
        if keep and s.complete():
            return s
        if keep:
            raise SecretsError(f"{s.root} holds an incomplete secrets set ({len(existing)} files): remove it or "
                               "use --force to replace it")
        raise SecretsError(f"{s.root} already holds a secrets set: --force replaces it (every service then needs "
                           "the new one), --keep uses it")
    try:
        s.ready.unlink(missing_ok=True)  # not complete while being (re)written
        s.root.mkdir(parents=True, exist_ok=True)
        os.chmod(s.root, 0o700)
        (s.root / "zenoh").mkdir(exist_ok=True)
        os.chmod(s.root / "zenoh", 0o700)
        _write_private(s.root / ".gitignore", "# quadcascade secrets: never commit\n*\n")
        write_key(s.mavlink_key)
        users = (ROUTER, *ZENOH_USERS, *(("insider",) if insider else ()))
        passwords = {u: pyrandom.token_hex(16) for u in users}
        _write_private(s.credentials, "".join(f"{u}:{pw}\n" for u, pw in passwords.items()))
        for u in users:
            auth = {"user": u, "password": passwords[u]}
            conf: dict[str, object]
            if u == ROUTER:
                auth["dictionary_file"] = s.credentials.name  # relative: resolved beside this file
                conf = {"mode": "router", "transport": {"auth": {"usrpwd": auth}},
                        "access_control": access_control(k, insider)}
            else:
                conf = {"mode": "client", "transport": {"auth": {"usrpwd": auth}}}
            _write_private(s.zenoh(u), json.dumps(conf, indent=2) + "\n")
        _write_private(s.ready, "complete\n")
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
    g = i.add_mutually_exclusive_group()
    g.add_argument("--force", action="store_true", help="replace a set already in DIR")
    g.add_argument("--keep", action="store_true", help="use a complete set already in DIR (compose's first start)")


def main(ns: argparse.Namespace, out: TextIO) -> int:
    folder = ns.dir if ns.dir is not None else default_dir()
    kept = ns.keep and SecretsSet(folder).complete()
    made = init(folder, vehicle=ns.vehicle, force=ns.force, keep=ns.keep)
    print(f"secrets: {'kept' if kept else 'wrote'} {made.root}: {made.mavlink_key.name}, "
          f"zenoh/ ({ROUTER} router with ACL; {', '.join(ZENOH_USERS)}); every file mode 0600, never commit them",
          file=sys.stderr)
    out.write(str(made.root) + "\n")
    return 0
