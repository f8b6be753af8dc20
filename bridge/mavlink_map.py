"""The MAVLink side of the co-simulation: message mapping, validation, and thin UDP links.

MAVLink 2, common dialect (``pymavlink.dialects.v20.common``). See bridge/README.md for the
field tables. In short:

* **State** (plant -> attitude controller, plant -> bridge): ``ODOMETRY`` (#331) with
  ``frame_id = MAV_FRAME_LOCAL_NED`` (position, attitude) and ``child_frame_id =
  MAV_FRAME_BODY_FRD`` (the twist: linear *and* angular velocity in the body frame, as the
  spec defines it). Our ``v`` is world-frame, so :func:`state_to_odometry` rotates it into the
  body frame and :func:`odometry_to_state` rotates it back (``child_frame_id =
  MAV_FRAME_LOCAL_NED`` is also accepted and sent on request: velocity then stays world-frame
  and is not rotated; the angular rates are always body FRD). ``time_usec`` is the simulation
  time ``tick * dt_us``. All floats are float32 (see "quantisation" below).
* **Exact state / actuator** ("lossless path"): a ``TUNNEL`` (#385) message whose payload is
  the exact :func:`bridge.messages.encode` bytes (StateMsg 128 bytes = the whole TUNNEL
  payload, ActuatorMsg 96 bytes), ``payload_type = TUNNEL_PAYLOAD_TYPE`` (a private-use value
  > 32767). Send it next to ODOMETRY / HIL_ACTUATOR_CONTROLS in the same datagram; receivers
  that know it (:func:`state_from_messages`, :func:`actuator_from_messages`) prefer it, so a
  MAVLink run can be bit-identical to an in-process one, while any other MAVLink tool still
  sees standard messages.
* **Actuators** (attitude controller -> plant): ``HIL_ACTUATOR_CONTROLS`` (#93),
  ``controls[i] = omega_i / omega_max`` in [0, 1] for motors 0..3 (linear in motor speed, like
  PX4's SITL motor outputs), ``controls[4:16] = 0``; ``mode`` has ``MAV_MODE_FLAG_SAFETY_ARMED``
  (when armed) and ``MAV_MODE_FLAG_HIL_ENABLED``; ``flags`` has
  ``HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP`` in lockstep runs; ``time_usec`` = simulation time of
  the state the command answers.
* **Ground-station telemetry** from a state: ``ATTITUDE_QUATERNION`` (#31) and
  ``LOCAL_POSITION_NED`` (#32), ``time_boot_ms`` = simulation time in ms.
* **HEARTBEAT** per component: :data:`PLANT`, :data:`ATTITUDE_CTRL`, :data:`BRIDGE`.

Quantisation: a float32 has a 24-bit significand, so a value ``y`` is carried with a rounding
error of at most ``|y| * 2**-24`` (6e-8 relative): 3.8e-6 m at 100 m, 6e-8 in quaternion
components, and for the motor commands at most ``omega_max * 2**-25`` = 3e-5 rad/s
(omega_max = 1000 rad/s). Received quaternions are renormalised in float64.

Validation: :class:`MavCodec.parse` takes one raw datagram and returns only valid messages;
garbage bytes, truncated frames, bad CRCs, unknown message ids, NaN/Inf in any float field
(except ODOMETRY's covariances, where NaN means "unknown") and quaternions with
``|norm - 1| > 1e-3`` are dropped and counted in a :class:`bridge.messages.RejectCounter`
(reasons :data:`MAVLINK_REJECT_REASONS`). It never raises on bad input.

UDP: :func:`parse_endpoint` reads pymavlink-style endpoint strings (``udpin:HOST:PORT`` binds
and answers the last sender, ``udpout:HOST:PORT`` sends to HOST:PORT from an ephemeral port and
receives the answers there). :class:`UdpLink` / :class:`MavConnection` are plain non-blocking
sockets with a ``select`` timeout, not ``mavutil`` connections (those keep their own stream
buffer across datagrams, target/heartbeat bookkeeping and other implicit state that we do not
want in a 1 kHz lockstep request/reply loop).
"""

from __future__ import annotations

import math
import os
import select
import socket
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple, TypeAlias

