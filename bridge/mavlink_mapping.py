"""The MAVLink 2 mapping of the co-simulation's messages (common dialect): what each field means.

* **State** (plant -> attitude controller, plant -> bridge): ``ODOMETRY`` (#331) with
  ``frame_id = MAV_FRAME_LOCAL_NED`` and ``child_frame_id = MAV_FRAME_BODY_FRD`` (the twist,
  linear and angular, in the body frame as the spec defines it; ``MAV_FRAME_LOCAL_NED`` is
  accepted too). ``time_usec`` is the simulation time ``tick * dt_us``. Floats are float32:
  a value ``y`` carries a rounding error of at most ``|y| * 2**-24``.
* **Exact path**: a ``TUNNEL`` (#385) of private payload type :data:`TUNNEL_PAYLOAD_TYPE`
  whose payload is the exact :func:`bridge.messages.encode` bytes, sent in the same datagram
  as the standard message; receivers prefer it, so lockstep runs are bit-identical.
* **Actuators** (attitude controller -> plant): ``HIL_ACTUATOR_CONTROLS`` (#93),
  ``controls[i] = omega_i / omega_max`` in [0, 1] for motors 0..3; ``mode`` has
  ``MAV_MODE_FLAG_SAFETY_ARMED`` and ``MAV_MODE_FLAG_HIL_ENABLED``; ``flags`` has
  ``HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP`` in lockstep; ``time_usec`` = the answered state's time.
* **Ground-station telemetry** (the bridge, as the vehicle, docs/gcs.md): ``ATTITUDE`` (#30),
  ``ATTITUDE_QUATERNION`` (#31), ``LOCAL_POSITION_NED`` (#32) and ``POSITION_TARGET_LOCAL_NED``
  (#85, the scenario's set point); the ``gcs/up`` envelope (a flags byte + the ground
  station's frame) and PARAM_VALUE. What the vehicle answers (arming, its parameter table) is
  the flight controller's behaviour: :mod:`attitude_ctrl.vehicle`.
* **HEARTBEAT** per component (:data:`PLANT`, :data:`ATTITUDE_CTRL`, :data:`BRIDGE`).
* **Run control** (the end of a run, complete or failed): a :class:`bridge.messages.ControlMsg`
  in an exact TUNNEL, validated by each receiver against the run it flies
  (:func:`foundation.runend.control_fits`), not a STATUSTEXT.
* **Standard wire** (``--wire standard``, docs/wire.md): ODOMETRY and HIL_ACTUATOR_CONTROLS
  alone. Senders leave the TUNNEL out (``exact=False``); receivers refuse an exact TUNNEL copy
  (counted ``"tunnel"``) and, given their mode, a command whose LOCKSTEP flag says otherwise
  (``"lockstep"``). The end of the run is read from standard messages (:class:`RunControl`):
  the state of the planned last tick completes it; a plant HEARTBEAT in ``MAV_STATE_POWEROFF``
  followed by silence fails it.

The conversions raise :class:`bridge.schema.MessageError` (reasons of
:data:`bridge.messages.REJECT_REASONS` plus ``"frame"``, and on a standard wire ``"tunnel"``,
``"lockstep"``); the batch readers
(:func:`states_from_messages`, :func:`actuators_from_messages`, :func:`controls_from_messages`)
count and skip bad messages; which ticks to take is the receiver's acceptance window.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import Any, TypeAlias

os.environ.setdefault("MAVLINK20", "1")  # for any later `pymavlink.mavutil` import in this process

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from bridge.messages import (
    CONTROL_COMPLETE,
    CONTROL_FAILED,
    QUAT_NORM_TOL,
    ActuatorMsg,
    ControlMsg,
    StateMsg,
    decode,
    encode,
    validate,
)
from bridge.schema import MessageError
from foundation.config import Home
from foundation.rejects import RejectCounter
from foundation.scenarios import Setpoint
from foundation.state import NMOTORS, NX, P, Q, V, W
from foundation.ticks import time_us

MAVLinkMessage: TypeAlias = mavlink.MAVLink_message  #: base class of every pymavlink message

#: TUNNEL.payload_type of the exact bridge encoding (private-use range is > 32767).
TUNNEL_PAYLOAD_TYPE = 0x8051
TUNNEL_PAYLOAD_MAX = 128  #: bytes in a TUNNEL payload
HIL_CONTROLS = 16  #: entries of HIL_ACTUATOR_CONTROLS.controls
CONTROL_TOL = 1e-6  #: motor commands in [-CONTROL_TOL, 1 + CONTROL_TOL] are accepted (and clipped)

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
#: MAV_AUTOPILOT_PX4: its flight modes are PX4's custom modes (:data:`PX4_MODES`), the encoding
#: MAVSDK, QGroundControl and MAVProxy decode for a PX4 autopilot (a generic autopilot's
#: custom_mode has no meaning any of them shows).
ATTITUDE_CTRL = Component("attitude_ctrl", SYSTEM_ID, mavlink.MAV_COMP_ID_AUTOPILOT1,
                          mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4)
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


sim_time_us = time_us  #: simulation time of a tick in microseconds (foundation.ticks)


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


def _rotation_rows(w: float, x: float, y: float, z: float) -> tuple[tuple[float, float, float], ...]:
    """The rows of the rotation matrix (body -> world) of the unit quaternion (w, x, y, z), as floats."""
    return ((1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)),
            (2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)),
            (2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)))


def rotation_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrix (body -> world) of a unit quaternion (w, x, y, z)."""
    w, x, y, z = (float(c) for c in q)
    return np.array(_rotation_rows(w, x, y, z))


