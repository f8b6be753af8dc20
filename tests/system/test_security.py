"""Authenticated wires (docs/security.md): MAVLink 2 signing, Zenoh authentication and ACL, on by default.

The first tests check the pieces in process (the codec, the key files, the secrets set, a
router with the generated ACL); the slow ones fly ``quadcascade run --inject forge:...`` and
compare with a clean run: lockstep bit-identical, realtime MSE within 5 %.
"""

from __future__ import annotations

import json
import os
import stat
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zenoh
from helpers import rejected_by

from bridge import mavlink_mapping as mav
from bridge.keys import keys
from bridge.mavlink_codec import VEHICLE_MOVING, MavCodec, Signing
from bridge.messages import ActuatorMsg
from bridge.security import KeyFileError, read_key
from bridge.session import SessionConfigError, build_config, check_security, load_config
from foundation import errors
from quadcascade import secrets

ATT = (mav.ATTITUDE_CTRL.system_id, mav.ATTITUDE_CTRL.component_id)


def command(tick: int = 5) -> list[Any]:
    return mav.actuator_messages(ActuatorMsg(tick, 0, 0, np.full(4, 500.0)), 1000.0, 1000)


def plant_rx(key: bytes) -> MavCodec:
    return MavCodec(mav.PLANT, signing=Signing(key, 1), senders=[ATT])


# -- the codec -------------------------------------------------------------------------------


def test_signed_frames_are_accepted_and_unsigned_wrongly_signed_replayed_or_foreign_ones_counted() -> None:
    key = os.urandom(32)
    tx = MavCodec(mav.ATTITUDE_CTRL, signing=Signing(key, 2))
    rx = plant_rx(key)
    genuine = tx.pack(*command())
    assert [m.get_type() for m in rx.parse(genuine)] == ["HIL_ACTUATOR_CONTROLS", "TUNNEL"]
    assert rx.parse(genuine) == []  # the same frames again
    assert rx.parse(MavCodec(mav.ATTITUDE_CTRL).pack(*command())) == []
    assert rx.parse(MavCodec(mav.ATTITUDE_CTRL, signing=Signing(os.urandom(32), 2)).pack(*command())) == []
    assert rx.parse(MavCodec(mav.ATTITUDE_CTRL.with_system(99), signing=Signing(key, 9)).pack(*command())) == []
    assert rx.counter.counts() == {"mavlink_replay": 2, "mavlink_unsigned": 2, "mavlink_bad_signature": 2,
                                   "mavlink_sender": 2}
    assert len(rx.parse(tx.pack(*command(6)))) == 2  # the genuine stream goes on


def test_a_wrongly_signed_frame_from_the_future_does_not_lock_the_genuine_stream_out() -> None:
    key = os.urandom(32)
    tx = MavCodec(mav.ATTITUDE_CTRL, signing=Signing(key, 2))
    rx = plant_rx(key)
    assert len(rx.parse(tx.pack(*command()))) == 2
    forger = MavCodec(mav.ATTITUDE_CTRL, signing=Signing(os.urandom(32), 2))  # same stream, wrong key
    forger._tx.signing.timestamp += 3600 * 100_000  # an hour ahead
    assert rx.parse(forger.pack(*command())) == []
    assert len(rx.parse(tx.pack(*command(6)))) == 2
    assert rx.counter.counts() == {"mavlink_bad_signature": 2}


def test_a_restarted_sender_with_the_same_key_is_accepted_but_an_old_frame_is_not() -> None:
    key = os.urandom(32)
    rx = plant_rx(key)
    first = MavCodec(mav.ATTITUDE_CTRL, signing=Signing(key, 2))
    old = first.pack(*command(1))
    for k in range(2, 200):  # a busy sender: its timestamp runs ahead of nothing but the wall clock
        assert len(rx.parse(first.pack(*command(k)))) == 2
    time.sleep(0.01)
    restarted = MavCodec(mav.ATTITUDE_CTRL, signing=Signing(key, 2))
    assert len(rx.parse(restarted.pack(*command(300)))) == 2
    assert rx.parse(old) == [] and rx.counter.counts() == {"mavlink_replay": 2}


