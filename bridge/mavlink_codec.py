"""MAVLink datagrams in and out: packing with our ids, parsing with validation.

:meth:`MavCodec.parse` takes one raw datagram and returns only valid messages; garbage bytes,
truncated frames, bad CRCs, unknown message ids, NaN/Inf in any float field (except
ODOMETRY's covariances, where NaN means "unknown") and quaternions with ``|norm - 1| > 1e-3``
are dropped and counted in a :class:`foundation.rejects.RejectCounter` (reasons
:data:`MAVLINK_REJECT_REASONS`). It never raises on bad input.

With a :class:`Signing` (a 32-byte secret key and this sender's link id) the codec signs what
it packs (MAVLink 2 signing through pymavlink's ``MAVLink.signing``: link id, a 48-bit
timestamp in 10 us since 2015-01-01 kept at least the wall clock, SHA-256 truncated to 48
bits) and accepts only frames signed with the same key, each stream (link id, system,
component) with timestamps that only go forward: unsigned frames are ``mavlink_unsigned``,
wrongly signed ones ``mavlink_bad_signature``, re-sent (or too old) ones ``mavlink_replay``.
A stream the receiver has not seen yet is accepted only from a timestamp after the receiver's
own start (:attr:`MavCodec.since`): nothing signed before it -- a command captured in an earlier
run with the same key -- is accepted (no cross-run replay; docs/security.md says what remains).
The signature is checked before the timestamp, so a frame with a wrong signature cannot move
a stream's timestamp (pymavlink's own check records the timestamp first; we override it).

The 500 Hz hot path: a datagram made only of well-formed MAVLink 2 frames of the few messages
the loop exchanges (:data:`FAST_IDS`: HEARTBEAT, HIL_ACTUATOR_CONTROLS, ODOMETRY, TUNNEL),
each with a valid checksum and (on a signed link) a valid, fresh signature, is split and
decoded in one pass (:class:`_FastFrames`) instead of pymavlink's byte-at-a-time parser; it
yields the same message objects. Anything else -- a frame of another id, MAVLink 1, a bad
checksum or signature, an unsigned frame on a signed link, garbage -- falls back to the full
parser for the whole datagram, which counts every reason; the fast path changes no state
until the whole datagram has passed, so the fallback sees what it would have seen.
``senders`` is an allowlist of (system id, component id): frames from anyone else, signed or
not, are ``mavlink_sender``. Without a key, ``refuse_unsigned`` names message ids that are
never accepted (the ground-station link: commands that move the vehicle,
``mavlink_unsigned_command``).
"""

from __future__ import annotations

import hashlib
import hmac
import math
import operator
import re
import struct
import time
from collections import deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any

from fastcrc.crc16 import mcrf4xx  # MAVLink's CRC-16/MCRF4XX in native code (as pymavlink uses it)

from bridge.mavlink_mapping import TUNNEL_PAYLOAD_TYPE, Component, MAVLinkMessage, from_tunnel, mavlink
from bridge.messages import QUAT_NORM_TOL
from bridge.schema import MessageError
from foundation.rejects import RejectCounter

