"""The flight controller's vehicle: MAVLink system 1, component 1 (the attitude stage), docs/gcs.md.

The attitude stage is the flight controller (:data:`bridge.mavlink_mapping.ATTITUDE_CTRL`,
MAV_COMP_ID_AUTOPILOT1, MAV_TYPE_QUADROTOR, MAV_AUTOPILOT_PX4: its modes are PX4's custom modes).
:class:`Vehicle` is its behaviour towards a ground station, without sockets (the messages are built and read by
:mod:`bridge.mavlink_mapping`):

* **HEARTBEAT** (1 Hz, and at once on a change of mode, :meth:`Vehicle.heartbeat`): ``base_mode`` =
  HIL | STABILIZE | GUIDED | AUTO | CUSTOM_MODE (+ SAFETY_ARMED when armed), ``custom_mode`` the
  PX4 flight mode of :class:`attitude_ctrl.steering.Steering` (AUTO.MISSION,
  :data:`CUSTOM_MODE_AUTO`, while it flies its scenario);
  ``system_status`` STANDBY (disarmed), ACTIVE (armed), CRITICAL (armed, but flying on a lost
  reference or without fresh states).
* **SYS_STATUS** (1 Hz, :meth:`Vehicle.sys_status`): the control loops and sensors present / enabled /
  healthy, the pre-arm check (MAVSDK's "armable"), the RTI's load, refused inputs; with it
  EXTENDED_SYS_STATE (the landed state) and HOME_POSITION (``[home]``).
* **Parameters** (:func:`param_table`): the configuration the services fly
  (``[airframe]``, ``[position]``, ``[attitude]``, ``[sim]``), as float32 PARAM_VALUEs with ids
  of at most 16 characters (``AF_MASS``, ``POS_Q_Z``, ``ATT_R_TX``, ``SIM_CMD_TMO``...).
  PARAM_REQUEST_LIST answers every one (``param_count`` / ``param_index``), paced
  (:meth:`Vehicle.paced`: one list per source at a time, at most one a second), PARAM_REQUEST_READ
  one by index or id. They are **read-only**: PARAM_SET on a signed link is answered with the
  current value and a STATUSTEXT; unsigned it is refused (at the bridge already).
* **COMMAND_LONG** MAV_CMD_COMPONENT_ARM_DISARM, honoured only from a signed link or a trusted
  address (the gcs/up flags), answered with COMMAND_ACK: the arm/disarm state machine. In the air
  a disarm needs the force value ``param2 = 21196`` (as PX4 and ArduPilot require); on the ground
  it does not; disarmed, the stage sends zero motor commands without
  ``MAV_MODE_FLAG_SAFETY_ARMED`` and the plant idles the motors. The steering commands, offboard
  set points and the mission protocol: :class:`attitude_ctrl.steering.Steering`. Other commands:
  MAV_RESULT_UNSUPPORTED. MAVFTP: a NAK "unknown command" (no file server; the bridge answers it first).
* **Its share of the loop** (:class:`VehicleQueue`): a bounded queue of gcs/up payloads, a few
  answered per pass, the parameter lists paced (docs/gcs.md, "A flood degrades the ground
  station only").

The path between the ground station and the vehicle (:class:`bridge.keys.Keys`):

    GCS --UDP--> bridge (signature checked, unsigned vehicle-moving commands refused)
        --Zenoh <prefix>/<vehicle>/gcs/up: one byte of flags (bit 0: signed) + the frame-->
    attitude stage (Vehicle.receive) --Zenoh .../gcs/down: MAVLink frames of 1/1--> bridge --UDP--> GCS

The ACL lets only the bridge put ``gcs/up`` and only the attitude stage put ``gcs/down``; the
bridge re-sends the vehicle's messages to the ground station as component 1 (signed with the
ground station's key if it has one). Malformed input is counted, never raised.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from attitude_ctrl.steering import NAV_COMMANDS, Steering
from bridge import mavlink_mapping as mav
from bridge.mavlink_codec import MavCodec
from bridge.mavlink_mapping import MAVLinkMessage, mavlink
from bridge.messages import ActuatorMsg, SetpointMsg
from foundation.config import Config
from foundation.rejects import RejectCounter
from foundation.state import NMOTORS

#: HEARTBEAT.custom_mode of the vehicle flying its scenario: PX4's AUTO.MISSION (the scenario is its mission)
CUSTOM_MODE_AUTO = mav.px4_custom_mode("MISSION")
#: HEARTBEAT.base_mode without the armed flag
BASE_MODE = (mavlink.MAV_MODE_FLAG_HIL_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
             | mavlink.MAV_MODE_FLAG_GUIDED_ENABLED | mavlink.MAV_MODE_FLAG_AUTO_ENABLED
             | mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)
FORCE_DISARM = 21196  #: COMMAND_LONG param2 that forces a disarm in flight (the MAVLink convention)
PARAMS_PER_DATAGRAM = 16  #: PARAM_VALUEs per gcs/down message (a datagram stays below 1 kB)
PARAM_LIST_S = 1.0  #: one source's PARAM_REQUEST_LIST starts a list at most once per this many s
MAX_PARAM_LISTS = 8  #: parameter lists pending at once (one per source); more requests are refused
GCS_QUEUE = 64  #: gcs/up payloads waiting at most; more are dropped and counted (``gcs_queue_full``)
GCS_PER_PASS = 2  #: gcs/up payloads answered in one pass of the 2 ms loop (the rest wait for the next)
STEER_S = 0.1  #: the navigator checks its modes and mission this often (attitude_ctrl.steering)
GCS_PACE_S = 0.01  #: one gcs/down payload of PARAM_VALUEs at most this often (1600 values/s)
#: the control loops of SYS_STATUS (the attitude stage's, the position stage's, the motors)
_ATTITUDE_LOOPS = (mavlink.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
                   | mavlink.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION)
_POSITION_LOOPS = (mavlink.MAV_SYS_STATUS_SENSOR_YAW_POSITION | mavlink.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
                   | mavlink.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL)
_MOTORS = mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
#: the sensors: the plant's state stands for the gyroscope, accelerometer, magnetometer and GPS (a
#: simulated vehicle's estimate is the true state), and the pre-arm check MAVSDK reads as "armable"
_SENSORS = (mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
            | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG | mavlink.MAV_SYS_STATUS_SENSOR_GPS)
_PREARM = mavlink.MAV_SYS_STATUS_PREARM_CHECK
#: the geofence: ``[envelope]``'s box, which every set point from a ground station must keep (healthy:
#: the vehicle is inside it)
_FENCE = mavlink.MAV_SYS_STATUS_GEOFENCE
#: MAV_CMD_REQUEST_MESSAGE's messages the vehicle sends on request (the rest: UNSUPPORTED)
REQUESTABLE = frozenset({mavlink.MAVLINK_MSG_ID_HOME_POSITION, mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
                         mavlink.MAVLINK_MSG_ID_HEARTBEAT})
_MISSION = frozenset({"MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_ITEM", "MISSION_REQUEST_LIST",
                      "MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_CLEAR_ALL", "MISSION_SET_CURRENT"})
_MISSION_READ = frozenset({"MISSION_REQUEST_LIST", "MISSION_REQUEST_INT", "MISSION_REQUEST"})

# --------------------------------------------------------------------------------------------
# Parameters

#: config section -> parameter id prefix (the sections a ground station sees)
PARAM_SECTIONS: dict[str, str] = {"airframe": "AF", "position": "POS", "attitude": "ATT", "sim": "SIM"}
#: field names shortened to fit 16 characters
_SHORT = {"inertia": "I", "command_timeout": "CMD_TMO", "accept_window": "ACC_WIN", "Q_N": "QN"}
#: names of the entries of list fields (default: 0, 1, 2, ...)
_ENTRIES: dict[tuple[str, str], tuple[str, ...]] = {
    ("airframe", "inertia"): ("XX", "YY", "ZZ"),
    ("position", "Q"): ("X", "Y", "Z", "QW", "QX", "QY", "QZ", "WX", "WY", "WZ"),
    ("position", "Q_N"): ("WX", "WY", "WZ"),
    ("position", "R"): ("F", "TX", "TY", "TZ"),
    ("attitude", "Q"): ("QW", "QX", "QY", "QZ"),
    ("attitude", "R"): ("F", "TX", "TY", "TZ"),
}


@dataclass(frozen=True)
class Param:
    """One parameter: its id, where it comes from (``[section] field``, entry ``index`` of a
    list), its value as float32, and (a text setting) the choices its value indexes."""

    id: str
    section: str
    field: str
    index: int | None
    value: float
    choices: tuple[str, ...] = ()

    @property
    def source(self) -> str:
        return f"[{self.section}] {self.field}" + ("" if self.index is None else f"[{self.index}]")


def _param_id(prefix: str, name: str, entry: str | None) -> str:
    pid = f"{prefix}_{_SHORT.get(name, name).upper()}" + ("" if entry is None else f"_{entry}")
    return pid[:mav.PARAM_ID_LEN]


def param_table(cfg: Config) -> list[Param]:
    """The vehicle's parameters from ``cfg``, in a fixed order (their ``param_index``).

    Numbers are sent as float32 (MAV_PARAM_TYPE_REAL32; whole numbers are exact); a text
    setting (``solver``) as the index of its value among the field's choices.
    """
    out: list[Param] = []
    for section, prefix in PARAM_SECTIONS.items():
        obj = getattr(cfg, section)
        for f in dataclasses.fields(obj):
            value, meta = getattr(obj, f.name), f.metadata
            if isinstance(value, tuple):
                names = _ENTRIES.get((section, f.name), tuple(str(i) for i in range(len(value))))
                out += [Param(_param_id(prefix, f.name, names[i]), section, f.name, i, float(np.float32(v)))
                        for i, v in enumerate(value)]
            elif isinstance(value, str):
                choices = tuple(meta.get("choices") or (value,))
                out.append(Param(_param_id(prefix, f.name, None), section, f.name, None,
                                 float(choices.index(value)), choices))
            else:
                out.append(Param(_param_id(prefix, f.name, None), section, f.name, None, float(np.float32(value))))
    ids = [p.id for p in out]
    dup = sorted({i for i in ids if ids.count(i) > 1})
    if dup:  # a new config field whose id collides: caught by the tests, never at run time unnoticed
        raise ValueError(f"parameter ids {dup} are not unique")
    return out



# --------------------------------------------------------------------------------------------
# The vehicle


class Vehicle:
    """The flight controller's MAVLink face: armed state, parameters, commands, heartbeat.

    ``armed``: the state at start (a normal run starts armed and flies as ever); ``log``: where
    arming events go (the service's logger). Not thread-safe: call from the service's loop.
    """

    def __init__(self, cfg: Config, *, armed: bool = True, component: mav.Component = mav.ATTITUDE_CTRL,
                 log: Callable[[str], None] | None = None, publish: Callable[[SetpointMsg], Any] | None = None,
                 mode: str = "MISSION", ground: bool = False) -> None:
        self.cfg = cfg
        self.component = component
        self.armed = armed
        self.params = param_table(cfg)
        self._by_id = {p.id: i for i, p in enumerate(self.params)}
        self.counter = RejectCounter()  #: ground-station input refused here (malformed, unsigned commands)
        self._rx = MavCodec(component, self.counter)
        self._tx = MavCodec(component)
        #: each PARAM_VALUE's frame, packed once (read-only parameters; the bridge re-frames what it relays)
        self._frames = [self._tx.pack(self._value(i)) for i in range(len(self.params))]
        self._log = log or (lambda _text: None)
        self.events: list[str] = []  #: arming events, with their tick
        self.handled: dict[str, int] = {}  #: ground-station messages taken, by type
        self.disarmed_since: int | None = None if armed else 0
        #: PARAM_REQUEST_LIST by source (system, component): the next index to send (len(params): done,
        #: waiting out PARAM_LIST_S), when it started, and whether a request came after it was done
        self._lists: dict[tuple[int, int], list[Any]] = {}
        self._solves = 0
        self._last_beat: float | None = None
        self._degraded = False
        #: the navigator: flight modes, set points, the mission (attitude_ctrl.steering)
        self.steering = Steering(cfg, publish, mode=mode, ground=ground, counter=self.counter, log=self._log)

    # -- out ----------------------------------------------------------------------------------
    def system_status(self, *, degraded: bool = False) -> int:
        """MAV_STATE: STANDBY disarmed, CRITICAL armed but ``degraded``, else ACTIVE."""
        if not self.armed:
            return int(mavlink.MAV_STATE_STANDBY)
        return int(mavlink.MAV_STATE_CRITICAL if degraded else mavlink.MAV_STATE_ACTIVE)

    def heartbeat(self, *, degraded: bool = False) -> mavlink.MAVLink_heartbeat_message:
        """The vehicle's HEARTBEAT (see the module's docstring)."""
        base = BASE_MODE | (mavlink.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0)
        return mavlink.MAVLink_heartbeat_message(self.component.mav_type, self.component.autopilot, base,
                                                 self.steering.custom_mode(), self.system_status(degraded=degraded), 3)

    def sys_status(self, *, reference_lost: bool = False, load: float = 0.0, errors: int = 0,
                   stale: bool = False) -> mavlink.MAVLink_sys_status_message:
        """SYS_STATUS: the loops and sensors present, enabled (the motors only when armed) and
        healthy (the position loops not while the reference is lost, the sensors not while the
        plant's states are ``stale`` or none came yet, the pre-arm check neither); ``load`` the
        RTI's share of ``h_a``; ``errors`` the inputs refused so far; no battery (voltage
        UINT16_MAX, current and remaining -1)."""
        present = _ATTITUDE_LOOPS | _POSITION_LOOPS | _MOTORS | _SENSORS | _PREARM | _FENCE
        enabled = present if self.armed else present & ~_MOTORS
        no_state = stale or self.steering.x is None
        health = present & ~(_POSITION_LOOPS if reference_lost else 0) & ~(_SENSORS if no_state else 0) \
            & ~(_PREARM if reference_lost or no_state else 0) & ~(0 if self.steering.in_envelope() else _FENCE)
        permille = int(min(1000, max(0, round(load * 1000)))) if math.isfinite(load) else 1000
        return mavlink.MAVLink_sys_status_message(present, enabled, health, permille, 0xFFFF, -1, -1, 0,
                                                  min(int(errors), 0xFFFF), 0, 0, 0, 0)

    def beat(self, now: float, *, solve_ms: Sequence[float] = (), reference_lost: bool = False,
             stale: bool = False, errors: int = 0) -> tuple[mavlink.MAVLink_heartbeat_message, bytes]:
        """The once-a-second status: the HEARTBEAT (for the plant) and the gcs/down payload of
        HEARTBEAT + SYS_STATUS. ``solve_ms``: every RTI step's time so far (the load is the share
        of the wall clock since the last beat spent in the new ones); ``reference_lost`` /
        ``stale`` (no fresh state): the vehicle is degraded (CRITICAL)."""
        new = solve_ms[self._solves:]
        self._solves = len(solve_ms)
        elapsed = now - self._last_beat if self._last_beat is not None else 0.0
        self._last_beat = now
        load = float(sum(new)) / (1e3 * elapsed) if elapsed > 0 else 0.0
        self._degraded = reference_lost or stale
        hb = self.heartbeat(degraded=self._degraded)
        return hb, self.pack(hb, self.sys_status(reference_lost=reference_lost, load=load, errors=errors, stale=stale),
                             mav.extended_sys_state(self.steering.landed_state()), mav.home_position(self.cfg.home))

    def pack(self, *msgs: MAVLinkMessage) -> bytes:
        """The gcs/down payload of ``msgs`` (MAVLink frames of this component, unsigned: Zenoh
        authenticates the attitude stage; the bridge signs towards the ground station)."""
        return self._tx.pack(*msgs)

    def output(self, cmd: ActuatorMsg) -> ActuatorMsg:
        """The command to send: ``cmd`` when armed, zero motor speeds (the disarmed output) when not."""
        if self.armed:
            return cmd
        return ActuatorMsg(cmd.tick, cmd.stamp_ns, cmd.state_stamp_ns, np.zeros(NMOTORS))

    # -- in -----------------------------------------------------------------------------------
    def receive(self, payload: bytes, tick: int | None = None, now: float = 0.0) -> list[bytes]:
        """Answer one gcs/up payload; the gcs/down payloads of the replies (may be empty).

        ``tick``: the newest state tick (for the record of arming events); ``now``: the loop's
        clock (s), when a PARAM_REQUEST_LIST starts its list (sent by :meth:`paced`).
        """
        if len(payload) < 2 or payload[0] & ~(mav.UP_SIGNED | mav.UP_TRUSTED):
            self.counter.reject("gcs_envelope", f"gcs/up payload of {len(payload)} bytes, flags "
                                                f"{payload[0] if payload else None}")
            return []
        signed = bool(payload[0] & (mav.UP_SIGNED | mav.UP_TRUSTED))  # allowed to steer: signed, or trusted
        replies: list[MAVLinkMessage] = []
        for m in self._rx.parse(payload[1:]):
            replies += self.handle(m, signed, tick, now)
        return [self.pack(*replies[i:i + PARAMS_PER_DATAGRAM]) for i in range(0, len(replies), PARAMS_PER_DATAGRAM)]

    def _for_me(self, m: Any) -> bool:
        ts = getattr(m, "target_system", 0)
        tc = getattr(m, "target_component", 0)
        return ts in (0, self.component.system_id) and tc in (0, self.component.component_id)

    def handle(self, m: Any, signed: bool, tick: int | None = None, now: float = 0.0) -> list[MAVLinkMessage]:
        """The replies to one ground-station message (``signed``: it came over a signed link or from a
        trusted address, ``--gcs-trust``: it may steer; ``tick``, ``now``: see :meth:`receive`)."""
        typ = m.get_type()
        if typ == "HEARTBEAT" or not self._for_me(m):
            return []
        self.handled[typ] = self.handled.get(typ, 0) + 1
        mode = self.steering.mode
        replies = self._handle(m, typ, signed, tick, now)
        if self.steering.mode != mode:  # the new mode at once, not at the next beat
            replies.append(self.heartbeat(degraded=self._degraded))
        return replies

    def _unallowed(self, m: Any, typ: str) -> list[MAVLinkMessage]:
        """A steering message that reached the vehicle unsigned (the bridge refuses them first): counted."""
        self.counter.reject("mavlink_unsigned_command", f"{typ} on an unsigned link")
        return [self._text(mavlink.MAV_SEVERITY_WARNING, f"{typ} denied: unsigned")]

    def _handle(self, m: Any, typ: str, signed: bool, tick: int | None, now: float) -> list[MAVLinkMessage]:
        st = self.steering
        if typ in _MISSION:
            if not signed and typ not in _MISSION_READ:
                return self._unallowed(m, typ)
            return st.mission_message(m, now)
        if typ == "SET_POSITION_TARGET_LOCAL_NED":
            return st.position_target(m, now) if signed else self._unallowed(m, typ)
        if typ == "SET_MODE":  # MAVLink's older way (no ACK: the heartbeat says); DO_SET_MODE is answered
            if not signed:
                return self._unallowed(m, typ)
            custom = int(m.custom_mode)
            _, why = st.set_mode(mav.px4_mode_name((custom >> 16) & 0xFF, (custom >> 24) & 0xFF)
                                 if m.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED else None, self.armed, now)
            return [] if why is None else [self._text(mavlink.MAV_SEVERITY_WARNING, f"SET_MODE: {why}"[:50])]
        if typ == "PARAM_REQUEST_LIST":
            self._request_list((m.get_srcSystem(), m.get_srcComponent()), now)
            return []
        if typ == "PARAM_REQUEST_READ":
            i = self._lookup(m)
            return [] if i is None else [self._value(i)]
        if typ == "PARAM_SET":
            if not signed:  # the bridge refuses these already; a second line of defence
                self.counter.reject("mavlink_unsigned_command", "PARAM_SET on an unsigned link")
                return []
            i = self._lookup(m)
            if i is None:
                return []
            p = self.params[i]
            return [self._value(i), self._text(mavlink.MAV_SEVERITY_WARNING, f"{p.id} is read-only: stays {p.value:g}")]
        if typ in ("COMMAND_LONG", "COMMAND_INT"):
            return self._command(m, signed, tick, now)
        if typ == "FILE_TRANSFER_PROTOCOL":  # the bridge answers these already; no file server here either
            return [mav.ftp_nak(m)]
        return []

    # -- the parameter list, paced ----------------------------------------------------------------
    def _request_list(self, source: tuple[int, int], now: float) -> None:
        """A PARAM_REQUEST_LIST from ``source``: starts its list unless one is being sent (then
        nothing: a repeat neither restarts nor doubles it) or it was sent and started less than
        :data:`PARAM_LIST_S` ago (then it starts once more when that has passed)."""
        n, lists = len(self.params), self._lists
        pending = lists.get(source)
        if pending is not None and pending[0] >= n and now - pending[1] >= PARAM_LIST_S:
            del lists[source]
            pending = None
        if pending is not None:
            if pending[0] >= n:
                pending[2] = True
            return
        if len(lists) >= MAX_PARAM_LISTS:
            for other, p in list(lists.items()):  # forget the done ones whose time has passed
                if p[0] >= n and not p[2] and now - p[1] >= PARAM_LIST_S:
                    del lists[other]
        if len(lists) >= MAX_PARAM_LISTS:
            self.counter.reject("gcs_busy", f"PARAM_REQUEST_LIST from {source}: {MAX_PARAM_LISTS} lists pending")
            return
        self._lists[source] = [0, now, False]

    @property
    def listing(self) -> bool:
        """A parameter list is being sent (:meth:`paced` has values to send)."""
        n = len(self.params)
        return any(p[0] < n or p[2] for p in self._lists.values())

    def paced(self, now: float, count: int = PARAMS_PER_DATAGRAM) -> bytes | None:
        """The next ``count`` PARAM_VALUEs of the pending lists (the oldest list first), as one gcs/down
        payload; None if there are none to send now. A list whose source asked again once it was done
        starts again :data:`PARAM_LIST_S` after its start; a done one is forgotten then."""
        n, lists = len(self.params), self._lists
        values: list[bytes] = []
        for source, pending in list(lists.items()):
            if pending[0] >= n and now - pending[1] >= PARAM_LIST_S:
                if pending[2]:
                    lists[source] = pending = [0, now, False]
                else:
                    del lists[source]
                    continue
            if pending[0] < n and len(values) < count:
                take = min(count - len(values), n - pending[0])
                values += self._frames[pending[0]:pending[0] + take]
                pending[0] += take
        return b"".join(values) if values else None

    def _value(self, i: int) -> mavlink.MAVLink_param_value_message:
        p = self.params[i]
        return mav.param_value(p.id, p.value, i, len(self.params))

    def _lookup(self, m: Any) -> int | None:
        index = int(getattr(m, "param_index", -1))
        if index >= 0:
            return index if index < len(self.params) else None
        return self._by_id.get(mav.param_id_text(m.param_id))

    def _text(self, severity: int, text: str) -> mavlink.MAVLink_statustext_message:
        return mav.statustext(severity, text)

    def _ack(self, m: Any, result: int) -> mavlink.MAVLink_command_ack_message:
        return mav.command_ack(m, result)

    def _request(self, m: Any) -> list[MAVLinkMessage]:
        """MAV_CMD_REQUEST_MESSAGE of :data:`REQUESTABLE` (and MAV_CMD_GET_HOME_POSITION): ACCEPTED and the message."""
        want = mavlink.MAVLINK_MSG_ID_HOME_POSITION if m.command == mavlink.MAV_CMD_GET_HOME_POSITION \
            else int(m.param1) if math.isfinite(float(m.param1)) else -1
        if want not in REQUESTABLE:
            return [self._ack(m, mavlink.MAV_RESULT_UNSUPPORTED)]
        msg = {mavlink.MAVLINK_MSG_ID_HOME_POSITION: lambda: mav.home_position(self.cfg.home),
               mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: lambda: mav.extended_sys_state(
                   self.steering.landed_state()),
               mavlink.MAVLINK_MSG_ID_HEARTBEAT: lambda: self.heartbeat(degraded=self._degraded)}[want]()
        return [self._ack(m, mavlink.MAV_RESULT_ACCEPTED), msg]

    def _command(self, m: Any, signed: bool, tick: int | None, now: float = 0.0) -> list[MAVLinkMessage]:
        if m.command in (mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAV_CMD_GET_HOME_POSITION):
            return self._request(m)  # a query: on any link
        if not signed:  # the bridge refuses (and answers) these already; a second line of defence
            self.counter.reject("mavlink_unsigned_command", f"{m.get_type()} {m.command} on an unsigned link")
            return [self._ack(m, mavlink.MAV_RESULT_DENIED),
                    self._text(mavlink.MAV_SEVERITY_WARNING, f"command {m.command} denied: link unsigned")]
        if m.command in NAV_COMMANDS:
            return self.steering.command(m, self.armed, now)
        if m.get_type() != "COMMAND_LONG" or m.command != mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            return [self._ack(m, mavlink.MAV_RESULT_UNSUPPORTED)]
        want = float(m.param1)
        if want == 1.0:
            if not self.armed:
                self._set_armed(True, tick)
            return [self._ack(m, mavlink.MAV_RESULT_ACCEPTED)]
        if want != 0.0:
            return [self._ack(m, mavlink.MAV_RESULT_DENIED), self._text(
                mavlink.MAV_SEVERITY_WARNING, f"arm/disarm: param1 = {want:g} is neither 1 nor 0")]
        if self.armed and float(m.param2) != FORCE_DISARM and not self.steering.on_ground():
            return [self._ack(m, mavlink.MAV_RESULT_DENIED), self._text(
                mavlink.MAV_SEVERITY_WARNING, f"in flight: disarm needs force (param2 {FORCE_DISARM})")]
        if self.armed:
            self._set_armed(False, tick)
        return [self._ack(m, mavlink.MAV_RESULT_ACCEPTED)]

    def _set_armed(self, armed: bool, tick: int | None) -> None:
        self.armed = armed
        self.disarmed_since = None if armed else (tick or 0)
        at = "before the first state" if tick is None else \
            f"tick {tick} (t = {tick * self.cfg.sim.dt:.3f} s)"
        text = (f"{at}: armed by the ground station: motor commands resume" if armed else
                f"{at}: disarmed by the ground station: motor commands zero, SAFETY_ARMED cleared")
        self.events.append(text)
        self._log(text)

    def record(self) -> dict[str, Any]:
        """The vehicle's part of the stage's statistics."""
        return {"armed": self.armed, "events": self.events, "gcs_handled": self.handled,
                "parameters": len(self.params), **self.steering.record()}

    def progress(self, now: float) -> bytes | None:
        """The navigator's timer (:meth:`attitude_ctrl.steering.Steering.progress`): the gcs/down payload of
        what it says (mission progress, re-asked items, the heartbeat of a new mode), None if nothing."""
        mode = self.steering.mode
        out = self.steering.progress(now)
        if self.steering.mode != mode:
            out.append(self.heartbeat(degraded=self._degraded))
        return self.pack(*out) if out else None


class VehicleQueue:
    """The ground station's share of the 2 ms loop: a bounded queue of gcs/up payloads
    (:data:`GCS_QUEUE`; above it the newest are dropped and counted, ``gcs_queue_full``), of which
    :meth:`serve` answers at most :data:`GCS_PER_PASS` per call and sends at most one payload of
    :data:`PARAMS_PER_DATAGRAM` PARAM_VALUEs per :data:`GCS_PACE_S`. ``put``: gcs/down."""

    def __init__(self, vehicle: Vehicle, put: Callable[[bytes], Any]) -> None:
        self.vehicle, self.put = vehicle, put
        self.inbox: deque[bytes] = deque()
        self.served = 0  #: payloads answered
        self.busy_ns = 0  #: wall time spent in :meth:`serve` (a figure for the record, never a decision)
        self.longest_ns = 0  #: ... in the longest call
        self._paced_at = -math.inf

    def push(self, batch: Sequence[bytes]) -> None:
        """Queue ``batch`` (what fits; the rest is counted and dropped)."""
        room = GCS_QUEUE - len(self.inbox)
        if len(batch) > room:
            for _ in range(len(batch) - max(room, 0)):
                self.vehicle.counter.reject("gcs_queue_full", f"{GCS_QUEUE} gcs/up payloads waiting")
            batch = batch[:max(room, 0)]
        self.inbox.extend(batch)

    def serve(self, now: float, tick: int | None) -> None:
        """One pass's share: at most :data:`GCS_PER_PASS` payloads, then the next paced PARAM_VALUEs if due."""
        t0 = time.perf_counter_ns()
        inbox, put, receive = self.inbox, self.put, self.vehicle.receive
        for _ in range(min(GCS_PER_PASS, len(inbox))):
            for reply in receive(inbox.popleft(), tick, now):
                put(reply)
            self.served += 1
        if now - self._paced_at >= GCS_PACE_S:
            chunk = self.vehicle.paced(now)
            if chunk is not None:
                self._paced_at = now
                put(chunk)
        took = time.perf_counter_ns() - t0
        self.busy_ns += took
        self.longest_ns = max(self.longest_ns, took)

    def record(self) -> dict[str, Any]:
        """The queue's part of the vehicle's record: payloads answered and dropped, the time spent."""
        return {"served": self.served, "waiting": len(self.inbox), "busy_ms": self.busy_ns / 1e6,
                "longest_us": self.longest_ns / 1e3}