def test_the_ground_station_link_never_takes_a_vehicle_moving_command_unsigned() -> None:
    unsigned = MavCodec(mav.BRIDGE, refuse_unsigned=VEHICLE_MOVING)
    arm = mav.mavlink.MAVLink_command_long_message(1, 1, mav.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0,
                                                   1, 0, 0, 0, 0, 0, 0)
    gcs = mav.Component("gcs", 255, mav.mavlink.MAV_COMP_ID_MISSIONPLANNER, mav.mavlink.MAV_TYPE_GCS,
                        mav.mavlink.MAV_AUTOPILOT_INVALID)
    got = unsigned.parse(MavCodec(gcs).pack(mav.heartbeat(gcs), arm, *command()))
    assert [m.get_type() for m in got] == ["HEARTBEAT"]
    assert unsigned.counter.counts() == {"mavlink_unsigned_command": 3}
    key = os.urandom(32)
    signed = MavCodec(mav.BRIDGE, signing=Signing(key, 4, frozenset({mav.mavlink.MAVLINK_MSG_ID_HEARTBEAT})))
    got = signed.parse(MavCodec(gcs).pack(mav.heartbeat(gcs), arm))
    assert [m.get_type() for m in got] == ["HEARTBEAT"] and signed.counter.counts() == {"mavlink_unsigned": 1}
    got = signed.parse(MavCodec(gcs, signing=Signing(key, 7)).pack(arm))
    assert [m.get_type() for m in got] == ["COMMAND_LONG"]


# -- key files, secrets, start-up refusals ---------------------------------------------------------


@pytest.mark.parametrize(("text", "why"), [(None, "does not exist"), ("abcd", "holds 2 bytes"),
                                           ("zz" * 32, "64 hex digits")])
def test_bad_key_files_are_one_line_errors(tmp_path: Path, text: str | None, why: str) -> None:
    path = tmp_path / "k"
    if text is not None:
        path.write_text(text)
    with pytest.raises(KeyFileError, match=why) as exc:
        read_key(path)
    assert "\n" not in str(exc.value)


def qc(*args: str, env: dict[str, str] | None = None, timeout: float = 120) -> subprocess.CompletedProcess[str]:
    clean = {k: v for k, v in os.environ.items() if not k.startswith("QC_")}
    return subprocess.run([sys.executable, "-m", "quadcascade", *args], capture_output=True, text=True,
                          timeout=timeout, env={**clean, **(env or {})})


def test_secrets_init_writes_a_private_set_and_refuses_to_overwrite_it(tmp_path: Path) -> None:
    d = tmp_path / "s"
    r = qc("secrets", "init", str(d))
    assert r.returncode == 0, r.stderr
    s = secrets.SecretsSet(d)
    assert s.complete() and len(read_key(s.mavlink_key)) == 32
    for p in [*s.files(), d / ".gitignore"]:
        assert stat.S_IMODE(p.stat().st_mode) == 0o600, p
    assert (d / ".gitignore").read_text().splitlines()[-1] == "*"
    users = dict(line.split(":") for line in s.credentials.read_text().splitlines())
    assert set(users) == {"bridge", "position", "attitude", "observer"} and len(set(users.values())) == 4
    router = json.loads(s.zenoh("bridge").read_text())
    assert router["access_control"]["default_permission"] == "deny"
    r = qc("secrets", "init", str(d))
    assert r.returncode == errors.EXIT_USAGE and "already holds" in r.stderr and "Traceback" not in r.stderr
    key = s.mavlink_key.read_text()
    assert qc("secrets", "init", str(d), "--keep").returncode == 0 and s.mavlink_key.read_text() == key
    assert qc("secrets", "init", str(d), "--force").returncode == 0 and s.mavlink_key.read_text() != key


@pytest.mark.parametrize(("service", "flag"), [("plant", "--mavlink-key"), ("attitude", "--mavlink-key"),
                                               ("bridge", "--mavlink-key"), ("position", "--zenoh-config")])
def test_a_service_without_credentials_refuses_to_start(tmp_path: Path, service: str, flag: str) -> None:
    r = qc(service, "--out", str(tmp_path), "--peer-timeout", "1")
    assert r.returncode == errors.EXIT_USAGE, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and flag in lines[0] and "--insecure" in lines[0] and "Traceback" not in r.stderr


def test_zenoh_security_is_checked(tmp_path: Path) -> None:
    with pytest.raises(SessionConfigError, match="no authentication"):
        check_security(build_config("router", [], []))
    with pytest.raises(SessionConfigError, match="no credentials"):
        check_security(build_config("client", ["tcp/127.0.0.1:7447"], []))
    assert "UNAUTHENTICATED" in check_security(build_config("client", ["tcp/127.0.0.1:7447"], []), insecure=True)
    s = secrets.init(tmp_path / "s")
    assert "access control on" in check_security(load_config(s.zenoh("bridge")))
    assert "authenticated as 'position'" in check_security(load_config(s.zenoh("position")))


