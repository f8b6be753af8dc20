"""bridge.session: config building, CLI flags, and two real Zenoh sessions on loopback."""

from __future__ import annotations

import argparse
import json
import socket
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

zenoh = pytest.importorskip("zenoh")

from bridge.keys import keys  # noqa: E402
from bridge.messages import StateMsg, encode, try_decode  # noqa: E402
from bridge.session import (  # noqa: E402
    DEFAULT_ZENOH,
    SessionConfigError,
    SessionOpenError,
    add_zenoh_args,
    build_config,
    config_from_args,
    describe,
    keys_from_args,
    open_retrying,
    open_session,
    validate_endpoint,
    wait_for_remote,
    zenoh_default,
)
from foundation.errors import PeerError  # noqa: E402
from foundation.rejects import RejectCounter  # noqa: E402
from foundation.state import Prediction  # noqa: E402


def free_tcp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def get(conf: object, key: str) -> object:
    return json.loads(conf.get_json(key))  # type: ignore[attr-defined]


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser()
    add_zenoh_args(p)
    return p


def reference() -> Prediction:
    rng = np.random.default_rng(5)
    X = rng.normal(size=(31, 13))
    X[:, 6:10] /= np.linalg.norm(X[:, 6:10], axis=1, keepdims=True)
    return Prediction(300, time.time_ns(), 0.3, X[0], X, rng.normal(size=(30, 4)), 3.25)


# ---------------------------------------------------------------------------- config


def test_defaults_turn_multicast_off() -> None:
    conf = build_config()
    assert get(conf, "mode") == "peer"
    assert get(conf, "scouting/multicast/enabled") is False
    assert get(conf, "connect/endpoints") == []


def test_build_config_values() -> None:
    conf = build_config("router", ["tcp/127.0.0.1:7447,tcp/10.0.0.2:7447"], ["tcp/0.0.0.0:7447"],
                        gossip=False, scouting_delay_ms=0)
    assert get(conf, "mode") == "router"
    assert get(conf, "connect/endpoints") == ["tcp/127.0.0.1:7447", "tcp/10.0.0.2:7447"]
    assert get(conf, "listen/endpoints") == ["tcp/0.0.0.0:7447"]
    assert get(conf, "scouting/gossip/enabled") is False
    assert get(conf, "scouting/delay") == 0
    assert "mode=router" in describe(conf)


@pytest.mark.parametrize(("endpoint", "match"), [
    ("127.0.0.1:7447", "did you mean 'tcp/127.0.0.1:7447'"),
    ("foo/127.0.0.1:7447", "unknown protocol"),
    ("tcp/127.0.0.1", "needs a port"),
    ("tcp/", "must be <protocol>/<address>"),
])
def test_bad_endpoints(endpoint: str, match: str) -> None:
    with pytest.raises(SessionConfigError, match=match):
        validate_endpoint(endpoint)
    with pytest.raises(SystemExit):
        parser().parse_args(["--connect", endpoint])


def test_bad_mode_and_client_without_router() -> None:
    with pytest.raises(SessionConfigError, match="mode"):
        build_config("bogus")
    with pytest.raises(SessionConfigError, match="--connect"):
        build_config("client")
    with pytest.raises(SystemExit):
        parser().parse_args(["--mode", "bogus"])


def test_cli_flags() -> None:
    ns = parser().parse_args(["--mode", "client", "--connect", "tcp/127.0.0.1:7447", "--connect",
                              "tcp/127.0.0.2:7447", "--vehicle", "uav3"])
    conf = config_from_args(ns)
    assert get(conf, "mode") == "client"
    assert get(conf, "connect/endpoints") == ["tcp/127.0.0.1:7447", "tcp/127.0.0.2:7447"]
    assert get(conf, "scouting/multicast/enabled") is False
    assert keys_from_args(ns).state == "quadcascade/uav3/state"
    ns = parser().parse_args([])
    assert ns.vehicle == "uav0" and get(config_from_args(ns), "mode") == "peer"
    assert get(config_from_args(parser().parse_args(["--multicast-scouting"])),
               "scouting/multicast/enabled") is True
    with pytest.raises(SystemExit):
        parser().parse_args(["--vehicle", "a/b"])


