"""Steering the vehicle from real ground-station software (issue 23, docs/gcs.md), slow: a realtime
``quadcascade run --gcs --gcs-trust 127.0.0.1`` flown by MAVSDK (PyPI ``mavsdk``, its library in
process) and by MAVProxy (a mission: ``wp load``, ``mode 4``), on a trusted address; the
refusals (an untrusted address, a set point outside the envelope, a malformed mission item) leave
the flight as it was.

Until the plant has a ground (the ``gcs`` scenario) the vehicle starts hovering at home's ground
level (the ``hover`` scenario): take-off is a climb, landing a descent to z = 0, where it hovers;
so these runs end armed (a disarm there would drop it); with the ``gcs`` scenario MAVSDK disarms.
"""

from __future__ import annotations

import json
import math
import os
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from helpers import acl_router, flight_verdict

from bridge import mavlink_mapping as mav
from bridge.mavlink_codec import MavCodec
from bridge.mavlink_mapping import mavlink
from foundation.config import Config
from foundation.scenarios import SCENARIOS
from quadcascade.launch import free_ports

AT_REST_M = 0.2  #: the flown track at rest within this of the commanded point (issue 23)
GCS = mav.Component("gcs", 255, mavlink.MAV_COMP_ID_MISSIONPLANNER, mavlink.MAV_TYPE_GCS,
                    mavlink.MAV_AUTOPILOT_INVALID)


#: the scenario a ground station flies: ``gcs`` (landed at home, disarmed, waiting) once the plant has a
#: ground; until then ``hover`` (flying at home's ground level, armed)
GROUND = "gcs" in SCENARIOS
SCENARIO = "gcs" if GROUND else "hover"


def start_run(out: Path, port: int, duration: float, *trust: str, scenario: str = SCENARIO) -> subprocess.Popen[str]:
    """A realtime run with the ground station at ``port``; ``scenario``: the ``gcs`` scenario (landed,
    disarmed, waiting) by default, ``hover`` for the tests of a vehicle already flying (armed, in the air)."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("QC_")}
    flags = [f for a in trust for f in ("--gcs-trust", a)]
    return subprocess.Popen([sys.executable, "-m", "quadcascade", "run", "--mode", "realtime", "--scenario", scenario,
                             "--duration", str(duration), "--gcs", f"udpout:127.0.0.1:{port}", *flags,
                             "--out", str(out), "--json"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, env=env)


def finish(run: subprocess.Popen[str], out: Path) -> tuple[int, dict[str, Any], str]:
    _, err = run.communicate(timeout=300)
    assert "Traceback" not in err, err[-3000:]
    return run.returncode, json.loads((out / "metrics.json").read_text()), err


def track(out: Path) -> tuple[np.ndarray, np.ndarray]:
    """The plant's record: times (s) and positions (m, world NED)."""
    with np.load(out / "plant.npz") as d:
        return d["t"], d["X"][:, :3]


def wait(cond: Any, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not cond():
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.1)