os.environ.setdefault("MAVLINK20", "1")  # for any later `pymavlink.mavutil` import in this process

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from bridge.messages import (
    NMOTORS,
    QUAT_NORM_TOL,
    ActuatorMsg,
    MessageError,
    RejectCounter,
    StateMsg,
    decode,
    encode,
    validate,
)
from plant.model import NX, P, Q, V, W, control_from_motor_speeds
from quadcascade.config import Airframe

MAVLinkMessage: TypeAlias = mavlink.MAVLink_message  #: base class of every pymavlink message

#: TUNNEL.payload_type of the exact bridge encoding (private-use range is > 32767).
TUNNEL_PAYLOAD_TYPE = 0x8051
TUNNEL_PAYLOAD_MAX = 128  #: bytes in a TUNNEL payload
HIL_CONTROLS = 16  #: entries of HIL_ACTUATOR_CONTROLS.controls
CONTROL_TOL = 1e-6  #: motor commands in [-CONTROL_TOL, 1 + CONTROL_TOL] are accepted (and clipped)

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
)
# The conversion helpers (odometry_to_state, hil_to_actuator, ...) raise MessageError with the
# reasons of bridge.messages.REJECT_REASONS plus "frame" (unsupported ODOMETRY frame).

#: Float fields allowed to be NaN (they carry "unknown" by spec), by message type.
NAN_ALLOWED: dict[str, frozenset[str]] = {
    "ODOMETRY": frozenset({"pose_covariance", "velocity_covariance"}),
}

#: Quaternion fields checked for unit norm, by message type (each entry: field names giving
#: the 4 components w, x, y, z; one name means an array field).
QUATERNION_FIELDS: dict[str, tuple[str, ...]] = {
    "ODOMETRY": ("q",),
    "ATTITUDE_QUATERNION": ("q1", "q2", "q3", "q4"),
    "HIL_STATE_QUATERNION": ("attitude_quaternion",),
}


# --------------------------------------------------------------------------------------------
# Components and heartbeats


@dataclass(frozen=True)
class Component:
    """A MAVLink component of the co-simulation."""

    name: str  # service name
    system_id: int  # MAVLink system id (the vehicle)
    component_id: int  # MAV_COMP_ID_*
    mav_type: int  # MAV_TYPE_* sent in HEARTBEAT.type
    autopilot: int  # MAV_AUTOPILOT_* sent in HEARTBEAT.autopilot

    def with_system(self, system_id: int) -> Component:
        """The same component on another vehicle (system id)."""
        return Component(self.name, system_id, self.component_id, self.mav_type, self.autopilot)


SYSTEM_ID = 1  #: default MAVLink system id of the vehicle
#: The plant simulates the airframe: MAV_TYPE_QUADROTOR, but it is no flight controller
#: (MAV_AUTOPILOT_INVALID), on a private-use component id.
PLANT = Component("plant", SYSTEM_ID, mavlink.MAV_COMP_ID_USER1, mavlink.MAV_TYPE_QUADROTOR,
                  mavlink.MAV_AUTOPILOT_INVALID)
#: The attitude controller is the vehicle's flight controller.
ATTITUDE_CTRL = Component("attitude_ctrl", SYSTEM_ID, mavlink.MAV_COMP_ID_AUTOPILOT1,
                          mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_GENERIC)
#: The bridge is an onboard companion relaying MAVLink telemetry to Zenoh.
BRIDGE = Component("bridge", SYSTEM_ID, mavlink.MAV_COMP_ID_ONBOARD_COMPUTER,
                   mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID)


def heartbeat(component: Component, *, armed: bool = False) -> mavlink.MAVLink_heartbeat_message:
    """HEARTBEAT of ``component``. A flight controller reports HIL and (if ``armed``) armed in
    ``base_mode`` and ACTIVE/STANDBY; other components send ``base_mode = 0`` and ACTIVE."""
    if component.autopilot == mavlink.MAV_AUTOPILOT_INVALID:
        base_mode, status = 0, mavlink.MAV_STATE_ACTIVE
    else:
        base_mode = mavlink.MAV_MODE_FLAG_HIL_ENABLED | (mavlink.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)
        status = mavlink.MAV_STATE_ACTIVE if armed else mavlink.MAV_STATE_STANDBY
    return mavlink.MAVLink_heartbeat_message(component.mav_type, component.autopilot, base_mode, 0, status, 3)