#: Reasons a :class:`MavCodec` counts for rejected input.
MAVLINK_REJECT_REASONS: tuple[str, ...] = (
    "mavlink_garbage",  # bytes that are not the start of a frame
    "mavlink_truncated",  # the datagram ends inside a frame
    "mavlink_crc",  # checksum mismatch
    "mavlink_length",  # length field does not match the frame
    "mavlink_unknown_id",  # a message id not in the common dialect (its CRC cannot be checked)
    "mavlink_bad_frame",  # any other undecodable frame (bad flags, unpack failure, ...)
    "mavlink_nonfinite",  # a NaN/Inf float field
    "mavlink_quaternion",  # a quaternion field with |norm - 1| > QUAT_NORM_TOL
    "mavlink_tunnel",  # a TUNNEL of our payload type whose payload does not decode
    "mavlink_unsigned",  # an unsigned frame on a signed link
    "mavlink_bad_signature",  # signed, but not with our key (or altered)
    "mavlink_replay",  # correctly signed, but its timestamp is not newer than its stream's (a re-sent frame)
    "mavlink_sender",  # a (system, component) id not in the link's allowlist
    "mavlink_unsigned_command",  # a command that moves the vehicle on an unsigned (ground-station) link
)
KEY_BYTES = 32  #: MAVLink 2 signing keys are 32 bytes
#: signing timestamps count 10 us from 2015-01-01 00:00:00 UTC
SIGNING_EPOCH_S = 1_420_070_400
#: messages that move the vehicle or change what it does: never accepted unsigned from a ground station
VEHICLE_MOVING: frozenset[int] = frozenset(
    getattr(mavlink, f"MAVLINK_MSG_ID_{name}") for name in (
        "COMMAND_LONG", "COMMAND_INT", "SET_MODE", "SET_POSITION_TARGET_LOCAL_NED",
        "SET_POSITION_TARGET_GLOBAL_INT", "SET_ATTITUDE_TARGET", "SET_ACTUATOR_CONTROL_TARGET",
        "HIL_ACTUATOR_CONTROLS", "MANUAL_CONTROL", "RC_CHANNELS_OVERRIDE", "MISSION_ITEM", "MISSION_ITEM_INT",
        "MISSION_COUNT", "MISSION_SET_CURRENT", "MISSION_CLEAR_ALL", "SET_HOME_POSITION", "PARAM_SET",
        "SETUP_SIGNING", "TUNNEL", "FILE_TRANSFER_PROTOCOL", "SET_GPS_GLOBAL_ORIGIN")
    if hasattr(mavlink, f"MAVLINK_MSG_ID_{name}"))


def signing_timestamp(now: float | None = None) -> int:
    """The MAVLink 2 signing timestamp of wall-clock time ``now`` (s since the Unix epoch)."""
    t = time.time() if now is None else now
    return max(0, int((t - SIGNING_EPOCH_S) * 100_000))


@dataclass(frozen=True)
class Signing:
    """MAVLink 2 signing of one link end: the shared secret ``key``, the ``link_id`` this end
    signs with, and the message ids it accepts unsigned (none by default)."""

    key: bytes
    link_id: int
    allow_unsigned: frozenset[int] = frozenset()

    def __post_init__(self) -> None:
        if len(self.key) != KEY_BYTES:
            raise ValueError(f"a MAVLink signing key is {KEY_BYTES} bytes, not {len(self.key)}")
        if not 0 <= self.link_id <= 255:
            raise ValueError(f"link id {self.link_id} outside [0, 255]")

    def __repr__(self) -> str:  # never print the key
        return f"Signing(link_id={self.link_id}, allow_unsigned={sorted(self.allow_unsigned)})"
# The conversion helpers (odometry_to_state, hil_to_actuator, ...) raise MessageError with the
# reasons of bridge.messages.REJECT_REASONS plus "frame" (unsupported ODOMETRY frame).

#: Float fields allowed to be NaN (they carry "unknown" by spec), by message type.
NAN_ALLOWED: dict[str, frozenset[str]] = {
    "ODOMETRY": frozenset({"pose_covariance", "velocity_covariance"}),
    # a ground station's NaN is MAVLink's "not given" (a take-off's altitude, a reposition's yaw, an
    # ignored field of a set point): the vehicle reads each (attitude_ctrl.steering) and refuses what it needs
    "COMMAND_LONG": frozenset(f"param{i}" for i in range(1, 8)),
    "COMMAND_INT": frozenset({"param1", "param2", "param3", "param4", "z"}),
    "MISSION_ITEM_INT": frozenset({"param1", "param2", "param3", "param4", "z"}),
    "MISSION_ITEM": frozenset({"param1", "param2", "param3", "param4", "x", "y", "z"}),
    "SET_POSITION_TARGET_LOCAL_NED": frozenset({"x", "y", "z", "vx", "vy", "vz", "afx", "afy", "afz", "yaw",
                                                "yaw_rate"}),
}

