"""The wires as links of the service loop (:class:`foundation.runtime.Link`): a MAVLink UDP
endpoint and a Zenoh subscription, and the Zenoh start-up the stages and the bridge share.

* :class:`MavLink`: ``recv`` drains the socket (through the link's fault-injection delay line,
  if any) and returns the validated MAVLink messages; ``fileno`` is the socket's.
* :class:`ZenohLink`: the subscription's callback queues each payload and wakes the loop
  (:attr:`foundation.runtime.Runtime.waker`); ``recv`` returns the queued payloads in order,
  through the receiver's delay line (``--inject``) if one is given.
"""

from __future__ import annotations

import argparse
import functools
from collections import deque
from collections.abc import Callable
from typing import Any

import zenoh

from bridge.keys import Keys
from bridge.mavlink_udp import MavConnection
from bridge.session import check_security, config_from_args, keys_from_args, open_retrying
from foundation.impairment import Impairment
from foundation.runtime import Runtime

_NONE: tuple[()] = ()


class MavLink:
    """A :class:`MavConnection` as a link of the loop (``conn``: for sending on it too)."""

    def __init__(self, conn: MavConnection) -> None:
        self.conn = conn
        self.fileno = conn.link.fileno
        self.recv = functools.partial(conn.poll, 0.0)  # bound once: no layer of ours per datagram
        if conn.impairment is not None:  # a delay line (--inject): the loop also wakes when it is due
            self.due_in = conn.next_due_in
        self.close = conn.close


class ZenohLink:
    """A Zenoh subscription to ``key`` as a link; ``line``: the receiver's loss / delay."""

    def __init__(self, session: zenoh.Session, key: str, rt: Runtime, line: Impairment[bytes] | None = None) -> None:
        self._queue: deque[bytes] = deque()
        self._wake = rt.waker.wake
        self._line = line if line is not None and line.active else None
        if self._line is not None:
            self.due_in = self._line.next_due_in
        self._sub = session.declare_subscriber(key, self._on_sample)

    def _on_sample(self, sample: zenoh.Sample) -> None:  # a Zenoh thread
        self._queue.append(sample.payload.to_bytes())
        self._wake()

    def fileno(self) -> int:
        return -1  # woken through the runtime's waker

    def recv(self) -> list[bytes] | tuple[()]:
        q, line = self._queue, self._line
        if line is None:
            if not q:
                return _NONE
            return [q.popleft() for _ in range(len(q))]
        while q:
            line.push(q.popleft())
        return line.due()

    def close(self) -> None:
        self._sub.undeclare()


def listen(session: zenoh.Session, key: str, rt: Runtime, on_sample: Any) -> None:
    """A subscription whose callback acts at once on Zenoh's thread (no route; undeclared at the end)."""
    sub = session.declare_subscriber(key, on_sample)
    rt.closing(sub.undeclare)


def zenoh_start(ns: argparse.Namespace) -> tuple[Keys, str]:
    """The Zenoh side of a service's start-up, before anything opens: its keys and its security
    (no credentials: one line, exit 2)."""
    return keys_from_args(ns), check_security(config_from_args(ns), ns.insecure)


def open_zenoh(ns: argparse.Namespace, rt: Runtime) -> zenoh.Session:
    """The service's Zenoh session (retrying until ``--peer-timeout``; closed at the end, after its links)."""
    session = open_retrying(ns, rt.spec.peer_timeout)
    rt.closing(session.close)
    return session


def publisher(session: zenoh.Session, key: str) -> Callable[[bytes], Any]:
    """A Zenoh publisher's ``put`` (the output of a route)."""
    return session.declare_publisher(key).put