# --------------------------------------------------------------------------------------------
# Time


def sim_time_us(tick: int, dt_us: int) -> int:
    """Simulation time of ``tick`` in microseconds."""
    return int(tick) * int(dt_us)


def tick_from_time_us(time_usec: int, dt_us: int) -> int:
    """The tick of a simulation time; raise :class:`MessageError` ("tick") if it is not one."""
    if dt_us <= 0:
        raise ValueError(f"dt_us = {dt_us} must be > 0")
    tick, rest = divmod(int(time_usec), int(dt_us))
    if rest:
        raise MessageError("tick", f"time_usec {time_usec} is not a multiple of dt_us = {dt_us}")
    return tick


# --------------------------------------------------------------------------------------------
# State <-> ODOMETRY


def rotation_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrix (body -> world) of a unit quaternion (w, x, y, z)."""
    w, x, y, z = (float(c) for c in q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def _unit(q: Sequence[float], what: str) -> np.ndarray:
    qa = np.asarray(q, dtype=np.float64)
    if not np.all(np.isfinite(qa)):
        raise MessageError("nonfinite", f"{what} contains NaN or Inf")
    n = float(np.linalg.norm(qa))
    if abs(n - 1.0) > QUAT_NORM_TOL:
        raise MessageError("quaternion", f"{what} norm {n:.6g} is not within {QUAT_NORM_TOL:g} of 1")
    return qa / n


_NAN_COV = [math.nan] + [0.0] * 20  # "covariance unknown" by the ODOMETRY spec


def state_to_odometry(state: StateMsg, dt_us: int, *,
                      velocity_frame: int = mavlink.MAV_FRAME_BODY_FRD) -> mavlink.MAVLink_odometry_message:
    """ODOMETRY of ``state`` (float32 on the wire). ``velocity_frame`` is the child frame:
    ``MAV_FRAME_BODY_FRD`` (default; v rotated into the body) or ``MAV_FRAME_LOCAL_NED``."""
    x = state.x
    if velocity_frame == mavlink.MAV_FRAME_BODY_FRD:
        vel = rotation_matrix(x[Q]).T @ x[V]
    elif velocity_frame == mavlink.MAV_FRAME_LOCAL_NED:
        vel = x[V]
    else:
        raise ValueError(f"velocity_frame must be MAV_FRAME_BODY_FRD ({mavlink.MAV_FRAME_BODY_FRD}) or "
                         f"MAV_FRAME_LOCAL_NED ({mavlink.MAV_FRAME_LOCAL_NED}), got {velocity_frame}")
    p, om = x[P], x[W]
    return mavlink.MAVLink_odometry_message(
        sim_time_us(state.tick, dt_us), mavlink.MAV_FRAME_LOCAL_NED, velocity_frame,
        float(p[0]), float(p[1]), float(p[2]), [float(c) for c in x[Q]],
        float(vel[0]), float(vel[1]), float(vel[2]), float(om[0]), float(om[1]), float(om[2]),
        _NAN_COV, _NAN_COV, 0, mavlink.MAV_ESTIMATOR_TYPE_UNKNOWN, 100)


def odometry_to_state(m: Any, dt_us: int) -> StateMsg:
    """StateMsg from an ODOMETRY message (``stamp_ns = 0``: ODOMETRY carries no wall clock).

    Raises :class:`MessageError` for an unsupported frame, a time that is not a tick, a
    non-finite value or a non-unit quaternion. The quaternion is renormalised in float64.
    """
    if m.get_type() != "ODOMETRY":
        raise MessageError("type", f"expected ODOMETRY, got {m.get_type()}")
    if m.frame_id != mavlink.MAV_FRAME_LOCAL_NED:
        raise MessageError("frame", f"ODOMETRY frame_id {m.frame_id} is not MAV_FRAME_LOCAL_NED")
    q = _unit(m.q, "ODOMETRY.q")
    vel = np.array([m.vx, m.vy, m.vz], dtype=np.float64)
    if m.child_frame_id == mavlink.MAV_FRAME_BODY_FRD:
        vel = rotation_matrix(q) @ vel
    elif m.child_frame_id != mavlink.MAV_FRAME_LOCAL_NED:
        raise MessageError("frame", f"ODOMETRY child_frame_id {m.child_frame_id} is neither "
                                    f"MAV_FRAME_BODY_FRD nor MAV_FRAME_LOCAL_NED")
    x = np.empty(NX)
    x[P] = (m.x, m.y, m.z)
    x[V] = vel
    x[Q] = q
    x[W] = (m.rollspeed, m.pitchspeed, m.yawspeed)
    msg = StateMsg(tick_from_time_us(m.time_usec, dt_us), 0, x)
    validate(msg)
    return msg


# --------------------------------------------------------------------------------------------
# Exact path: the bridge encoding inside TUNNEL


def exact_tunnel(msg: StateMsg | ActuatorMsg, target_system: int = 0,
                 target_component: int = 0) -> mavlink.MAVLink_tunnel_message:
    """TUNNEL carrying the exact float64 encoding of a StateMsg or ActuatorMsg."""
    if not isinstance(msg, (StateMsg, ActuatorMsg)):
        raise TypeError(f"only StateMsg and ActuatorMsg fit a TUNNEL, not {type(msg).__name__}")
    data = encode(msg)
    payload = list(data) + [0] * (TUNNEL_PAYLOAD_MAX - len(data))
    return mavlink.MAVLink_tunnel_message(target_system, target_component, TUNNEL_PAYLOAD_TYPE,
                                          len(data), payload)


def is_exact_tunnel(m: Any) -> bool:
    """True if ``m`` is a TUNNEL of :data:`TUNNEL_PAYLOAD_TYPE`."""
    return bool(m.get_type() == "TUNNEL" and m.payload_type == TUNNEL_PAYLOAD_TYPE)


def tunnel_bytes(m: Any) -> bytes:
    """The payload bytes of a TUNNEL (``payload_length`` of them)."""
    n = int(m.payload_length)
    if not 0 <= n <= TUNNEL_PAYLOAD_MAX:
        raise MessageError("size", f"TUNNEL payload_length {n} > {TUNNEL_PAYLOAD_MAX}")
    return bytes(m.payload[:n])


def from_tunnel(m: Any) -> StateMsg | ActuatorMsg:
    """The message inside an exact TUNNEL; raise :class:`MessageError` if it is not one.

    The result is cached on ``m`` (validation in :meth:`MavCodec.parse` decodes it once).
    """
    cached = getattr(m, "_bridge_msg", None)
    if cached is not None:
        return cached
    if not is_exact_tunnel(m):
        raise MessageError("type", f"not a TUNNEL of payload type {TUNNEL_PAYLOAD_TYPE}")
    msg = decode(tunnel_bytes(m))
    if not isinstance(msg, (StateMsg, ActuatorMsg)):
        raise MessageError("type", f"a TUNNEL cannot carry a {type(msg).__name__}")
    m._bridge_msg = msg
    return msg


# --------------------------------------------------------------------------------------------
# ActuatorMsg <-> HIL_ACTUATOR_CONTROLS


def actuator_to_hil(msg: ActuatorMsg, omega_max: float, dt_us: int, *, lockstep: bool = False,
                    armed: bool = True) -> mavlink.MAVLink_hil_actuator_controls_message:
    """HIL_ACTUATOR_CONTROLS of ``msg``: ``controls[i] = clip(omega_i / omega_max, 0, 1)``."""
    if not omega_max > 0:
        raise ValueError(f"omega_max = {omega_max} must be > 0")
    c = np.clip(msg.omega / float(omega_max), 0.0, 1.0)
    controls = [float(v) for v in c] + [0.0] * (HIL_CONTROLS - NMOTORS)
    mode = mavlink.MAV_MODE_FLAG_HIL_ENABLED | (mavlink.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)
    flags = mavlink.HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP if lockstep else 0
    return mavlink.MAVLink_hil_actuator_controls_message(sim_time_us(msg.tick, dt_us), controls, mode, flags)


def hil_armed(m: Any) -> bool:
    """``MAV_MODE_FLAG_SAFETY_ARMED`` of a HIL_ACTUATOR_CONTROLS (the plant should idle if not)."""
    return bool(m.mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)


def hil_lockstep(m: Any) -> bool:
    """``HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP`` of a HIL_ACTUATOR_CONTROLS."""
    return bool(m.flags & mavlink.HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP)


def hil_to_actuator(m: Any, af: Airframe, dt_us: int) -> ActuatorMsg:
    """ActuatorMsg from HIL_ACTUATOR_CONTROLS: ``omega = controls[0:4] * omega_max``.

    HIL_ACTUATOR_CONTROLS cannot carry the unsaturated control, so ``u`` is the (saturated)
    ``(F, tau)`` the motor speeds produce; stamps are 0. Use the exact TUNNEL for both.
    Raises :class:`MessageError` for non-finite or out-of-range ([0, 1]) motor commands.
    """
    if m.get_type() != "HIL_ACTUATOR_CONTROLS":
        raise MessageError("type", f"expected HIL_ACTUATOR_CONTROLS, got {m.get_type()}")
    c = np.asarray(m.controls, dtype=np.float64)
    if not np.all(np.isfinite(c)):
        raise MessageError("nonfinite", "HIL_ACTUATOR_CONTROLS.controls contains NaN or Inf")
    motors = c[:NMOTORS]
    if motors.min() < -CONTROL_TOL or motors.max() > 1.0 + CONTROL_TOL:
        raise MessageError("motor_speed", f"motor commands {motors.tolist()} outside [0, 1]")
    omega = np.clip(motors, 0.0, 1.0) * af.omega_max
    u = control_from_motor_speeds(af, omega)
    msg = ActuatorMsg(tick_from_time_us(m.time_usec, dt_us), 0, 0, omega, u)
    validate(msg)
    return msg


# --------------------------------------------------------------------------------------------
# Ground-station telemetry


def _boot_ms(tick: int, dt_us: int) -> int:
    return (sim_time_us(tick, dt_us) // 1000) & 0xFFFFFFFF


def state_to_attitude_quaternion(state: StateMsg, dt_us: int) -> mavlink.MAVLink_attitude_quaternion_message:
    """ATTITUDE_QUATERNION: q1..q4 = (w, x, y, z) body->NED, rates body FRD rad/s."""
    q, om = state.x[Q], state.x[W]
    return mavlink.MAVLink_attitude_quaternion_message(
        _boot_ms(state.tick, dt_us), float(q[0]), float(q[1]), float(q[2]), float(q[3]),
        float(om[0]), float(om[1]), float(om[2]), [0.0, 0.0, 0.0, 0.0])


def state_to_local_position_ned(state: StateMsg, dt_us: int) -> mavlink.MAVLink_local_position_ned_message:
    """LOCAL_POSITION_NED: position m and velocity m/s, both world NED."""
    p, v = state.x[P], state.x[V]
    return mavlink.MAVLink_local_position_ned_message(
        _boot_ms(state.tick, dt_us), float(p[0]), float(p[1]), float(p[2]),
        float(v[0]), float(v[1]), float(v[2]))


def telemetry(state: StateMsg, dt_us: int) -> list[MAVLinkMessage]:
    """The ground-station telemetry of ``state``: [ATTITUDE_QUATERNION, LOCAL_POSITION_NED]."""
    return [state_to_attitude_quaternion(state, dt_us), state_to_local_position_ned(state, dt_us)]


# --------------------------------------------------------------------------------------------
# Bundles: what to send, and how to read it back


def state_messages(state: StateMsg, dt_us: int, *, odometry: bool = True, exact: bool = True,
                   gcs: bool = False, target: tuple[int, int] = (0, 0)) -> list[MAVLinkMessage]:
    """The messages that carry ``state``: ODOMETRY, the exact TUNNEL, and/or GCS telemetry."""
    out: list[MAVLinkMessage] = []
    if odometry:
        out.append(state_to_odometry(state, dt_us))
    if exact:
        out.append(exact_tunnel(state, *target))
    if gcs:
        out.extend(telemetry(state, dt_us))
    return out


def actuator_messages(msg: ActuatorMsg, omega_max: float, dt_us: int, *, lockstep: bool = False,
                      armed: bool = True, exact: bool = True,
                      target: tuple[int, int] = (0, 0)) -> list[MAVLinkMessage]:
    """The messages that carry ``msg``: HIL_ACTUATOR_CONTROLS and (``exact``) the TUNNEL."""
    out: list[MAVLinkMessage] = [actuator_to_hil(msg, omega_max, dt_us, lockstep=lockstep, armed=armed)]
    if exact:
        out.append(exact_tunnel(msg, *target))
    return out


def _newest(msgs: Iterable[Any], standard: str, kind: type, convert: Callable[[Any], Any], dt_us: int,
            counter: RejectCounter | None) -> Any:
    """The newest ``kind`` message: exact TUNNELs first, ``standard`` ones only if newer."""
    exact: Any = None
    others: list[Any] = []
    for m in msgs:
        try:
            if is_exact_tunnel(m):
                inner = from_tunnel(m)
                if isinstance(inner, kind) and (exact is None or inner.tick > exact.tick):
                    exact = inner
            elif m.get_type() == standard:
                others.append(m)
        except MessageError as exc:
            if counter is not None:
                counter.reject(exc.reason, exc.detail)
    best = exact
    for m in others:  # converted only if newer than the best exact message
        if best is not None and m.time_usec <= sim_time_us(best.tick, dt_us):
            continue
        try:
            cand = convert(m)
        except MessageError as exc:
            if counter is not None:
                counter.reject(exc.reason, exc.detail)
            continue
        if best is None or cand.tick > best.tick:
            best = cand
    return best


def states_from_messages(msgs: Iterable[Any], dt_us: int,
                         counter: RejectCounter | None = None) -> list[StateMsg]:
    """Every state of a batch of messages, oldest first, one per tick (exact TUNNEL preferred).

    A datagram carries ODOMETRY and the exact TUNNEL of the same state; an ODOMETRY is
    converted only when no TUNNEL of its tick came along (a third-party simulator). Messages
    that do not convert are skipped and counted with their reason.
    """
    exact: dict[int, StateMsg] = {}
    odometry: list[Any] = []
    for m in msgs:
        try:
            if is_exact_tunnel(m):
                inner = from_tunnel(m)
                if isinstance(inner, StateMsg):
                    exact[inner.tick] = inner
            elif m.get_type() == "ODOMETRY":
                odometry.append(m)
        except MessageError as exc:
            if counter is not None:
                counter.reject(exc.reason, exc.detail)
    for m in odometry:
        if m.time_usec % dt_us == 0 and m.time_usec // dt_us in exact:
            continue
        try:
            st = odometry_to_state(m, dt_us)
        except MessageError as exc:
            if counter is not None:
                counter.reject(exc.reason, exc.detail)
            continue
        exact.setdefault(st.tick, st)
    return [exact[t] for t in sorted(exact)]


def state_from_messages(msgs: Iterable[Any], dt_us: int,
                        counter: RejectCounter | None = None) -> StateMsg | None:
    """The newest state among ODOMETRY and exact-TUNNEL messages (exact wins at equal tick).

    Messages that do not convert are skipped (and counted with their reason); ``None`` if
    there is no state at all.
    """
    states = states_from_messages(msgs, dt_us, counter)
    return states[-1] if states else None


def actuator_from_messages(msgs: Iterable[Any], af: Airframe, dt_us: int,
                           counter: RejectCounter | None = None) -> ActuatorMsg | None:
    """The newest command among HIL_ACTUATOR_CONTROLS and exact-TUNNEL messages (exact wins)."""
    return _newest(msgs, "HIL_ACTUATOR_CONTROLS", ActuatorMsg,
                   lambda m: hil_to_actuator(m, af, dt_us), dt_us, counter)


# --------------------------------------------------------------------------------------------
# Validation and the codec


_FLOAT_TYPES = ("float", "double")
_float_fields_cache: dict[type, tuple[str, ...]] = {}


def _float_fields(m: Any) -> tuple[str, ...]:
    cls = type(m)
    names = _float_fields_cache.get(cls)
    if names is None:
        allowed = NAN_ALLOWED.get(m.get_type(), frozenset())
        names = tuple(n for n, t in zip(cls.fieldnames, cls.fieldtypes, strict=True)
                      if t in _FLOAT_TYPES and n not in allowed)
        _float_fields_cache[cls] = names
    return names


def check_mavlink(m: Any) -> None:
    """Raise :class:`MessageError` if a decoded MAVLink message carries NaN/Inf (outside
    :data:`NAN_ALLOWED`), a non-unit quaternion, or (exact TUNNEL) an invalid payload."""
    typ = m.get_type()
    for name in _float_fields(m):
        v = getattr(m, name)
        vals = v if isinstance(v, (list, tuple)) else (v,)
        if not all(math.isfinite(c) for c in vals):
            raise MessageError("mavlink_nonfinite", f"{typ}.{name} = {v!r} is not finite")
    fields = QUATERNION_FIELDS.get(typ)
    if fields:
        comps = list(getattr(m, fields[0])) if len(fields) == 1 else [getattr(m, f) for f in fields]
        n = math.sqrt(sum(c * c for c in comps))
        if abs(n - 1.0) > QUAT_NORM_TOL:
            raise MessageError("mavlink_quaternion", f"{typ} quaternion norm {n:.6g} is not within "
                                                     f"{QUAT_NORM_TOL:g} of 1")
    if typ == "TUNNEL" and m.payload_type == TUNNEL_PAYLOAD_TYPE:
        try:
            from_tunnel(m)
        except MessageError as exc:
            raise MessageError("mavlink_tunnel", f"exact payload rejected: {exc}") from None


def _bad_data_reason(text: str) -> str:
    t = text.lower()
    if "prefix" in t:
        return "mavlink_garbage"
    if "crc" in t:
        return "mavlink_crc"
    if "length" in t:
        return "mavlink_length"
    return "mavlink_bad_frame"


class MavCodec:
    """Packs outgoing messages (MAVLink 2, with this component's ids and a sequence number)
    and parses incoming datagrams into validated messages. Not thread-safe: use one per thread.
    """

    def __init__(self, component: Component, counter: RejectCounter | None = None) -> None:
        self.component = component
        self.counter = counter if counter is not None else RejectCounter()
        self._tx = mavlink.MAVLink(None, component.system_id, component.component_id)
        self._rx = mavlink.MAVLink(None, component.system_id, component.component_id)
        self._rx.robust_parsing = True

    def pack(self, *msgs: MAVLinkMessage) -> bytes:
        """The wire bytes of ``msgs`` (one frame each, concatenated: one datagram)."""
        out = []
        for m in msgs:
            out.append(m.pack(self._tx))
            self._tx.seq = (self._tx.seq + 1) % 256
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
        self._reset_rx()
        try:
            raw = self._rx.parse_buffer(bytes(data)) or []
        except Exception as exc:  # pymavlink should not raise in robust mode; be safe anyway
            self._reset_rx()
            self._reject("mavlink_bad_frame", f"{type(exc).__name__}: {exc}")
            return []
        leftover = self._rx.buf_len()
        self._reset_rx()
        out: list[MAVLinkMessage] = []
        for m in raw:
            if isinstance(m, mavlink.MAVLink_bad_data):
                self._reject(_bad_data_reason(str(m.reason)), str(m.reason))
                continue
            if isinstance(m, mavlink.MAVLink_unknown):
                self._reject("mavlink_unknown_id", m.get_type())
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


# --------------------------------------------------------------------------------------------
# UDP endpoints


class EndpointError(ValueError):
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
    """A :class:`UdpLink` plus a :class:`MavCodec`: send messages, receive validated messages."""

    def __init__(self, endpoint: str | Endpoint, component: Component, counter: RejectCounter | None = None,
                 *, remote: tuple[str, int] | None = None) -> None:
        self.link = UdpLink(endpoint, remote=remote)
        self.codec = MavCodec(component, counter)

    @property
    def counter(self) -> RejectCounter:
        """Accepted / rejected counts of everything received."""
        return self.codec.counter

    def send(self, *msgs: MAVLinkMessage) -> bool:
        """Send ``msgs`` in one datagram."""
        return self.link.send(self.codec.pack(*msgs))

    def recv(self, timeout: float | None = 0.0) -> list[MAVLinkMessage]:
        """The valid messages of one datagram (waiting up to ``timeout`` s); [] if none."""
        data = self.link.recv(timeout)
        return [] if data is None else self.codec.parse(data)

    def poll(self, timeout: float | None = 0.0) -> list[MAVLinkMessage]:
        """Wait up to ``timeout`` s for a datagram, then drain all queued ones; their messages."""
        out: list[MAVLinkMessage] = []
        data = self.link.recv(timeout)
        while data is not None:
            out.extend(self.codec.parse(data))
            data = self.link.recv(0.0)
        return out

    def close(self) -> None:
        """Close the socket."""
        self.link.close()

    def __enter__(self) -> MavConnection:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