@pytest.mark.slow
def test_mavsdk_arms_takes_off_goes_2_m_and_lands_on_a_trusted_address(tmp_path: Path) -> None:
    """MAVSDK: connect, see health and position, arm, take off to 1 m, go to a point 2 m away
    (goto_location), land; the run's verdict ok, the track at rest within 0.2 m of each point."""
    from mavsdk import ComponentType, Configuration, Mavsdk
    from mavsdk.plugins.action import Action, ActionResult
    from mavsdk.plugins.telemetry import FlightMode, LandedState, Telemetry

    cfg = Config()
    port = free_ports(socket.SOCK_DGRAM, 1)[0]
    sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    out = tmp_path / "run"
    modes: list[str] = []
    assert int(sdk.add_any_connection(f"udpin://127.0.0.1:{port}")) == 0
    run = start_run(out, port, 60.0, "127.0.0.1")
    try:
        system = sdk.first_autopilot(90.0)
        assert system is not None, "MAVSDK found no autopilot"
        telemetry, action = Telemetry(system), Action(system)
        telemetry.subscribe_flight_mode(lambda m, *_: modes.append(FlightMode(int(m)).name))
        pv: list[Any] = []
        telemetry.subscribe_position_velocity_ned(lambda p, *_: pv.append(p))
        wait(lambda: telemetry.health().is_armable and telemetry.health().is_global_position_ok
             and telemetry.health().is_home_position_ok, 60.0, "health: armable, global position and home ok")
        home = telemetry.home()
        assert abs(home.latitude_deg - cfg.home.lat) < 1e-6 and abs(home.absolute_altitude_m - cfg.home.alt) < 0.01
        wait(lambda: len(pv) > 10, 30.0, "positions")
        ok = ActionResult.SUCCESS
        assert action.arm() == ok  # gcs: armed on the ground; hover: armed already (it flies), accepted

        def settled(goal: tuple[float, float, float]) -> bool:
            p = pv[-1]
            return (math.dist((p.position.north_m, p.position.east_m, p.position.down_m), goal) < AT_REST_M / 2
                    and math.hypot(p.velocity.north_m_s, p.velocity.east_m_s, p.velocity.down_m_s) < 0.05)

        def at_rest(phase: str, goal: tuple[float, float, float], timeout: float = 20.0) -> None:
            wait(lambda: settled(goal), timeout, f"{phase}: at rest at {goal}")

        assert action.takeoff() == ok  # MAVSDK sends no altitude (NaN): [envelope] takeoff_altitude, 1 m
        at_rest("takeoff", (0.0, 0.0, -1.0))
        lat, lon, alt = mav.ned_to_global((2.0, 0.0, -1.0), cfg.home)
        assert action.goto_location(lat, lon, alt, 0.0) == ok
        at_rest("goto", (2.0, 0.0, -1.0))
        assert action.land() == ok
        at_rest("land", (2.0, 0.0, 0.0))
        if GROUND:  # landed on the ground: a disarm needs no force (without a ground it would drop the vehicle)
            wait(lambda: telemetry.landed_state() == LandedState.ON_GROUND, 10.0, "landed")
            assert action.disarm() == ok
            wait(lambda: not telemetry.armed(), 5.0, "disarmed")
        telemetry.destroy()
        action.destroy()
    finally:
        rc, m, err = finish(run, out)
        sdk.destroy()
    assert "TRUSTED to steer the vehicle unsigned (--gcs-trust): 127.0.0.1" in err  # said at start-up, and logged
    assert "TRUSTED to steer unsigned: 127.0.0.1" in (out / "bridge.log").read_text()
    assert m["gcs_trust"] == ["127.0.0.1"]
    # MAVSDK decoded PX4's modes: the gcs scenario waits disarmed in HOLD (hover: flying it, MISSION), ...
    assert modes[0] == ("HOLD" if GROUND else "MISSION") and {"TAKEOFF", "HOLD", "LAND"} <= set(modes), modes
    t, p = track(out)
    sp = json.loads((out / "position.json").read_text())["setpoints"]
    commanded = [(0.0, 0.0, -1.0), (2.0, 0.0, -1.0), (2.0, 0.0, 0.0)]
    # MAVSDK may first switch to HOLD (a set point where the vehicle is: the origin); then the three commands
    assert all(math.dist(s["p"], (0.0, 0.0, 0.0)) < 0.05 for s in sp[:-3]), sp
    # the land point is where the vehicle was when it came (NAV_LAND lands there): within at-rest of the goto's
    assert [pytest.approx(s["p"], abs=0.01) for s in sp[-3:-1]] == commanded[:2], sp
    assert sp[-1]["p"][2] == 0.0 and math.dist(sp[-1]["p"][:2], commanded[2][:2]) < AT_REST_M / 2, sp
    ends = [*(s["t0"] for s in sp[-2:]), float(t[-1])]
    for goal, end in zip(commanded, ends, strict=True):
        # the plant's track in the last 0.1 s before the next command (the run's end): MAVSDK saw it at rest
        # then (within 0.1 m, below 0.05 m/s) before it sent it; a take-off at 1 m/s reached rest only then
        window = (t > end - 0.1) & (t <= end)
        err_m = float(np.linalg.norm(p[window] - np.array(goal), axis=1).max())
        print(f"at rest before {end:.2f} s: within {err_m:.3f} m of {goal}")
        assert err_m < AT_REST_M, (goal, err_m)
    assert m["rejected_inputs"] == 0 and m["complete"], m["services"]["bridge"]
    # the landing touched down (below 0.5 m/s) and stayed: the flight controller idled the motors there
    # (its land detector; before it, a touchdown between two position samples bounced: 0.75 m, 1.64 m/s)
    if GROUND:
        landing = [d for d in m["touchdowns"] if d["t"] > sp[-1]["t0"]]
        assert landing and max(d["speed_m_s"] for d in landing) < 0.5, m["touchdowns"]
        assert p[t >= landing[0]["t"], 2].min() > -0.001  # no lift off the ground after it (a micrometre at most)
        assert m["services"]["attitude"]["landed_commands"] > 0
        assert any("landed (on the ground on a landing): motors idle" in e for e in m["events"]), m["events"]
    flight_verdict(rc, m, [])


