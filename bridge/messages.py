"""The five messages of the co-simulation, each declared once, and their exact binary wire encoding.

:class:`StateMsg`, :class:`ActuatorMsg`, :class:`ControlMsg` and :class:`SetpointMsg` are defined here; the position
stage's prediction is :class:`foundation.state.Prediction` (the one type from the OCP to the
attitude stage). Each message's wire form is declared once, as data, below: a
:class:`bridge.schema.Schema` (type byte, fields in wire order with dtype, shape, unit, valid
range and meaning). :data:`WIRE` compiles the five at import; encoding, decoding, validation
and the message tables of bridge/README.md all come from the declarations
(``python -m bridge.messages --write bridge/README.md`` regenerates the tables, and
tests/bridge/test_bridge_messages.py fails when they differ). A new field is a Field line below, its
attribute in the class, and a :data:`VERSION` bump: this file only.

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

Wire format: an 8-byte preamble (magic ``b"QC"``, type byte, :data:`VERSION`, uint32 ``n`` =
N of a Prediction, else 0), then the fields as declared, little-endian, no padding; every
float is an IEEE-754 float64, so encoding is exact: ``decode(encode(m))`` is bit-identical to
``m``. The offsets and sizes are in the generated tables (``python -m bridge.messages``); a
StateMsg fits a MAVLink TUNNEL payload. Version 2 dropped the controller's wrench from
ActuatorMsg (the plant needs only motor speeds); version 3 added the Prediction's ``flags`` (a
shifted fallback, unconverged, late) and the run-control message, which replaced free-form
STATUSTEXT / text events that any sender could forge; version 4 the ground station's set point
(:class:`SetpointMsg`); version 5 the Prediction's ``landing`` flag (a receiver of version 4 would
refuse it as an unknown bit). A change of layout or meaning bumps :data:`VERSION`.

:func:`decode` validates everything and raises :class:`bridge.schema.MessageError` (a
``ValueError``) with a short machine-readable ``reason`` (one of :data:`REJECT_REASONS`) and a
one-line human-readable text. :func:`try_decode` never raises on bad input; it counts the
rejection in a :class:`foundation.rejects.RejectCounter` and returns ``None``. :func:`encode`
does not check values (use :func:`validate` on the sending side if wanted), only shapes.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar, overload

import numpy as np

from bridge.schema import AtLeast, Bits, Dim, Field, MessageError, OneOf, Schema, UnitQuaternion, Wire, splice
from foundation.rejects import RejectCounter
from foundation.state import (
    NMOTORS,
    NU,
    NX,
    PREDICTION_LANDING,
    PREDICTION_LATE,
    PREDICTION_SHIFTED,
    PREDICTION_UNCONVERGED,
    P,
    Prediction,
    Q,
    V,
    W,
)

MAGIC = b"QC"  #: first two bytes of every encoded message
VERSION = 5  #: wire-format version written by :func:`encode`; :func:`decode` accepts only this
TYPE_STATE = 1  #: type byte of :class:`StateMsg`
TYPE_REFERENCE = 2  #: type byte of :class:`foundation.state.Prediction`
TYPE_ACTUATOR = 3  #: type byte of :class:`ActuatorMsg`
TYPE_CONTROL = 4  #: type byte of :class:`ControlMsg`
TYPE_SETPOINT = 5  #: type byte of :class:`SetpointMsg`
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
    "speed",  # a SetpointMsg's speed <= 0
    "control",  # a ControlMsg of unknown kind, or one that does not fit the run (foundation.runend)
    "future",  # a tick beyond the receiver's acceptance window (foundation.window)
    "stale",  # a tick older than the receiver's acceptance window
    "malformed",  # not bytes at all, or an unforeseen decoding failure (try_decode only)
)


class _Msg:
    """Common behaviour: fields made exact by the declaration; equality and hash bitwise on the encoding."""

    def __post_init__(self) -> None:
        _COERCE[type(self)](self)

    def __eq__(self, other: object) -> bool:
        if type(other) is not type(self):
            return NotImplemented
        return encode(self) == encode(other)  # type: ignore[arg-type]

    def __hash__(self) -> int:
        return hash(encode(self))  # type: ignore[arg-type]


@dataclass(frozen=True, eq=False)
class StateMsg(_Msg):
    """The plant state at one tick (plant -> controllers, and bridge -> position stage)."""

    tick: int
    stamp_ns: int
    x: np.ndarray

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

    tick: int
    stamp_ns: int
    state_stamp_ns: int
    omega: np.ndarray


@dataclass(frozen=True, eq=False)
class ControlMsg(_Msg):
    """Run control (plant -> attitude stage and bridge over MAVLink; bridge -> stages over Zenoh).

    ``kind`` is :data:`CONTROL_COMPLETE` or :data:`CONTROL_FAILED`, ``tick`` the plant's tick
    when it was sent and ``planned`` the run's planned number of ticks. A receiver takes it
    only if it fits the run as the receiver knows it (:func:`foundation.runend.control_fits`):
    a completion must be at the planned end of the run and near the states the receiver has seen.
    """

    tick: int
    kind: int
    planned: int

    @property
    def complete(self) -> bool:
        """Whether it says the run is complete (else: failed, or an unknown kind)."""
        return self.kind == CONTROL_COMPLETE

    @property
    def text(self) -> str:
        """:data:`RUN_COMPLETE` / :data:`RUN_FAILED`."""
        return CONTROL_KINDS.get(self.kind, f"unknown control kind {self.kind}")


@dataclass(frozen=True, eq=False)
class SetpointMsg(_Msg):
    """A ground station's set point (the vehicle, attitude stage -> position stage; docs/gcs.md).

    The position stage applies it at the first of its samples at or after ``tick`` (never "the
    newest wins": set points apply in the order of their ticks, then of ``seq``); from there its
    reference moves straight to ``p`` at ``speed``, with yaw ``yaw``. The vehicle checked it
    against ``[envelope]`` before it sent it; the position stage checks again.
    """

    tick: int
    seq: int
    p: np.ndarray
    yaw: float
    speed: float


N = Dim("N", 1, MAX_HORIZON, "horizon")  #: a Prediction's steps, carried in the preamble's n
TICK = Field("tick", "int64", (), "tick", AtLeast(0, "tick"), "tick of the state (sim time = tick * dt)")
STAMP = Field("stamp_ns", "int64", (), "ns", AtLeast(0, "stamp"),
              "wall-clock send time since the Unix epoch (`time.time_ns()`); 0 in lockstep")
_STATE = "p (m, world NED), v (m/s, world NED), q (w, x, y, z, body->world), Omega (rad/s, body FRD)"

STATE = Schema(TYPE_STATE, StateMsg, (
    TICK, STAMP,
    Field("x", "float64", (NX,), "m, m/s, 1, rad/s", UnitQuaternion(Q, QUAT_NORM_TOL), f"the state: {_STATE}"),
), "the plant state at one tick (plant -> controllers, bridge -> position stage); it fits a MAVLink TUNNEL")

PREDICTION = Schema(TYPE_REFERENCE, Prediction, (
    Field("tick", "int64", (), "tick", AtLeast(0, "tick"), "tick of the state the solution was computed from"),
    STAMP,
    Field("h", "float64", (), "s", AtLeast(0.0, "sample_time", strict=True), "sample time h_p of the prediction"),
    Field("solve_ms", "float64", (), "ms", AtLeast(0.0, "solve_time"), "wall-clock solver time of this solution"),
    Field("flags", "int64", (), "", Bits({PREDICTION_SHIFTED: "shifted", PREDICTION_UNCONVERGED: "unconverged",
                                          PREDICTION_LATE: "late", PREDICTION_LANDING: "landing"}, "flags"),
          "how the stage came by it (0: a converged solve, in time, not landing)"),
    Field("x0", "float64", (NX,), "as `x`", UnitQuaternion(Q, QUAT_NORM_TOL), "the state it was computed from"),
    Field("X", "float64", (N + 1, NX), "as `x`", UnitQuaternion(Q, PREDICTION_QUAT_NORM_TOL),
          "predicted states at t = tick dt + k h, k = 0..N (RK4 at h_p lets the quaternion norm drift)"),
    Field("U", "float64", (N, NU), "N, N m", None, "predicted controls (F >= 0 along body -z, tau body FRD), "
                                                  "U[k] held over [k h, (k+1) h)"),
), "the position stage's solution, the trajectory the attitude stage tracks (position -> attitude stage)")

ACTUATOR = Schema(TYPE_ACTUATOR, ActuatorMsg, (
    Field("tick", "int64", (), "tick", AtLeast(0, "tick"),
          "tick of the state the command answers (applied from the next plant step)"),
    STAMP,
    Field("state_stamp_ns", "int64", (), "ns", AtLeast(0, "stamp"),
          "`stamp_ns` of the StateMsg it answers (latency = `stamp_ns` - this); 0 in lockstep"),
    Field("omega", "float64", (NMOTORS,), "rad/s", AtLeast(0.0, "motor_speed"),
          "motor speeds, motors 0..3 (the order of eq. 1), at most `[airframe] omega_max`"),
), "motor commands of the attitude stage (attitude stage -> plant)")

CONTROL = Schema(TYPE_CONTROL, ControlMsg, (
    Field("tick", "int64", (), "tick", AtLeast(0, "tick"), "the plant's tick when it was sent"),
    Field("kind", "int64", (), "", OneOf({CONTROL_COMPLETE: "complete", CONTROL_FAILED: "failed"}, "control"),
          "how the run ended"),
    Field("planned", "int64", (), "tick", AtLeast(0, "control"), "the run's planned number of ticks"),
), "run control, the end of a run (plant -> attitude stage, bridge; bridge -> stages)")

SETPOINT = Schema(TYPE_SETPOINT, SetpointMsg, (
    Field("tick", "int64", (), "tick", AtLeast(0, "tick"), "the set point applies from the first position sample "
                                                           "at or after this tick"),
    Field("seq", "int64", (), "", AtLeast(0, "tick"), "the vehicle's count of its set points (orders those of "
                                                       "one tick)"),
    Field("p", "float64", (3,), "m", None, "the set point, world NED (z down)"),
    Field("yaw", "float64", (), "rad", None, "yaw at the set point"),
    Field("speed", "float64", (), "m/s", AtLeast(0.0, "speed", strict=True),
          "speed of the reference towards it (at most `[envelope] speed`)"),
), "a ground station's set point, checked against the flight envelope (attitude stage -> position stage)")

WIRE = Wire(MAGIC, VERSION, (STATE, PREDICTION, ACTUATOR, CONTROL, SETPOINT))  #: the one wire format, compiled
_COERCE = {c.schema.cls: c.coerce for c in WIRE.codecs}

Message = StateMsg | Prediction | ActuatorMsg | ControlMsg | SetpointMsg  #: any bridge message
M = TypeVar("M", StateMsg, Prediction, ActuatorMsg, ControlMsg, SetpointMsg)
Buffer = bytes | bytearray | memoryview

STATE_SIZE = WIRE.codec(StateMsg).layout(0).size  #: encoded StateMsg size, bytes (128)
ACTUATOR_SIZE = WIRE.codec(ActuatorMsg).layout(0).size  #: encoded ActuatorMsg size (64)
CONTROL_SIZE = WIRE.codec(ControlMsg).layout(0).size  #: encoded ControlMsg size (32)
SETPOINT_SIZE = WIRE.codec(SetpointMsg).layout(0).size  #: encoded SetpointMsg size (64)


def reference_size(n: int) -> int:
    """Encoded size in bytes of a Prediction with ``n`` prediction steps."""
    return WIRE.codec(Prediction).layout(n).size


def encode(msg: Message) -> bytes:
    """The exact binary encoding of ``msg`` (the layout: the declarations above)."""
    return WIRE.encode(msg)


def validate(msg: Message) -> None:
    """Raise :class:`MessageError` unless ``msg`` passes every check :func:`decode` makes."""
    WIRE.validate(msg)


def peek_type(data: Buffer) -> int | None:
    """The type byte of an encoded message, or ``None`` if it does not even have a preamble."""
    return WIRE.peek_type(data)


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
    msg: Message = WIRE.decode(data, expect)
    return msg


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


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m bridge.messages [--write FILE ...]``: print the message tables, or rewrite them in FILE."""
    ap = argparse.ArgumentParser(prog="python -m bridge.messages", description=main.__doc__)
    ap.add_argument("--write", type=Path, nargs="*", default=[], metavar="FILE",
                    help="rewrite the generated tables in these documents (e.g. bridge/README.md)")
    ns = ap.parse_args(argv)
    tables = WIRE.markdown()
    for path in ns.write:
        path.write_text(splice(path.read_text(), tables))
    if not ns.write:
        sys.stdout.write(tables)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