def test_config_file_is_overridden_by_flags(tmp_path: Path) -> None:
    f = tmp_path / "z.json5"
    f.write_text('{ mode: "client", connect: { endpoints: ["tcp/127.0.0.1:1"] },'
                 ' scouting: { multicast: { enabled: true } } }')
    conf = config_from_args(parser().parse_args(["--zenoh-config", str(f)]))
    assert get(conf, "mode") == "client" and get(conf, "scouting/multicast/enabled") is True
    conf = config_from_args(parser().parse_args(["--zenoh-config", str(f), "--mode", "peer",
                                                 "--connect", "tcp/127.0.0.1:2"]))
    assert get(conf, "mode") == "peer" and get(conf, "connect/endpoints") == ["tcp/127.0.0.1:2"]
    g = tmp_path / "plain.json5"
    g.write_text('{ mode: "peer" }')  # says nothing about scouting: still off
    assert get(config_from_args(parser().parse_args(["--zenoh-config", str(g)])),
               "scouting/multicast/enabled") is False
    with pytest.raises(SessionConfigError, match="cannot load"):
        config_from_args(parser().parse_args(["--zenoh-config", str(tmp_path / "missing.json5")]))


def test_client_open_failure_is_clear() -> None:
    conf = build_config("client", [f"tcp/127.0.0.1:{free_tcp_port()}"])
    with pytest.raises(SessionOpenError, match="cannot open Zenoh session"):
        with open_session(conf):
            pass
    ns = parser().parse_args(["--mode", "client", "--connect", f"tcp/127.0.0.1:{free_tcp_port()}"])
    with pytest.raises(PeerError, match="is the bridge"):
        open_retrying(ns, 0.0)


def test_zenoh_default_fills_only_an_absent_flag() -> None:
    ns = parser().parse_args([])
    zenoh_default(ns, "connect")
    zenoh_default(ns, "listen")
    assert ns.connect == ns.listen == [DEFAULT_ZENOH]
    ns = parser().parse_args(["--connect", "tcp/10.0.0.2:7447"])
    zenoh_default(ns, "connect")
    assert ns.connect == ["tcp/10.0.0.2:7447"]


# ---------------------------------------------------------------------------- two sessions


@pytest.fixture
def router_endpoint() -> str:
    return f"tcp/127.0.0.1:{free_tcp_port()}"


@pytest.fixture
def router(router_endpoint: str) -> Iterator[object]:
    with open_session(build_config("router", (), [router_endpoint], scouting_delay_ms=0)) as s:
        yield s
    assert s.is_closed()


def _exchange(sub_session: object, pub_session: object, key: str, payload: bytes,
              timeout: float = 5.0) -> list[bytes]:
    got: list[bytes] = []
    done = threading.Event()

    def on_sample(sample: object) -> None:
        got.append(sample.payload.to_bytes())  # type: ignore[attr-defined]
        done.set()

    sub = sub_session.declare_subscriber(key, on_sample)  # type: ignore[attr-defined]
    pub = pub_session.declare_publisher(key)  # type: ignore[attr-defined]
    deadline = time.monotonic() + timeout
    while not done.is_set() and time.monotonic() < deadline:  # the subscription may need a moment
        pub.put(payload)
        done.wait(0.05)
    pub.undeclare()
    sub.undeclare()
    return got


@pytest.mark.parametrize("mode", ["peer", "client"])
def test_reference_over_loopback(router: object, router_endpoint: str, mode: str) -> None:
    k = keys("uav0")
    ref = reference()
    with open_session(build_config(mode, [router_endpoint], [], scouting_delay_ms=0)) as other:
        assert wait_for_remote(other, 5.0)
        got = _exchange(router, other, k.reference, encode(ref))
    assert got, "no sample within 5 s"
    c = RejectCounter()
    back = try_decode(got[0], c, Prediction)
    assert back is not None and encode(back) == encode(ref) and c.accepted == 1


def test_open_retrying_reaches_the_router(router: object, router_endpoint: str) -> None:
    ns = parser().parse_args(["--mode", "client", "--connect", router_endpoint])
    session = open_retrying(ns, 5.0)
    try:
        assert wait_for_remote(session, 5.0)
    finally:
        session.close()


def test_state_both_directions_and_wildcard(router: object, router_endpoint: str) -> None:
    k = keys("uav1")
    state = StateMsg(7, 0, np.r_[np.zeros(6), 1.0, np.zeros(6)])
    with open_session(build_config("peer", [router_endpoint], [], scouting_delay_ms=0)) as peer:
        assert wait_for_remote(peer, 5.0)
        got = _exchange(peer, router, k.all, encode(state))  # router -> peer, subscribe to **
        assert got and try_decode(got[0]) == state


def test_peer_started_before_listener_connects_later(router_endpoint: str) -> None:
    """Peer mode retries its connect endpoint: start order does not matter."""
    with open_session(build_config("peer", [router_endpoint], [], scouting_delay_ms=0)) as early:
        time.sleep(0.3)  # the first connection attempt fails
        assert not early.info.routers_zid()
        with open_session(build_config("router", (), [router_endpoint], scouting_delay_ms=0)) as late:
            assert wait_for_remote(early, 5.0)
            got = _exchange(late, early, keys().state, b"x" * 8)
    assert got == [b"x" * 8]