def test_the_router_refuses_strangers_and_its_acl_lets_each_identity_put_only_its_keys(tmp_path: Path) -> None:
    from quadcascade.launch import free_ports

    s = secrets.init(tmp_path / "s")
    k = keys()
    endpoint = f"tls/127.0.0.1:{free_ports(__import__('socket').SOCK_STREAM, 1)[0]}"
    router = zenoh.open(build_config("router", [], [endpoint], scouting_delay_ms=0,
                                     base=load_config(s.zenoh("bridge"))))
    try:
        def client(identity: str | None, password: str | None = None) -> zenoh.Session:
            base = load_config(s.zenoh(identity)) if identity else None
            conf = build_config("client", [endpoint], [], base=base)
            if password is not None:
                conf.insert_json5("transport/auth/usrpwd/password", json.dumps(password))
            return zenoh.open(conf)

        for who, pw in ((None, None), ("position", "wrong")):
            with pytest.raises(zenoh.ZError):
                client(who, pw)
        got: list[tuple[str, bytes]] = []
        attitude = client("attitude")
        sub = attitude.declare_subscriber(k.reference,
                                          lambda x: got.append((str(x.key_expr), x.payload.to_bytes())))
        observer, impostor, position = client("observer"), client("attitude"), client("position")
        time.sleep(0.5)
        observer.put(k.reference, b"observer")
        impostor.put(k.reference, b"attitude")  # (a session's own puts reach its own subscribers without the router)
        position.put(k.reference, b"position")
        deadline = time.monotonic() + 3.0
        while not got and time.monotonic() < deadline:
            time.sleep(0.05)
        time.sleep(0.3)
        assert got == [(k.reference, b"position")]
        sub.undeclare()
        for c in (attitude, observer, impostor, position):
            c.close()
    finally:
        router.close()


# -- the fault harness: forgeries through the command line (slow) --------------------------------

LOCKSTEP_S, REALTIME_S = "3", "5"


def run(out: Path, mode: str, *args: str) -> tuple[int, dict[str, Any], str]:
    r = subprocess.run([sys.executable, "-m", "quadcascade", "run", "--mode", mode, "--duration",
                        LOCKSTEP_S if mode == "lockstep" else REALTIME_S, *args, "--out", str(out), "--json"],
                       capture_output=True, text=True, timeout=300)
    assert "Traceback" not in r.stderr, r.stderr[-3000:]
    m = json.loads((out / "metrics.json").read_text())
    return r.returncode, m, r.stderr


def trajectory(out: Path) -> np.ndarray:
    with np.load(out / "plant.npz") as d:
        return np.asarray(d["X"])


def kinds(m: dict[str, Any]) -> list[str]:
    return list(dict.fromkeys(r["kind"] for r in m["verdict"]["reasons"]))


@pytest.fixture(scope="module")
def clean(tmp_path_factory: pytest.TempPathFactory) -> dict[str, tuple[Path, dict[str, Any]]]:
    runs = {}
    for mode in ("lockstep", "realtime"):
        out = tmp_path_factory.mktemp(f"clean-{mode}")
        rc, m, _ = run(out, mode)
        assert rc == 0 and m["verdict"]["ok"] and m["rejected_inputs"] == 0, m["verdict"]
        runs[mode] = (out, m)
    return runs


def same_flight(out: Path, m: dict[str, Any], mode: str, clean: dict[str, tuple[Path, dict[str, Any]]]) -> None:
    assert m["complete"], m["verdict"]
    if mode == "lockstep":
        assert np.array_equal(trajectory(out), trajectory(clean[mode][0]))  # bit-identical
    else:
        base = clean[mode][1]["mse_cm2"]
        assert abs(m["mse_cm2"] - base) < 0.05 * base, (m["mse_cm2"], base)