def _unit(q: Sequence[float], what: str) -> np.ndarray:
    qa = np.asarray(q, dtype=np.float64)
    if not np.all(np.isfinite(qa)):
        raise MessageError("nonfinite", f"{what} contains NaN or Inf")
    n = float(np.linalg.norm(qa))
    if abs(n - 1.0) > QUAT_NORM_TOL:
        raise MessageError("quaternion", f"{what} norm {n:.6g} is not within {QUAT_NORM_TOL:g} of 1")
    return qa / n


_NAN_COV = [math.nan] + [0.0] * 20  # "covariance unknown" by the ODOMETRY spec


def _to_body(q: Sequence[float], v: Sequence[float]) -> tuple[float, float, float]:
    """``R(q).T @ v``: a world vector in the body frame, in Python floats (no numpy dispatch for
    3 numbers; the entries of :func:`rotation_matrix`, each column's dot product left to right)."""
    r0, r1, r2 = _rotation_rows(*q)
    v0, v1, v2 = v
    return (r0[0] * v0 + r1[0] * v1 + r2[0] * v2, r0[1] * v0 + r1[1] * v1 + r2[1] * v2,
            r0[2] * v0 + r1[2] * v1 + r2[2] * v2)


def state_to_odometry(state: StateMsg, dt_us: int, *,
                      velocity_frame: int = mavlink.MAV_FRAME_BODY_FRD) -> mavlink.MAVLink_odometry_message:
    """ODOMETRY of ``state`` (float32 on the wire). ``velocity_frame`` is the child frame:
    ``MAV_FRAME_BODY_FRD`` (default; v rotated into the body) or ``MAV_FRAME_LOCAL_NED``."""
    x = state.x.tolist()  # 13 Python floats, read once
    q = x[Q]
    if velocity_frame == mavlink.MAV_FRAME_BODY_FRD:
        vel = _to_body(q, x[V])
    elif velocity_frame == mavlink.MAV_FRAME_LOCAL_NED:
        vel = tuple(x[V])
    else:
        raise ValueError(f"velocity_frame must be MAV_FRAME_BODY_FRD ({mavlink.MAV_FRAME_BODY_FRD}) or "
                         f"MAV_FRAME_LOCAL_NED ({mavlink.MAV_FRAME_LOCAL_NED}), got {velocity_frame}")
    return mavlink.MAVLink_odometry_message(
        sim_time_us(state.tick, dt_us), mavlink.MAV_FRAME_LOCAL_NED, velocity_frame, x[0], x[1], x[2], q,
        vel[0], vel[1], vel[2], x[10], x[11], x[12], _NAN_COV, _NAN_COV, 0, mavlink.MAV_ESTIMATOR_TYPE_UNKNOWN, 100)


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