#: Quaternion fields checked for unit norm, by message type (each entry: field names giving
#: the 4 components w, x, y, z; one name means an array field).
QUATERNION_FIELDS: dict[str, tuple[str, ...]] = {
    "ODOMETRY": ("q",),
    "ATTITUDE_QUATERNION": ("q1", "q2", "q3", "q4"),
    "HIL_STATE_QUATERNION": ("attitude_quaternion",),
}


# --------------------------------------------------------------------------------------------
# Validation and the codec


_FLOAT_TYPES = ("float", "double")
#: per message class: its check (:func:`check_mavlink`), made at its first message
_checks: dict[type, Callable[[Any], None]] = {}


def _getter(names: tuple[str, ...]) -> Callable[[Any], tuple[Any, ...]]:
    if not names:
        return lambda _m: ()
    get = operator.attrgetter(*names)
    return (lambda m: (get(m),)) if len(names) == 1 else get


def _make_check(m: Any) -> Callable[[Any], None]:
    """The check of every message of ``m``'s class: its float fields (scalars, arrays), its
    quaternion and, for a TUNNEL, the exact payload, looked up once for the class."""
    cls, typ = type(m), m.get_type()
    allowed = NAN_ALLOWED.get(typ, frozenset())
    floats = [n for n, t in zip(cls.fieldnames, cls.fieldtypes, strict=True) if t in _FLOAT_TYPES and n not in allowed]
    scalars = tuple(n for n in floats if not isinstance(getattr(m, n), (list, tuple)))
    arrays = tuple(n for n in floats if isinstance(getattr(m, n), (list, tuple)))
    get_scalars, get_arrays = _getter(scalars), _getter(arrays)
    quat = QUATERNION_FIELDS.get(typ)
    get_quat = None if not quat else operator.attrgetter(quat[0]) if len(quat) == 1 else operator.attrgetter(*quat)
    tunnel = typ == "TUNNEL"
    isfinite, sqrt = math.isfinite, math.sqrt

    def check(m: Any) -> None:
        values = get_scalars(m)
        if not all(map(isfinite, values)):
            name = next(n for n, v in zip(scalars, values, strict=True) if not isfinite(v))
            raise MessageError("mavlink_nonfinite", f"{typ}.{name} = {getattr(m, name)!r} is not finite")
        for name, v in zip(arrays, get_arrays(m), strict=True):
            if not all(map(isfinite, v)):
                raise MessageError("mavlink_nonfinite", f"{typ}.{name} = {v!r} is not finite")
        if get_quat is not None:
            n = sqrt(sum([c * c for c in get_quat(m)]))
            if abs(n - 1.0) > QUAT_NORM_TOL:
                raise MessageError("mavlink_quaternion", f"{typ} quaternion norm {n:.6g} is not within "
                                                         f"{QUAT_NORM_TOL:g} of 1")
        if tunnel and m.payload_type == TUNNEL_PAYLOAD_TYPE:
            try:
                from_tunnel(m)
            except MessageError as exc:
                raise MessageError("mavlink_tunnel", f"exact payload rejected: {exc}") from None
    return check


def check_mavlink(m: Any) -> None:
    """Raise :class:`MessageError` if a decoded MAVLink message carries NaN/Inf (outside
    :data:`NAN_ALLOWED`), a non-unit quaternion, or (exact TUNNEL) an invalid payload."""
    check = _checks.get(type(m))
    if check is None:
        check = _checks[type(m)] = _make_check(m)
    check(m)


