"""The three messages of the co-simulation and their exact binary wire encoding.

:class:`StateMsg` and :class:`ActuatorMsg` are defined here; the position stage's prediction
is :class:`foundation.state.Prediction` (the one type from the OCP to the attitude stage),
encoded here like the others. Decoding needs numpy only.

Conventions (those of :mod:`foundation.state`):

* Time is an integer **tick** of the plant step ``[sim] dt``; tick 0 is the simulation start
  and the simulation time in microseconds is ``tick * dt_us``.
* ``stamp_ns`` fields are wall-clock ``time.time_ns()`` at send time, used only to measure
  latency; they are 0 in lockstep / in-process runs, so that those runs stay deterministic.
* A state ``x`` has 13 float64 entries ``[p (3, m, world NED, z down), v (3, m/s, world NED),
  q (4, unit quaternion body->world), Omega (3, rad/s, body FRD)]``.
* **Every quaternion is ordered (w, x, y, z)** (scalar first), as in MAVLink.
* A control ``u`` is ``(F, tau_roll, tau_pitch, tau_yaw)``: ``F`` the thrust magnitude in N
  (>= 0, acting along body -z) and ``tau`` in N m about the body FRD axes.

Wire format (little-endian, no padding, every float is an IEEE-754 float64, so encoding is
exact: ``decode(encode(m))`` is bit-identical to ``m``)::

    offset size  field
    0      2     magic  b"QC"
    2      1     type   1 = StateMsg, 2 = Prediction, 3 = ActuatorMsg, 4 = ControlMsg
    3      1     version (3)
    4      4     n      uint32: N (prediction steps) for a Prediction, 0 otherwise
    8      ...   body: StateMsg     int64 tick, stamp_ns; float64 x (13)
                       ActuatorMsg  int64 tick, stamp_ns, state_stamp_ns; float64 omega (4)
                       Prediction   int64 tick, stamp_ns; float64 h, solve_ms; int64 flags;
                                    float64 x0 (13), X (N+1, 13), U (N, 4)
                       ControlMsg   int64 tick, kind, planned

Sizes: StateMsg 128 bytes (it fits a MAVLink TUNNEL payload), ActuatorMsg 64 bytes,
Prediction ``48 + 8 * (26 + 17 N)`` bytes, ControlMsg 32 bytes. Version 2 dropped the
controller's wrench from ActuatorMsg (the plant needs only motor speeds); version 3 added the
Prediction's ``flags`` (a shifted fallback, unconverged, late) and the run-control message,
which replaced free-form STATUSTEXT / text events that any sender could forge.

:func:`decode` validates everything and raises :class:`MessageError` (a ``ValueError``) with a
short machine-readable :attr:`MessageError.reason` (one of :data:`REJECT_REASONS`) and a
one-line human-readable text. :func:`try_decode` never raises on bad input; it counts the
rejection in a :class:`RejectCounter` and returns ``None``. :func:`encode` does not check
values (use :func:`validate` on the sending side if wanted), only shapes.
"""

from __future__ import annotations

import math
import struct
import threading
from dataclasses import dataclass
from typing import Any, SupportsIndex, TypeVar, overload

import numpy as np

from foundation.errors import UsageError
from foundation.state import (
    NMOTORS,
    NU,
    NX,
    PREDICTION_FLAGS_ALL,
    ArrayLike,
    P,
    Prediction,
    Q,
    V,
    W,
    frozen_array,
    int64,
)

