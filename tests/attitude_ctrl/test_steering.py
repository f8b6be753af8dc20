"""Steering the vehicle from a ground station (issue 23, docs/gcs.md), in process: the vehicle as
MAVSDK / QGroundControl recognise it (PX4 modes, SYS_STATUS, landed state, home, global position),
who may steer it (signed or trusted), the commands, offboard set points and the mission protocol,
each acknowledged, refused with its reason and counted; the set points the position stage gets
(SetpointMsg, from the next sample) and the plan they make."""

from __future__ import annotations

import itertools
import math
from typing import Any

import numpy as np
import pytest
from pymavlink import mavutil

from attitude_ctrl import steering, vehicle
from bridge import mavlink_mapping as mav
from bridge.mavlink_codec import MavCodec
from bridge.mavlink_mapping import mavlink
from bridge.messages import SetpointMsg, decode, encode
from foundation.config import Config
from foundation.scenarios import get
from foundation.setpoints import SetpointPlan, envelope_violation
from foundation.state import NX

GCS = mav.Component("gcs", 255, mavlink.MAV_COMP_ID_MISSIONPLANNER, mavlink.MAV_TYPE_GCS,
                    mavlink.MAV_AUTOPILOT_INVALID)
CLOCK = itertools.count(0.0, 0.05)


