"""The MAVLink vehicle a ground station sees (docs/gcs.md): system 1 component 1, its heartbeat,
telemetry, parameters and arming.

The first tests check the pieces in process (the parameter table, :class:`Vehicle`'s answers,
the plant idling its motors while disarmed, the verdict); the slow ones fly ``quadcascade run
--gcs`` against MAVProxy (PyPI ``MAVProxy``, a dev dependency) and a pymavlink listener.
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
import os
import socket
import subprocess
import sys
import threading
import time
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from helpers import ROOT, acl_router, flight_verdict

from attitude_ctrl import vehicle
from bridge import mavlink_codec as mc
from bridge import mavlink_mapping as mav
from bridge import relay
from bridge.mavlink_codec import MavCodec
from bridge.mavlink_mapping import mavlink
from bridge.messages import ActuatorMsg
from foundation import errors, verdict
from foundation.config import Config
from model import quadrotor
from plant.handler import PlantHandler
from plant.simulator import BuiltinPlant
from quadcascade import recorder
from quadcascade.launch import free_ports

GCS = mav.Component("gcs", 255, mavlink.MAV_COMP_ID_MISSIONPLANNER, mavlink.MAV_TYPE_GCS,
                    mavlink.MAV_AUTOPILOT_INVALID)
ARM = mavlink.MAV_CMD_COMPONENT_ARM_DISARM


def arm_cmd(arm: bool, force: bool = False) -> Any:
    return mavlink.MAVLink_command_long_message(1, 1, ARM, 0, 1.0 if arm else 0.0,
                                                float(vehicle.FORCE_DISARM) if force else 0.0, 0, 0, 0, 0, 0)


_CLOCK = itertools.count(0.0, 10.0)  # each ask well after the last: no parameter list waits for PARAM_LIST_S


def ask(v: vehicle.Vehicle, *msgs: Any, signed: bool = True) -> list[Any]:
    """What ``v`` answers to ``msgs`` from the ground station (through the gcs/up envelope), a
    parameter list's paced values included."""
    rx = MavCodec(GCS)
    out = []
    for m in msgs:
        frame = MavCodec(GCS).pack(m)
        now = next(_CLOCK)
        downs = v.receive(bytes([mav.UP_SIGNED if signed else 0]) + frame, tick=500, now=now)
        while (chunk := v.paced(now)) is not None:
            downs.append(chunk)
        for down in downs:
            got = rx.parse(down)
            assert all((r.get_srcSystem(), r.get_srcComponent()) == (1, 1) for r in got)
            out += got
    return out


# -- parameters --------------------------------------------------------------------------------


def test_parameter_ids_are_short_unique_and_cover_every_controller_setting(cfg: Config) -> None:
    table = vehicle.param_table(cfg)
    ids = [p.id for p in table]
    assert len(set(ids)) == len(ids) and all(0 < len(i) <= mav.PARAM_ID_LEN and i.isascii() for i in ids)
    want = {(s, f.name) for s in vehicle.PARAM_SECTIONS for f in dataclasses.fields(getattr(cfg, s))}
    assert {(p.section, p.field) for p in table} == want
    for p in table:  # each value is the config's, as float32 (a text setting: its index among the choices)
        value = getattr(getattr(cfg, p.section), p.field)
        value = value[p.index] if p.index is not None else value
        expect = float(p.choices.index(value)) if isinstance(value, str) else float(np.float32(value))
        assert p.value == expect, p
    by_id = {p.id: p for p in table}
    assert by_id["AF_MASS"].value == 1.5 and by_id["POS_Q_Z"].value == 100.0 and by_id["ATT_R_TX"].source == \
        "[attitude] R[1]" and by_id["SIM_CMD_TMO"].field == "command_timeout"
    assert by_id["POS_SOLVER"].choices[int(by_id["POS_SOLVER"].value)] == cfg.position.solver
    doc = (ROOT / "docs" / "gcs.md").read_text()
    missing = [i for i in ids if f"`{i}`" not in doc]
    assert not missing, f"docs/gcs.md does not list {missing}"