MAGIC = b"QC"  #: first two bytes of every encoded message
VERSION = 3  #: wire-format version written by :func:`encode`; :func:`decode` accepts only this
TYPE_STATE = 1  #: type byte of :class:`StateMsg`
TYPE_REFERENCE = 2  #: type byte of :class:`foundation.state.Prediction`
TYPE_ACTUATOR = 3  #: type byte of :class:`ActuatorMsg`
TYPE_CONTROL = 4  #: type byte of :class:`ControlMsg`
MAX_HORIZON = 1000  #: largest N accepted in a Prediction (the config allows at most 500)
QUAT_NORM_TOL = 1e-3  #: a quaternion is rejected when ``abs(norm - 1) > QUAT_NORM_TOL``
#: the same for the rows of a *prediction* (Prediction.X): RK4 at h_p does not keep |q| = 1, and
#: with fast rotation (strong disturbances) the prediction drifts by more than 1e-3 over its horizon
PREDICTION_QUAT_NORM_TOL = 0.05
#: the run status the plant announces (ControlMsg.kind) and the bridge repeats on Zenoh, as text for logs
RUN_COMPLETE = "quadcascade: run complete"
RUN_FAILED = "quadcascade: run failed"
CONTROL_COMPLETE = 1  #: ControlMsg.kind: the plant reached the planned end of the run
CONTROL_FAILED = 2  #: ControlMsg.kind: the plant stopped early (error, signal)
CONTROL_KINDS = {CONTROL_COMPLETE: RUN_COMPLETE, CONTROL_FAILED: RUN_FAILED}

#: Every reason :class:`MessageError` (and so :class:`RejectCounter`) can report for a message.
REJECT_REASONS: tuple[str, ...] = (
    "size",  # too short, or the length does not match the type (and N)
    "magic",  # does not start with b"QC"
    "type",  # unknown type byte, or not the type the caller expected
    "version",  # unknown format version
    "header",  # non-zero n field for a type without N
    "horizon",  # N outside [1, MAX_HORIZON]
    "tick",  # negative tick
    "stamp",  # negative stamp_ns / state_stamp_ns
    "nonfinite",  # NaN or Inf in any float field
    "quaternion",  # |norm(q) - 1| > QUAT_NORM_TOL in x, x0 or any row of X
    "sample_time",  # h <= 0
    "solve_time",  # solve_ms < 0
    "motor_speed",  # a negative motor speed
    "flags",  # unknown Prediction flag bits
    "control",  # a ControlMsg of unknown kind, or one that does not fit the run (see ControlMsg)
    "future",  # a tick beyond the receiver's acceptance window (foundation.window)
    "stale",  # a tick older than the receiver's acceptance window
    "malformed",  # not bytes at all, or an unforeseen decoding failure (try_decode only)
)

_PREAMBLE = struct.Struct("<2sBBI")
_STATE_HEAD = struct.Struct("<qq")  # tick, stamp_ns
_REF_HEAD = struct.Struct("<qqddq")  # tick, stamp_ns, h, solve_ms, flags
_ACT_HEAD = struct.Struct("<qqq")  # tick, stamp_ns, state_stamp_ns
_CTL_HEAD = struct.Struct("<qqq")  # tick, kind, planned
_F8 = np.dtype("<f8")



class MessageError(UsageError):
    """An encoded message is invalid. ``reason`` is one of :data:`REJECT_REASONS`."""

    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(f"{reason}: {detail}")
        self.reason = reason
        self.detail = detail


class _Msg:
    """Common behaviour: equality and hash are bitwise on the exact encoding."""

    def __eq__(self, other: object) -> bool:
        if type(other) is not type(self):
            return NotImplemented
        return encode(self) == encode(other)  # type: ignore[arg-type]

    def __hash__(self) -> int:
        return hash(encode(self))  # type: ignore[arg-type]


@dataclass(frozen=True, eq=False)
class StateMsg(_Msg):
    """The plant state at one tick (plant -> controllers, and bridge -> position stage)."""

    tick: int  # tick the state belongs to (sim time = tick * dt_us us), >= 0
    stamp_ns: int  # wall-clock send time, ns since the Unix epoch (time.time_ns()); 0 in lockstep
    x: np.ndarray  # (13,) [p m world NED, v m/s world NED, q (w,x,y,z) body->world, Omega rad/s body FRD]

    def __init__(self, tick: SupportsIndex, stamp_ns: SupportsIndex, x: ArrayLike) -> None:
        object.__setattr__(self, "tick", int64("tick", tick))
        object.__setattr__(self, "stamp_ns", int64("stamp_ns", stamp_ns))
        object.__setattr__(self, "x", frozen_array("x", x, (NX,)))

    @property
    def p(self) -> np.ndarray:
        """Position (3, m, world NED)."""
        return self.x[P]

    @property
    def v(self) -> np.ndarray:
        """Velocity (3, m/s, world NED)."""
        return self.x[V]

    @property
    def q(self) -> np.ndarray:
        """Attitude (4, unit quaternion body->world, w x y z)."""
        return self.x[Q]

    @property
    def omega_body(self) -> np.ndarray:
        """Angular velocity (3, rad/s, body FRD)."""
        return self.x[W]