def exact_tunnel(msg: StateMsg | ActuatorMsg | ControlMsg, target_system: int = 0,
                 target_component: int = 0) -> mavlink.MAVLink_tunnel_message:
    """TUNNEL carrying the exact float64 encoding of a StateMsg, ActuatorMsg or ControlMsg."""
    if not isinstance(msg, (StateMsg, ActuatorMsg, ControlMsg)):
        raise TypeError(f"only StateMsg, ActuatorMsg and ControlMsg fit a TUNNEL, not {type(msg).__name__}")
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


def from_tunnel(m: Any) -> StateMsg | ActuatorMsg | ControlMsg:
    """The message inside an exact TUNNEL; raise :class:`MessageError` if it is not one.

    The result is cached on ``m`` (validation in :meth:`MavCodec.parse` decodes it once).
    """
    cached = getattr(m, "_bridge_msg", None)
    if cached is not None:
        return cached
    if not is_exact_tunnel(m):
        raise MessageError("type", f"not a TUNNEL of payload type {TUNNEL_PAYLOAD_TYPE}")
    msg = decode(tunnel_bytes(m))
    if not isinstance(msg, (StateMsg, ActuatorMsg, ControlMsg)):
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
    om = float(omega_max)
    controls = [min(max(w / om, 0.0), 1.0) for w in msg.omega.tolist()] + [0.0] * (HIL_CONTROLS - NMOTORS)
    mode = mavlink.MAV_MODE_FLAG_HIL_ENABLED | (mavlink.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)
    flags = mavlink.HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP if lockstep else 0
    return mavlink.MAVLink_hil_actuator_controls_message(sim_time_us(msg.tick, dt_us), controls, mode, flags)


def hil_armed(m: Any) -> bool:
    """``MAV_MODE_FLAG_SAFETY_ARMED`` of a HIL_ACTUATOR_CONTROLS (the plant should idle if not)."""
    return bool(m.mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)