def test_the_parameter_protocol_lists_reads_and_keeps_parameters_read_only(cfg: Config) -> None:
    v = vehicle.Vehicle(cfg)
    n = len(v.params)
    got = ask(v, mavlink.MAVLink_param_request_list_message(1, 1), signed=False)
    assert [m.get_type() for m in got] == ["PARAM_VALUE"] * n
    assert sorted(m.param_index for m in got) == list(range(n)) and {m.param_count for m in got} == {n}
    assert {m.param_type for m in got} == {mavlink.MAV_PARAM_TYPE_REAL32}
    [one] = ask(v, mavlink.MAVLink_param_request_read_message(1, 1, b"ATT_H", -1), signed=False)
    assert (mav.param_id_text(one.param_id), one.param_value, one.param_count) == ("ATT_H", np.float32(0.002), n)
    [by_index] = ask(v, mavlink.MAVLink_param_request_read_message(1, 1, b"", one.param_index), signed=False)
    assert mav.param_id_text(by_index.param_id) == "ATT_H"
    assert ask(v, mavlink.MAVLink_param_request_read_message(1, 1, b"NO_SUCH", -1)) == []
    assert ask(v, mavlink.MAVLink_param_request_read_message(1, 1, b"", n)) == []
    assert ask(v, mavlink.MAVLink_param_request_list_message(1, 191)) == []  # another component's
    assert ask(v, mavlink.MAVLink_param_request_list_message(2, 0)) == []  # another vehicle's
    # PARAM_SET: signed, answered with the value that stays; unsigned, refused and counted
    setp = mavlink.MAVLink_param_set_message(1, 1, b"AF_MASS", 3.0, mavlink.MAV_PARAM_TYPE_REAL32)
    value, text = ask(v, setp)
    assert (mav.param_id_text(value.param_id), value.param_value) == ("AF_MASS", 1.5) and "read-only" in text.text
    assert ask(v, setp, signed=False) == [] and v.counter.counts() == {"mavlink_unsigned_command": 1}
    assert v.params[0].value == 1.5


def test_arming_is_honoured_only_signed_and_a_disarm_in_flight_must_be_forced(cfg: Config) -> None:
    v = vehicle.Vehicle(cfg)
    hb = v.heartbeat()
    assert (hb.type, hb.autopilot, hb.custom_mode) == (mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4,
                                                       vehicle.CUSTOM_MODE_AUTO)
    assert hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED and hb.system_status == mavlink.MAV_STATE_ACTIVE
    assert v.heartbeat(degraded=True).system_status == mavlink.MAV_STATE_CRITICAL
    cmd = ActuatorMsg(7, 1, 2, np.full(4, 600.0))
    assert v.output(cmd) is cmd
    ack, why = ask(v, arm_cmd(False, force=True), signed=False)  # the bridge refuses it first; a second line
    assert (ack.command, ack.result) == (ARM, mavlink.MAV_RESULT_DENIED) and "unsigned" in why.text and v.armed
    ack, text = ask(v, arm_cmd(False))
    assert ack.result == mavlink.MAV_RESULT_DENIED and "force" in text.text and v.armed
    [ack] = ask(v, arm_cmd(False, force=True))
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED and not v.armed and (ack.target_system, ack.target_component) \
        == (GCS.system_id, GCS.component_id)
    hb = v.heartbeat()
    assert not hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED and hb.system_status == mavlink.MAV_STATE_STANDBY
    off = v.output(cmd)
    assert off.tick == 7 and not off.omega.any()
    hil = mav.actuator_messages(off, cfg.airframe.omega_max, cfg.sim.dt_us, armed=v.armed)
    assert mav.armed_by_tick(hil, cfg.sim.dt_us) == {7: False}
    [ack] = ask(v, arm_cmd(True))
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED and v.armed and v.output(cmd) is cmd
    [ack] = ask(v, mavlink.MAVLink_command_long_message(1, 1, mavlink.MAV_CMD_DO_SET_SERVO, 0, 1, 1500, 0, 0, 0, 0, 0))
    assert ack.result == mavlink.MAV_RESULT_UNSUPPORTED
    assert len(v.events) == 2 and "tick 500" in v.events[0] and "disarmed" in v.events[0]
    sys_status = MavCodec(GCS).parse(v.beat(1.0)[1])
    assert [m.get_type() for m in sys_status] == ["HEARTBEAT", "SYS_STATUS", "EXTENDED_SYS_STATE", "HOME_POSITION"]


def test_malformed_ground_station_input_is_counted_never_raised(cfg: Config) -> None:
    v = vehicle.Vehicle(cfg)
    frame = MavCodec(GCS).pack(mavlink.MAVLink_param_request_list_message(1, 1))
    for bad in (b"", b"\x00", b"\x07" + frame, b"\x01" + os.urandom(40), b"\x00" + frame[:-3]):
        assert v.receive(bad) == []
    assert v.counter.total >= 4 and "gcs_envelope" in v.counter.counts()


# -- the plant and the verdict ------------------------------------------------------------------


@pytest.mark.parametrize("mode", ["lockstep", "realtime"])
def test_the_plant_idles_the_motors_while_the_flight_controller_is_disarmed(cfg: Config, mode: str) -> None:
    h = PlantHandler(cfg, BuiltinPlant(cfg.airframe, cfg.sim), mode, n_ticks=40, seed=0)  # type: ignore[arg-type]
    hover = quadrotor.motor_speeds(cfg.airframe, quadrotor.hover_control(cfg.airframe))
    a = cfg.ticks_a
    for k in range(0, 40, a):
        armed = not 10 <= k < 20
        h.on_actuator(ActuatorMsg(k, 0, 0, hover), armed=armed)
        if mode == "realtime":
            for _ in range(a):
                h.advance(0)
    _, omega = h.trajectory()
    idle = np.asarray(~omega.any(axis=1))
    assert idle[10:20].all() and not idle[:10].any() and not idle[20:].any()
    assert h.rec.disarmed_ticks == 10 and h.rec.disarms == [10] and h.rec.arms == [20]
    assert any("disarmed" in e for e in h.rec.events) and any("armed again" in e for e in h.rec.events)


