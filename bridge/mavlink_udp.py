"""Thin UDP links for MAVLink: pymavlink-style endpoint strings, non-blocking sockets.

:func:`parse_endpoint` reads ``udpin:HOST:PORT`` (bind, answer the last sender) and
``udpout:HOST:PORT`` (send to HOST:PORT from an ephemeral port, receive the answers there).
:class:`UdpLink` / :class:`MavConnection` are plain sockets with a ``select`` timeout, not
``mavutil`` connections (those keep a stream buffer across datagrams and other implicit state
that we do not want in a 1 kHz lockstep request/reply loop).
"""

from __future__ import annotations

import select
import socket
import time
from collections.abc import Callable, Iterable
from typing import Any, NamedTuple

from bridge.mavlink_codec import MavCodec, Signing
from bridge.mavlink_mapping import Component, MAVLinkMessage
from foundation.errors import UsageError
from foundation.impairment import Impairment
from foundation.rejects import RejectCounter

#: defaults of the loopback layout; the launcher picks free ports instead
DEFAULT_PLANT_LISTEN = "udpin:127.0.0.1:14560"  #: plant <- actuator commands
DEFAULT_ATTITUDE_LISTEN = "udpin:127.0.0.1:14561"  #: attitude <- plant state
DEFAULT_BRIDGE_LISTEN = "udpin:127.0.0.1:14562"  #: bridge <- plant telemetry
GCS_PORT = 14550  #: ground-station UDP port (MAVProxy / QGroundControl)


def udpout(udpin: str) -> str:
    """The sending endpoint that reaches a listening one: ``udpin:H:P`` -> ``udpout:H:P``."""
    return "udpout:" + udpin.split(":", 1)[1]

# --------------------------------------------------------------------------------------------
# UDP endpoints


class EndpointError(UsageError):
    """A MAVLink endpoint string is malformed or unsupported."""


class Endpoint(NamedTuple):
    """A parsed endpoint: ``kind`` is ``"udpin"`` (bind, answer the last sender) or ``"udpout"``
    (send to host:port)."""

    kind: str
    host: str
    port: int


_KIND_ALIASES = {"udpin": "udpin", "udp": "udpin", "udpout": "udpout"}


def parse_endpoint(s: str) -> Endpoint:
    """Parse ``udpin:HOST:PORT`` / ``udpout:HOST:PORT`` (``udp:`` = ``udpin:``, pymavlink's
    meaning; IPv6 hosts in brackets: ``udpin:[::1]:14560``)."""
    usage = "use udpin:HOST:PORT (listen) or udpout:HOST:PORT (send), e.g. udpin:0.0.0.0:14560"
    if not isinstance(s, str) or ":" not in s:
        raise EndpointError(f"MAVLink endpoint {s!r} is malformed: {usage}")
    kind, rest = s.strip().split(":", 1)
    kind = kind.lower()
    if kind not in _KIND_ALIASES:
        raise EndpointError(f"MAVLink endpoint {s!r}: unsupported kind {kind!r} (only UDP is supported); "
                            f"{usage}")
    if rest.startswith("["):
        close = rest.find("]")
        if close < 0 or rest[close + 1:close + 2] != ":":
            raise EndpointError(f"MAVLink endpoint {s!r}: IPv6 host must be [ADDR]:PORT; {usage}")
        host, port_s = rest[1:close], rest[close + 2:]
    else:
        if rest.count(":") != 1:
            raise EndpointError(f"MAVLink endpoint {s!r} must have exactly HOST:PORT after "
                                f"'{kind}:'; {usage}")
        host, port_s = rest.split(":")
    if not host:
        raise EndpointError(f"MAVLink endpoint {s!r} has no host; {usage}")
    if not port_s.isdigit():
        raise EndpointError(f"MAVLink endpoint {s!r}: port {port_s!r} is not a number; {usage}")
    port = int(port_s)
    kind = _KIND_ALIASES[kind]
    lo = 0 if kind == "udpin" else 1  # udpin port 0 = any free port
    if not lo <= port <= 65535:
        raise EndpointError(f"MAVLink endpoint {s!r}: port {port} outside [{lo}, 65535]")
    return Endpoint(kind, host, port)


