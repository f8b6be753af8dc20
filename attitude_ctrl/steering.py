"""Steering the vehicle from a ground station: flight modes, set points, the mission (docs/gcs.md).

:class:`Steering` is the flight controller's navigator, without sockets: it reads the commands a
(signed or trusted: :class:`attitude_ctrl.vehicle.Vehicle` decides) ground station sends, answers
them (COMMAND_ACK, MISSION_ACK, STATUSTEXT) and turns the accepted ones into set points
(:class:`bridge.messages.SetpointMsg`, published by ``publish`` to the position stage):

* **Flight modes**: PX4's custom modes (:data:`bridge.mavlink_mapping.PX4_MODES`): MISSION (the
  scenario, or the uploaded mission), TAKEOFF, HOLD (AUTO.LOITER: holds the last set point),
  LAND, OFFBOARD, POSITION (holds, as HOLD: there is no stick). MAV_CMD_DO_SET_MODE switches.
* **Commands**: MAV_CMD_NAV_TAKEOFF (``param7`` altitude AMSL; NaN: ``[envelope]
  takeoff_altitude`` above home), MAV_CMD_NAV_LAND (down to home's ground, z = 0, where it is or
  at ``param5/6``), MAV_CMD_DO_REPOSITION (COMMAND_LONG or COMMAND_INT, global frames; ``param1``
  speed, ``param4`` yaw), MAV_CMD_MISSION_START; each answered ACCEPTED, or DENIED with a
  STATUSTEXT that says why (outside the envelope naming the bound, disarmed, on the ground...).
* **Offboard**: SET_POSITION_TARGET_LOCAL_NED (MAV_FRAME_LOCAL_NED, a position; velocity, if
  given, is the speed asked) flies in OFFBOARD mode (entered with a set point less than
  :data:`OFFBOARD_FRESH_S` old, as PX4 requires); refused ones are answered by a STATUSTEXT.
* **Mission** (the MAVLink mission protocol): MISSION_COUNT, then the vehicle asks for each item
  (MISSION_REQUEST_INT, re-asked after :data:`MISSION_RETRY_S`), MISSION_ITEM_INT (or MISSION_ITEM)
  answered by MISSION_ACK: ACCEPTED after the last, or the error (unsupported command or frame,
  an invalid coordinate, outside the envelope) with a STATUSTEXT: the upload is abandoned and the
  mission flown so far stays. MISSION_REQUEST_LIST / MISSION_REQUEST_INT read it back;
  MISSION_CLEAR_ALL clears it. Flown in MISSION mode, item after item (MISSION_CURRENT,
  MISSION_ITEM_REACHED).

Refusals are counted in ``counter`` (``envelope``, ``mission_item``, ``command``): they happen
before anything reaches the flight (docs/gcs.md: ``rejected_gcs``, never the verdict's).
Every set point applies from the first position sample after the newest state
(:attr:`Steering.tick`): time in integer ticks, never "the newest wins".
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from bridge import mavlink_mapping as mav
from bridge.mavlink_mapping import MAVLinkMessage, mavlink
from bridge.messages import SetpointMsg
from foundation.config import Config
from foundation.rejects import RejectCounter
from foundation.setpoints import envelope_violation
from foundation.state import P, Q, V

OFFBOARD_FRESH_S = 1.0  #: OFFBOARD is entered only with an offboard set point at most this old (s)
MISSION_RETRY_S = 0.5  #: an item not sent within this is asked for again ...
MISSION_RETRIES = 5  #: ... this often, then the upload is abandoned
MAX_MISSION_ITEMS = 100  #: a longer mission is refused (MAV_MISSION_NO_SPACE)
REPEAT_S = 1.0  #: the same refused set point is explained (STATUSTEXT) at most once per this many s
RECORDED_SETPOINTS = 1000  #: the first this many set points sent are in the record (all are counted)
#: mission items the vehicle flies
MISSION_COMMANDS = {mavlink.MAV_CMD_NAV_WAYPOINT: "waypoint", mavlink.MAV_CMD_NAV_TAKEOFF: "takeoff",
                    mavlink.MAV_CMD_NAV_LAND: "land"}
#: the frames of a mission item's position: global, altitude AMSL or above home
GLOBAL_FRAMES = {mavlink.MAV_FRAME_GLOBAL: False, mavlink.MAV_FRAME_GLOBAL_INT: False,
                 mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT: True, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT: True}
_POSITION_IGNORED = (mavlink.POSITION_TARGET_TYPEMASK_X_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_Y_IGNORE
                     | mavlink.POSITION_TARGET_TYPEMASK_Z_IGNORE)
_VELOCITY_IGNORED = (mavlink.POSITION_TARGET_TYPEMASK_VX_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_VY_IGNORE
                     | mavlink.POSITION_TARGET_TYPEMASK_VZ_IGNORE)
_NAV = {mavlink.MAV_CMD_NAV_TAKEOFF, mavlink.MAV_CMD_NAV_LAND, mavlink.MAV_CMD_DO_REPOSITION,
        mavlink.MAV_CMD_MISSION_START, mavlink.MAV_CMD_DO_SET_MODE}
NAV_COMMANDS = frozenset(_NAV)  #: the commands :meth:`Steering.command` answers


@dataclass(frozen=True)
class Item:
    """One mission item: its command, position (world NED; NaN x/y: where the vehicle is when it
    starts the item) and yaw (NaN: keep), as uploaded (``raw``: the MISSION_ITEM_INT read back)."""

    command: int
    p: tuple[float, float, float]
    yaw: float
    raw: Any


class Steering:
    """See the module docstring. ``publish``: sends a SetpointMsg to the position stage; ``mode``:
    the flight mode at start (MISSION: flying the scenario)."""

    def __init__(self, cfg: Config, publish: Callable[[SetpointMsg], Any] | None = None, *,
                 mode: str = "MISSION", ground: bool = False, counter: RejectCounter | None = None,
                 log: Callable[[str], None] | None = None) -> None:
        self.cfg, self.env, self.home = cfg, cfg.envelope, cfg.home
        self.publish = publish or (lambda _msg: None)
        self.counter = counter if counter is not None else RejectCounter()
        self._log = log or (lambda _text: None)
        self.mode = mode
        #: the plant has a ground at home's level (z = 0): the vehicle can be on it. Without one (the
        #: paper's scenarios) it is always in the air, z = 0 included: a disarm there needs force
        self.ground = ground
        self.tick: int | None = None  #: the newest state's tick
        self.x: np.ndarray | None = None  #: ... and the state
        self.goal: np.ndarray | None = None  #: the last set point sent (None: the scenario's)
        self.yaw = 0.0
        self.seq = 0  #: set points sent
        self.sent: list[dict[str, Any]] = []  #: the set points sent, for the record
        self.offboard: tuple[np.ndarray, float, float | None, float] | None = None  #: (p, yaw, speed, when)
        self.mission: list[Item] = []
        self.current = 0  #: the mission item flown (MISSION mode)
        self._upload: dict[str, Any] | None = None  #: count, items, next seq, source, asked at, retries
        self._phase_reached = False
        self._said: tuple[str, float] = ("", -math.inf)  #: the last set point refusal said, and when

    # -- what the vehicle shows ------------------------------------------------------------------
    def observe(self, tick: int, x: np.ndarray) -> None:
        """The newest state (the attitude stage's loop: two assignments)."""
        self.tick, self.x = tick, x

    def custom_mode(self) -> int:
        return mav.px4_custom_mode(self.mode)

    def on_ground(self) -> bool:
        """On the ground: the plant has one (``ground``), and the vehicle is at its level (z = 0; within
        ``[envelope] reached``) and slower than a tenth of ``speed`` (no state yet: not known to be, so False)."""
        x = self.x
        if x is None or not self.ground:
            return False
        return bool(-x[P][2] < self.env.reached and np.linalg.norm(x[V]) < self.env.speed / 10)

    def in_envelope(self) -> bool:
        """The newest state inside ``[envelope]``'s box (the geofence of SYS_STATUS; before the first state
        nothing is known to be outside)."""
        return self.x is None or envelope_violation(self.env, self.x[P]) is None

    def landed_state(self) -> int:
        """MAV_LANDED_STATE: TAKEOFF / LANDING while those modes climb / descend, else on the ground or in the air."""
        if self.x is None:
            return int(mavlink.MAV_LANDED_STATE_UNDEFINED)
        if self.mode == "TAKEOFF" and not self._phase_reached:
            return int(mavlink.MAV_LANDED_STATE_TAKEOFF)
        if self.mode == "LAND" and not self.on_ground():
            return int(mavlink.MAV_LANDED_STATE_LANDING)
        return int(mavlink.MAV_LANDED_STATE_ON_GROUND if self.on_ground() else mavlink.MAV_LANDED_STATE_IN_AIR)

    def _here(self) -> np.ndarray:
        return np.zeros(3) if self.x is None else np.array(self.x[P], dtype=float)

    def _yaw_now(self) -> float:
        return 0.0 if self.x is None else mav.euler(self.x[Q])[2]

    def _reached(self) -> bool:
        if self.goal is None or self.x is None:
            return False
        return bool(np.linalg.norm(self.x[P] - self.goal) < self.env.reached
                    and np.linalg.norm(self.x[V]) < self.env.speed / 10)

    # -- set points --------------------------------------------------------------------------------
    def _go(self, goal: np.ndarray, yaw: float, speed: float | None = None) -> str | None:
        """Send the set point ``goal`` (yaw NaN: keep) if the envelope allows it; else why not. Not before
        the first state: the flight (and the position stage that takes set points) has not begun."""
        if self.tick is None:
            return "no state yet: the flight has not begun"
        why = envelope_violation(self.env, goal, speed)
        if why is not None:
            return why
        yaw = yaw if math.isfinite(yaw) else (self.yaw if self.goal is not None else self._yaw_now())
        ticks_p = self.cfg.ticks_p
        tick = (self.tick // ticks_p + 1) * ticks_p
        speed = self.env.speed if speed is None else speed
        self.goal, self.yaw, self._phase_reached = np.array(goal, dtype=float), float(yaw), False
        self.publish(SetpointMsg(tick, self.seq, self.goal, self.yaw, float(speed)))
        if len(self.sent) < RECORDED_SETPOINTS:
            self.sent.append({"tick": tick, "seq": self.seq, "p": self.goal.tolist(), "yaw": self.yaw,
                              "speed": float(speed)})
        self.seq += 1
        return None

    def _hold(self) -> None:
        """HOLD / POSITION: keep the last set point, or (flying the scenario) hold where the vehicle is."""
        if self.goal is None:
            self._go(np.clip(self._here(), self.env.box_min, self.env.box_max), math.nan)

    def _refuse(self, reason: str, text: str, now: float | None = None) -> list[MAVLinkMessage]:
        """Count a refusal; say why (a STATUSTEXT, a log line), but of a stream of the same refused set
        point (``now`` given: MAVSDK's offboard resends it at 20 Hz) at most once per :data:`REPEAT_S`."""
        self.counter.reject(reason, text)
        if now is not None:
            if text == self._said[0] and now - self._said[1] < REPEAT_S:
                return []
            self._said = (text, now)
        self._log(f"ground station refused: {text}")
        return [mav.statustext(mavlink.MAV_SEVERITY_WARNING, text)]

    # -- commands ----------------------------------------------------------------------------------
    def command(self, m: Any, armed: bool, now: float) -> list[MAVLinkMessage]:
        """The answer to a COMMAND_LONG / COMMAND_INT of :data:`NAV_COMMANDS` from an allowed link."""
        cmd = int(m.command)
        result, why = self._command(m, cmd, armed, now)
        ack = [mav.command_ack(m, result)]
        if why is None:
            return ack
        return ack + self._refuse("command", f"cmd {cmd}: {why}")

    def _command(self, m: Any, cmd: int, armed: bool, now: float) -> tuple[int, str | None]:
        denied = mavlink.MAV_RESULT_DENIED
        if cmd == mavlink.MAV_CMD_DO_SET_MODE:
            return self._set_mode(m, armed, now)
        if not armed:
            return denied, "disarmed: arm first"
        if cmd == mavlink.MAV_CMD_NAV_TAKEOFF:
            return self._takeoff(float(m.param7) if m.get_type() == "COMMAND_LONG" else float(m.z))
        if cmd == mavlink.MAV_CMD_NAV_LAND:
            lat, lon = self._latlon(m)
            return self._land(lat, lon)
        if cmd == mavlink.MAV_CMD_DO_REPOSITION:
            return self._reposition(m)
        if cmd == mavlink.MAV_CMD_MISSION_START:
            first = float(m.param1) if m.get_type() == "COMMAND_LONG" else 0.0
            return self._mission_start(int(first) if math.isfinite(first) and first >= 0 else 0)
        return mavlink.MAV_RESULT_UNSUPPORTED, None

    def _accepted(self, why: str | None) -> tuple[int, str | None]:
        return (mavlink.MAV_RESULT_ACCEPTED, None) if why is None else (mavlink.MAV_RESULT_DENIED, why)

    def _switch(self, mode: str) -> None:
        if mode != self.mode:
            self._log(f"flight mode {self.mode} -> {mode}")
        self.mode = mode

    def _takeoff(self, alt_amsl: float) -> tuple[int, str | None]:
        height = self.env.takeoff_altitude if not math.isfinite(alt_amsl) else alt_amsl - self.home.alt
        here = self._here()
        why = self._go(np.array([here[0], here[1], -height]), math.nan)
        if why is None:
            self._switch("TAKEOFF")
        return self._accepted(why)

    def _land(self, lat: float, lon: float) -> tuple[int, str | None]:
        here = self._here()
        north, east = (here[0], here[1]) if not (math.isfinite(lat) and math.isfinite(lon)) or (lat, lon) == (0, 0) \
            else mav.global_to_ned(lat, lon, self.home.alt, self.home)[:2]
        why = self._go(np.array([north, east, 0.0]), math.nan, self._land_speed())
        if why is None:
            self._switch("LAND")
        return self._accepted(why)

    def _latlon(self, m: Any) -> tuple[float, float]:
        if m.get_type() == "COMMAND_INT":
            return m.x * 1e-7, m.y * 1e-7
        return float(m.param5), float(m.param6)

    def _reposition(self, m: Any) -> tuple[int, str | None]:
        lat, lon = self._latlon(m)
        alt = float(m.param7) if m.get_type() == "COMMAND_LONG" else float(m.z)
        frame = getattr(m, "frame", mavlink.MAV_FRAME_GLOBAL)
        if frame not in GLOBAL_FRAMES:
            return mavlink.MAV_RESULT_UNSUPPORTED, f"frame {frame}: only global frames"
        here = self._here()
        north, east = (here[0], here[1]) if not (math.isfinite(lat) and math.isfinite(lon)) else \
            mav.global_to_ned(lat, lon, self.home.alt, self.home)[:2]
        down = here[2] if not math.isfinite(alt) else (-alt if GLOBAL_FRAMES[frame] else self.home.alt - alt)
        speed = float(m.param1)
        goal, asked = np.array([north, east, down]), speed if math.isfinite(speed) and speed > 0 else None
        why = envelope_violation(self.env, goal, asked)  # the envelope's reason first
        if why is None and self.on_ground() and self.mode != "TAKEOFF":
            why = "on the ground: take off first"
        why = why or self._go(goal, float(m.param4), asked)
        if why is None:
            self._switch("HOLD")
        return self._accepted(why)

    def _set_mode(self, m: Any, armed: bool, now: float) -> tuple[int, str | None]:
        base, main, sub = float(m.param1), float(m.param2), float(m.param3)
        if not all(map(math.isfinite, (base, main, sub))) or not 0 <= base < 256:
            return mavlink.MAV_RESULT_DENIED, "param1 is not a base mode (0..255)"
        if not int(base) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:  # a base mode alone, as PX4 reads it
            return self.set_mode(mav.px4_base_mode_name(int(base)), armed, now)
        return self.set_mode(mav.px4_mode_name(int(main), int(sub)), armed, now)

    def set_mode(self, name: str | None, armed: bool, now: float) -> tuple[int, str | None]:
        """Switch to the flight mode ``name`` (None: one the vehicle does not fly)."""
        if name is None:
            return mavlink.MAV_RESULT_DENIED, f"a mode the vehicle does not fly (it flies {', '.join(mav.PX4_MODES)})"
        if name == self.mode:
            return mavlink.MAV_RESULT_ACCEPTED, None
        if name in ("HOLD", "POSITION"):
            self._hold()
            self._switch(name)
            return mavlink.MAV_RESULT_ACCEPTED, None
        if name == "OFFBOARD":
            sp = self.offboard
            if sp is None or now - sp[3] > OFFBOARD_FRESH_S:
                return mavlink.MAV_RESULT_DENIED, f"no offboard set point in the last {OFFBOARD_FRESH_S:g} s"
            self._switch("OFFBOARD")
            return self._accepted(self._go(sp[0], sp[1], sp[2]))
        if not armed:
            return mavlink.MAV_RESULT_DENIED, "disarmed: arm first"
        if name == "TAKEOFF":
            return self._takeoff(math.nan)
        if name == "LAND":
            return self._land(math.nan, math.nan)
        return self._mission_start(self.current)

    # -- offboard ------------------------------------------------------------------------------------
    def position_target(self, m: Any, now: float) -> list[MAVLinkMessage]:
        """A SET_POSITION_TARGET_LOCAL_NED: kept (and flown in OFFBOARD mode), or refused with a STATUSTEXT."""
        if m.coordinate_frame != mavlink.MAV_FRAME_LOCAL_NED:
            return self._refuse("envelope", f"setpoint: frame {m.coordinate_frame}: only LOCAL_NED (1)", now)
        if m.type_mask & _POSITION_IGNORED:
            return self._refuse("envelope", "setpoint without a position: only positions", now)
        p = np.array([m.x, m.y, m.z], dtype=float)
        speed = None
        if not m.type_mask & _VELOCITY_IGNORED:
            v = np.array([m.vx, m.vy, m.vz], dtype=float)
            n = float(np.linalg.norm(v))
            speed = n if n > 0 or not math.isfinite(n) else None
        yaw = math.nan if m.type_mask & mavlink.POSITION_TARGET_TYPEMASK_YAW_IGNORE else float(m.yaw)
        why = envelope_violation(self.env, p, speed)
        if why is not None:
            return self._refuse("envelope", f"setpoint: {why}", now)
        old = self.offboard
        self.offboard = (p, yaw, speed, now)
        if self.mode == "OFFBOARD" and (old is None or not np.array_equal(old[0], p) or old[2] != speed
                                        or not (old[1] == yaw or (math.isnan(old[1]) and math.isnan(yaw)))):
            self._go(p, yaw, speed)
        return []

    # -- the mission -----------------------------------------------------------------------------------
    def _mission_start(self, first: int) -> tuple[int, str | None]:
        if not self.mission:
            return mavlink.MAV_RESULT_DENIED, "no mission uploaded"
        if not 0 <= first < len(self.mission):
            return mavlink.MAV_RESULT_DENIED, f"item {first} of a mission of {len(self.mission)}"
        self._switch("MISSION")
        return self._accepted(self._start_item(first))

    def _start_item(self, i: int) -> str | None:
        self.current = i
        item = self.mission[i]
        here = self._here()
        p = np.array([here[k] if math.isnan(item.p[k]) else item.p[k] for k in range(3)])
        return self._go(p, item.yaw, self._land_speed() if item.command == mavlink.MAV_CMD_NAV_LAND else None)

    def _land_speed(self) -> float:
        """The descent's speed when landing: ``[envelope] land_speed``, at most ``speed``."""
        return min(self.env.land_speed, self.env.speed)

    def mission_message(self, m: Any, now: float) -> list[MAVLinkMessage]:
        """The mission protocol's messages (from an allowed link, but for the read-back requests)."""
        typ = m.get_type()
        src = (m.get_srcSystem(), m.get_srcComponent())
        if getattr(m, "mission_type", 0) != mavlink.MAV_MISSION_TYPE_MISSION:
            return [self._mission_ack(src, mavlink.MAV_MISSION_UNSUPPORTED)]
        if typ == "MISSION_COUNT":
            return self._count(src, int(m.count), now)
        if typ in ("MISSION_ITEM_INT", "MISSION_ITEM"):
            return self._item(m, src, now)
        if typ == "MISSION_REQUEST_LIST":
            return [mavlink.MAVLink_mission_count_message(src[0], src[1], len(self.mission))]
        if typ in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            seq = int(m.seq)
            if 0 <= seq < len(self.mission):
                raw = self.mission[seq].raw
                raw.target_system, raw.target_component = src
                return [raw]
            return [self._mission_ack(src, mavlink.MAV_MISSION_INVALID_SEQUENCE)]
        if typ == "MISSION_CLEAR_ALL":
            self.mission, self.current = [], 0
            return [self._mission_ack(src, mavlink.MAV_MISSION_ACCEPTED)]
        if typ == "MISSION_SET_CURRENT":
            if 0 <= int(m.seq) < len(self.mission):
                self.current = int(m.seq)
                if self.mode == "MISSION" and self.goal is not None:
                    self._start_item(self.current)
            return [self._mission_current()]
        return []

    def _mission_ack(self, src: tuple[int, int], result: int) -> mavlink.MAVLink_mission_ack_message:
        return mavlink.MAVLink_mission_ack_message(src[0], src[1], result)

    def _mission_current(self) -> mavlink.MAVLink_mission_current_message:
        return mavlink.MAVLink_mission_current_message(self.current, len(self.mission))

    def _count(self, src: tuple[int, int], count: int, now: float) -> list[MAVLinkMessage]:
        if count > MAX_MISSION_ITEMS:
            return [self._mission_ack(src, mavlink.MAV_MISSION_NO_SPACE),
                    *self._refuse("mission_item", f"mission of {count} items: at most {MAX_MISSION_ITEMS}")]
        if count <= 0:
            self.mission, self.current = [], 0
            return [self._mission_ack(src, mavlink.MAV_MISSION_ACCEPTED)]
        self._upload = {"count": count, "items": [], "src": src, "at": now, "retries": 0}
        return [mavlink.MAVLink_mission_request_int_message(src[0], src[1], 0)]

    def _item(self, m: Any, src: tuple[int, int], now: float) -> list[MAVLinkMessage]:
        up = self._upload
        if up is None or src != up["src"]:
            return []  # not uploading (a late repeat): nothing to answer
        expected = len(up["items"])
        if int(m.seq) != expected:  # the protocol: ask again for the one expected
            return [mavlink.MAVLink_mission_request_int_message(src[0], src[1], expected)]
        item, result, why = self._read_item(m)
        if item is None:
            self._upload = None
            return [self._mission_ack(src, result),
                    *self._refuse("mission_item", f"item {expected}: {why}")]
        up["items"].append(item)
        up["at"], up["retries"] = now, 0
        if len(up["items"]) < up["count"]:
            return [mavlink.MAVLink_mission_request_int_message(src[0], src[1], expected + 1)]
        self.mission, self.current, self._upload = up["items"], 0, None
        self._log(f"mission of {len(self.mission)} items uploaded")
        return [self._mission_ack(src, mavlink.MAV_MISSION_ACCEPTED)]

    def _read_item(self, m: Any) -> tuple[Item | None, int, str]:
        """The item of a MISSION_ITEM_INT / MISSION_ITEM, or None, the MAV_MISSION_RESULT and why not."""
        cmd, frame = int(m.command), int(m.frame)
        if cmd not in MISSION_COMMANDS:
            return None, mavlink.MAV_MISSION_UNSUPPORTED, f"command {cmd}: only {', '.join(MISSION_COMMANDS.values())}"
        if frame not in GLOBAL_FRAMES:
            return None, mavlink.MAV_MISSION_UNSUPPORTED_FRAME, f"frame {frame}: only global frames (0, 3, 5, 6)"
        scale = 1e-7 if m.get_type() == "MISSION_ITEM_INT" else 1.0
        lat, lon, alt = float(m.x) * scale, float(m.y) * scale, float(m.z)
        if not math.isfinite(alt):
            return None, mavlink.MAV_MISSION_INVALID_PARAM7, f"altitude {alt} is not a number"
        if math.isinf(float(m.param4)):
            return None, mavlink.MAV_MISSION_INVALID_PARAM4, f"yaw {m.param4} is not a number"
        if not (math.isfinite(lat) and -90 <= lat <= 90):
            return None, mavlink.MAV_MISSION_INVALID_PARAM5_X, f"latitude {lat} outside [-90, 90]"
        if not (math.isfinite(lon) and -180 <= lon <= 180):
            return None, mavlink.MAV_MISSION_INVALID_PARAM6_Y, f"longitude {lon} outside [-180, 180]"
        down = -alt if GLOBAL_FRAMES[frame] else self.home.alt - alt
        here = (lat, lon) == (0.0, 0.0) and cmd != mavlink.MAV_CMD_NAV_WAYPOINT  # take off / land where it is
        north, east = (math.nan, math.nan) if here else mav.global_to_ned(lat, lon, self.home.alt, self.home)[:2]
        if cmd == mavlink.MAV_CMD_NAV_LAND:
            down = 0.0
        probe = [0.0 if math.isnan(north) else north, 0.0 if math.isnan(east) else east, down]
        why = envelope_violation(self.env, probe)
        if why is not None:
            axis = why[0]
            return None, {"x": mavlink.MAV_MISSION_INVALID_PARAM5_X, "y": mavlink.MAV_MISSION_INVALID_PARAM6_Y}.get(
                axis, mavlink.MAV_MISSION_INVALID_PARAM7), why
        raw = mavlink.MAVLink_mission_item_int_message(0, 0, int(m.seq), frame, cmd, 0, 1, float(m.param1),
                                                       float(m.param2), float(m.param3), float(m.param4),
                                                       round(lat * 1e7), round(lon * 1e7), alt)
        return Item(cmd, (north, east, down), float(m.param4), raw), mavlink.MAV_MISSION_ACCEPTED, ""

    # -- progress (a timer of the loop) ---------------------------------------------------------------
    def progress(self, now: float) -> list[MAVLinkMessage]:
        """Modes that complete (TAKEOFF -> HOLD once at altitude; the mission's next item) and the
        mission upload's re-asks; the messages that say so."""
        out: list[MAVLinkMessage] = []
        up = self._upload
        if up is not None and now - up["at"] > MISSION_RETRY_S:
            src = up["src"]
            if up["retries"] >= MISSION_RETRIES:
                self._upload = None
                out += [self._mission_ack(src, mavlink.MAV_MISSION_OPERATION_CANCELLED),
                        *self._refuse("mission_item", f"mission upload: no item {len(up['items'])} "
                                                      f"after {MISSION_RETRIES} requests")]
            else:
                up["at"], up["retries"] = now, up["retries"] + 1
                out.append(mavlink.MAVLink_mission_request_int_message(src[0], src[1], len(up["items"])))
        if self._phase_reached or not self._reached():
            return out
        self._phase_reached = True
        if self.mode == "TAKEOFF":
            self._switch("HOLD")
        elif self.mode == "MISSION" and self.mission and self.goal is not None:
            out.append(mavlink.MAVLink_mission_item_reached_message(self.current))
            if self.current + 1 < len(self.mission):
                self._start_item(self.current + 1)
            else:  # the mission is flown: hold there, or (it ended landing) stay landed
                self._switch("LAND" if self.mission[self.current].command == mavlink.MAV_CMD_NAV_LAND else "HOLD")
            out.append(self._mission_current())
        return out

    def record(self) -> dict[str, Any]:
        return {"mode": self.mode, "setpoints": self.sent, "setpoints_sent": self.seq,
                "mission_items": len(self.mission)}