@dataclass(frozen=True, eq=False)
class ActuatorMsg(_Msg):
    """Motor commands of the attitude stage (attitude controller -> plant)."""

    tick: int  # tick of the state the command answers (it is applied from the next plant step), >= 0
    stamp_ns: int  # wall-clock send time, ns since the Unix epoch; 0 in lockstep
    state_stamp_ns: int  # stamp_ns of the StateMsg it answers, ns (latency = stamp_ns - this); 0 in lockstep
    omega: np.ndarray  # (4,) motor speeds, rad/s, in [0, omega_max], motors 0..3 (the order of eq. 1)

    def __init__(self, tick: SupportsIndex, stamp_ns: SupportsIndex, state_stamp_ns: SupportsIndex,
                 omega: ArrayLike) -> None:
        object.__setattr__(self, "tick", int64("tick", tick))
        object.__setattr__(self, "stamp_ns", int64("stamp_ns", stamp_ns))
        object.__setattr__(self, "state_stamp_ns", int64("state_stamp_ns", state_stamp_ns))
        object.__setattr__(self, "omega", frozen_array("omega", omega, (NMOTORS,)))


@dataclass(frozen=True, eq=False)
class ControlMsg(_Msg):
    """Run control (plant -> attitude stage and bridge over MAVLink; bridge -> stages over Zenoh).

    ``kind`` is :data:`CONTROL_COMPLETE` or :data:`CONTROL_FAILED`, ``tick`` the plant's tick
    when it was sent and ``planned`` the run's planned number of ticks. A receiver takes it
    only if it fits the run as the receiver knows it (:func:`control_fits`): a completion must
    be at the planned end of the run and near the states the receiver has seen.
    """

    tick: int
    kind: int
    planned: int

    def __init__(self, tick: SupportsIndex, kind: SupportsIndex, planned: SupportsIndex) -> None:
        object.__setattr__(self, "tick", int64("tick", tick))
        object.__setattr__(self, "kind", int64("kind", kind))
        object.__setattr__(self, "planned", int64("planned", planned))

    @property
    def text(self) -> str:
        """:data:`RUN_COMPLETE` / :data:`RUN_FAILED`."""
        return CONTROL_KINDS.get(self.kind, f"unknown control kind {self.kind}")


def control_fits(msg: ControlMsg, planned: int, newest_tick: int | None, slack_ticks: int,
                 horizon: int | None = None) -> str | None:
    """Why a run-control message does not fit the run the receiver is flying (None if it does).

    ``planned`` is the run's planned number of ticks, ``newest_tick`` the newest input tick the
    receiver has accepted (None if none yet), ``slack_ticks`` its acceptance window and
    ``horizon`` the latest tick its clock allows now (default ``newest_tick + slack_ticks``).
    """
    if msg.planned != planned:
        return f"{msg.text}: planned {msg.planned} ticks, this run has {planned}"
    if msg.kind == CONTROL_COMPLETE and msg.tick != planned:
        return f"{msg.text} at tick {msg.tick}, but the run ends at tick {planned}"
    seen = -1 if newest_tick is None else newest_tick
    hi = seen + slack_ticks if horizon is None else max(horizon, seen + slack_ticks)
    if not seen - slack_ticks <= msg.tick <= hi:
        return f"{msg.text} at tick {msg.tick}, but the newest state here is tick {seen}"
    return None


Message = StateMsg | Prediction | ActuatorMsg | ControlMsg  #: any bridge message
M = TypeVar("M", StateMsg, Prediction, ActuatorMsg, ControlMsg)

_TYPE_OF: dict[type, int] = {StateMsg: TYPE_STATE, Prediction: TYPE_REFERENCE, ActuatorMsg: TYPE_ACTUATOR,
                             ControlMsg: TYPE_CONTROL}
_NAME_OF: dict[int, str] = {v: k.__name__ for k, v in _TYPE_OF.items()}