def test_a_run_with_motors_idled_by_a_disarm_is_not_ok(cfg: Config) -> None:
    plant = {"disarmed": {"ticks": 1500, "s": 1.5, "disarmed_at": [2.0], "armed_at": [3.5]}}
    [detail] = recorder._disarmed(plant)
    assert "disarmed at t = 2.000 s" in detail and "1.500 s" in detail and "armed again at t = 3.500" in detail
    v = verdict.judge(cfg.verdict, disarmed=(detail,))
    assert v.kind == "disarmed" and v.exit_code == errors.EXIT_DISARMED
    assert recorder._disarmed({"disarmed": {"ticks": 0, "s": 0.0, "disarmed_at": [], "armed_at": []}}) == ()
    assert recorder._disarmed({}) == ()


def test_ground_station_refusals_are_counted_apart_from_the_flights() -> None:
    """The recorder's sums: ``rejected.gcs`` (refused at the ground-station link) is not an input the
    flight refused (issue 22: a passive MAVProxy turned a clean run into rejected_input)."""
    bridge = {"rejected": {"mavlink": {"mavlink_unsigned": 2}, "gcs": {"mavlink_unsigned_command": 5,
                                                                      "mavlink_replay": 1}, "gcs_down": {"x": 1}}}
    att = {"rejected": {"mavlink": {}, "reference": {"future": 4}, "gcs": {"gcs_envelope": 1}}}
    assert recorder._rejections(bridge) == 3 and recorder._rejections(bridge, recorder.GCS_LINK) == 6
    assert recorder._rejections(att) == 4 and recorder._rejections(att, recorder.GCS_LINK) == 1
    assert recorder._rejections({}) == 0 and recorder._rejections({"rejected": {"mavlink": 3}}, recorder.GCS_LINK) == 0


# -- quadcascade run --gcs against real ground-station software (slow) ----------------------------

PASSPHRASE = "quadcascade-gcs-test"  #: MAVProxy's `signing key` makes its key as sha256(passphrase) (one word)
N_PARAMS = len(vehicle.param_table(Config()))