def _bad_data_reason(text: str) -> str:
    t = text.lower()
    if "prefix" in t:
        return "mavlink_garbage"
    if "crc" in t:
        return "mavlink_crc"
    if "length" in t:
        return "mavlink_length"
    return "mavlink_bad_frame"


#: message ids the fast path decodes (the 500 Hz loop's messages and the heartbeat)
FAST_IDS: frozenset[int] = frozenset({mavlink.MAVLINK_MSG_ID_HEARTBEAT, mavlink.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS,
                                      mavlink.MAVLINK_MSG_ID_ODOMETRY, mavlink.MAVLINK_MSG_ID_TUNNEL})
_V2_HEADER = struct.Struct("<BBBBBBBHB")  # magic, len, incompat, compat, seq, sys, comp, id low 16, id high 8
_CRC = struct.Struct("<H")
_SIGNED = mavlink.MAVLINK_IFLAG_SIGNED
_SIG_LEN = mavlink.MAVLINK_SIGNATURE_BLOCK_LEN


class _Plan:
    """How one message type's payload packs from, and unpacks into, its constructor's arguments
    (the bytes and objects pymavlink makes). A ``uint8_t`` array (TUNNEL's 128-byte payload) is
    packed and unpacked as one bytes object (``Ns``, not ``NB``: the same bytes, one argument
    instead of N); the other arrays are spliced in and out of the flat tuple."""

    def __init__(self, cls: Any) -> None:
        self.cls = cls
        self.size = cls.unpacker.size
        self.crc_extra = bytes([cls.crc_extra])
        tokens = re.findall(r"(\d*)([a-zA-Z?])", cls.unpacker.format[1:])
        if len(tokens) != len(cls.ordered_fieldnames):
            raise ValueError(f"{cls.msgname}: struct format {cls.unpacker.format} is not one token per field")
        types = dict(zip(cls.fieldnames, cls.fieldtypes, strict=True))
        fmt, starts, at = [], [], 0  # per field in wire order: its token and its start in the unpacked tuple
        blobs, arrays, strings = [], [], []  # wire-order field indices
        for i, ((count, code), name, length) in enumerate(zip(tokens, cls.ordered_fieldnames, cls.lengths,
                                                              strict=True)):
            starts.append(at)
            if code == "s":
                strings.append(i)
            elif length > 1 and types[name] == "uint8_t":
                blobs.append(i)
                code = "s"
            elif length > 1:
                arrays.append(i)
            fmt.append(count + code)
            at += length if code != "s" and length > 1 else 1
        self.unpacker = struct.Struct("<" + "".join(fmt))
        if self.unpacker.size != self.size:
            raise ValueError(f"{cls.msgname}: repacked format {self.unpacker.format} is not {self.size} bytes")
        self.ordered = operator.attrgetter(*cls.ordered_fieldnames)
        self._one = len(cls.ordered_fieldnames) == 1
        self._blobs = tuple(blobs)
        self._splice = tuple(reversed(arrays))  # spliced from the end: earlier positions stay put
        # unpacking: constructor argument j is wire field orders[j]
        self._take = operator.itemgetter(*(starts[o] for o in cls.orders))
        where = {o: j for j, o in enumerate(cls.orders)}
        self._lists = tuple((where[i], starts[i], starts[i] + cls.lengths[i]) for i in arrays)
        self._bytes_lists = tuple(where[i] for i in blobs)
        self._strings = tuple(where[i] for i in strings)

    def payload(self, m: Any) -> bytes:
        """The untruncated payload of message ``m`` (the fields in wire order)."""
        vals = [self.ordered(m)] if self._one else list(self.ordered(m))
        for i in self._blobs:
            vals[i] = bytes(vals[i])
        for i in self._splice:
            vals[i:i + 1] = vals[i]
        return self.unpacker.pack(*vals)

    def make(self, payload: bytes) -> Any:
        if len(payload) < self.size:  # MAVLink 2 drops trailing zero bytes
            payload = payload + bytes(self.size - len(payload))
        t = self.unpacker.unpack(payload)
        args = list(self._take(t)) if len(self.cls.orders) > 1 else [self._take(t)]
        for j, a, b in self._lists:
            args[j] = list(t[a:b])
        for j in self._bytes_lists:
            args[j] = list(args[j])
        for j in self._strings:
            args[j] = args[j].rstrip(b"\x00")
        return self.cls(*args)