def _addrinfo(host: str, port: int) -> tuple[int, tuple[Any, ...]]:
    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_DGRAM)
    except socket.gaierror as exc:
        raise EndpointError(f"cannot resolve host {host!r}: {exc}") from None
    family, _, _, _, addr = infos[0]
    return family, addr


class UdpLink:
    """One UDP socket following an :class:`Endpoint`; non-blocking, ``select``-based timeouts.

    ``udpin`` binds HOST:PORT and sends to whoever sent the last datagram (or ``remote``);
    ``udpout`` sends to HOST:PORT from an ephemeral port and receives the replies there.
    """

    RCVBUF = 1 << 22  #: requested receive buffer, bytes

    def __init__(self, endpoint: str | Endpoint, *, remote: tuple[str, int] | None = None) -> None:
        ep = parse_endpoint(endpoint) if isinstance(endpoint, str) else endpoint
        self.endpoint = ep
        self._unresolved = False  # udpout to a host name that does not resolve yet (a container not up)
        self._next_resolve = 0.0
        try:
            family, addr = _addrinfo(ep.host, ep.port)
        except EndpointError:
            if ep.kind != "udpout":
                raise
            family, addr = socket.AF_INET, ("0.0.0.0", 0)
            self._unresolved = True
        self._sock = socket.socket(family, socket.SOCK_DGRAM)
        try:
            try:
                self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, self.RCVBUF)
            except OSError:
                pass
            if ep.kind == "udpin":
                self._sock.bind(addr)
                self.remote: tuple[Any, ...] | None = _addrinfo(*remote)[1] if remote else None
            else:
                self._sock.bind(("::", 0) if family == socket.AF_INET6 else ("0.0.0.0", 0))
                self.remote = None if self._unresolved else addr
        except OSError as exc:
            self._sock.close()
            raise EndpointError(f"cannot open {ep.kind}:{ep.host}:{ep.port}: {exc}") from None
        self._sock.setblocking(False)
        self.sender: tuple[Any, ...] | None = None  #: the address the last datagram received came from

    @property
    def local_address(self) -> tuple[Any, ...]:
        """The bound (host, port) (useful with ``udpin:...:0``)."""
        return tuple(self._sock.getsockname())

    def fileno(self) -> int:
        """The socket's file descriptor (for ``select``)."""
        return self._sock.fileno()

    def send(self, data: bytes) -> bool:
        """Send one datagram to the remote; False if no remote is known yet or it is unreachable.

        A ``udpout`` host name that did not resolve (its container not started yet) is looked up
        again, at most once a second, until it does.
        """
        if self.remote is None and self._unresolved and time.monotonic() >= self._next_resolve:
            self._next_resolve = time.monotonic() + 1.0
            try:
                family, addr = _addrinfo(self.endpoint.host, self.endpoint.port)
            except EndpointError:
                return False
            if family == self._sock.family:
                self.remote, self._unresolved = addr, False
        if self.remote is None:
            return False
        try:
            self._sock.sendto(data, self.remote)
        except (BlockingIOError, ConnectionRefusedError, InterruptedError):
            return False
        return True

    def recv(self, timeout: float | None = 0.0) -> bytes | None:
        """One datagram, waiting up to ``timeout`` s (0 = poll, None = forever); None if none."""
        while True:
            try:
                data, addr = self._sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                if timeout == 0.0:
                    return None
                ready, _, _ = select.select([self._sock], [], [], timeout)
                if not ready:
                    return None
                timeout = 0.0  # readable now: one more try, then give up
                continue
            except ConnectionRefusedError:  # ICMP port-unreachable from an earlier send
                continue
            self.sender = addr
            if self.endpoint.kind == "udpin":
                self.remote = addr
            return data

    def close(self) -> None:
        """Close the socket (idempotent)."""
        self._sock.close()

    def __enter__(self) -> UdpLink:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class MavConnection:
    """A :class:`UdpLink` plus a :class:`MavCodec`: send messages, receive validated messages
    (``signing``, ``senders``, ``refuse_unsigned``: see :class:`MavCodec`); ``link``: makes a link
    that stands in for the UDP link of ``endpoint`` (:class:`bridge.tlog.TeeLink`), after the codec."""

    def __init__(self, endpoint: str | Endpoint | None, component: Component, counter: RejectCounter | None = None,
                 *, remote: tuple[str, int] | None = None, impairment: Impairment[bytes] | None = None,
                 signing: Signing | None = None, senders: Iterable[tuple[int, int]] | None = None,
                 refuse_unsigned: frozenset[int] = frozenset(), link: Callable[[], Any] | None = None) -> None:
        # the codec first: its start (MavCodec.since) is before the socket can receive anything
        self.codec = MavCodec(component, counter, signing=signing, senders=senders, refuse_unsigned=refuse_unsigned)
        if link is None:
            if endpoint is None:
                raise EndpointError("a MAVLink connection needs an endpoint or a link")
            self.link = UdpLink(endpoint, remote=remote)
        else:
            self.link = link()
        #: the fault harness's loss / delay at this receiver (None or inactive: none)
        self.impairment = impairment if impairment is not None and impairment.active else None
        #: wall-clock time (ns) the first datagram of the last :meth:`poll` was in hand (foundation.hops)
        self.rx_ns = 0

    @property
    def counter(self) -> RejectCounter:
        """Accepted / rejected counts of everything received."""
        return self.codec.counter

    def send(self, *msgs: MAVLinkMessage) -> bool:
        """Send ``msgs`` in one datagram."""
        return self.link.send(self.codec.pack(*msgs))

    def recv(self, timeout: float | None = 0.0) -> list[MAVLinkMessage]:
        """The valid messages of one datagram (waiting up to ``timeout`` s); [] if none."""
        if self.impairment is not None:
            return self.poll(timeout)
        data = self.link.recv(timeout)
        return [] if data is None else self.codec.parse(data)

    def poll(self, timeout: float | None = 0.0) -> list[MAVLinkMessage]:
        """Wait up to ``timeout`` s for a datagram, then drain all queued ones; their messages."""
        if self.impairment is not None:
            return self._poll_impaired(timeout)
        out: list[MAVLinkMessage] = []
        data = self.link.recv(timeout)
        if data is not None:
            self.rx_ns = time.time_ns()
        while data is not None:
            out.extend(self.codec.parse(data))
            data = self.link.recv(0.0)
        return out

    def next_due_in(self) -> float | None:
        """Seconds until a delayed datagram is due (None without a delay line or if none waits)."""
        return None if self.impairment is None else self.impairment.next_due_in()

    def _poll_impaired(self, timeout: float | None) -> list[MAVLinkMessage]:
        imp = self.impairment
        assert imp is not None
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            left = None if deadline is None else max(0.0, deadline - time.monotonic())
            due_in = imp.next_due_in()
            wait = due_in if left is None else (left if due_in is None else min(left, due_in))
            data = self.link.recv(wait)
            while data is not None:
                imp.push(data)
                data = self.link.recv(0.0)
            ready = imp.due()
            if ready:
                self.rx_ns = time.time_ns()
            if ready or (deadline is not None and time.monotonic() >= deadline):
                out: list[MAVLinkMessage] = []
                for d in ready:
                    out.extend(self.codec.parse(d))
                return out

    def close(self) -> None:
        """Close the socket."""
        self.link.close()

    def __enter__(self) -> MavConnection:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