def start_run(out: Path, port: int, duration: float, key: Path | None = None) -> subprocess.Popen[str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("QC_")}
    if key is not None:
        env["QC_GCS_KEY_FILE"] = str(key)
    return subprocess.Popen([sys.executable, "-m", "quadcascade", "run", "--mode", "realtime", "--duration",
                             str(duration), "--gcs", f"udpout:127.0.0.1:{port}", "--out", str(out), "--json"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, env=env)


def finish(run: subprocess.Popen[str], out: Path) -> tuple[int, dict[str, Any]]:
    _, err = run.communicate(timeout=240)
    assert "Traceback" not in err, err[-3000:]
    return run.returncode, json.loads((out / "metrics.json").read_text())


class MAVProxy:
    """MAVProxy on ``udpin:127.0.0.1:port``, fed commands on stdin, its output collected (``modules``
    empty: MAVProxy's default modules)."""

    def __init__(self, port: int, cwd: Path, modules: str, cmd: str = "") -> None:
        exe = Path(sys.executable).with_name("mavproxy.py")
        assert exe.exists(), "MAVProxy is a dev dependency: pip install -e .[dev]"
        self.lines: list[str] = []
        self.p = subprocess.Popen([str(exe), f"--master=udpin:127.0.0.1:{port}",
                                   *([f"--default-modules={modules}"] if modules else []),
                                   *([f"--cmd={cmd}"] if cmd else [])], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                  stderr=subprocess.STDOUT, text=True, cwd=cwd)
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        assert self.p.stdout is not None
        for line in self.p.stdout:
            self.lines.append(line.rstrip())

    @property
    def text(self) -> str:
        return "\n".join(self.lines)

    def wait_for(self, needle: str, timeout: float = 60.0) -> None:
        deadline = time.monotonic() + timeout
        while needle not in self.text:
            assert time.monotonic() < deadline, f"MAVProxy never printed {needle!r}:\n{self.text}"
            time.sleep(0.1)

    def say(self, command: str) -> None:
        assert self.p.stdin is not None
        self.p.stdin.write(command + "\n")
        self.p.stdin.flush()

    def close(self) -> None:
        self.p.terminate()
        try:
            self.p.wait(10)
        except subprocess.TimeoutExpired:
            self.p.kill()
            self.p.wait()


@pytest.mark.slow
def test_mavproxy_sees_system_1_online_armed_in_mission_downloads_every_parameter_and_cannot_disarm_unsigned(
        tmp_path: Path) -> None:
    port = free_ports(socket.SOCK_DGRAM, 1)[0]
    mp = MAVProxy(port, tmp_path, "param,arm", "param fetch")
    run = start_run(tmp_path / "run", port, 12.0)
    try:
        mp.wait_for(f"Received {N_PARAMS} parameters")
        mp.say("disarm force")
        time.sleep(3.0)
    finally:
        mp.close()
        rc, m = finish(run, tmp_path / "run")
    lines = mp.lines
    for needle in ("Detected vehicle 1:1 on link 0", "online system 1", "ARMED", "Mode MISSION"):
        assert any(needle in ln for ln in lines), (needle, mp.text)
    assert not any("DISARMED" in ln for ln in lines), mp.text
    bridge = json.loads((tmp_path / "run" / "bridge.json").read_text())
    assert bridge["rejected"]["gcs"] == {"mavlink_unsigned_command": 1}, bridge["rejected"]
    assert m["plant_stats"]["disarmed"]["ticks"] == 0 and m["complete"]
    # refused at the ground-station link, before the flight: counted apart, the run is ok (issue 22)
    assert m["rejected_gcs"] == 1 and m["rejected_inputs"] == 0
    flight_verdict(rc, m, [])


@pytest.mark.slow
def test_mavproxy_signing_with_the_ground_station_key_disarms_and_arms_the_vehicle(tmp_path: Path) -> None:
    key = tmp_path / "gcs.key"
    key.write_text(hashlib.sha256(PASSPHRASE.encode()).hexdigest() + "\n")
    port = free_ports(socket.SOCK_DGRAM, 1)[0]
    # it signs what it sends; the bridge signs its telemetry with the same key
    mp = MAVProxy(port, tmp_path, "param,arm,signing", f"signing key {PASSPHRASE}")
    out = tmp_path / "run"
    run = start_run(out, port, 20.0, key)
    try:
        mp.wait_for("ARMED")
        mp.say("param fetch")
        mp.wait_for(f"Received {N_PARAMS} parameters")
        mp.say("disarm force")
        mp.wait_for("DISARMED", 20)
        time.sleep(1.5)
        mp.say("arm throttle")
        deadline = time.monotonic() + 20
        while sum("ARMED" in ln and "DISARMED" not in ln for ln in mp.lines) < 2:
            assert time.monotonic() < deadline, mp.text
            time.sleep(0.1)
    finally:
        mp.close()
        rc, m = finish(run, out)
    for needle in ("online system 1", "Mode MISSION", "Setup signing key"):
        assert any(needle in ln for ln in mp.lines), (needle, mp.text)
    d = m["plant_stats"]["disarmed"]
    assert len(d["disarmed_at"]) == 1 and len(d["armed_at"]) == 1 and 1.0 < d["s"] < 20.0, d
    with np.load(out / "plant.npz") as z:
        t, omega = z["t"], z["omega"]
    off, on = d["disarmed_at"][0], d["armed_at"][0]
    steps = t[1:] if len(t) == len(omega) + 1 else t
    idle = (steps > off + 0.002) & (steps <= on)
    assert idle.sum() > 500 and not omega[idle].any()  # the motors at zero while disarmed
    again = omega[steps > on + 0.01]  # turning again once armed (the controller catching the fall may idle some)
    assert len(again) > 100 and again.any(axis=1).mean() > 0.95 and again.mean() > 300
    flight_verdict(rc, m, ["disarmed"], errors.EXIT_DISARMED, first=True)
    assert not m["services"]["bridge"]["rejected"]["gcs"].get("mavlink_bad_signature")


def test_pymavlink_is_an_installed_dependency() -> None:
    from pymavlink import mavutil  # noqa: F401  (the listener below)


@pytest.mark.slow
def test_a_listener_sees_the_vehicle_heartbeat_at_1_hz_the_telemetry_the_parameters_and_a_signed_disarm(
        tmp_path: Path) -> None:
    from pymavlink import mavutil

    key_bytes = os.urandom(32)
    key = tmp_path / "gcs.key"
    key.write_text(key_bytes.hex())
    port = free_ports(socket.SOCK_DGRAM, 1)[0]
    conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255, source_component=190)
    conn.setup_signing(key_bytes, sign_outgoing=True, link_id=9)
    out = tmp_path / "run"
    run = start_run(out, port, 12.0, key)
    seen: dict[tuple[str, int], list[float]] = defaultdict(list)
    beats: list[Any] = []
    params: dict[int, Any] = {}
    acks: list[Any] = []
    texts: list[str] = []
    phase, phase_at, t_disarm = "wait", time.monotonic(), None

    def send(msg: Any, signed: bool = True) -> None:
        conn.mav.signing.sign_outgoing = signed
        conn.mav.send(msg)
        conn.mav.signing.sign_outgoing = True

    try:
        deadline = time.monotonic() + 120
        while run.poll() is None and time.monotonic() < deadline:
            m = conn.recv_match(blocking=True, timeout=0.2)
            now = time.monotonic()
            if m is not None and m.get_type() != "BAD_DATA":
                assert m.get_signed(), m  # the link is signed with the ground station's key
                seen[(m.get_type(), m.get_srcComponent())].append(now)
                if m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1:
                    beats.append((now, m))
                elif m.get_type() == "PARAM_VALUE":
                    assert m.param_index not in params, "a parameter came twice"
                    params[m.param_index] = m
                elif m.get_type() == "COMMAND_ACK":
                    acks.append(m)
                elif m.get_type() == "STATUSTEXT":
                    texts.append(m.text)
            if phase == "wait" and len(beats) >= 3 and seen[("LOCAL_POSITION_NED", 1)]:
                send(mavlink.MAVLink_param_request_list_message(1, 1))
                phase, phase_at = "params", now
            elif phase == "params" and (len(params) == N_PARAMS or now - phase_at > 10):
                assert len(params) == N_PARAMS
                send(arm_cmd(False, force=True), signed=False)  # unsigned: refused at the bridge, no answer
                send(arm_cmd(False))  # signed but not forced: denied in flight
                phase, phase_at = "unsigned", now
            elif phase == "unsigned" and now - phase_at > 2.0:
                assert [a.result for a in acks] == [mavlink.MAV_RESULT_DENIED], acks
                assert beats[-1][1].base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
                send(arm_cmd(False, force=True))
                phase, phase_at, t_disarm = "disarmed", now, now
    finally:
        conn.close()
        rc, m = finish(run, out)
    assert phase == "disarmed", (phase, sorted(seen))
    # the vehicle's heartbeat: component 1, a quadrotor with a generic autopilot, once a second
    armed_beats = [(t, b) for t, b in beats if t_disarm is None or t < t_disarm]
    assert all((b.type, b.autopilot) == (mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4) for _, b in beats)
    period = (armed_beats[-1][0] - armed_beats[0][0]) / (len(armed_beats) - 1)
    assert 1 / 1.3 <= period <= 1 / 0.7, period
    assert all(b.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED for _, b in armed_beats)
    last = beats[-1][1]
    assert not last.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED and last.system_status == mavlink.MAV_STATE_STANDBY
    bridge_beats = seen[("HEARTBEAT", mav.BRIDGE.component_id)]
    assert 0.7 <= (len(bridge_beats) - 1) / (bridge_beats[-1] - bridge_beats[0]) <= 1.3  # never at telemetry rate
    assert not seen[("HEARTBEAT", mav.PLANT.component_id)]  # the simulator is no part of the vehicle
    for typ in mav.TELEMETRY:  # each at about 20 Hz while the plant flies (a loaded machine: a wide range)
        ts = seen[(typ, 1)]
        rate = (len(ts) - 1) / (ts[-1] - ts[0])
        assert 10 <= rate <= 25, (typ, rate)
    assert len(seen[("SYS_STATUS", 1)]) >= 3
    # every parameter once, with the right count
    assert sorted(params) == list(range(N_PARAMS)) and {p.param_count for p in params.values()} == {N_PARAMS}
    table = vehicle.param_table(Config())
    assert [mav.param_id_text(params[i].param_id) for i in range(N_PARAMS)] == [p.id for p in table]
    # the signed forced disarm: accepted, and the plant's motors at zero from then on
    assert [a.result for a in acks] == [mavlink.MAV_RESULT_DENIED, mavlink.MAV_RESULT_ACCEPTED], acks
    assert any("force" in t for t in texts), texts
    d = m["plant_stats"]["disarmed"]
    assert len(d["disarmed_at"]) == 1 and not d["armed_at"] and d["s"] > 0.5, d
    with np.load(out / "plant.npz") as z:
        t, omega = z["t"], z["omega"]
    steps = t[1:] if len(t) == len(omega) + 1 else t
    after = steps > d["disarmed_at"][0] + 0.002
    assert after.sum() > 500 and not omega[after].any() and omega[~after][:100].all()
    assert m["services"]["bridge"]["rejected"]["gcs"] == {"mavlink_unsigned": 1}
    flight_verdict(rc, m, ["disarmed"], errors.EXIT_DISARMED, first=True)
    events = (out / "events.log").read_text()
    assert "disarmed by the ground station" in events