STATE_SIZE = _PREAMBLE.size + _STATE_HEAD.size + 8 * NX  #: encoded StateMsg size, bytes (128)
ACTUATOR_SIZE = _PREAMBLE.size + _ACT_HEAD.size + 8 * NMOTORS  #: encoded ActuatorMsg size (64)
CONTROL_SIZE = _PREAMBLE.size + _CTL_HEAD.size  #: encoded ControlMsg size (32)


def reference_size(n: int) -> int:
    """Encoded size in bytes of a Prediction with ``n`` prediction steps."""
    return _PREAMBLE.size + _REF_HEAD.size + 8 * (NX + (n + 1) * NX + n * NU)


def _f8(a: np.ndarray) -> bytes:
    return np.ascontiguousarray(a, dtype=_F8).tobytes()


def encode(msg: Message) -> bytes:
    """The exact binary encoding of ``msg`` (see the module docstring for the layout)."""
    if isinstance(msg, StateMsg):
        return b"".join((_PREAMBLE.pack(MAGIC, TYPE_STATE, VERSION, 0),
                         _STATE_HEAD.pack(msg.tick, msg.stamp_ns), _f8(msg.x)))
    if isinstance(msg, Prediction):
        return b"".join((_PREAMBLE.pack(MAGIC, TYPE_REFERENCE, VERSION, msg.N),
                         _REF_HEAD.pack(msg.tick, msg.stamp_ns, msg.h, msg.solve_ms, msg.flags),
                         _f8(msg.x0), _f8(msg.X), _f8(msg.U)))
    if isinstance(msg, ActuatorMsg):
        return b"".join((_PREAMBLE.pack(MAGIC, TYPE_ACTUATOR, VERSION, 0),
                         _ACT_HEAD.pack(msg.tick, msg.stamp_ns, msg.state_stamp_ns),
                         _f8(msg.omega)))
    if isinstance(msg, ControlMsg):
        return _PREAMBLE.pack(MAGIC, TYPE_CONTROL, VERSION, 0) + _CTL_HEAD.pack(msg.tick, msg.kind, msg.planned)
    raise TypeError(f"cannot encode {type(msg).__name__}: not a bridge message")


def _floats(data: bytes, offset: int, count: int) -> np.ndarray:
    return np.frombuffer(data, dtype=_F8, count=count, offset=offset)


def _check_quaternions(name: str, xs: np.ndarray, tol: float = QUAT_NORM_TOL) -> None:
    """``xs`` is (13,) or (n, 13); check the quaternion of every state."""
    if xs.ndim == 1:
        qa = xs[Q]
        n = math.sqrt(float(qa.dot(qa)))
        if abs(n - 1.0) > tol:
            raise MessageError("quaternion", f"{name} quaternion norm {n:.6g} is not within "
                                             f"{tol:g} of 1")
        return
    qs = xs[:, Q]
    norms = np.sqrt(np.einsum("ij,ij->i", qs, qs))
    err = np.abs(norms - 1.0)
    if err.size and float(err.max()) > tol:
        i = int(err.argmax())
        raise MessageError("quaternion", f"{name}[{i}] quaternion norm {float(norms[i]):.6g} is not "
                                         f"within {tol:g} of 1")


_SMALL = 32  #: up to this many numbers, Python's isfinite over a list beats numpy's isfinite().all()


def _check_finite(name: str, *arrays: np.ndarray | float) -> None:
    for a in arrays:
        if isinstance(a, float):
            ok = math.isfinite(a)
        elif a.ndim == 1 and a.size <= _SMALL:
            ok = all(map(math.isfinite, a.tolist()))
        else:
            ok = bool(np.isfinite(a).all())
        if not ok:
            raise MessageError("nonfinite", f"{name} contains NaN or Inf")


def _check_time(tick: int, **stamps: int) -> None:
    if tick < 0:
        raise MessageError("tick", f"negative tick {tick}")
    for name, s in stamps.items():
        if s < 0:
            raise MessageError("stamp", f"negative {name} {s}")