@pytest.mark.slow
def test_mavsdk_offboard_flies_position_set_points_and_one_outside_the_envelope_is_refused(tmp_path: Path) -> None:
    """MAVSDK's Offboard plugin: SET_POSITION_TARGET_LOCAL_NED streamed, OFFBOARD entered (DO_SET_MODE),
    the vehicle at rest within 0.2 m of each point; a point outside the envelope refused (a
    STATUSTEXT, counted ``envelope``) while the vehicle holds the last good one; ``stop()``: HOLD."""
    from mavsdk import ComponentType, Configuration, Mavsdk
    from mavsdk.plugins.offboard import Offboard, PositionNedYaw
    from mavsdk.plugins.telemetry import FlightMode, Telemetry

    port = free_ports(socket.SOCK_DGRAM, 1)[0]
    sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    out = tmp_path / "run"
    assert int(sdk.add_any_connection(f"udpin://127.0.0.1:{port}")) == 0
    run = start_run(out, port, 40.0, "127.0.0.1", scenario="hover")  # offboard from a vehicle in the air
    texts: list[str] = []
    try:
        system = sdk.first_autopilot(90.0)
        assert system is not None, "MAVSDK found no autopilot"
        telemetry, offboard = Telemetry(system), Offboard(system)
        telemetry.subscribe_status_text(lambda t, *_: texts.append(str(t)))
        wait(lambda: telemetry.health().is_armable, 60.0, "armable")

        def at(goal: tuple[float, float, float]) -> bool:
            p = telemetry.position_velocity_ned()
            return math.dist((p.position.north_m, p.position.east_m, p.position.down_m), goal) < AT_REST_M / 2 \
                and math.hypot(p.velocity.north_m_s, p.velocity.east_m_s, p.velocity.down_m_s) < 0.05

        offboard.set_position_ned(PositionNedYaw(1.0, 1.0, -1.0, 0.0))
        offboard.start()
        wait(lambda: at((1.0, 1.0, -1.0)), 25.0, "at (1, 1, -1)")
        offboard.set_position_ned(PositionNedYaw(1.0, 1.0, -9.0, 0.0))  # 9 m up: above the box
        wait(lambda: any("box_min[2] = -5" in t for t in texts), 10.0, "the refusal's STATUSTEXT")
        offboard.set_position_ned(PositionNedYaw(0.0, 2.0, -1.5, 0.0))
        wait(lambda: at((0.0, 2.0, -1.5)), 25.0, "at (0, 2, -1.5)")
        offboard.stop()
        wait(lambda: FlightMode(int(telemetry.flight_mode())) == FlightMode.HOLD, 10.0, "HOLD")
        telemetry.destroy()
        offboard.destroy()
    finally:
        rc, m, _ = finish(run, out)
        sdk.destroy()
    sp = json.loads((out / "position.json").read_text())["setpoints"]
    assert [tuple(s["p"]) for s in sp] == [(1.0, 1.0, -1.0), (0.0, 2.0, -1.5)], sp
    assert m["services"]["attitude"]["rejected"]["gcs"].get("envelope", 0) >= 1
    assert m["services"]["attitude"]["vehicle"]["mode"] == "HOLD"
    assert m["rejected_inputs"] == 0
    flight_verdict(rc, m, [])