def test_only_the_bridge_speaks_for_the_ground_station_and_only_the_attitude_stage_for_the_vehicle(
        tmp_path: Path) -> None:
    with acl_router(tmp_path / "s") as (router, client, k):
        up: list[bytes] = []
        down: list[bytes] = []
        attitude, position, observer = client("attitude"), client("position"), client("observer")
        subs = [attitude.declare_subscriber(k.gcs_up, lambda x: up.append(x.payload.to_bytes())),
                router.declare_subscriber(k.gcs_down, lambda x: down.append(x.payload.to_bytes()))]
        time.sleep(0.5)
        for who, session in (("position", position), ("observer", observer), ("bridge", router)):
            session.put(k.gcs_up, who.encode())
        for who, session in (("position", position), ("observer", observer), ("attitude", attitude)):
            session.put(k.gcs_down, who.encode())
        deadline = time.monotonic() + 3.0
        while (not up or not down) and time.monotonic() < deadline:
            time.sleep(0.05)
        time.sleep(0.3)
        assert up == [b"bridge"] and down == [b"attitude"], (up, down)
        for sub in subs:
            sub.undeclare()


@pytest.mark.slow
def test_a_signed_disarm_captured_before_the_run_is_refused_as_a_replay_and_counted(tmp_path: Path) -> None:
    """No replay across runs (issue 22): a forced disarm signed with the ground-station key before
    this run started -- what a capture of an earlier run with the same key holds -- is sent into the
    run from the ground station's own port: the bridge refuses it (``mavlink_replay``), the vehicle
    never disarms. (A signed command from before the bridge's start was accepted within 60 s.)"""
    key_bytes = os.urandom(32)
    key = tmp_path / "gcs.key"
    key.write_text(key_bytes.hex())
    captured = MavCodec(GCS, signing=mc.Signing(key_bytes, 9)).pack(arm_cmd(False, force=True))
    time.sleep(0.01)
    port = free_ports(socket.SOCK_DGRAM, 1)[0]
    gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gcs.bind(("127.0.0.1", port))
    gcs.settimeout(0.2)
    out = tmp_path / "run"
    run = start_run(out, port, 6.0, key)
    sent = 0
    try:
        deadline = time.monotonic() + 120
        while run.poll() is None and time.monotonic() < deadline and sent < 3:
            try:
                _, bridge = gcs.recvfrom(65536)  # the bridge's telemetry: where it listens
            except TimeoutError:
                continue
            gcs.sendto(captured, bridge)
            sent += 1
            time.sleep(0.5)
    finally:
        gcs.close()
        rc, m = finish(run, out)
    assert sent == 3
    assert m["services"]["bridge"]["rejected"]["gcs"] == {"mavlink_replay": 3}, m["services"]["bridge"]["rejected"]
    assert m["plant_stats"]["disarmed"]["ticks"] == 0 and m["complete"]
    assert m["rejected_gcs"] == 3 and m["rejected_inputs"] == 0  # refused before the flight: counted apart
    flight_verdict(rc, m, [])