def armed_by_tick(msgs: Iterable[Any], dt_us: int) -> dict[int, bool]:
    """The ``MAV_MODE_FLAG_SAFETY_ARMED`` of every HIL_ACTUATOR_CONTROLS of a batch, by the tick it
    answers (the plant idles the motors for a command whose HIL says disarmed)."""
    out: dict[int, bool] = {}
    for m in msgs:
        if m.get_type() == "HIL_ACTUATOR_CONTROLS" and dt_us > 0 and m.time_usec % dt_us == 0:
            out[int(m.time_usec) // dt_us] = hil_armed(m)
    return out


def hil_lockstep(m: Any) -> bool:
    """``HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP`` of a HIL_ACTUATOR_CONTROLS."""
    return bool(m.flags & mavlink.HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP)


def hil_to_actuator(m: Any, omega_max: float, dt_us: int) -> ActuatorMsg:
    """ActuatorMsg from HIL_ACTUATOR_CONTROLS: ``omega = controls[0:4] * omega_max`` (stamps 0).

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
    msg = ActuatorMsg(tick_from_time_us(m.time_usec, dt_us), 0, 0, np.clip(motors, 0.0, 1.0) * omega_max)
    validate(msg)
    return msg


# --------------------------------------------------------------------------------------------
# Ground-station telemetry (sent by the bridge as the vehicle)

#: the GCS telemetry the bridge sends as the vehicle (each at :data:`TELEMETRY_HZ`)
TELEMETRY = ("ATTITUDE", "ATTITUDE_QUATERNION", "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT",
             "POSITION_TARGET_LOCAL_NED")
TELEMETRY_HZ = 20.0  #: wall-clock rate of the bridge's GCS telemetry
STATUS_HZ = 1.0  #: HEARTBEAT and SYS_STATUS of the vehicle (and the bridge's own HEARTBEAT)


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


def euler(q: Sequence[float] | np.ndarray) -> tuple[float, float, float]:
    """(roll, pitch, yaw) rad of a body->NED unit quaternion (w, x, y, z), ZYX (aerospace) order."""
    w, x, y, z = (float(c) for c in q)
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return roll, pitch, yaw


def state_to_attitude(state: StateMsg, dt_us: int) -> mavlink.MAVLink_attitude_message:
    """ATTITUDE: roll, pitch, yaw (rad, body FRD w.r.t. NED) and the body rates (rad/s)."""
    roll, pitch, yaw = euler(state.x[Q])
    om = state.x[W]
    return mavlink.MAVLink_attitude_message(_boot_ms(state.tick, dt_us), roll, pitch, yaw,
                                            float(om[0]), float(om[1]), float(om[2]))


#: POSITION_TARGET_LOCAL_NED.type_mask: position and yaw given, velocity, acceleration, yaw rate not
TARGET_POSITION_YAW = (mavlink.POSITION_TARGET_TYPEMASK_VX_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_VY_IGNORE
                       | mavlink.POSITION_TARGET_TYPEMASK_VZ_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_AX_IGNORE
                       | mavlink.POSITION_TARGET_TYPEMASK_AY_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_AZ_IGNORE
                       | mavlink.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE)


def position_target(tick: int, dt_us: int, p: Sequence[float], yaw: float
                    ) -> mavlink.MAVLink_position_target_local_ned_message:
    """POSITION_TARGET_LOCAL_NED of the set point ``p`` (m, world NED) and ``yaw`` (rad) at ``tick``."""
    return mavlink.MAVLink_position_target_local_ned_message(
        _boot_ms(tick, dt_us), mavlink.MAV_FRAME_LOCAL_NED, TARGET_POSITION_YAW, float(p[0]), float(p[1]),
        float(p[2]), 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, float(yaw), 0.0)


def gcs_telemetry(state: StateMsg, dt_us: int, setpoint: Setpoint, home: Home | None = None
                  ) -> list[MAVLinkMessage]:
    """The telemetry of :data:`TELEMETRY` for ``state``; ``setpoint`` is the set-point function
    (the scenario's, or the ground station's plan, :mod:`foundation.setpoints`), evaluated at the
    state's time; GLOBAL_POSITION_INT from ``home`` (the config's ``[home]`` by default)."""
    p, yaw = setpoint(np.array([sim_time_us(state.tick, dt_us) * 1e-6]))
    return [state_to_attitude(state, dt_us), *telemetry(state, dt_us),
            global_position(state, dt_us, home or Home()),
            position_target(state.tick, dt_us, p[0], float(yaw[0]))]


# --------------------------------------------------------------------------------------------
# The vehicle a ground station recognises: PX4's flight modes, the landed state, home, global position

#: PX4's custom main modes (HEARTBEAT.custom_mode bits 16-23) and AUTO's sub modes (bits 24-31),
#: as PX4's px4_custom_mode.h numbers them
PX4_MAIN_POSCTL, PX4_MAIN_AUTO, PX4_MAIN_OFFBOARD = 3, 4, 6
PX4_AUTO_TAKEOFF, PX4_AUTO_LOITER, PX4_AUTO_MISSION, PX4_AUTO_LAND = 2, 3, 4, 6
#: the flight modes the vehicle flies, by the names MAVSDK and QGroundControl show -> (main, sub)
PX4_MODES: dict[str, tuple[int, int]] = {
    "POSITION": (PX4_MAIN_POSCTL, 0), "OFFBOARD": (PX4_MAIN_OFFBOARD, 0),
    "TAKEOFF": (PX4_MAIN_AUTO, PX4_AUTO_TAKEOFF), "HOLD": (PX4_MAIN_AUTO, PX4_AUTO_LOITER),
    "MISSION": (PX4_MAIN_AUTO, PX4_AUTO_MISSION), "LAND": (PX4_MAIN_AUTO, PX4_AUTO_LAND),
}


def px4_custom_mode(mode: str) -> int:
    """HEARTBEAT.custom_mode of the flight mode ``mode`` (a key of :data:`PX4_MODES`)."""
    main, sub = PX4_MODES[mode]
    return (main << 16) | (sub << 24)


def px4_mode_name(main: int, sub: int) -> str | None:
    """The flight mode of a PX4 (main, sub) mode (a DO_SET_MODE's param2, param3), None if the vehicle
    has none such (an AUTO mode without a sub mode is HOLD, PX4's AUTO.LOITER)."""
    if main == PX4_MAIN_AUTO and sub == 0:
        sub = PX4_AUTO_LOITER
    for name, (m, s) in PX4_MODES.items():
        if m == main and (s == sub or m != PX4_MAIN_AUTO):
            return name
    return None


def px4_base_mode_name(base: int) -> str | None:
    """The flight mode PX4 reads from a DO_SET_MODE whose base mode has no CUSTOM_MODE_ENABLED (its
    commander): AUTO_ENABLED -> AUTO.MISSION (MAVProxy's ``mode 4``), MANUAL_INPUT with GUIDED ->
    POSCTL; any other (manual, stabilized: a stick this vehicle has not) None."""
    if base & mavlink.MAV_MODE_FLAG_AUTO_ENABLED:
        return "MISSION"
    if base & mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED and base & mavlink.MAV_MODE_FLAG_GUIDED_ENABLED:
        return "POSITION"
    return None


EARTH_RADIUS_M = 6_378_137.0  #: WGS84 equatorial radius: the flat-Earth map of world NED onto lat/lon


def ned_to_global(p: Sequence[float] | np.ndarray, home: Home) -> tuple[float, float, float]:
    """(lat deg, lon deg, alt m AMSL) of the world NED position ``p`` (m) around ``home``."""
    lat = home.lat + math.degrees(float(p[0]) / EARTH_RADIUS_M)
    lon = home.lon + math.degrees(float(p[1]) / (EARTH_RADIUS_M * math.cos(math.radians(home.lat))))
    return lat, lon, home.alt - float(p[2])


def global_to_ned(lat: float, lon: float, alt: float, home: Home) -> tuple[float, float, float]:
    """World NED (m) of (lat deg, lon deg, alt m AMSL) around ``home`` (the inverse of :func:`ned_to_global`)."""
    north = math.radians(lat - home.lat) * EARTH_RADIUS_M
    east = math.radians(lon - home.lon) * EARTH_RADIUS_M * math.cos(math.radians(home.lat))
    return north, east, home.alt - alt


def global_position(state: StateMsg, dt_us: int, home: Home) -> mavlink.MAVLink_global_position_int_message:
    """GLOBAL_POSITION_INT: lat/lon (1e-7 deg), alt AMSL and above home (mm), velocity (cm/s, NED), heading (cdeg)."""
    p, v = state.x[P], state.x[V]
    lat, lon, alt = ned_to_global(p, home)
    heading = math.degrees(euler(state.x[Q])[2]) % 360.0

    def cm(x: float) -> int:
        return max(-32768, min(32767, round(x * 100)))

    return mavlink.MAVLink_global_position_int_message(
        _boot_ms(state.tick, dt_us), round(lat * 1e7), round(lon * 1e7), round(alt * 1000), round(-p[2] * 1000),
        cm(v[0]), cm(v[1]), cm(v[2]), round(heading * 100) % 36000)


def home_position(home: Home) -> mavlink.MAVLink_home_position_message:
    """HOME_POSITION: ``home`` (the local origin, on the ground), local (0, 0, 0), no approach."""
    return mavlink.MAVLink_home_position_message(round(home.lat * 1e7), round(home.lon * 1e7),
                                                 round(home.alt * 1000), 0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0],
                                                 0.0, 0.0, 0.0)


def extended_sys_state(landed: int) -> mavlink.MAVLink_extended_sys_state_message:
    """EXTENDED_SYS_STATE: a multicopter (no VTOL state) in the MAV_LANDED_STATE ``landed``."""
    return mavlink.MAVLink_extended_sys_state_message(mavlink.MAV_VTOL_STATE_UNDEFINED, landed)


# --------------------------------------------------------------------------------------------
# The ground-station path over Zenoh: the gcs/up envelope, parameters

UP_SIGNED = 0x01  #: gcs/up flags: the frame came over a signed ground-station link
UP_TRUSTED = 0x02  #: gcs/up flags: ... from an address the user trusts (``--gcs-trust``: a local tool that cannot sign)
PARAM_ID_LEN = 16  #: characters of a MAVLink parameter id


def up_payload(m: MAVLinkMessage, signed: bool, trusted: bool = False) -> bytes:
    """The gcs/up payload of a message the bridge accepted from the ground station: flags + its frame."""
    return bytes([(UP_SIGNED if signed else 0) | (UP_TRUSTED if trusted else 0)]) + bytes(m.get_msgbuf())


def param_value(param_id: str, value: float, index: int, count: int) -> mavlink.MAVLink_param_value_message:
    """PARAM_VALUE of the parameter ``param_id`` (``value`` as float32) at ``index`` of ``count``."""
    return mavlink.MAVLink_param_value_message(param_id.encode(), value, mavlink.MAV_PARAM_TYPE_REAL32, count, index)


#: MAVFTP (FILE_TRANSFER_PROTOCOL): the NAK opcode and the error "unknown command" (the MAVLink FTP
#: spec's kErrUnknownCommand, MAVProxy's ERR_UnknownCommand): the vehicle has no file server
FTP_OP_NAK = 129
FTP_ERR_UNKNOWN_COMMAND = 7
FTP_HEADER = 12  #: bytes of the MAVFTP header in FILE_TRANSFER_PROTOCOL.payload
STATUSTEXT_LEN = 50  #: characters of a STATUSTEXT


def command_ack(m: Any, result: int) -> mavlink.MAVLink_command_ack_message:
    """COMMAND_ACK of the COMMAND_LONG / COMMAND_INT ``m`` with ``result``, addressed to its sender."""
    return mavlink.MAVLink_command_ack_message(m.command, result, 0, 0, m.get_srcSystem(), m.get_srcComponent())


def statustext(severity: int, text: str) -> mavlink.MAVLink_statustext_message:
    """STATUSTEXT of ``text`` (cut to :data:`STATUSTEXT_LEN` bytes)."""
    return mavlink.MAVLink_statustext_message(severity, text.encode()[:STATUSTEXT_LEN])


def ftp_nak(m: Any, error: int = FTP_ERR_UNKNOWN_COMMAND) -> mavlink.MAVLink_file_transfer_protocol_message:
    """The MAVFTP answer "not supported" to the request ``m``: a NAK (opcode 129) of its session
    with ``req_opcode`` its opcode, ``seq`` its seq + 1 and one byte of data, ``error`` (default
    kErrUnknownCommand), as the MAVLink FTP protocol's servers answer a request they do not serve."""
    req = bytes(m.payload)[:FTP_HEADER].ljust(FTP_HEADER, b"\x00")
    seq, session, opcode = int.from_bytes(req[0:2], "little"), req[2], req[3]
    header = ((seq + 1) % 65536).to_bytes(2, "little") + bytes([session, FTP_OP_NAK, 1, opcode, 0, 0]) + bytes(4)
    payload = (header + bytes([error])).ljust(251, b"\x00")
    return mavlink.MAVLink_file_transfer_protocol_message(0, m.get_srcSystem(), m.get_srcComponent(), list(payload))


def param_id_text(raw: bytes | str) -> str:
    """A PARAM_* message's ``param_id`` as text (pymavlink gives bytes or str, NUL-terminated or not)."""
    text = raw.decode("ascii", errors="replace") if isinstance(raw, bytes) else str(raw)
    return text.split("\x00", 1)[0]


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


def _by_tick(msgs: Iterable[Any], standard: str, kind: type, convert: Callable[[Any], Any], dt_us: int,
             counter: RejectCounter | None, exact_wire: bool = True) -> list[Any]:
    """Every ``kind`` message of a batch, oldest first, one per tick (the exact TUNNEL preferred).

    A datagram carries the standard message and the exact TUNNEL of the same content; a
    ``standard`` message is converted only when no TUNNEL of its tick came along (a
    third-party peer). Messages that do not convert are skipped and counted with their reason.
    On a standard wire (``exact_wire=False``) every exact TUNNEL copy of a ``kind`` message is
    refused and counted (``"tunnel"``): only the standard messages are read.
    """
    exact: dict[int, Any] = {}
    others: list[Any] = []
    for m in msgs:
        try:
            if is_exact_tunnel(m):
                inner = from_tunnel(m)
                if isinstance(inner, kind):
                    if not exact_wire:
                        raise MessageError("tunnel", f"exact TUNNEL copy of a {kind.__name__} for tick "
                                                     f"{inner.tick} on a standard wire")
                    exact[inner.tick] = inner
            elif m.get_type() == standard:
                others.append(m)
        except MessageError as exc:
            if counter is not None:
                counter.reject(exc.reason, exc.detail)
    for m in others:
        if m.time_usec % dt_us == 0 and m.time_usec // dt_us in exact:
            continue
        cand = _counted(convert, m, counter)
        if cand is not None:
            exact.setdefault(cand.tick, cand)
    return [exact[t] for t in sorted(exact)]


def _counted(convert: Callable[[Any], Any], m: Any, counter: RejectCounter | None) -> Any:
    """``convert(m)``, or None (the rejection counted with its reason) if it raises MessageError."""
    try:
        return convert(m)
    except MessageError as exc:
        if counter is not None:
            counter.reject(exc.reason, exc.detail)
        return None


def states_from_messages(msgs: Iterable[Any], dt_us: int, counter: RejectCounter | None = None, *,
                         exact: bool = True) -> list[StateMsg]:
    """Every state of a batch of messages (ODOMETRY, exact TUNNEL), oldest first, one per tick.
    ``exact=False`` (a standard wire): ODOMETRY only, TUNNEL copies refused (``"tunnel"``)."""
    return _by_tick(msgs, "ODOMETRY", StateMsg, lambda m: odometry_to_state(m, dt_us), dt_us, counter, exact)


def state_from_messages(msgs: Iterable[Any], dt_us: int,
                        counter: RejectCounter | None = None) -> StateMsg | None:
    """The newest state of a batch (tests and tools; receivers use :func:`states_from_messages`
    and their acceptance window), ``None`` if there is none."""
    states = states_from_messages(msgs, dt_us, counter)
    return states[-1] if states else None


def hil_to_actuator_in_mode(m: Any, omega_max: float, dt_us: int, lockstep: bool) -> ActuatorMsg:
    """:func:`hil_to_actuator` for a receiver running in lockstep (``lockstep``) or realtime: a
    command whose ``HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP`` says otherwise raises
    :class:`MessageError` (``"lockstep"``): a lockstep plant steps only on LOCKSTEP commands,
    a realtime plant takes none (the flight controller runs in the other mode)."""
    if m.get_type() == "HIL_ACTUATOR_CONTROLS" and hil_lockstep(m) != lockstep:
        raise MessageError("lockstep", f"HIL_ACTUATOR_CONTROLS for time_usec {m.time_usec} "
                           + ("without the LOCKSTEP flag to a lockstep plant" if lockstep else
                              "with the LOCKSTEP flag to a realtime plant"))
    return hil_to_actuator(m, omega_max, dt_us)


def actuators_from_messages(msgs: Iterable[Any], omega_max: float, dt_us: int,
                            counter: RejectCounter | None = None, *, exact: bool = True,
                            lockstep: bool | None = None) -> list[ActuatorMsg]:
    """Every command of a batch (HIL_ACTUATOR_CONTROLS, exact TUNNEL), oldest first, one per tick.
    ``exact=False`` (a standard wire): HIL_ACTUATOR_CONTROLS only, TUNNEL copies refused
    (``"tunnel"``); ``lockstep`` (the receiver's mode, if given): HIL_ACTUATOR_CONTROLS whose
    LOCKSTEP flag disagrees are refused (``"lockstep"``, :func:`hil_to_actuator_in_mode`)."""
    if lockstep is None:
        def convert(m: Any) -> ActuatorMsg:
            return hil_to_actuator(m, omega_max, dt_us)
    else:
        def convert(m: Any) -> ActuatorMsg:
            return hil_to_actuator_in_mode(m, omega_max, dt_us, lockstep)
    return _by_tick(msgs, "HIL_ACTUATOR_CONTROLS", ActuatorMsg, convert, dt_us, counter, exact)


def actuator_from_messages(msgs: Iterable[Any], omega_max: float, dt_us: int,
                           counter: RejectCounter | None = None) -> ActuatorMsg | None:
    """The newest command of a batch (tests and tools), ``None`` if there is none."""
    cmds = actuators_from_messages(msgs, omega_max, dt_us, counter)
    return cmds[-1] if cmds else None


# --------------------------------------------------------------------------------------------
# Run control


def control_messages(msg: ControlMsg) -> list[MAVLinkMessage]:
    """The run-control message as an exact TUNNEL (plant -> attitude stage and bridge)."""
    return [exact_tunnel(msg)]


def controls_from_messages(msgs: Iterable[Any], counter: RejectCounter | None = None, *,
                           exact: bool = True) -> list[ControlMsg]:
    """The run-control messages of a batch (malformed ones counted and skipped).

    A receiver then checks each with :func:`foundation.runend.control_fits`; the run's status
    no longer travels as free-form STATUSTEXT, which any sender could forge. On a standard
    wire (``exact=False``) a run-control TUNNEL is refused and counted (``"tunnel"``); the end
    of the run is then :class:`RunControl`'s reading of the standard messages.
    """
    inner = [c for c in (_counted(from_tunnel, m, counter) for m in msgs if is_exact_tunnel(m))
             if isinstance(c, ControlMsg)]
    if exact:
        return inner
    if counter is not None:
        for c in inner:
            counter.reject("tunnel", f"run-control TUNNEL ({c.text} at tick {c.tick}) on a standard wire")
    return []


def run_end_heartbeat(component: Component) -> mavlink.MAVLink_heartbeat_message:
    """``component``'s HEARTBEAT with ``system_status = MAV_STATE_POWEROFF``: the plant stops
    (sent at the end of every run, on a standard wire the only word of a failed one)."""
    hb = heartbeat(component)
    hb.system_status = mavlink.MAV_STATE_POWEROFF
    return hb


def is_run_end_heartbeat(m: Any) -> bool:
    """True for a HEARTBEAT whose ``system_status`` is ``MAV_STATE_POWEROFF``."""
    return bool(m.get_type() == "HEARTBEAT" and m.system_status == mavlink.MAV_STATE_POWEROFF)


class RunControl:
    """The end of the run as a receiver reads it from the plant's messages, on either wire.

    * **exact** wire: the plant's :class:`bridge.messages.ControlMsg` in an exact TUNNEL
      (:func:`controls_from_messages`).
    * **standard** wire (ODOMETRY + HIL_ACTUATOR_CONTROLS + HEARTBEAT only): every service
      knows the planned number of ticks from the run's spec, and the plant sends the state of
      that last tick when it gets there (lockstep: the state it would have stepped from next;
      realtime: the state it publishes anyway): a state of tick ``planned`` reads as
      ``ControlMsg(planned, complete, planned)``. A plant that stops early sends its
      HEARTBEAT with ``system_status = MAV_STATE_POWEROFF`` (:func:`run_end_heartbeat`): if
      no state follows it within ``grace`` s, that reads as ``ControlMsg(newest, failed,
      planned)`` (``newest``: the newest state tick the receiver accepted); a state that does
      follow proves the plant alive: the heartbeat was not the plant's word, and is counted
      (``"control"``).

    Either way the receiver then checks each ControlMsg with
    :func:`foundation.runend.control_fits` against the run it flies, so a completion is taken
    only at the planned last tick and within the acceptance window of the states it has seen:
    forging one means forging the state stream itself (which the acceptance windows and, with
    a key, MAVLink signing refuse).
    """

    GRACE_S = 1.0  #: s of silence after a POWEROFF heartbeat before the run counts as failed

    def __init__(self, exact: bool, planned: int, *, grace: float = GRACE_S,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.exact = exact
        self.planned = planned
        self.grace = grace
        self._clock = clock
        self._off_at: float | None = None  #: when a POWEROFF heartbeat came with no state since

    def controls(self, msgs: Sequence[Any], states: Sequence[StateMsg], counter: RejectCounter | None = None,
                 *, newest: int | None = None) -> list[ControlMsg]:
        """The run-control messages of one batch: ``msgs`` as parsed, ``states`` the states read
        from it (:func:`states_from_messages` with the same wire), ``newest`` the newest state
        tick the receiver has accepted (the tick of a failure)."""
        out = controls_from_messages(msgs, counter, exact=self.exact)
        if self.exact:
            return out
        now = self._clock()
        if states:
            if any(st.tick == self.planned for st in states):
                out.append(ControlMsg(self.planned, CONTROL_COMPLETE, self.planned))
            if self._off_at is not None:  # the plant still sends: that POWEROFF was not its word
                self._off_at = None
                if counter is not None:
                    counter.reject("control", "a POWEROFF HEARTBEAT, but the plant's states go on")
        if self._off_at is None and any(is_run_end_heartbeat(m) for m in msgs):
            self._off_at = now
        if self._off_at is not None and now - self._off_at >= self.grace:
            self._off_at = None
            out.append(ControlMsg(newest or 0, CONTROL_FAILED, self.planned))
        return out
