"""The flight's MAVLink telemetry log, ``flight.tlog``: the ground-station stream as it left the bridge.

The standard tlog format (MAVProxy's, QGroundControl's, pymavlink's ``mavlogfile``): each record is
an 8-byte big-endian count of microseconds since the UNIX epoch (when the bridge sent it), then
one raw MAVLink frame. :class:`TelemetryLog` writes every frame of every datagram
:class:`bridge.relay.GroundStation` sends -- the vehicle's telemetry, the bridge's heartbeat, the
attitude stage's ``gcs/down`` frames -- through :class:`TeeLink` (made by :func:`tee`), which
stands in for its UDP link: the datagram goes to the ground station if there is one (``--gcs``) and into the log in
any case. The stream is the bridge's own (20 Hz telemetry, 1 Hz heartbeats, wall clock), so the
log adds nothing to the 500 Hz loop. Frames with a signature (``--gcs-key``) are logged as sent.
"""

from __future__ import annotations

import struct
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import IO, Any, Protocol

from pymavlink.dialects.v20 import common as mavlink

from bridge.mavlink_udp import UdpLink

TLOG = "flight.tlog"  #: its name in the results folder
STX_V1, STX_V2 = 0xFE, 0xFD
_SIGNED = 0x01  #: MAVLink 2 incompat flag: a 13-byte signature follows the checksum
_STAMP = struct.Struct(">Q")


def frames(data: bytes) -> Iterator[tuple[int, bytes]]:
    """``(msgid, frame)`` of each whole MAVLink frame in a datagram, in order; a trailing partial
    frame or a byte that starts none ends the walk (the codec only packs whole frames)."""
    i, n = 0, len(data)
    while i < n:
        stx = data[i]
        if stx == STX_V2 and i + 10 <= n:
            size = 12 + data[i + 1] + (13 if data[i + 2] & _SIGNED else 0)
            msgid = data[i + 7] | data[i + 8] << 8 | data[i + 9] << 16
        elif stx == STX_V1 and i + 6 <= n:
            size, msgid = 8 + data[i + 1], data[i + 5]
        else:
            return
        if i + size > n:
            return
        yield msgid, data[i:i + size]
        i += size


def type_name(msgid: int) -> str:
    """The MAVLink message name of ``msgid`` (``MSG_<id>`` if the common dialect has none)."""
    cls = mavlink.mavlink_map.get(msgid)
    return cls.msgname if cls is not None else f"MSG_{msgid}"


class TelemetryLog:
    """``flight.tlog`` being written: :meth:`write` logs a datagram's frames stamped now (the
    service loop's one thread writes); :meth:`close` ends it; :meth:`record` is what went in."""

    def __init__(self, path: Path) -> None:
        self.path = path
        path.parent.mkdir(parents=True, exist_ok=True)
        self._file: IO[bytes] | None = open(path, "wb")
        self.counts: dict[int, int] = {}
        self.first_us = self.last_us = 0

    def write(self, data: bytes, now_us: int | None = None) -> None:
        f = self._file
        if f is None:
            return
        us = time.time_ns() // 1000 if now_us is None else now_us
        stamp = _STAMP.pack(us)
        for msgid, frame in frames(data):
            f.write(stamp)
            f.write(frame)
            self.counts[msgid] = self.counts.get(msgid, 0) + 1
            self.first_us = self.first_us or us
            self.last_us = us

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None

    def record(self) -> dict[str, Any]:
        """For ``bridge.json``: the file, the frames by message type, the span (s) they were sent over."""
        return {"file": self.path.name, "messages": {type_name(k): v for k, v in sorted(self.counts.items())},
                "span_s": (self.last_us - self.first_us) / 1e6}


class _Link(Protocol):
    def send(self, data: bytes) -> bool: ...

    def close(self) -> None: ...


class TeeLink:
    """A ground-station link's ``send``: to ``link`` (the UDP link of ``--gcs``; None: no ground
    station, the stream exists for the log only) and to ``log``."""

    def __init__(self, link: _Link | None, log: TelemetryLog) -> None:
        self.link, self.log = link, log

    def send(self, data: bytes) -> bool:
        self.log.write(data)
        return self.link.send(data) if self.link is not None else True

    def close(self) -> None:
        if self.link is not None:
            self.link.close()

    def __getattr__(self, name: str) -> Any:  # fileno, recv, close, remote...: the UDP link's
        if self.link is None:
            raise AttributeError(name)
        return getattr(self.link, name)


def tee(endpoint: str | None, log: TelemetryLog) -> Callable[[], TeeLink]:
    """What makes the ground-station link (``MavConnection(link=...)``, after its codec): the UDP
    link of ``endpoint`` (None: none) teed into ``log``."""
    return lambda: TeeLink(UdpLink(endpoint) if endpoint else None, log)