def validate(msg: Message) -> None:
    """Raise :class:`MessageError` unless ``msg`` passes every check :func:`decode` makes."""
    if isinstance(msg, StateMsg):
        _check_time(msg.tick, stamp_ns=msg.stamp_ns)
        _check_finite("StateMsg.x", msg.x)
        _check_quaternions("x", msg.x)
    elif isinstance(msg, Prediction):
        _check_time(msg.tick, stamp_ns=msg.stamp_ns)
        if not 1 <= msg.N <= MAX_HORIZON:
            raise MessageError("horizon", f"N = {msg.N} outside [1, {MAX_HORIZON}]")
        _check_finite("Prediction", msg.h, msg.solve_ms, msg.x0, msg.X, msg.U)
        if msg.h <= 0.0:
            raise MessageError("sample_time", f"h = {msg.h!r} s must be > 0")
        if msg.solve_ms < 0.0:
            raise MessageError("solve_time", f"solve_ms = {msg.solve_ms!r} must be >= 0")
        if msg.flags & ~PREDICTION_FLAGS_ALL:
            raise MessageError("flags", f"unknown Prediction flags {msg.flags:#x}")
        _check_quaternions("x0", msg.x0)
        _check_quaternions("X", msg.X, PREDICTION_QUAT_NORM_TOL)
    elif isinstance(msg, ActuatorMsg):
        _check_time(msg.tick, stamp_ns=msg.stamp_ns, state_stamp_ns=msg.state_stamp_ns)
        _check_finite("ActuatorMsg", msg.omega)
        if float(msg.omega.min()) < 0.0:
            raise MessageError("motor_speed", f"negative motor speed in omega = {msg.omega.tolist()}")
    elif isinstance(msg, ControlMsg):
        _check_time(msg.tick)
        if msg.kind not in CONTROL_KINDS:
            raise MessageError("control", f"unknown control kind {msg.kind}")
        if msg.planned < 0:
            raise MessageError("control", f"negative planned ticks {msg.planned}")
    else:
        raise TypeError(f"cannot validate {type(msg).__name__}: not a bridge message")


def peek_type(data: bytes | bytearray | memoryview) -> int | None:
    """The type byte of an encoded message, or ``None`` if it does not even have a preamble."""
    if len(data) < _PREAMBLE.size or bytes(data[:2]) != MAGIC:
        return None
    return int(data[2])


Buffer = bytes | bytearray | memoryview


def _as_bytes(data: Any) -> bytes:
    if isinstance(data, bytes):
        return data
    if isinstance(data, (bytearray, memoryview)):
        return bytes(data)
    to_bytes = getattr(data, "to_bytes", None)  # zenoh.ZBytes (a sample's payload)
    if to_bytes is None or isinstance(data, int):
        raise TypeError(f"cannot decode a {type(data).__name__}: expected bytes")
    return bytes(to_bytes())


@overload
def decode(data: Buffer | Any, expect: None = None) -> Message: ...
@overload
def decode(data: Buffer | Any, expect: type[M]) -> M: ...