@pytest.mark.slow
def test_quadcascade_run_is_signed_and_authenticated_without_flags(
        clean: dict[str, tuple[Path, dict[str, Any]]]) -> None:
    out = clean["lockstep"][0]
    assert secrets.SecretsSet(out / "secrets").complete()
    assert "MAVLink signed" in (out / "plant.log").read_text()
    att = (out / "attitude.log").read_text()
    assert "MAVLink signed" in att and "Zenoh authenticated as 'attitude'" in att
    assert "Zenoh authenticated as 'position'" in (out / "position.log").read_text()
    bridge = (out / "bridge.log").read_text()
    assert "MAVLink signed" in bridge and "Zenoh authentication required" in bridge and "access control on" in bridge
    # the ACL lets through what must pass: the stages' events and statistics reach the bridge
    events = (out / "events.log").read_text()
    assert "[attitude]" in events and "[position]" in events
    assert json.loads((out / "bridge.json").read_text())["stages_heard"] == ["attitude", "position"]


@pytest.mark.slow
def test_an_insecure_run_says_so_and_flies_the_same_trajectory(
        tmp_path: Path, clean: dict[str, tuple[Path, dict[str, Any]]]) -> None:
    rc, m, _ = run(tmp_path, "lockstep", "--insecure")
    assert rc == 0 and not (tmp_path / "secrets").exists()
    assert "MAVLink UNSIGNED" in (tmp_path / "plant.log").read_text()
    assert "Zenoh UNAUTHENTICATED" in (tmp_path / "bridge.log").read_text()
    same_flight(tmp_path, m, "lockstep", clean)


#: forgery -> the plant's rejection reason
MAVLINK_FORGED = {"actuator": "mavlink_unsigned", "actuator-badkey": "mavlink_bad_signature",
                  "actuator-replay": "mavlink_replay", "actuator-sysid": "mavlink_sender"}


@pytest.mark.slow
@pytest.mark.parametrize("mode", ["lockstep", "realtime"])
@pytest.mark.parametrize("forgery", list(MAVLINK_FORGED))
def test_in_window_mavlink_forgeries_are_rejected_by_reason_and_change_nothing(
        tmp_path: Path, forgery: str, mode: str, clean: dict[str, tuple[Path, dict[str, Any]]]) -> None:
    rc, m, _ = run(tmp_path, mode, "--inject", f"forge:{forgery}@1")
    injected = m["faults"]["injected"][0]
    assert injected["t"] >= 1.0 and injected["sent"] > 0, m["faults"]
    assert rc == errors.EXIT_REJECTED_INPUT and kinds(m) == ["rejected_input"], m["verdict"]
    reasons = rejected_by(m, "plant")
    assert reasons.get(MAVLINK_FORGED[forgery], 0) > 0, reasons
    same_flight(tmp_path, m, mode, clean)


@pytest.mark.slow
@pytest.mark.parametrize("mode", ["lockstep", "realtime"])
@pytest.mark.parametrize(("forgery", "identity"), [("reference", "attitude"), ("state", "position"),
                                                   ("metrics", "observer")])
def test_zenoh_forgeries_are_refused_or_denied_and_change_nothing(
        tmp_path: Path, forgery: str, identity: str, mode: str,
        clean: dict[str, tuple[Path, dict[str, Any]]]) -> None:
    rc, m, _ = run(tmp_path, mode, "--inject", f"forge:{forgery}@1")
    z = m["faults"]["injected"][0]["zenoh"]
    assert z["unauthenticated"]["refused"], z  # the session was refused
    assert z[f"as {identity}"]["refused"] is None and z[f"as {identity}"]["sent"] > 0, z
    assert z[f"as {identity}"]["delivered"] == 0, z  # denied by the ACL: nobody received it
    assert rc == 0 and m["verdict"]["ok"], m["verdict"]
    same_flight(tmp_path, m, mode, clean)
    if forgery == "metrics":  # neither in the stages' statistics as the bridge heard them nor in metrics.json
        bridge = json.loads((tmp_path / "bridge.json").read_text())
        assert "FORGED" not in json.dumps(bridge) and "FORGED" not in json.dumps(m)
        assert set(bridge["stages_heard"]) == {"attitude", "position"}


@pytest.mark.slow
def test_without_security_the_same_forgery_is_delivered_and_flown(
        tmp_path: Path, clean: dict[str, tuple[Path, dict[str, Any]]]) -> None:
    """The control: in an insecure run the wrong identity's in-window reference is delivered and moves
    the vehicle (so the test above would fail without the authentication and the ACL)."""
    _, m, _ = run(tmp_path, "lockstep", "--insecure", "--inject", "forge:reference@1")
    z = m["faults"]["injected"][0]["zenoh"]
    assert z["unauthenticated"]["refused"] is None and z["unauthenticated"]["delivered"] > 0, z
    assert not np.array_equal(trajectory(tmp_path), trajectory(clean["lockstep"][0]))