def state(p: tuple[float, float, float], v: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> np.ndarray:
    x = np.zeros(NX)
    x[0:3], x[3:6], x[6] = p, v, 1.0
    return x


class Fly:
    """A Vehicle whose set points are kept (as the position stage would get them), on a plant with a
    ground (the ``gcs`` scenario's) unless ``ground`` is False (the paper's scenarios)."""

    def __init__(self, cfg: Config, armed: bool = True, ground: bool = True) -> None:
        self.sent: list[SetpointMsg] = []
        self.v = vehicle.Vehicle(cfg, armed=armed, publish=lambda sp: self.sent.append(decode(encode(sp))),
                                 ground=ground)
        self.now = 0.0
        self.at((0.0, 0.0, 0.0), tick=1000)

    def at(self, p: tuple[float, float, float], tick: int | None = None) -> None:
        st = self.v.steering
        st.observe(tick if tick is not None else (st.tick or 0) + 100, state(p))

    def ask(self, *msgs: Any, flags: int = mav.UP_TRUSTED) -> list[Any]:
        out = []
        for m in msgs:
            self.now = next(CLOCK)
            for down in self.v.receive(bytes([flags]) + MavCodec(GCS).pack(m), self.v.steering.tick, self.now):
                out += MavCodec(GCS).parse(down)
        return out

    def progress(self) -> list[Any]:
        self.now = next(CLOCK)
        down = self.v.progress(self.now)
        return [] if down is None else MavCodec(GCS).parse(down)


def cmd(command: int, *params: float) -> Any:
    p = list(params) + [0.0] * (7 - len(params))
    return mavlink.MAVLink_command_long_message(1, 1, command, 0, *p)


def acks(msgs: list[Any]) -> list[tuple[int, int]]:
    return [(m.command, m.result) for m in msgs if m.get_type() == "COMMAND_ACK"]


def texts(msgs: list[Any]) -> list[str]:
    return [m.text for m in msgs if m.get_type() == "STATUSTEXT"]


# -- the vehicle the tools recognise (item 4) ----------------------------------------------------------


def test_the_heartbeat_carries_px4_custom_modes_that_pymavlink_decodes(cfg: Config) -> None:
    v = vehicle.Vehicle(cfg)
    hb = v.heartbeat()
    assert hb.autopilot == mavlink.MAV_AUTOPILOT_PX4 and hb.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert hb.custom_mode == (4 << 16) | (4 << 24) == vehicle.CUSTOM_MODE_AUTO
    assert mavutil.mode_string_v10(hb) == "MISSION"
    for name, decoded in (("TAKEOFF", "TAKEOFF"), ("HOLD", "LOITER"), ("LAND", "LAND"), ("OFFBOARD", "OFFBOARD"),
                          ("POSITION", "POSCTL")):
        v.steering.mode = name
        assert mavutil.mode_string_v10(v.heartbeat()) == decoded
        main, sub = mav.PX4_MODES[name]
        assert mav.px4_mode_name(main, sub) == name


def test_sys_status_makes_it_armable_once_states_flow_and_extended_sys_state_says_where_it_is(cfg: Config) -> None:
    f = Fly(cfg)
    msgs = MavCodec(GCS).parse(f.v.beat(1.0)[1])
    assert [m.get_type() for m in msgs] == ["HEARTBEAT", "SYS_STATUS", "EXTENDED_SYS_STATE", "HOME_POSITION"]
    s = msgs[1]
    for bit in (mavlink.MAV_SYS_STATUS_PREARM_CHECK, mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO,
                mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL, mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG,
                mavlink.MAV_SYS_STATUS_SENSOR_GPS, mavlink.MAV_SYS_STATUS_GEOFENCE):
        assert s.onboard_control_sensors_present & s.onboard_control_sensors_enabled \
            & s.onboard_control_sensors_health & bit
    assert msgs[2].landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND  # at home's ground, at rest
    stale = f.v.sys_status(stale=True)
    assert not stale.onboard_control_sensors_health & mavlink.MAV_SYS_STATUS_PREARM_CHECK
    assert not f.v.sys_status(reference_lost=True).onboard_control_sensors_health & mavlink.MAV_SYS_STATUS_PREARM_CHECK
    f.at((0.0, 0.0, -1.0))
    assert f.v.steering.landed_state() == mavlink.MAV_LANDED_STATE_IN_AIR
    f.at((12.0, 0.0, -1.0))  # outside [envelope]'s box: the geofence unhealthy
    assert not f.v.sys_status().onboard_control_sensors_health & mavlink.MAV_SYS_STATUS_GEOFENCE
    home = msgs[3]
    assert (home.latitude, home.longitude, home.altitude) == (round(cfg.home.lat * 1e7), round(cfg.home.lon * 1e7),
                                                              round(cfg.home.alt * 1000))


def test_global_position_is_the_local_position_around_the_configured_home(cfg: Config) -> None:
    c = cfg.replace(home={"lat": -33.8568, "lon": 151.2153, "alt": 20.0})
    from bridge.messages import StateMsg
    g = mav.global_position(StateMsg(2000, 0, state((111.32, -50.0, -3.0), (1.0, 2.0, -0.5))), 1000, c.home)
    assert g.time_boot_ms == 2000 and g.relative_alt == 3000 and g.alt == 23000
    assert abs(g.lat * 1e-7 - (-33.8568 + 0.001)) < 1e-6 and g.lon * 1e-7 < 151.2153
    assert (g.vx, g.vy, g.vz) == (100, 200, -50)
    back = mav.global_to_ned(g.lat * 1e-7, g.lon * 1e-7, g.alt / 1000, c.home)
    assert np.allclose(back, (111.32, -50.0, -3.0), atol=0.02)
    assert "GLOBAL_POSITION_INT" in [m.get_type() for m in mav.gcs_telemetry(
        StateMsg(5, 0, state((0, 0, 0))), 1000, get("hover").setpoint, c.home)]


# -- who may steer (item 5) ------------------------------------------------------------------------------


def test_only_a_signed_or_trusted_link_steers_anything_else_is_denied_and_counted(cfg: Config) -> None:
    f = Fly(cfg)
    takeoff = cmd(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, 0, 0, math.nan)
    got = f.ask(takeoff, flags=0)
    assert acks(got) == [(mavlink.MAV_CMD_NAV_TAKEOFF, mavlink.MAV_RESULT_DENIED)] and "unsigned" in texts(got)[0]
    sp = mavlink.MAVLink_set_position_target_local_ned_message(0, 1, 1, 1, 0b110111111000, 1, 0, -1, 0, 0, 0,
                                                               0, 0, 0, 0, 0)
    assert "unsigned" in texts(f.ask(sp, flags=0))[0]
    assert "unsigned" in texts(f.ask(mavlink.MAVLink_mission_count_message(1, 1, 1), flags=0))[0]
    assert f.v.counter.counts() == {"mavlink_unsigned_command": 3} and f.sent == []
    # reading the mission back is no steering: answered on any link
    [count] = f.ask(mavlink.MAVLink_mission_request_list_message(1, 1), flags=0)
    assert count.get_type() == "MISSION_COUNT" and count.count == 0
    assert acks(f.ask(takeoff, flags=mav.UP_SIGNED)) == [(mavlink.MAV_CMD_NAV_TAKEOFF, mavlink.MAV_RESULT_ACCEPTED)]
    assert acks(f.ask(cmd(mavlink.MAV_CMD_NAV_LAND), flags=mav.UP_TRUSTED)) == \
        [(mavlink.MAV_CMD_NAV_LAND, mavlink.MAV_RESULT_ACCEPTED)]


# -- the commands (item 3) -------------------------------------------------------------------------------


def test_takeoff_goto_land_disarm_each_acknowledged_in_the_heartbeats_mode(cfg: Config) -> None:
    f = Fly(cfg, armed=False)
    denied = f.ask(cmd(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, 0, 0, math.nan))
    assert acks(denied) == [(mavlink.MAV_CMD_NAV_TAKEOFF, mavlink.MAV_RESULT_DENIED)]
    assert "arm first" in texts(denied)[0]
    assert acks(f.ask(cmd(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1))) == \
        [(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, mavlink.MAV_RESULT_ACCEPTED)]
    got = f.ask(cmd(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, 0, 0, math.nan))  # NaN: [envelope]'s 1 m
    assert acks(got) == [(mavlink.MAV_CMD_NAV_TAKEOFF, mavlink.MAV_RESULT_ACCEPTED)]
    assert [mavutil.mode_string_v10(m) for m in got if m.get_type() == "HEARTBEAT"] == ["TAKEOFF"]  # at once
    [sp] = f.sent
    # from the first position sample after the newest state (tick 1000, ticks_p 300): tick 1200
    assert (sp.tick, sp.seq, sp.p.tolist(), sp.speed) == (1200, 0, [0.0, 0.0, -1.0], cfg.envelope.speed)
    assert f.v.steering.landed_state() == mavlink.MAV_LANDED_STATE_TAKEOFF
    assert f.progress() == []  # not there yet
    f.at((0.0, 0.0, -0.95))
    [hb] = f.progress()
    assert mavutil.mode_string_v10(hb) == "LOITER" and f.v.steering.landed_state() == mavlink.MAV_LANDED_STATE_IN_AIR
    # reposition 2 m north at 0.5 m/s, 1.5 m above home (COMMAND_INT, as MAVSDK's goto_location)
    lat, lon, alt = mav.ned_to_global((2.0, 0.0, -1.5), cfg.home)
    go = mavlink.MAVLink_command_int_message(1, 1, mavlink.MAV_FRAME_GLOBAL_INT, mavlink.MAV_CMD_DO_REPOSITION, 0, 0,
                                             0.5, 0, 0, math.nan, round(lat * 1e7), round(lon * 1e7), alt)
    assert acks(f.ask(go)) == [(mavlink.MAV_CMD_DO_REPOSITION, mavlink.MAV_RESULT_ACCEPTED)]
    assert np.allclose(f.sent[-1].p, (2.0, 0.0, -1.5), atol=0.01) and f.sent[-1].speed == 0.5
    # in the air, a disarm needs force; landed it does not
    assert acks(f.ask(cmd(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0)))[0][1] == mavlink.MAV_RESULT_DENIED
    got = f.ask(cmd(mavlink.MAV_CMD_NAV_LAND))
    assert acks(got) == [(mavlink.MAV_CMD_NAV_LAND, mavlink.MAV_RESULT_ACCEPTED)]
    assert f.sent[-1].p.tolist() == [0.0, 0.0, 0.0]  # down where it is (the state says: still at the take-off point)
    assert f.v.steering.landed_state() == mavlink.MAV_LANDED_STATE_LANDING
    f.at((0.0, 0.0, -0.02))
    assert f.v.steering.landed_state() == mavlink.MAV_LANDED_STATE_ON_GROUND
    assert acks(f.ask(cmd(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0))) == \
        [(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, mavlink.MAV_RESULT_ACCEPTED)] and not f.v.armed
    assert [s.seq for s in f.sent] == [0, 1, 2] and f.v.counter.counts() == {"command": 1}


@pytest.mark.parametrize(("where", "speed", "bound"), [
    ((11.0, 0.0, -1.0), None, "box_max[0] = 10"), ((0.0, -10.5, -1.0), None, "box_min[1] = -10"),
    ((0.0, 0.0, -6.0), None, "box_min[2] = -5"), ((0.0, 0.0, 0.5), None, "box_max[2] = 0"),
    ((1.0, 0.0, -1.0), 3.0, "3 m/s above speed = 1 m/s")])
def test_a_set_point_outside_the_envelope_is_refused_naming_the_bound(cfg: Config, where: tuple[float, float, float],
                                                                       speed: float | None, bound: str) -> None:
    f = Fly(cfg)
    f.at((0.0, 0.0, -1.0))
    lat, lon, alt = mav.ned_to_global(where, cfg.home)
    go = cmd(mavlink.MAV_CMD_DO_REPOSITION, -1.0 if speed is None else speed, 0, 0, math.nan, lat, lon, alt)
    got = f.ask(go)
    assert acks(got) == [(mavlink.MAV_CMD_DO_REPOSITION, mavlink.MAV_RESULT_DENIED)]
    assert bound in texts(got)[0] and f.sent == [] and f.v.counter.counts() == {"command": 1}
    assert f.v.steering.mode == "MISSION"  # the flight goes on as before
    # offboard: the same bound, a STATUSTEXT (SET_POSITION_TARGET has no ACK), counted
    mask = 0b110111111000 if speed is None else 0b110111000000
    v = (0.0, 0.0, 0.0) if speed is None else (speed, 0.0, 0.0)
    sp = mavlink.MAVLink_set_position_target_local_ned_message(0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, mask, *where,
                                                               *v, 0, 0, 0, 0, 0)
    assert bound in texts(f.ask(sp))[0] and f.v.counter.counts() == {"command": 1, "envelope": 1}
    assert texts(f.ask(sp, sp)) == [] and f.v.counter.counts() == {"command": 1, "envelope": 3}  # a stream: said once


def test_offboard_flies_position_targets_once_the_mode_is_entered_with_a_fresh_one(cfg: Config) -> None:
    f = Fly(cfg)
    f.at((0.0, 0.0, -1.0))
    offboard = cmd(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, mav.PX4_MAIN_OFFBOARD, 0)
    got = f.ask(offboard)
    assert acks(got)[0][1] == mavlink.MAV_RESULT_DENIED and "offboard set point" in texts(got)[0]
    target = mavlink.MAVLink_set_position_target_local_ned_message(0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED,
                                                                   0b100111111000, 1.0, 2.0, -1.5, 0, 0, 0, 0, 0, 0,
                                                                   0.5, 0)
    assert f.ask(target) == [] and f.sent == []  # kept, not flown: not in OFFBOARD
    got = f.ask(offboard)
    assert acks(got)[0][1] == mavlink.MAV_RESULT_ACCEPTED and mavutil.mode_string_v10(got[-1]) == "OFFBOARD"
    assert f.sent[-1].p.tolist() == [1.0, 2.0, -1.5] and f.sent[-1].yaw == 0.5
    f.ask(target, target)  # a stream of the same target: no new set point
    assert len(f.sent) == 1
    got = f.ask(cmd(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, mav.PX4_MAIN_AUTO,
                    mav.PX4_AUTO_LOITER))
    assert acks(got)[0][1] == mavlink.MAV_RESULT_ACCEPTED and f.v.steering.mode == "HOLD" and len(f.sent) == 1
    assert acks(f.ask(cmd(mavlink.MAV_CMD_DO_SET_MODE, 1, 7, 0)))[0][1] == mavlink.MAV_RESULT_DENIED  # STABILIZED
    # MAVLink's older SET_MODE: no ACK, the heartbeat says (at once)
    [hb] = f.ask(mavlink.MAVLink_set_mode_message(1, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                                                  mav.px4_custom_mode("POSITION")))
    assert mavutil.mode_string_v10(hb) == "POSCTL" and f.v.steering.mode == "POSITION"


# -- the mission protocol --------------------------------------------------------------------------------


def item(seq: int, command: int, north: float, east: float, down: float, cfg: Config,
         frame: int = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT) -> Any:
    lat, lon, _ = mav.ned_to_global((north, east, down), cfg.home)
    return mavlink.MAVLink_mission_item_int_message(1, 1, seq, frame, command, 0, 1, 0, 0, 0, math.nan,
                                                    round(lat * 1e7), round(lon * 1e7), -down)


def upload(f: Fly, items: list[Any]) -> list[Any]:
    got = f.ask(mavlink.MAVLink_mission_count_message(1, 1, len(items)))
    for it in items:
        assert [(m.get_type(), m.seq) for m in got] == [("MISSION_REQUEST_INT", it.seq)]
        got = f.ask(it)
    return got


def test_a_mission_is_uploaded_item_by_item_acknowledged_and_flown(cfg: Config) -> None:
    f = Fly(cfg)
    w = mavlink.MAV_CMD_NAV_WAYPOINT
    mission = [item(0, mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, -1.0, cfg), item(1, w, 2.0, 0, -1.0, cfg),
               item(2, w, 2.0, 2.0, -1.5, cfg), item(3, mavlink.MAV_CMD_NAV_LAND, 0, 0, 0, cfg)]
    [ack] = upload(f, mission)
    assert (ack.get_type(), ack.type) == ("MISSION_ACK", mavlink.MAV_MISSION_ACCEPTED)
    # read back
    assert f.ask(mavlink.MAVLink_mission_request_list_message(1, 1))[0].count == 4
    [back] = f.ask(mavlink.MAVLink_mission_request_int_message(1, 1, 2))
    assert (back.seq, back.x, back.y) == (2, mission[2].x, mission[2].y)
    got = f.ask(cmd(mavlink.MAV_CMD_MISSION_START, 0, 3))
    assert acks(got) == [(mavlink.MAV_CMD_MISSION_START, mavlink.MAV_RESULT_ACCEPTED)]
    reached = []
    for k in range(4):
        assert np.allclose(f.sent[-1].p, [(0, 0, -1), (2, 0, -1), (2, 2, -1.5), (0, 0, 0)][k], atol=0.01)
        f.at(tuple(f.sent[-1].p.tolist()))
        reached += [m.seq for m in f.progress() if m.get_type() == "MISSION_ITEM_REACHED"]
    assert reached == [0, 1, 2, 3] and f.v.steering.mode == "LAND" and len(f.sent) == 4


def test_a_base_mode_alone_is_read_as_px4_reads_it_auto_is_the_mission(cfg: Config) -> None:
    """DO_SET_MODE without CUSTOM_MODE_ENABLED (MAVProxy's ``mode 4`` for a PX4 autopilot, whose ``mode AUTO``
    is no PX4 name): AUTO_ENABLED starts the mission, MANUAL_INPUT + GUIDED is POSCTL, a stick mode is denied."""
    f = Fly(cfg)
    f.at((0.0, 0.0, -1.0))
    upload(f, [item(0, mavlink.MAV_CMD_NAV_WAYPOINT, 2.0, 0, -1.0, cfg)])
    f.ask(cmd(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, mav.PX4_MAIN_AUTO,
              mav.PX4_AUTO_LOITER))
    assert f.v.steering.mode == "HOLD"
    auto = cmd(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_AUTO_ENABLED, 0, 0)
    got = f.ask(auto)
    assert acks(got) == [(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_RESULT_ACCEPTED)], texts(got)
    assert f.v.steering.mode == "MISSION" and np.allclose(f.sent[-1].p, (2.0, 0, -1.0), atol=0.01)
    guided = mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED | mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
    assert acks(f.ask(cmd(mavlink.MAV_CMD_DO_SET_MODE, guided, 0, 0)))[0][1] == mavlink.MAV_RESULT_ACCEPTED
    assert f.v.steering.mode == "POSITION"
    for base, why in ((mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED, "does not fly"), (300, "not a base mode"),
                      (math.nan, "not a base mode")):
        got = f.ask(cmd(mavlink.MAV_CMD_DO_SET_MODE, base, 0, 0))
        assert acks(got)[0][1] == mavlink.MAV_RESULT_DENIED and why in texts(got)[0], (base, texts(got))
    assert f.v.steering.mode == "POSITION"  # the refusals changed nothing


@pytest.mark.parametrize(("bad", "result", "why"), [
    (lambda c: mavlink.MAVLink_mission_item_int_message(1, 1, 1, 6, mavlink.MAV_CMD_DO_SET_SERVO, 0, 1, 1, 1500, 0, 0,
                                                        0, 0, 0), mavlink.MAV_MISSION_UNSUPPORTED, "command 183"),
    (lambda c: item(1, mavlink.MAV_CMD_NAV_WAYPOINT, 1, 0, -1, c, frame=mavlink.MAV_FRAME_LOCAL_NED),
     mavlink.MAV_MISSION_UNSUPPORTED_FRAME, "frame 1"),
    (lambda c: mavlink.MAVLink_mission_item_int_message(1, 1, 1, 6, mavlink.MAV_CMD_NAV_WAYPOINT, 0, 1, 0, 0, 0, 0,
                                                        950000000, 85455940, 1.0),
     mavlink.MAV_MISSION_INVALID_PARAM5_X, "latitude 95"),
    (lambda c: item(1, mavlink.MAV_CMD_NAV_WAYPOINT, 30.0, 0, -1, c), mavlink.MAV_MISSION_INVALID_PARAM5_X,
     "box_max[0] = 10"),
    (lambda c: item(1, mavlink.MAV_CMD_NAV_WAYPOINT, 1.0, 0, -8.0, c), mavlink.MAV_MISSION_INVALID_PARAM7,
     "box_min[2] = -5"),
])
def test_a_mission_with_a_malformed_item_is_refused_with_its_reason_and_the_old_one_stays(
        cfg: Config, bad: Any, result: int, why: str) -> None:
    f = Fly(cfg)
    good = [item(0, mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, -1.0, cfg)]
    assert upload(f, good)[0].type == mavlink.MAV_MISSION_ACCEPTED
    got = upload(f, [item(0, mavlink.MAV_CMD_NAV_WAYPOINT, 1, 1, -1, cfg), bad(cfg)])
    [ack] = [m for m in got if m.get_type() == "MISSION_ACK"]
    assert ack.type == result and why in texts(got)[0]
    assert f.v.counter.counts() == {"mission_item": 1} and f.sent == []
    assert len(f.v.steering.mission) == 1  # the mission flown so far stays


def test_a_stalled_upload_is_asked_again_then_abandoned(cfg: Config) -> None:
    f = Fly(cfg)
    f.ask(mavlink.MAVLink_mission_count_message(1, 1, 2))
    asked = []
    for _ in range(80):  # 4 s of the navigator's timer
        asked += [m for m in f.progress() if m.get_type() in ("MISSION_REQUEST_INT", "MISSION_ACK")]
    assert [m.get_type() for m in asked] == ["MISSION_REQUEST_INT"] * steering.MISSION_RETRIES + ["MISSION_ACK"]
    assert asked[-1].type == mavlink.MAV_MISSION_OPERATION_CANCELLED and f.v.counter.counts() == {"mission_item": 1}


# -- the plan the position stage makes of them -----------------------------------------------------------


def test_the_plan_is_the_scenario_until_a_set_point_applies_then_moves_to_it_at_its_speed() -> None:
    scenario = get("step").setpoint
    plan = SetpointPlan(scenario)
    t = np.linspace(0.0, 5.0, 51)
    p0, y0 = scenario(t)
    p, y = plan(t)
    assert np.array_equal(p, p0) and np.array_equal(y, y0)  # bit for bit: the digests hold
    plan.apply(2.0, (0.0, 1.0, -1.0), math.nan, 0.5)
    p, y = plan(t)
    assert np.array_equal(p[t < 2.0], p0[t < 2.0])
    assert np.allclose(plan.at(3.0)[0], (0.0, 1.0, -0.5)) and np.allclose(plan.at(4.5)[0], (0.0, 1.0, -1.0))
    plan.apply(4.0, (2.0, 1.0, -1.0), 0.3, 1.0)  # from where the plan is at 4 s
    assert np.allclose(plan.at(4.0)[0], (0.0, 1.0, -1.0)) and np.allclose(plan.at(5.0)[0], (1.0, 1.0, -1.0))
    assert plan.at(5.0)[1] == 0.3
    with pytest.raises(ValueError):
        plan.apply(3.0, (0.0, 0.0, 0.0), 0.0, 1.0)
    assert envelope_violation(Config().envelope, (0.0, 0.0, -1.0), 1.0) is None


def test_a_reposition_on_the_ground_is_denied_and_one_outside_the_envelope_says_so_first(cfg: Config) -> None:
    f = Fly(cfg)  # at home's ground level, at rest
    here = mav.ned_to_global((1.0, 0.0, -1.0), cfg.home)
    got = f.ask(cmd(mavlink.MAV_CMD_DO_REPOSITION, -1, 0, 0, math.nan, *here))
    assert acks(got)[0][1] == mavlink.MAV_RESULT_DENIED and "take off first" in texts(got)[0]
    far = mav.ned_to_global((15.0, 0.0, -1.0), cfg.home)
    got = f.ask(cmd(mavlink.MAV_CMD_DO_REPOSITION, -1, 0, 0, math.nan, *far))
    assert acks(got)[0][1] == mavlink.MAV_RESULT_DENIED and "box_max[0] = 10" in texts(got)[0] and f.sent == []


def test_without_a_ground_the_vehicle_is_always_in_the_air_and_a_disarm_needs_force(cfg: Config) -> None:
    f = Fly(cfg, ground=False)  # the paper's scenarios: hovering at z = 0 is flying, not standing
    assert f.v.steering.landed_state() == mavlink.MAV_LANDED_STATE_IN_AIR
    assert acks(f.ask(cmd(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0)))[0][1] == mavlink.MAV_RESULT_DENIED and f.v.armed
    got = f.ask(cmd(mavlink.MAV_CMD_DO_REPOSITION, -1, 0, 0, math.nan, *mav.ned_to_global((1.0, 0.0, -1.0), cfg.home)))
    assert acks(got)[0][1] == mavlink.MAV_RESULT_ACCEPTED  # no ground to take off from first