_PLANS: dict[int, _Plan] = {i: _Plan(mavlink.mavlink_map[i]) for i in FAST_IDS}


class _FastFrames:
    """The hot path of :meth:`MavCodec.parse`: every frame of a datagram of :data:`FAST_IDS`
    messages, checked (length, checksum, signature, replay) and decoded, or ``None`` (the full
    parser then takes the datagram). Stream timestamps are committed only on success."""

    def __init__(self, signing: Signing | None, rx: Any) -> None:
        self.key = signing.key if signing is not None else None
        self.sg = rx.signing  # the full parser's signing state: one set of stream timestamps
        self.since: int = getattr(rx, "since", 0)  # a new stream's first timestamp must be after this

    def parse(self, data: bytes) -> list[Any] | None:
        n = len(data)
        pos = 0
        out: list[Any] = []
        stamps: dict[tuple[int, int, int], int] = {}
        key = self.key
        known = self.sg.stream_timestamps
        while pos < n:
            if n - pos < 12 or data[pos] != mavlink.PROTOCOL_MARKER_V2:
                return None
            _, mlen, incompat, compat, seq, sysid, compid, low, high = _V2_HEADER.unpack_from(data, pos)
            signed = incompat & _SIGNED
            if incompat & ~_SIGNED or bool(signed) != (key is not None):
                return None
            plan = _PLANS.get(low | (high << 16))
            body_end = pos + 10 + mlen
            end = body_end + 2 + (_SIG_LEN if signed else 0)
            if plan is None or end > n or mlen > plan.size:
                return None
            crc = data[body_end] | (data[body_end + 1] << 8)
            if mcrf4xx(plan.crc_extra, mcrf4xx(data[pos + 1:body_end])) != crc:
                return None
            if key is not None:
                if not hmac.compare_digest(hashlib.sha256(key + data[pos:end - 6]).digest()[:6], data[end - 6:end]):
                    return None
                low32, high16 = struct.unpack_from("<IH", data, end - 12)
                stamp = low32 + (high16 << 32)
                stream = (data[end - 13], sysid, compid)
                if stamp <= stamps.get(stream, known.get(stream, self.since)):
                    return None
                stamps[stream] = stamp
            m = plan.make(data[pos + 10:body_end])
            m._signed = bool(signed)
            if signed:
                m._link_id = data[end - 13]
            m._msgbuf = bytearray(data[pos:end])
            m._payload = m._msgbuf[6:-(2 + (_SIG_LEN if signed else 0))]
            m._crc = crc
            h = m._header  # made by the message's constructor with its id: the frame's header fields
            h.incompat_flags, h.compat_flags, h.mlen, h.seq, h.srcSystem, h.srcComponent = (
                incompat, compat, mlen, seq, sysid, compid)
            out.append(m)
            pos = end
        for stream, stamp in stamps.items():
            known[stream] = stamp
            self.sg.timestamp = max(self.sg.timestamp, stamp)
        return out