# -- the edges hold (issue 22): a flood, honest ground stations, an unsigned arm ------------------

FLOOD_HZ, FLOOD_S = 2000, 5.0
MAX_GAP_MS = 20.0  #: the longest the plant may go without a new command during the flood (h_a = 2 ms)
#: the attacker: PARAM_REQUEST_LIST frames to HOST PORT at HZ for SECONDS, on schedule; prints how many, how long.
#: Another host in the wild; here it shares the test machine's cores, so it runs niced (its own sending is no
#: part of what the run must bear: the bridge's and the vehicle's work on the flood is)
FLOODER = """
import socket, sys, time
host, port, frame, hz, seconds = sys.argv[1], int(sys.argv[2]), bytes.fromhex(sys.argv[3]), float(sys.argv[4]), \\
    float(sys.argv[5])
sock, n, sent, t0 = socket.socket(socket.AF_INET, socket.SOCK_DGRAM), int(hz * seconds), 0, time.monotonic()
while sent < n:
    due = min(n, int((time.monotonic() - t0) * hz) + 1)
    while sent < due:
        sock.sendto(frame, (host, port))
        sent += 1
    time.sleep(0.005)
print(sent, time.monotonic() - t0)
"""


class Listener:
    """A ground station's UDP socket on ``port`` (where ``--gcs udpout:`` sends): what it received."""

    def __init__(self, port: int) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
        self.sock.bind(("127.0.0.1", port))
        self.sock.setblocking(False)
        self.rx = MavCodec(GCS)
        self.bridge: Any = None  #: the bridge's address (where its telemetry comes from)
        self.bytes = 0
        self.msgs: list[Any] = []

    def drain(self) -> None:
        while True:
            try:
                data, addr = self.sock.recvfrom(65536)
            except BlockingIOError:
                return
            self.bridge = addr
            self.bytes += len(data)
            self.msgs += self.rx.parse(data)

    def wait(self, run: subprocess.Popen[str], what: Any, timeout: float = 120.0) -> None:
        deadline = time.monotonic() + timeout
        while not what():
            assert run.poll() is None and time.monotonic() < deadline, "the run ended first"
            time.sleep(0.02)
            self.drain()

    def of(self, typ: str) -> list[Any]:
        return [m for m in self.msgs if m.get_type() == typ]

    def close(self) -> None:
        self.sock.close()