class Link:
    """A pymavlink-free ground station on a UDP port: the vehicle's frames in, ours out."""

    def __init__(self, port: int | None = None) -> None:
        self.s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.s.bind(("127.0.0.1", port or 0))
        self.s.settimeout(0.2)
        self.port = self.s.getsockname()[1]
        self.rx, self.tx = MavCodec(GCS), MavCodec(GCS)
        self.addr: Any = None
        self.msgs: list[tuple[float, Any]] = []
        self.stop = False
        self.t = threading.Thread(target=self._read, daemon=True)
        self.t.start()

    def _read(self) -> None:
        while not self.stop:
            try:
                data, self.addr = self.s.recvfrom(65535)
            except (TimeoutError, OSError):
                continue
            now = time.monotonic()
            self.msgs += [(now, m) for m in self.rx.parse(data)]

    def of(self, typ: str) -> list[Any]:
        return [m for _, m in self.msgs if m.get_type() == typ]

    def send(self, *msgs: Any, to: Any = None) -> None:
        self.s.sendto(self.tx.pack(*msgs), to or self.addr)

    def close(self) -> None:
        self.stop = True
        self.t.join(2)
        self.s.close()


@pytest.mark.slow
def test_refusals_are_answered_with_their_reason_counted_and_leave_the_flight_as_it_was(tmp_path: Path) -> None:
    """An unsigned command from an untrusted address, a set point outside the envelope, a mission
    with a malformed item: each refused with its reason (COMMAND_ACK / MISSION_ACK and a STATUSTEXT),
    counted (``rejected_gcs``), and the flight unaffected (no set point sent, the verdict ok)."""
    cfg = Config()
    trusted = Link()
    out = tmp_path / "run"
    run = start_run(out, trusted.port, 15.0, f"127.0.0.1:{trusted.port}", scenario="hover")  # flying, armed
    untrusted = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # the same host, another port: not trusted
    untrusted.bind(("127.0.0.1", 0))
    try:
        wait(lambda: len(trusted.of("LOCAL_POSITION_NED")) > 20, 90.0, "the flight's telemetry")
        takeoff = mavlink.MAVLink_command_long_message(1, 1, mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, math.nan,
                                                       0, 0, math.nan)
        untrusted.sendto(MavCodec(GCS).pack(takeoff), trusted.addr)  # answered to the link's endpoint (udpout)
        wait(lambda: trusted.of("COMMAND_ACK"), 10.0, "the untrusted take-off's COMMAND_ACK")
        lat, lon, alt = mav.ned_to_global((15.0, 0.0, -1.0), cfg.home)
        trusted.send(mavlink.MAVLink_command_long_message(1, 1, mavlink.MAV_CMD_DO_REPOSITION, 0, -1, 0, 0,
                                                          math.nan, lat, lon, alt))
        trusted.send(mavlink.MAVLink_set_position_target_local_ned_message(
            0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, 0b110111111000, 0.0, 0.0, -7.0, 0, 0, 0, 0, 0, 0, 0, 0))
        trusted.send(mavlink.MAVLink_mission_count_message(1, 1, 2))
        wait(lambda: trusted.of("MISSION_REQUEST_INT"), 10.0, "the request of item 0")
        la, lo, _ = mav.ned_to_global((1.0, 0.0, -1.0), cfg.home)
        trusted.send(mavlink.MAVLink_mission_item_int_message(1, 1, 0, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                                                              mavlink.MAV_CMD_NAV_WAYPOINT, 0, 1, 0, 0, 0, math.nan,
                                                              round(la * 1e7), round(lo * 1e7), 1.0))
        wait(lambda: len(trusted.of("MISSION_REQUEST_INT")) >= 2, 10.0, "the request of item 1")
        trusted.send(mavlink.MAVLink_mission_item_int_message(1, 1, 1, mavlink.MAV_FRAME_LOCAL_NED,
                                                              mavlink.MAV_CMD_NAV_WAYPOINT, 0, 1, 0, 0, 0, 0,
                                                              10000, 0, -1.0))
        wait(lambda: trusted.of("MISSION_ACK"), 10.0, "the MISSION_ACK")
        time.sleep(1.0)
    finally:
        rc, m, _ = finish(run, out)
        trusted.close()
        untrusted.close()
    acks = [(a.command, a.result) for a in trusted.of("COMMAND_ACK")]
    assert acks == [(mavlink.MAV_CMD_NAV_TAKEOFF, mavlink.MAV_RESULT_DENIED),
                    (mavlink.MAV_CMD_DO_REPOSITION, mavlink.MAV_RESULT_DENIED)], acks
    assert [a.type for a in trusted.of("MISSION_ACK")] == [mavlink.MAV_MISSION_UNSUPPORTED_FRAME]
    texts = [t.text for t in trusted.of("STATUSTEXT")]
    assert any("box_max[0] = 10" in t for t in texts) and any("box_min[2] = -5" in t for t in texts), texts
    assert any("item 1: frame 1" in t for t in texts) and any("unsigned" in t for t in texts), texts
    att = m["services"]["attitude"]
    assert att["rejected"]["gcs"] == {"command": 1, "envelope": 1, "mission_item": 1}, att["rejected"]
    assert m["services"]["bridge"]["rejected"]["gcs"] == {"mavlink_unsigned_command": 1}
    assert m["rejected_gcs"] == 4 and m["rejected_inputs"] == 0
    assert att["vehicle"]["setpoints"] == [] and att["vehicle"]["mode"] == "MISSION"  # the flight as it was
    flight_verdict(rc, m, [])