class _VerifyingMAVLink(mavlink.MAVLink):  # type: ignore[misc]
    """pymavlink's parser with the signature checked before the stream's timestamp, and the
    reason of every refused frame queued (pymavlink reports them all as "Invalid signature").
    ``since``: the receiver's start (a signing timestamp); a new stream must begin after it."""

    def __init__(self, component: Component, signing: Signing, since: int) -> None:
        super().__init__(None, component.system_id, component.component_id)
        self.since = since
        self.robust_parsing = True
        self.reasons: deque[str] = deque()
        self._bad_signature = False
        sg = self.signing
        sg.secret_key = signing.key
        sg.link_id = signing.link_id
        sg.sign_outgoing = False
        sg.timestamp = since
        allowed = signing.allow_unsigned

        def unsigned(_mav: Any, msg_id: int) -> bool:
            if self._bad_signature:  # called after a failed check too: that frame stays refused
                self._bad_signature = False
                return False
            if msg_id in allowed:
                return True
            self.reasons.append("mavlink_unsigned")
            return False

        sg.allow_unsigned_callback = unsigned

    def check_signature(self, msgbuf: bytearray, srcSystem: int, srcComponent: int) -> bool:
        sg = self.signing
        want = hashlib.sha256(sg.secret_key + bytes(msgbuf[:-6])).digest()[:6]
        if not hmac.compare_digest(want, bytes(msgbuf[-6:])):
            return self._refuse("mavlink_bad_signature")
        low, high = struct.unpack("<IH", bytes(msgbuf[-12:-6]))
        stamp = low + (high << 32)
        stream = (msgbuf[-13], srcSystem, srcComponent)
        if stamp <= sg.stream_timestamps.get(stream, self.since):  # a new stream: after our start
            return self._refuse("mavlink_replay")
        sg.stream_timestamps[stream] = stamp
        sg.timestamp = max(sg.timestamp, stamp)
        return True

    def _refuse(self, reason: str) -> bool:
        self.reasons.append(reason)
        self._bad_signature = True
        return False