def command_gaps(out: Path, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """From the plant's record of the commands it received (``plant.in.hops.npz``: each command's
    tick and how long after its state's stamp it arrived): when each arrived (s on the run's
    clock, the tick's time plus that delay) and the gap since the one before (ms)."""
    with np.load(out / "plant.in.hops.npz") as z:
        t = np.sort(z["tick"] * dt + z["arrive"] / 1e6)
    return t[1:], np.diff(t) * 1e3


def longest(t: np.ndarray, gaps: np.ndarray, *spans: tuple[float, float]) -> float:
    sel = np.zeros(len(t), dtype=bool)
    for lo, hi in spans:
        sel |= (t >= lo) & (t < hi)
    assert sel.sum() > 100, spans  # enough commands in the window to say anything
    return float(gaps[sel].max())


@pytest.mark.slow
def test_a_parameter_list_flood_on_the_ground_station_port_degrades_the_ground_station_only(
        tmp_path: Path, cfg: Config) -> None:
    """Issue 22: unsigned PARAM_REQUEST_LIST at 2000/s for 5 s on the ``--gcs`` port during a realtime
    run cut the motors (a 724 ms gap in commands, 110x amplification). Now: the verdict ok, no gap
    between the commands the plant received above 20 ms during the flood, the bytes out below the
    bytes in, and the ground station still gets every parameter.

    The baseline is the same run's quiet part (from 0.5 s to the flood, and from 0.5 s after it to
    the end), measured the same way and printed: if the machine alone makes gaps above 20 ms there,
    its longest gap is the floor and the flood may add at most 20 ms to it (reported, not a wider margin)."""
    port = free_ports(socket.SOCK_DGRAM, 1)[0]
    gcs = Listener(port)
    out = tmp_path / "run"
    run = start_run(out, port, 12.0)
    request = MavCodec(GCS).pack(mavlink.MAVLink_param_request_list_message(1, 1))

    def sim_s() -> float:  # the newest state's time, from the vehicle's telemetry
        return float(gcs.of("LOCAL_POSITION_NED")[-1].time_boot_ms) / 1e3
    try:
        gcs.wait(run, lambda: gcs.of("LOCAL_POSITION_NED") and sim_s() >= 1.0)  # the plant flies, past its start
        before, t_on = gcs.bytes, sim_s()
        host, bridge_port = gcs.bridge[:2]
        flooder = subprocess.Popen([sys.executable, "-c", FLOODER, host, str(bridge_port), request.hex(),
                                    str(FLOOD_HZ), str(FLOOD_S)], stdout=subprocess.PIPE, text=True,
                                   preexec_fn=lambda: os.nice(10))
        while flooder.poll() is None:
            gcs.drain()
            time.sleep(0.02)
        count, took = flooder.communicate()[0].split()
        sent, flood_s = int(count), float(took)
        gcs.drain()
        t_off = sim_s()
        time.sleep(0.5)
        gcs.drain()
        received = gcs.bytes - before
    finally:
        gcs.close()
        rc, m = finish(run, out)
    bridge = m["services"]["bridge"]
    bytes_in = sent * len(request)
    values = gcs.of("PARAM_VALUE")
    t, gaps = command_gaps(out, cfg.sim.dt)
    flood_gap = longest(t, gaps, (t_on, t_off + 0.5))
    quiet_gap = longest(t, gaps, (0.5, t_on), (t_off + 1.0, float(t[-1]) + 1))
    print(f"\nflood: {sent} PARAM_REQUEST_LIST in {flood_s:.2f} s ({sent / flood_s:.0f}/s, {bytes_in} B in), "
          f"t = {t_on:.2f}..{t_off:.2f} s of the run; received {received} B during it and 0.5 s after "
          f"({len(values)} PARAM_VALUE, telemetry included): bytes out / bytes in = {received / bytes_in:.3f}; "
          f"the bridge's count {bridge['gcs_bytes']}; relayed up {bridge['gcs_relayed']['up']}, rate-limited "
          f"{bridge['rejected']['gcs'].get('gcs_rate_limited')}; longest gap between commands: {flood_gap:.1f} ms "
          f"during the flood, {quiet_gap:.1f} ms in the quiet part (the plant's max_command_gap_ms "
          f"{m['plant_stats']['max_command_gap_ms']:.1f}); {m['plant_stats']['commands']} commands, "
          f"deadline misses {m['plant_stats']['deadline_misses']}; the attitude stage's ground-station work "
          f"{m['services']['attitude']['vehicle']['gcs_queue']}")
    assert sent >= FLOOD_HZ * FLOOD_S
    if quiet_gap <= MAX_GAP_MS:
        assert flood_gap <= MAX_GAP_MS, (flood_gap, quiet_gap)
    else:  # this machine stalls the run by itself (a loaded host): its own stall is the floor
        assert flood_gap <= quiet_gap + MAX_GAP_MS, (flood_gap, quiet_gap)
    flight_verdict(rc, m, [])
    assert m["failsafe"] is None and m["plant_stats"]["failsafe"] is None, m["failsafe"]
    assert m["rejected_inputs"] == 0 and m["plant_stats"]["disarmed"]["ticks"] == 0
    # the limits held: most of the flood dropped at the bridge before parsing, the rest bounded
    assert bridge["rejected"]["gcs"]["gcs_rate_limited"] > sent * 0.9
    assert bridge["gcs_relayed"]["up"] <= relay.GCS_TOTAL_RATE * 20 + relay.GCS_TOTAL_BURST
    # one list a second at most, whatever the requests; and the ground station had every parameter
    assert len(values) <= N_PARAMS * (FLOOD_S + 3) / vehicle.PARAM_LIST_S
    assert {v.param_index for v in values} == set(range(N_PARAMS))
    assert received < bytes_in


@pytest.mark.slow
def test_an_unsigned_arm_from_the_ground_station_is_denied_with_a_statustext(tmp_path: Path) -> None:
    port = free_ports(socket.SOCK_DGRAM, 1)[0]
    gcs = Listener(port)
    out = tmp_path / "run"
    run = start_run(out, port, 6.0)
    try:
        gcs.wait(run, lambda: gcs.bridge is not None)
        gcs.sock.sendto(MavCodec(GCS).pack(arm_cmd(False, force=True)), gcs.bridge)  # MAVProxy's `disarm force`
        gcs.wait(run, lambda: gcs.of("COMMAND_ACK") and gcs.of("STATUSTEXT"), 10.0)
    finally:
        gcs.close()
        rc, m = finish(run, out)
    [ack], [text] = gcs.of("COMMAND_ACK"), gcs.of("STATUSTEXT")
    assert (ack.get_srcSystem(), ack.get_srcComponent(), ack.target_system, ack.target_component) == \
        (1, 1, GCS.system_id, GCS.component_id)
    assert (ack.command, ack.result) == (ARM, mavlink.MAV_RESULT_DENIED)
    assert (text.get_srcSystem(), text.get_srcComponent()) == (1, 1) and "unsigned" in text.text, text
    assert m["services"]["bridge"]["rejected"]["gcs"] == {"mavlink_unsigned_command": 1}
    assert m["plant_stats"]["disarmed"]["ticks"] == 0 and m["rejected_gcs"] == 1 and m["rejected_inputs"] == 0
    flight_verdict(rc, m, [])


@pytest.mark.slow
def test_a_passive_mavproxy_on_a_clean_run_leaves_the_verdict_ok(tmp_path: Path) -> None:
    """MAVProxy with its default modules: its MAVFTP parameter download gets the NAK "not supported"
    and it falls back to the parameter protocol at once; nothing it sends is an input the flight refused."""
    port = free_ports(socket.SOCK_DGRAM, 1)[0]
    mp = MAVProxy(port, tmp_path, "")
    out = tmp_path / "run"
    run = start_run(out, port, 12.0)
    try:
        mp.wait_for(f"Received {N_PARAMS} parameters")
        time.sleep(2.0)
    finally:
        mp.close()
        rc, m = finish(run, out)
    assert "(ftp)" not in mp.text and "online system 1" in mp.text, mp.text
    bridge = m["services"]["bridge"]
    assert bridge["gcs_heard"].get("FILE_TRANSFER_PROTOCOL", 0) >= 1 and bridge["gcs_answered"]["ftp_nak"] == \
        bridge["gcs_heard"]["FILE_TRANSFER_PROTOCOL"], bridge
    assert bridge["gcs_heard"]["FILE_TRANSFER_PROTOCOL"] < 32  # answered: no retries until a timeout
    assert m["rejected_inputs"] == 0 and m["complete"]
    flight_verdict(rc, m, [])


@pytest.mark.slow
def test_a_passive_mavsdk_reads_the_telemetry_of_a_clean_run_and_leaves_the_verdict_ok(tmp_path: Path) -> None:
    """MAVSDK (PyPI ``mavsdk``, a dev dependency: its library in process) connects as a ground station
    and reads the position and the armed state for a few seconds; its queries (REQUEST_MESSAGE...)
    get UNSUPPORTED, as the vehicle answers them."""
    from mavsdk import ComponentType, Configuration, Mavsdk
    from mavsdk.plugins.telemetry import Telemetry

    port = free_ports(socket.SOCK_DGRAM, 1)[0]
    sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    out = tmp_path / "run"
    positions: list[Any] = []
    try:
        assert int(sdk.add_any_connection(f"udpin://127.0.0.1:{port}")) == 0  # ConnectionResult.SUCCESS
        run = start_run(out, port, 12.0)
        try:
            system = sdk.first_autopilot(60.0)
            assert system is not None, "MAVSDK found no autopilot"
            telemetry = Telemetry(system)
            telemetry.subscribe_position_velocity_ned(lambda p, *_: positions.append(p))
            time.sleep(4.0)
            armed = telemetry.armed()
            telemetry.destroy()
        finally:
            rc, m = finish(run, out)
    finally:
        sdk.destroy()
    assert armed and len(positions) >= 40, len(positions)  # 20 Hz for 4 s, on a loaded machine
    assert abs(positions[-1].position.east_m - 1.0) < 0.2, positions[-1]  # hover's set point (0, 1, 0)
    bridge = m["services"]["bridge"]
    assert m["rejected_inputs"] == 0 and m["complete"], bridge
    flight_verdict(rc, m, [])
