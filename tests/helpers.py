"""Helpers shared by the system tests (imported as ``helpers``; pytest puts tests/ on the path)."""

from __future__ import annotations

import contextlib
import time
import warnings
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

from foundation import errors

#: the repository's root (tests live in folders below tests/)
ROOT = Path(__file__).resolve().parents[1]


def wait_for_line(path: Path, text: str, timeout: float = 30.0, poll: float = 0.05) -> None:
    """Wait until the file at ``path`` contains ``text``; fail the test after ``timeout`` s."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if path.exists() and text in path.read_text(errors="replace"):
            return
        time.sleep(poll)
    pytest.fail(f"{path} never said {text!r}")


def rejected_by(m: dict[str, Any], service: str) -> dict[str, int]:
    """One service's refused inputs in a run's metrics, by reason (its nested ``rejected`` counts summed)."""
    stats = m["plant_stats"] if service == "plant" else m["services"][service]
    out: dict[str, int] = {}

    def add(v: Any) -> None:
        for k, n in v.items():
            if isinstance(n, dict):
                add(n)
            else:
                out[k] = out.get(k, 0) + n
    add(stats["rejected"])
    return out


#: what a starved host explains beside its own verdict: solves it slowed past h_p
STARVED_HOST = ("host_overloaded", "overruns")


def flight_kinds(m: dict[str, Any]) -> list[str]:
    """A run's verdict kinds, in order, without those a starved host explains (:data:`STARVED_HOST`): on a
    host that did not keep real time (``host_overloaded``, a true verdict: another job starved it) they
    are set aside, with a warning in pytest's summary; the rest are the flight's own."""
    got = list(dict.fromkeys(r["kind"] for r in m["verdict"]["reasons"]))
    if "host_overloaded" not in got:
        return got
    warnings.warn(f"the host did not keep real time in this run: {m['verdict']['reasons'][0]['detail'][:300]}",
                  stacklevel=3)
    return [k for k in got if k not in STARVED_HOST]


def flight_verdict(rc: int, m: dict[str, Any], kinds: list[str], code: int = errors.EXIT_OK, *,
                   first: bool = False) -> None:
    """Assert a realtime run's verdict: its flight's kinds (:func:`flight_kinds`), in order, are ``kinds``
    (``first``: begin with them) and its exit code ``code``, or on a starved host ``host_overloaded``'s."""
    flight = flight_kinds(m)
    if "host_overloaded" in (r["kind"] for r in m["verdict"]["reasons"]):
        code = errors.EXIT_HOST_OVERLOADED
    assert (flight[:len(kinds)] if first else flight) == kinds and rc == code, (rc, m["verdict"])


@contextlib.contextmanager
def acl_router(folder: Path) -> Iterator[tuple[Any, Callable[[str], Any], Any]]:
    """A fresh secrets set in ``folder``, the bridge's Zenoh router on a free loopback TLS port with its
    ACL, and ``client(identity)`` opening a session as one of the set's identities: ``(router, client,
    keys)``; every session closed at the end."""
    import socket

    import zenoh

    from bridge.keys import keys
    from bridge.session import build_config, load_config
    from quadcascade import secrets
    from quadcascade.launch import free_ports

    s = secrets.init(folder)
    endpoint = f"tls/127.0.0.1:{free_ports(socket.SOCK_STREAM, 1)[0]}"
    router = zenoh.open(build_config("router", [], [endpoint], scouting_delay_ms=0,
                                     base=load_config(s.zenoh("bridge"))))
    sessions: list[Any] = []

    def client(identity: str) -> Any:
        sessions.append(zenoh.open(build_config("client", [endpoint], [], base=load_config(s.zenoh(identity)))))
        return sessions[-1]

    try:
        yield router, client, keys()
    finally:
        for c in sessions:
            c.close()
        router.close()