class MavCodec:
    """Packs outgoing messages (MAVLink 2, with this component's ids and a sequence number)
    and parses incoming datagrams into validated messages. Not thread-safe: use one per thread.

    ``signing``: sign what is packed and accept only correctly signed, fresh frames;
    ``senders``: the (system id, component id) pairs accepted (None: any);
    ``refuse_unsigned``: message ids never accepted from a frame whose signature was not
    checked (the ground-station link without a key: :data:`VEHICLE_MOVING`).
    :attr:`since`: the signing timestamp of the codec's creation; a signed stream it has not
    seen yet is accepted only from a later timestamp (no replay of an earlier run's frames).
    """

    def __init__(self, component: Component, counter: RejectCounter | None = None, *,
                 signing: Signing | None = None, senders: Iterable[tuple[int, int]] | None = None,
                 refuse_unsigned: frozenset[int] = frozenset()) -> None:
        self.component = component
        self.counter = counter if counter is not None else RejectCounter()
        self.signing = signing
        self.senders = None if senders is None else frozenset(senders)
        self.refuse_unsigned = frozenset() if signing is not None else refuse_unsigned
        #: called with each message refused by ``refuse_unsigned`` after it is counted (the ground-station
        #: link says why in a STATUSTEXT, docs/gcs.md); None: refused silently
        self.on_refused: Callable[[MAVLinkMessage], Any] | None = None
        self._tx = mavlink.MAVLink(None, component.system_id, component.component_id)
        self.since = signing_timestamp()
        if signing is not None:
            self._tx.signing.secret_key = signing.key
            self._tx.signing.link_id = signing.link_id
            self._tx.signing.sign_outgoing = True
            self._tx.signing.timestamp = signing_timestamp()
            self._rx: Any = _VerifyingMAVLink(component, signing, self.since)
        else:
            self._rx = mavlink.MAVLink(None, component.system_id, component.component_id)
            self._rx.robust_parsing = True
        self._fast = _FastFrames(signing, self._rx)

    def pack(self, *msgs: MAVLinkMessage) -> bytes:
        """The wire bytes of ``msgs`` (one frame each, concatenated: one datagram); signed with a key.

        Messages of :data:`FAST_IDS` are framed here (the same bytes pymavlink's ``pack`` makes:
        MAVLink 2, trailing zeros of the payload dropped, CRC with the message's extra byte,
        then link id, 48-bit timestamp and the SHA-256 signature); others by pymavlink."""
        out = []
        tx = self._tx
        sg = tx.signing
        key = self.signing.key if self.signing is not None else None
        if key is not None:  # never behind the wall clock: a restarted sender's stream goes on
            sg.timestamp = max(sg.timestamp, signing_timestamp())
        for m in msgs:
            msg_id = type(m).id  # not m.id: an instance field `id` (STATUSTEXT.id) shadows the message id
            plan = _PLANS.get(msg_id)
            if plan is None:
                out.append(m.pack(tx))
            else:
                payload = plan.payload(m).rstrip(b"\x00") or b"\x00"
                frame = bytearray(_V2_HEADER.pack(mavlink.PROTOCOL_MARKER_V2, len(payload),
                                                  _SIGNED if key is not None else 0, 0, tx.seq, tx.srcSystem,
                                                  tx.srcComponent, msg_id & 0xFFFF, msg_id >> 16))
                frame += payload
                frame += _CRC.pack(mcrf4xx(plan.crc_extra, mcrf4xx(frame[1:])))
                if key is not None:
                    frame += struct.pack("<BQ", sg.link_id, sg.timestamp)[:7]
                    frame += hashlib.sha256(key + frame).digest()[:6]
                    sg.timestamp += 1
                out.append(bytes(frame))
            tx.seq = (tx.seq + 1) % 256
        return b"".join(out)

    def _reset_rx(self) -> None:
        rx = self._rx
        rx.buf = bytearray()
        rx.buf_index = 0
        rx.expected_length = mavlink.HEADER_LEN_V1 + 2
        rx.have_prefix_error = False

    def _reject(self, reason: str, detail: str) -> None:
        self.counter.reject(reason, detail)

    def parse(self, data: bytes | bytearray | memoryview) -> list[MAVLinkMessage]:
        """Every valid message in one datagram; everything else is counted, never raised."""
        data = bytes(data)
        raw: list[Any] | None = self._fast.parse(data)
        leftover = 0
        reasons: deque[str] = deque()
        if raw is None:  # not only well-formed hot-path frames: the full parser counts every reason
            self._reset_rx()
            if isinstance(self._rx, _VerifyingMAVLink):
                self._rx.reasons.clear()
            try:
                raw = self._rx.parse_buffer(data) or []
            except Exception as exc:  # pymavlink should not raise in robust mode; be safe anyway
                self._reset_rx()
                self._reject("mavlink_bad_frame", f"{type(exc).__name__}: {exc}")
                return []
            leftover = self._rx.buf_len()
            self._reset_rx()
            reasons = getattr(self._rx, "reasons", deque())
        out: list[MAVLinkMessage] = []
        for m in raw:
            if isinstance(m, mavlink.MAVLink_bad_data):
                text = str(m.reason)
                if text == "Invalid signature" and reasons:
                    self._reject(reasons.popleft(), f"frame of {len(m.data)} bytes")
                else:
                    self._reject(_bad_data_reason(text), text)
                continue
            if isinstance(m, mavlink.MAVLink_unknown):
                self._reject("mavlink_unknown_id", m.get_type())
                continue
            sender = (m.get_srcSystem(), m.get_srcComponent())
            if self.senders is not None and sender not in self.senders:
                self._reject("mavlink_sender", f"{m.get_type()} from system {sender[0]} component {sender[1]}")
                continue
            if m.get_msgId() in self.refuse_unsigned:
                self._reject("mavlink_unsigned_command", f"{m.get_type()} on an unsigned link")
                if self.on_refused is not None:
                    self.on_refused(m)
                continue
            try:
                check_mavlink(m)
            except MessageError as exc:
                self._reject(exc.reason, exc.detail)
                continue
            self.counter.accept()
            out.append(m)
        if leftover:
            self._reject("mavlink_truncated", f"{leftover} bytes of an incomplete frame at the end")
        return out


