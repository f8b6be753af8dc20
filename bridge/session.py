"""The one place that builds Zenoh configurations and opens Zenoh sessions (eclipse-zenoh 1.x).

Every service adds the same command-line flags with :func:`add_zenoh_args`::

    --mode {peer,client,router}   Zenoh mode (default peer)
    --connect ENDPOINT            endpoint to connect to, e.g. tls/10.0.0.2:7447 (repeatable)
    --listen ENDPOINT             endpoint to listen on, e.g. tls/0.0.0.0:7447 (repeatable)
    --vehicle ID                  vehicle id of the key expressions (default uav0)
    --zenoh-config FILE           a Zenoh JSON5 config file; the flags above override it
    --multicast-scouting          turn multicast scouting on (it is off by default)

and turns them into a ``zenoh.Config`` with :func:`config_from_args`, then uses
:func:`open_session` (a context manager that always closes the session).

Choices:

* **Multicast scouting is off** (Docker networks carry no multicast): peers find each other
  through explicit ``--connect`` endpoints. **Gossip scouting is left on** (the Zenoh
  default): a peer that connects to any entry point (a router or another peer) learns the
  other peers from it and connects to them directly.
* There is no ``zenohd`` binary here: any service (or a tiny script) can be the router, since
  the Python package opens sessions in ``router`` mode too. Typical deployment: one process in
  ``--mode router --listen tls/0.0.0.0:7447`` and all others ``--connect tls/<host>:7447``.
* ``client`` mode needs ``--connect`` and ``zenoh.open`` fails at once if no router answers;
  ``peer`` mode opens even if the endpoint is not up yet and keeps retrying in the background
  (useful when containers start in any order).
* Opening a router, or a peer whose connect endpoints are not reachable yet, waits
  ``scouting/delay`` (500 ms by default) before returning; pass ``scouting_delay_ms`` to
  :func:`build_config` to shorten that (tests use 0).

Security (docs/security.md): every link is TLS with client certificates (mutual TLS,
``transport/link/tls`` with the set's CA; ``transport/link/protocols`` ``["tls"]``), the bridge's
router requires user/password authentication
(``transport/auth/usrpwd`` with a ``dictionary_file``) and enforces an ACL
(``access_control``, :func:`access_control`: each service puts only its own keys, everything
else denied); every client carries its own user and password. The files come from
``quadcascade secrets init`` (:mod:`quadcascade.secrets`) and are given with
``--zenoh-config`` (env ``QC_ZENOH_CONFIG``). :func:`check_security` refuses a configuration
without them unless ``--insecure``; a ``tcp/`` endpoint with a TLS configuration is refused too.
``--insecure`` turns ``tls/`` endpoints into plain ``tcp/`` and drops the TLS section (debugging only).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import time
from collections.abc import Iterable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import zenoh

from bridge.keys import DEFAULT_VEHICLE, KeyExprError, Keys, keys, validate_vehicle
from foundation.errors import PeerError, UsageError

DEFAULT_ZENOH = "tls/127.0.0.1:7447"  #: the bridge's Zenoh router on the loopback layout (tcp/ with --insecure)
#: the files of ``transport/link/tls`` (a relative path is resolved beside the config file)
TLS_FILES: tuple[str, ...] = ("root_ca_certificate", "listen_private_key", "listen_certificate",
                              "connect_private_key", "connect_certificate")
ZENOH_CONFIG_ENV = "QC_ZENOH_CONFIG"  #: env default of --zenoh-config

MODES: tuple[str, ...] = ("peer", "client", "router")  #: accepted Zenoh modes
#: Zenoh link protocols accepted in endpoints (what the eclipse-zenoh wheel can be built with).
PROTOCOLS: tuple[str, ...] = ("tcp", "udp", "tls", "quic", "ws", "unixsock-stream", "unixpipe",
                              "serial", "vsock")
_ENDPOINT = re.compile(r"^(?P<proto>[a-z][a-z0-9-]*)/(?P<addr>[^?#\s]+)(?:[?#]\S*)?$")


class SessionConfigError(UsageError):
    """A Zenoh mode, endpoint or config file is not usable."""


class SessionOpenError(PeerError):
    """``zenoh.open`` failed (e.g. client mode and no router reachable)."""


def validate_endpoint(endpoint: str) -> str:
    """Return ``endpoint`` if it looks like ``<protocol>/<address>``, else raise with a hint."""
    m = _ENDPOINT.match(endpoint.strip()) if isinstance(endpoint, str) else None
    if m is None:
        hint = ""
        if isinstance(endpoint, str) and re.match(r"^[\w.\-\[\]:]+:\d+$", endpoint.strip()):
            hint = f" (did you mean 'tcp/{endpoint.strip()}'?)"
        raise SessionConfigError(f"Zenoh endpoint {endpoint!r} must be <protocol>/<address>, e.g. "
                                 f"tcp/127.0.0.1:7447{hint}")
    if m["proto"] not in PROTOCOLS:
        raise SessionConfigError(f"Zenoh endpoint {endpoint!r}: unknown protocol {m['proto']!r}; "
                                 f"known: {', '.join(PROTOCOLS)}")
    if m["proto"] in ("tcp", "udp", "tls", "quic") and not re.search(r":\d+$", m["addr"]):
        raise SessionConfigError(f"Zenoh endpoint {endpoint!r} needs a port, e.g. {m['proto']}/"
                                 f"{m['addr']}:7447")
    return endpoint.strip()


def _endpoints(values: Iterable[str] | None) -> list[str]:
    """Flatten repeated and comma-separated endpoint lists and validate each."""
    out: list[str] = []
    for v in values or ():
        out.extend(validate_endpoint(e) for e in v.split(",") if e.strip())
    return out


def _zerr(exc: BaseException) -> str:
    """A Zenoh error message without the Rust source locations it carries."""
    return re.sub(r"\s+at /\S+:\d+\.?", "", str(exc)).strip()


def _insert(conf: zenoh.Config, key: str, value: Any) -> None:
    try:
        conf.insert_json5(key, json.dumps(value))
    except zenoh.ZError as exc:
        raise SessionConfigError(f"Zenoh rejected {key} = {json.dumps(value)}: {_zerr(exc)}") from None


def build_config(
    mode: str | None = "peer",
    connect: Sequence[str] = (),
    listen: Sequence[str] | None = None,
    *,
    multicast_scouting: bool | None = False,
    gossip: bool | None = None,
    scouting_delay_ms: int | None = None,
    base: zenoh.Config | None = None,
) -> zenoh.Config:
    """Build a ``zenoh.Config``.

    ``None`` for any argument means "leave the value of ``base`` (or Zenoh's default)": e.g.
    ``listen=None`` keeps Zenoh's default listener (router ``tcp/[::]:7447``, peer
    ``tcp/[::]:0``), ``listen=[]`` listens nowhere. ``connect`` replaces the connect list when
    non-empty. ``multicast_scouting`` defaults to off (``None`` keeps an explicit value of
    ``base`` but still turns it off if ``base`` leaves it unset, where Zenoh would turn it on);
    ``gossip`` defaults to Zenoh's default (on).
    """
    conf = base if base is not None else zenoh.Config()
    if mode is not None:
        if mode not in MODES:
            raise SessionConfigError(f"Zenoh mode {mode!r} is invalid: allowed {', '.join(MODES)}")
        _insert(conf, "mode", mode)
    connect_l = _endpoints(connect)
    if connect_l:
        _insert(conf, "connect/endpoints", connect_l)
    if listen is not None:
        _insert(conf, "listen/endpoints", _endpoints(listen))
    if multicast_scouting is not None:
        _insert(conf, "scouting/multicast/enabled", bool(multicast_scouting))
    elif json.loads(conf.get_json("scouting/multicast/enabled")) is None:
        _insert(conf, "scouting/multicast/enabled", False)  # unset in base: off, not Zenoh's "on"
    if gossip is not None:
        _insert(conf, "scouting/gossip/enabled", bool(gossip))
    if scouting_delay_ms is not None:
        if scouting_delay_ms < 0:
            raise SessionConfigError(f"scouting delay {scouting_delay_ms} ms must be >= 0")
        _insert(conf, "scouting/delay", int(scouting_delay_ms))
    effective_mode = json.loads(conf.get_json("mode")) or "peer"
    if effective_mode == "client" and not json.loads(conf.get_json("connect/endpoints")):
        if not json.loads(conf.get_json("scouting/multicast/enabled")):
            raise SessionConfigError("Zenoh client mode needs a router to connect to: give --connect "
                                     "tcp/<router-host>:<port> (multicast scouting is off)")
    return conf


def _vehicle_arg(value: str) -> str:
    try:
        return validate_vehicle(value)
    except KeyExprError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _endpoint_arg(value: str) -> str:
    try:
        _endpoints([value])
    except SessionConfigError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return value


def add_zenoh_args(parser: argparse.ArgumentParser) -> None:
    """Add the shared Zenoh flags (``--mode --connect --listen --vehicle --zenoh-config
    --multicast-scouting``) to ``parser``, in an argument group of their own."""
    g = parser.add_argument_group("zenoh")
    g.add_argument("--mode", choices=MODES, default=None,
                   help="Zenoh mode (default: peer, or the mode of --zenoh-config)")
    g.add_argument("--connect", action="append", default=None, metavar="ENDPOINT", type=_endpoint_arg,
                   help="Zenoh endpoint to connect to, e.g. tls/127.0.0.1:7447 (tcp/ with --insecure) "
                        "(repeatable or comma-separated)")
    g.add_argument("--listen", action="append", default=None, metavar="ENDPOINT", type=_endpoint_arg,
                   help="Zenoh endpoint to listen on, e.g. tls/0.0.0.0:7447 (repeatable or "
                        "comma-separated; default: Zenoh's, router tcp/[::]:7447, peer tcp/[::]:0)")
    g.add_argument("--vehicle", default=DEFAULT_VEHICLE, type=_vehicle_arg, metavar="ID",
                   help=f"vehicle id used in the key expressions (default {DEFAULT_VEHICLE})")
    g.add_argument("--zenoh-config", default=os.environ.get(ZENOH_CONFIG_ENV) or None, metavar="FILE",
                   help="Zenoh JSON5 config file, e.g. the service's credentials from `quadcascade secrets init` "
                        f"(env {ZENOH_CONFIG_ENV}); --mode/--connect/--listen override it")
    g.add_argument("--multicast-scouting", action="store_true", default=None,
                   help="enable Zenoh multicast scouting (off by default; Docker has no multicast)")


def config_from_args(ns: argparse.Namespace) -> zenoh.Config:
    """The ``zenoh.Config`` described by the flags of :func:`add_zenoh_args` (and ``--insecure``:
    :func:`transport_security`)."""
    path = getattr(ns, "zenoh_config", None)
    base = load_config(path) if path else None
    mode = getattr(ns, "mode", None)
    multicast = getattr(ns, "multicast_scouting", None)
    if base is None:
        mode = mode or "peer"
        multicast = bool(multicast)
    conf = build_config(mode, getattr(ns, "connect", None) or (), getattr(ns, "listen", None),
                        multicast_scouting=multicast, base=base)
    return transport_security(conf, bool(getattr(ns, "insecure", False)))


def _has_tls(conf: zenoh.Config) -> bool:
    tls = _get(conf, "transport/link/tls") or {}
    return any(tls.get(k) for k in TLS_FILES)


def transport_security(conf: zenoh.Config, insecure: bool) -> zenoh.Config:
    """The links' protocol follows the security. Secure: a configuration with TLS takes only
    ``tls/`` endpoints (a ``tcp/`` one is a one-line error, never a silent downgrade). ``insecure``:
    plain TCP for debugging: ``tls/`` endpoints become ``tcp/``, the TLS section and the ACL's binding
    of certificate names are dropped (user/password and the ACL stay if the config has them)."""
    def plain(eps: Any) -> Any:  # a list, or Zenoh's per-mode {"router": [...], "peer": [...]}
        if isinstance(eps, dict):
            return {m: plain(v) for m, v in eps.items()}
        return [("tcp/" + e[4:]) if isinstance(e, str) and e.startswith("tls/") else e for e in eps or ()]

    mode = _get(conf, "mode") or "peer"

    def flat(eps: Any) -> list[str]:  # the endpoints of this mode
        if isinstance(eps, dict):
            return flat(eps.get(mode))
        return [str(e) for e in eps or ()]

    if insecure:
        for key in ("connect/endpoints", "listen/endpoints"):
            eps = _get(conf, key)
            if eps and plain(eps) != eps:
                _insert(conf, key, plain(eps))
        if _get(conf, "transport/link/protocols") is not None:
            _insert(conf, "transport/link/protocols", None)
        for k in TLS_FILES:
            if _get(conf, f"transport/link/tls/{k}") is not None:
                _insert(conf, f"transport/link/tls/{k}", None)
        if _get(conf, "transport/link/tls/enable_mtls") is not None:
            _insert(conf, "transport/link/tls/enable_mtls", None)
        subjects = _get(conf, "access_control/subjects")
        if subjects and any("cert_common_names" in x for x in subjects):
            _insert(conf, "access_control/subjects",
                    [{k: v for k, v in x.items() if k != "cert_common_names"} for x in subjects])
        return conf
    if _has_tls(conf):
        for key in ("connect/endpoints", "listen/endpoints"):
            other = [e for e in flat(_get(conf, key)) if not e.startswith("tls/")]
            if other:
                raise SessionConfigError(f"Zenoh endpoint {other[0]!r} is not TLS, but the configuration is: use "
                                         f"tls/{other[0].split('/', 1)[-1]} (--insecure: plain tcp, debugging only)")
    return conf


def load_config(path: str | Path) -> zenoh.Config:
    """A Zenoh config file; a relative ``transport/auth/usrpwd/dictionary_file`` or TLS file
    (:data:`TLS_FILES`) is taken relative to the file's folder (so a secrets folder can be mounted
    anywhere)."""
    try:
        conf = zenoh.Config.from_file(str(path))
    except (zenoh.ZError, OSError) as exc:
        raise SessionConfigError(f"cannot load Zenoh config file {str(path)!r}: {_zerr(exc)}") from None
    for key in ("transport/auth/usrpwd/dictionary_file", *(f"transport/link/tls/{k}" for k in TLS_FILES)):
        value = _get(conf, key)
        if isinstance(value, str) and value and not Path(value).is_absolute():
            _insert(conf, key, str(Path(path).resolve().parent / value))
    return conf


def _get(conf: zenoh.Config, key: str) -> Any:
    try:
        return json.loads(conf.get_json(key))
    except (zenoh.ZError, ValueError):
        return None


RESEED_HINT = ("run `quadcascade secrets init DIR --keep` to add them (a set made before TLS), or --insecure "
               "(plain tcp, debugging only)")


def _tls_line(conf: zenoh.Config, mode: str) -> str | None:
    """How the links are secured (``None``: no TLS); a one-line error if a TLS file is missing or
    mutual TLS is half configured."""
    tls = _get(conf, "transport/link/tls") or {}
    if not any(tls.get(k) for k in TLS_FILES):
        return None
    side = "listen" if mode == "router" else "connect"
    need = ["root_ca_certificate", f"{side}_private_key", f"{side}_certificate"]
    missing = [k for k in need if not tls.get(k)]
    if missing or tls.get("enable_mtls") is not True:
        what = ", ".join(f"transport/link/tls/{k}" for k in missing) or "transport/link/tls/enable_mtls: true"
        raise SessionConfigError(f"the Zenoh {mode} configuration has TLS without {what}: mutual TLS needs the CA, "
                                 f"the {side} key and certificate; {RESEED_HINT}")
    for k in need:
        if not Path(tls[k]).is_file():
            raise SessionConfigError(f"Zenoh TLS file {tls[k]!r} ({k}) does not exist; {RESEED_HINT}")
    return f"mutual TLS (certificate {Path(tls[need[2]]).stem!r}, CA {Path(tls['root_ca_certificate']).name})"


def check_security(conf: zenoh.Config, insecure: bool = False) -> str:
    """One start-up line saying how this session is secured; a one-line :class:`SessionConfigError`
    if it is not (a router without TLS, required authentication and an ACL that denies by default, a
    client without TLS or credentials) and ``insecure`` is not set. (With ``insecure`` the config
    has been through :func:`transport_security`: plain tcp.)"""
    mode = _get(conf, "mode") or "peer"
    user = _get(conf, "transport/auth/usrpwd/user")
    password = _get(conf, "transport/auth/usrpwd/password")
    dictionary = _get(conf, "transport/auth/usrpwd/dictionary_file")
    acl = _get(conf, "access_control") or {}
    hint = (f"give --zenoh-config FILE (or {ZENOH_CONFIG_ENV}) from `quadcascade secrets init DIR` "
            "(`quadcascade run` makes its own), or --insecure (debugging only)")
    tls = _tls_line(conf, mode)
    plain = "plain TCP, NOT encrypted (--insecure: debugging only)"
    if mode == "router":
        secured = bool(dictionary) and acl.get("enabled") is True and acl.get("default_permission") == "deny"
        if secured:
            try:
                users = sum(1 for ln in Path(dictionary).read_text().splitlines() if ":" in ln)
            except OSError as exc:
                raise SessionConfigError(f"Zenoh credentials file {dictionary!r}: {exc}") from None
            line = (f"Zenoh authentication required (user/password, {users} users), access control on "
                    f"({len(acl.get('rules', []))} rules, everything else denied)")
            if tls is not None:
                return f"{line}, over {tls}"
            if insecure:
                return f"{line}, {plain}"
            raise SessionConfigError(f"the Zenoh router configuration has no TLS certificates "
                                     f"(transport/link/tls); {RESEED_HINT}")
        what = ("authentication (transport/auth/usrpwd/dictionary_file)" if not dictionary
                else "an access_control that denies by default")
    else:
        if user and password:
            line = f"Zenoh authenticated as {user!r} (user/password)"
            if tls is not None:
                return f"{line}, over {tls}"
            if insecure:
                return f"{line}, {plain}"
            raise SessionConfigError(f"the Zenoh {mode} configuration has no TLS certificates "
                                     f"(transport/link/tls); {RESEED_HINT}")
        what = "credentials (transport/auth/usrpwd user and password)"
    if insecure:
        return "Zenoh UNAUTHENTICATED, no access control, plain TCP (--insecure: debugging only)"
    raise SessionConfigError(f"the Zenoh {mode} configuration has no {what}: {hint}")


#: the services that hold Zenoh identities (the bridge is the router itself) and the fault
#: harness's read-only observer
ZENOH_USERS: tuple[str, ...] = ("position", "attitude", "observer")


def rights(k: Keys, insider: bool = False) -> dict[str, dict[str, list[str]]]:
    """Per Zenoh user: the keys it may ``put`` and those it may ``subscribe`` to.

    ``insider`` adds the fault harness's identity that may put anything a service may (it plays
    a compromised service, to test the acceptance windows behind the ACL; only ever in runs with
    such forgeries)."""
    r = {
        "position": {"put": [k.reference, k.event("position"), k.metric("position")],
                     "subscribe": [k.state, k.control, k.setpoint]},
        "attitude": {"put": [k.event("attitude"), k.metric("attitude"), k.gcs_down, k.setpoint],
                     "subscribe": [k.reference, k.gcs_up]},
        "observer": {"put": [], "subscribe": [k.all]},
    }
    if insider:
        r["insider"] = {"put": [k.state, k.reference, k.control], "subscribe": []}
    return r


def access_control(k: Keys, insider: bool = False, tls: bool = False) -> dict[str, Any]:
    """The router's ``access_control`` section: default deny; each user puts only its keys
    (ingress), subscribes only to its keys, and receives only those (egress). ``tls``: a subject is
    its user name *and* its certificate's common name (one identity's certificate with another's
    password gets nothing)."""
    rules: list[dict[str, Any]] = []
    subjects: list[dict[str, Any]] = []
    policies: list[dict[str, Any]] = []
    for user, r in rights(k, insider).items():
        ids = []
        if r["put"]:
            rules.append({"id": f"{user}-put", "permission": "allow", "flows": ["ingress"], "messages": ["put"],
                          "key_exprs": r["put"]})
            # a publisher sends only when it hears of a subscriber: it may learn of this vehicle's subscribers
            # (the bridge's are wildcards, e.g. metrics/**, which a rule on metrics/attitude would not cover)
            rules.append({"id": f"{user}-matching", "permission": "allow", "flows": ["egress"],
                          "messages": ["declare_subscriber"], "key_exprs": [k.all]})
            ids += [f"{user}-put", f"{user}-matching"]
        if r["subscribe"]:
            rules.append({"id": f"{user}-subscribe", "permission": "allow", "flows": ["ingress"],
                          "messages": ["declare_subscriber"], "key_exprs": r["subscribe"]})
            rules.append({"id": f"{user}-receive", "permission": "allow", "flows": ["egress"], "messages": ["put"],
                          "key_exprs": r["subscribe"]})
            ids += [f"{user}-subscribe", f"{user}-receive"]
        subjects.append({"id": user, "usernames": [user], **({"cert_common_names": [user]} if tls else {})})
        policies.append({"id": user, "rules": ids, "subjects": [user]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
            "policies": policies}


def keys_from_args(ns: argparse.Namespace) -> Keys:
    """The :class:`bridge.keys.Keys` of ``--vehicle``."""
    return keys(getattr(ns, "vehicle", DEFAULT_VEHICLE))


def describe(conf: zenoh.Config) -> str:
    """One line: mode, connect and listen endpoints, scouting (for start-up logs)."""
    def get(key: str) -> Any:
        return json.loads(conf.get_json(key))
    return (f"zenoh mode={get('mode') or 'peer'} connect={get('connect/endpoints')} "
            f"listen={get('listen/endpoints')} multicast={get('scouting/multicast/enabled')} "
            f"gossip={get('scouting/gossip/enabled')}")


@contextmanager
def open_session(conf: zenoh.Config) -> Iterator[zenoh.Session]:
    """Open a Zenoh session for the ``with`` block and close it afterwards, even on error."""
    try:
        session = zenoh.open(conf)
    except zenoh.ZError as exc:
        raise SessionOpenError(f"cannot open Zenoh session ({describe(conf)}): {_zerr(exc)}") from None
    try:
        yield session
    finally:
        session.close()


def wait_for_remote(session: zenoh.Session, timeout: float = 5.0, poll: float = 0.01) -> bool:
    """Wait until ``session`` is connected to at least one router or peer; False on timeout."""
    deadline = time.monotonic() + timeout
    while True:
        info = session.info
        if info.routers_zid() or info.peers_zid():
            return True
        if time.monotonic() >= deadline:
            return False
        time.sleep(poll)


def zenoh_default(ns: argparse.Namespace, attr: str) -> None:
    """Give ``--connect`` / ``--listen`` the loopback router endpoint when the flag is absent.

    (A default list in the parser would be appended to by the flag, not replaced.)
    """
    if getattr(ns, attr) is None:
        setattr(ns, attr, [DEFAULT_ZENOH])


def open_retrying(ns: argparse.Namespace, timeout: float) -> zenoh.Session:
    """Open the Zenoh session the flags describe, retrying until ``timeout`` s (router not up yet)."""
    deadline = time.monotonic() + timeout
    while True:
        conf = config_from_args(ns)
        try:
            return zenoh.open(conf)
        except zenoh.ZError as exc:
            if time.monotonic() > deadline:
                user = _get(conf, "transport/auth/usrpwd/user")
                auth = f", and does it accept the credentials of {user!r}" if user else ""
                raise PeerError(f"cannot reach Zenoh ({describe(conf)}) within {timeout:g} s: is the bridge "
                                f"(the router) running{auth}? ({_zerr(exc).splitlines()[0][:120]})") from None
            time.sleep(0.2)