def decode(data: Buffer | Any, expect: type[M] | None = None) -> Message:
    """Decode and validate one message; raise :class:`MessageError` if it is bad.

    ``data`` is bytes-like (a ``zenoh.ZBytes`` payload is accepted too). ``expect`` (a message
    class) additionally rejects any other message type with reason ``"type"``. The arrays of
    the result are read-only float64 copies.
    """
    buf = _as_bytes(data)
    if len(buf) < _PREAMBLE.size:
        raise MessageError("size", f"{len(buf)} bytes is shorter than the {_PREAMBLE.size}-byte preamble")
    magic, typ, version, n = _PREAMBLE.unpack_from(buf, 0)
    if magic != MAGIC:
        raise MessageError("magic", f"bad magic {magic!r}, expected {MAGIC!r}")
    if typ not in _NAME_OF:
        raise MessageError("type", f"unknown message type {typ}")
    if expect is not None and typ != _TYPE_OF[expect]:
        raise MessageError("type", f"got {_NAME_OF[typ]}, expected {expect.__name__}")
    if version != VERSION:
        raise MessageError("version", f"unknown {_NAME_OF[typ]} version {version}, this build reads "
                                      f"{VERSION}")
    off = _PREAMBLE.size
    msg: Message
    if typ == TYPE_REFERENCE:
        if not 1 <= n <= MAX_HORIZON:
            raise MessageError("horizon", f"N = {n} outside [1, {MAX_HORIZON}]")
        size = reference_size(n)
        if len(buf) != size:
            raise MessageError("size", f"Prediction with N = {n} must be {size} bytes, got {len(buf)}")
        tick, stamp, h, solve_ms, flags = _REF_HEAD.unpack_from(buf, off)
        off += _REF_HEAD.size
        x0 = _floats(buf, off, NX)
        off += 8 * NX
        X = _floats(buf, off, (n + 1) * NX).reshape(n + 1, NX)
        off += 8 * (n + 1) * NX
        U = _floats(buf, off, n * NU).reshape(n, NU)
        if flags & ~PREDICTION_FLAGS_ALL:
            raise MessageError("flags", f"unknown Prediction flags {flags:#x}")
        msg = Prediction(tick, stamp, h, x0, X, U, solve_ms, flags)
    else:
        if n != 0:
            raise MessageError("header", f"{_NAME_OF[typ]} must have n = 0 in its preamble, got {n}")
        size = {TYPE_STATE: STATE_SIZE, TYPE_ACTUATOR: ACTUATOR_SIZE, TYPE_CONTROL: CONTROL_SIZE}[typ]
        if len(buf) != size:
            raise MessageError("size", f"{_NAME_OF[typ]} must be {size} bytes, got {len(buf)}")
        if typ == TYPE_CONTROL:
            msg = ControlMsg(*_CTL_HEAD.unpack_from(buf, off))
        elif typ == TYPE_STATE:
            tick, stamp = _STATE_HEAD.unpack_from(buf, off)
            msg = StateMsg(tick, stamp, _floats(buf, off + _STATE_HEAD.size, NX))
        else:
            tick, stamp, sstamp = _ACT_HEAD.unpack_from(buf, off)
            off += _ACT_HEAD.size
            msg = ActuatorMsg(tick, stamp, sstamp, _floats(buf, off, NMOTORS))
    validate(msg)
    return msg


class RejectCounter:
    """Counts accepted and rejected inputs, rejections by reason. Safe to share between threads."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._counts: dict[str, int] = {}
        self._accepted = 0
        self._last = ""

    def reject(self, reason: str, detail: str = "") -> None:
        """Count one rejection for ``reason``; ``detail`` is kept as :attr:`last`."""
        with self._lock:
            self._counts[reason] = self._counts.get(reason, 0) + 1
            self._last = f"{reason}: {detail}" if detail else reason

    def accept(self) -> None:
        """Count one accepted input."""
        with self._lock:
            self._accepted += 1

    def __getitem__(self, reason: str) -> int:
        with self._lock:
            return self._counts.get(reason, 0)

    @property
    def accepted(self) -> int:
        """Number of accepted inputs."""
        with self._lock:
            return self._accepted

    @property
    def total(self) -> int:
        """Number of rejected inputs, all reasons."""
        with self._lock:
            return sum(self._counts.values())

    @property
    def last(self) -> str:
        """The latest rejection as ``"reason: detail"`` (empty if none)."""
        with self._lock:
            return self._last

    def counts(self) -> dict[str, int]:
        """A snapshot of the rejections by reason."""
        with self._lock:
            return dict(self._counts)

    def reset(self) -> None:
        """Forget everything."""
        with self._lock:
            self._counts.clear()
            self._accepted = 0
            self._last = ""

    def __repr__(self) -> str:
        return f"RejectCounter(accepted={self.accepted}, rejected={self.counts()})"


@overload
def try_decode(data: Buffer | Any, counter: RejectCounter | None = None,
               expect: None = None) -> Message | None: ...
@overload
def try_decode(data: Buffer | Any, counter: RejectCounter | None, expect: type[M]) -> M | None: ...


def try_decode(data: Buffer | Any, counter: RejectCounter | None = None,
               expect: type[M] | None = None) -> Message | None:
    """:func:`decode` that never raises on bad input: returns ``None`` and counts the reason."""
    try:
        msg = decode(data, expect)
    except MessageError as exc:
        if counter is not None:
            counter.reject(exc.reason, exc.detail)
        return None
    except Exception as exc:  # anything unforeseen in hostile input is still a rejection
        if counter is not None:
            counter.reject("malformed", f"{type(exc).__name__}: {exc}")
        return None
    if counter is not None:
        counter.accept()
    return msg