WPL = "QGC WPL 110\n{}\n"  #: MAVProxy's waypoint file: seq current frame command p1 p2 p3 p4 lat lon alt autocontinue


def waypoints(cfg: Config, items: list[tuple[int, tuple[float, float, float]]]) -> str:
    lines = []
    for seq, (command, p) in enumerate(items):
        lat, lon, _ = mav.ned_to_global(p, cfg.home)
        lines.append(f"{seq}\t0\t{mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT}\t{command}\t0\t0\t0\t0\t{lat:.8f}\t{lon:.8f}"
                     f"\t{-p[2]:.3f}\t1")
    return WPL.format("\n".join(lines))


@pytest.mark.slow
def test_mavproxy_uploads_a_mission_with_wp_load_and_flies_it_in_auto_mode(tmp_path: Path) -> None:
    """MAVProxy (``wp load``, then ``mode 4``: AUTO, as PX4 reads a base mode) on a trusted address: every
    item requested and acknowledged, then flown in order, the track at rest within 0.2 m of each item."""
    from test_gcs import MAVProxy

    cfg = Config()
    w, to, land = mavlink.MAV_CMD_NAV_WAYPOINT, mavlink.MAV_CMD_NAV_TAKEOFF, mavlink.MAV_CMD_NAV_LAND
    items = [(to, (0.0, 0.0, -1.0)), (w, (2.0, 0.0, -1.0)), (w, (2.0, 2.0, -1.5)), (land, (0.0, 0.0, 0.0))]
    plan = tmp_path / "mission.txt"
    plan.write_text(waypoints(cfg, items))
    port = free_ports(socket.SOCK_DGRAM, 1)[0]
    out = tmp_path / "run"
    proxy = MAVProxy(port, tmp_path, "")
    run = start_run(out, port, 60.0, "127.0.0.1")
    try:
        proxy.wait_for("online system 1", 90.0)
        proxy.say(f"wp load {plan}")
        proxy.wait_for("Sent all 4 waypoints", 30.0)
        proxy.wait_for("MISSION_ACK: TYPE_MISSION: ACCEPTED", 10.0)
        deadline = time.monotonic() + 60.0
        if GROUND:  # the gcs scenario waits disarmed on the ground: arm it first, as for a PX4 vehicle
            while "ARMED" not in proxy.text.replace("DISARMED", ""):  # denied until the flight's first state
                assert time.monotonic() < deadline, proxy.text[-3000:]
                proxy.say("arm throttle")
                time.sleep(2.0)
        while "DO_SET_MODE: ACCEPTED" not in proxy.text:  # denied until the flight's first state
            assert time.monotonic() < deadline, proxy.text[-3000:]
            proxy.say("mode 4")
            time.sleep(2.0)
        # `mode 4`: DO_SET_MODE with the base mode AUTO_ENABLED, which PX4 reads as AUTO.MISSION; MAVProxy's
        # `mode AUTO` is no PX4 mode name ("Unknown mode") and its `mode MISSION` fails for a PX4 autopilot
        # (it sends pymavlink's mode tuple as DO_SET_MODE's param1, "required argument is not a float")
    finally:
        rc, m, _ = finish(run, out)
        proxy.close()
    sp = json.loads((out / "position.json").read_text())["setpoints"]
    # each item's point as the vehicle read it: MISSION_ITEM_INT's 1e-7 deg (MAVProxy truncates) is 1.1 cm
    assert [pytest.approx(s["p"], abs=0.02) for s in sp] == [p for _, p in items], (sp, proxy.text[-3000:])
    vehicle = m["services"]["attitude"]["vehicle"]
    assert vehicle["mission_items"] == 4 and vehicle["mode"] == "LAND", vehicle
    t, p = track(out)
    ends = [*(s["t0"] for s in sp[1:]), float(t[-1])]
    for goal, end in zip((s["p"] for s in sp), ends, strict=True):  # at rest at each commanded point
        window = (t > end - 0.3) & (t <= end)
        err_m = float(np.linalg.norm(p[window] - np.array(goal), axis=1).max())
        print(f"at rest before {end:.2f} s: within {err_m:.3f} m of {goal}")
        assert err_m < AT_REST_M, (goal, err_m)
    refused = m["services"]["attitude"]["rejected"]["gcs"]  # only the mode changes before the first state
    assert m["rejected_inputs"] == 0 and set(refused) <= {"command"} and m["rejected_gcs"] == sum(refused.values())
    flight_verdict(rc, m, [])


def test_only_the_attitude_stage_puts_set_points_and_the_position_stage_hears_them(tmp_path: Path) -> None:
    """The Zenoh ACL (bridge/session.py rights): ``setpoint`` is the vehicle's (the attitude stage)
    alone among the clients; the position stage subscribes to it; the observer's put never arrives
    (a session's own put reaches its own subscribers without the router: not a case of the ACL)."""
    with acl_router(tmp_path / "s") as (_router, client, k):
        heard: list[bytes] = []
        attitude, position, observer = client("attitude"), client("position"), client("observer")
        sub = position.declare_subscriber(k.setpoint, lambda x: heard.append(x.payload.to_bytes()))
        time.sleep(0.5)
        for who, session in (("observer", observer), ("attitude", attitude)):
            session.put(k.setpoint, who.encode())
        deadline = time.monotonic() + 3.0
        while not heard and time.monotonic() < deadline:
            time.sleep(0.05)
        time.sleep(0.3)
        assert heard == [b"attitude"], heard
        sub.undeclare()
