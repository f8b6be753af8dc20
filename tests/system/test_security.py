"""Authenticated wires (docs/security.md): MAVLink 2 signing, Zenoh over mutual TLS with authentication
and ACL, on by default.

The first tests check the pieces in process (the codec, the key files, the secrets set and its
certificates, a router with the generated ACL and TLS, the bridge's count of refused sessions);
the slow ones fly ``quadcascade run --inject forge:...`` and compare with a clean run: lockstep
bit-identical, realtime MSE within 5 %.
"""

from __future__ import annotations

import datetime
import json
import os
import shutil
import signal
import socket
import stat
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zenoh
from helpers import rejected_by, wait_for_line

from bridge import mavlink_mapping as mav
from bridge.keys import keys
from bridge.mavlink_codec import VEHICLE_MOVING, MavCodec, Signing
from bridge.messages import ActuatorMsg
from bridge.security import KeyFileError, read_key
from bridge.session import ZENOH_USERS, SessionConfigError, build_config, check_security, load_config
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


# -- TLS: the certificates, the router's refusals, the bridge's count -------------------------------


def test_secrets_init_makes_a_ca_and_a_valid_certificate_per_identity(tmp_path: Path) -> None:
    from cryptography import x509
    from cryptography.hazmat.primitives import serialization
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    s = secrets.init(tmp_path / "s", router_hosts=["gw.example", "10.1.2.3"])
    ca = x509.load_pem_x509_certificate(s.ca.read_bytes())
    assert ca.extensions.get_extension_for_class(x509.BasicConstraints).value.ca
    now = datetime.datetime.now(datetime.UTC)
    identities = ("bridge", *ZENOH_USERS)
    for who in identities:
        cert = x509.load_pem_x509_certificate(s.cert(who).read_bytes())
        cert.verify_directly_issued_by(ca)  # signed by the set's CA (raises otherwise)
        key = serialization.load_pem_private_key(s.key(who).read_bytes(), None)
        assert key.public_key().public_numbers() == cert.public_key().public_numbers()  # type: ignore[union-attr]
        assert cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value == who
        assert cert.not_valid_before_utc <= now <= cert.not_valid_after_utc
        assert not cert.extensions.get_extension_for_class(x509.BasicConstraints).value.ca
        eku = list(cert.extensions.get_extension_for_class(x509.ExtendedKeyUsage).value)
        assert eku == [ExtendedKeyUsageOID.SERVER_AUTH if who == "bridge" else ExtendedKeyUsageOID.CLIENT_AUTH]
        for f in (s.cert(who), s.key(who)):
            assert stat.S_IMODE(f.stat().st_mode) == 0o600, f
    router = x509.load_pem_x509_certificate(s.cert("bridge").read_bytes())
    alt = router.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert set(alt.get_values_for_type(x509.DNSName)) == {"bridge", "localhost", "gw.example"}
    assert {str(a) for a in alt.get_values_for_type(x509.IPAddress)} == {"127.0.0.1", "::1", "10.1.2.3"}
    # the CA's private key is not kept: nothing in tls/ but the CA's certificate and the identities' files
    assert sorted(p.name for p in s.ca.parent.iterdir()) == sorted(
        ["ca.pem", *(f"{who}.{ext}" for who in identities for ext in ("pem", "key"))])
    assert stat.S_IMODE(s.ca.parent.stat().st_mode) == 0o700
    if shutil.which("openssl"):  # and OpenSSL agrees
        r = subprocess.run(["openssl", "verify", "-CAfile", str(s.ca), *(str(s.cert(w)) for w in identities)],
                           capture_output=True, text=True)
        assert r.returncode == 0, r.stdout + r.stderr
    other = secrets.init(tmp_path / "other")  # every set its own CA
    assert other.ca.read_bytes() != s.ca.read_bytes()
    with pytest.raises(Exception):  # noqa: B017 (cryptography raises InvalidSignature or ValueError)
        x509.load_pem_x509_certificate(other.cert("position").read_bytes()).verify_directly_issued_by(ca)


def _strip_tls(s: secrets.SecretsSet) -> None:
    """Make ``s`` look like a set from before TLS: no tls/, configs without their TLS section."""
    shutil.rmtree(s.ca.parent)
    for who in ("bridge", *ZENOH_USERS):
        conf = json.loads(s.zenoh(who).read_text())
        del conf["transport"]["link"]
        for subject in conf.get("access_control", {}).get("subjects", []):
            subject.pop("cert_common_names", None)
        s.zenoh(who).write_text(json.dumps(conf))


def test_a_set_made_before_tls_is_refused_with_one_line_and_secrets_init_keep_adds_the_certificates(
        tmp_path: Path) -> None:
    d = tmp_path / "s"
    s = secrets.init(d)
    _strip_tls(s)
    key, creds = s.mavlink_key.read_text(), s.credentials.read_text()
    assert not s.complete() and s.before_tls()
    r = qc("position", "--out", str(tmp_path / "out"), "--peer-timeout", "1",
           "--zenoh-config", str(s.zenoh("position")))
    lines = r.stderr.strip().splitlines()
    assert r.returncode == errors.EXIT_USAGE and len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    assert "no TLS certificates" in lines[0] and "secrets init DIR --keep" in lines[0] and "--insecure" in lines[0]
    with pytest.raises(SessionConfigError, match="no TLS certificates"):
        check_security(load_config(s.zenoh("bridge")))
    r = qc("secrets", "init", str(d), "--keep")
    assert r.returncode == 0 and "added TLS certificates" in r.stderr, r.stderr
    assert s.complete() and s.mavlink_key.read_text() == key and s.credentials.read_text() == creds
    assert "mutual TLS" in check_security(load_config(s.zenoh("position")))
    assert "mutual TLS" in check_security(load_config(s.zenoh("bridge")))


def test_a_tls_configuration_refuses_a_plain_tcp_endpoint_and_insecure_turns_tls_into_tcp(tmp_path: Path) -> None:
    import argparse

    from bridge.session import config_from_args

    s = secrets.init(tmp_path / "s")

    def ns(endpoint: str, insecure: bool) -> argparse.Namespace:
        return argparse.Namespace(zenoh_config=str(s.zenoh("position")), mode=None, connect=[endpoint], listen=None,
                                  multicast_scouting=None, insecure=insecure)
    with pytest.raises(SessionConfigError, match=r"'tcp/127\.0\.0\.1:7447' is not TLS.*use tls/127\.0\.0\.1:7447"):
        config_from_args(ns("tcp/127.0.0.1:7447", False))
    conf = config_from_args(ns("tls/127.0.0.1:7447", True))
    assert json.loads(conf.get_json("connect/endpoints")) == ["tcp/127.0.0.1:7447"]
    assert json.loads(conf.get_json("transport/link/tls/connect_certificate")) is None
    assert "plain TCP, NOT encrypted" in check_security(conf, insecure=True)


def test_the_router_refuses_a_session_without_a_certificate_or_with_another_cas(tmp_path: Path) -> None:
    """The right password is not enough: no client certificate, or one of another CA (with the
    same name), and the session is refused (so it can neither subscribe to the state nor put a
    reference); one identity's certificate with another's password is denied everything."""
    from quadcascade.launch import free_ports

    s, other = secrets.init(tmp_path / "s"), secrets.init(tmp_path / "other")
    k = keys()
    endpoint = f"tls/127.0.0.1:{free_ports(socket.SOCK_STREAM, 1)[0]}"
    router = zenoh.open(build_config("router", [], [endpoint], scouting_delay_ms=0,
                                     base=load_config(s.zenoh("bridge"))))

    def client(identity: str, **tls: Any) -> zenoh.Session:
        conf = build_config("client", [endpoint], [], base=load_config(s.zenoh(identity)))
        for key, value in tls.items():
            conf.insert_json5(f"transport/link/tls/{key}", json.dumps(value))
        return zenoh.open(conf)

    opened: list[zenoh.Session] = []
    try:
        refused = {"no certificate": {"enable_mtls": False, "connect_private_key": None, "connect_certificate": None},
                   "another CA's certificate": {"connect_private_key": str(other.key("position")),
                                                "connect_certificate": str(other.cert("position"))},
                   "trusting another CA": {"root_ca_certificate": str(other.ca)}}
        for why, tls in refused.items():
            with pytest.raises(zenoh.ZError):
                opened.append(client("position", **tls))
                pytest.fail(f"a session with {why} was opened")
        states: list[bytes] = []
        refs: list[bytes] = []
        crossed = client("position", connect_private_key=str(s.key("attitude")),
                         connect_certificate=str(s.cert("attitude")))
        genuine, attitude = client("position"), client("attitude")
        opened += [crossed, genuine, attitude]
        subs = [crossed.declare_subscriber(k.state, lambda x: states.append(x.payload.to_bytes())),
                attitude.declare_subscriber(k.reference, lambda x: refs.append(x.payload.to_bytes()))]
        time.sleep(0.5)
        router.put(k.state, b"state")
        crossed.put(k.reference, b"crossed")
        genuine.put(k.reference, b"genuine")
        deadline = time.monotonic() + 3.0
        while not refs and time.monotonic() < deadline:
            time.sleep(0.05)
        time.sleep(0.3)
        assert refs == [b"genuine"] and states == []
        for sub in subs:
            sub.undeclare()
    finally:
        for c in opened:
            c.close()
        router.close()


def test_the_bridge_logs_and_counts_the_sessions_it_refuses(tmp_path: Path) -> None:
    """The real bridge service, refusing a session without a certificate, one with another CA's,
    one with a wrong password and a plain tcp client: one line each in its log, counted by reason
    in ``bridge.json`` beside the sessions it accepted."""
    from quadcascade.launch import free_ports

    s, other = secrets.init(tmp_path / "s"), secrets.init(tmp_path / "other")
    port = free_ports(socket.SOCK_STREAM, 1)[0]
    endpoint = f"tls/127.0.0.1:{port}"
    udp = free_ports(socket.SOCK_DGRAM, 1)[0]
    log = tmp_path / "bridge.log"
    clean = {k: v for k, v in os.environ.items() if not k.startswith("QC_") and k != "RUST_LOG"}
    with log.open("wb") as f:
        cmd = [sys.executable, "-m", "quadcascade", "bridge", "--mode", "router", "--listen", endpoint,
               "--mavlink-listen", f"udpin:127.0.0.1:{udp}", "--zenoh-config", str(s.zenoh("bridge")),
               "--mavlink-key", str(s.mavlink_key), "--out", str(tmp_path), "--peer-timeout", "120"]
        proc = subprocess.Popen(cmd, stdout=f, stderr=subprocess.STDOUT, env=clean)
    try:
        wait_for_line(log, "Zenoh router on", timeout=60)

        def attempt(base: Path | None, link: str = "tls", **inserts: Any) -> bool:
            conf = build_config("client", [f"{link}/127.0.0.1:{port}"], [],
                                base=load_config(base) if base is not None else None)
            for key, value in inserts.items():
                conf.insert_json5(key, json.dumps(value))
            try:
                zenoh.open(conf).close()
            except zenoh.ZError:
                return False
            return True

        tls = "transport/link/tls/"
        assert attempt(s.zenoh("position"))  # accepted
        assert not attempt(s.zenoh("position"), **{tls + "enable_mtls": False, tls + "connect_private_key": None,
                                                   tls + "connect_certificate": None})
        assert not attempt(s.zenoh("position"), **{tls + "connect_private_key": str(other.key("position")),
                                                   tls + "connect_certificate": str(other.cert("position"))})
        assert not attempt(s.zenoh("position"), **{"transport/auth/usrpwd/password": "wrong"})
        assert not attempt(None, link="tcp")  # plain tcp on the TLS port
        for reason in ("tls_no_certificate", "tls_bad_certificate", "zenoh_bad_credentials", "tls_not_tls"):
            wait_for_line(log, f"Zenoh session refused ({reason})", timeout=30)
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=60)
    text = log.read_text()
    sessions = json.loads((tmp_path / "bridge.json").read_text())["zenoh_sessions"]
    assert sessions["refused"] == {"tls_no_certificate": 1, "tls_bad_certificate": 1, "zenoh_bad_credentials": 1,
                                   "tls_not_tls": 1}, (sessions, text[-3000:])
    assert sessions["refused_total"] == 4 and sessions["accepted"] == 1
    assert sessions["tls_accepted"] == {"position": 2}  # the wrong password came with the right certificate
    assert "Zenoh refused 4 session(s)" in text
    passwords = [line.split(":", 1)[1] for line in s.credentials.read_text().splitlines()]
    assert not any(pw in text for pw in passwords)  # Zenoh's log at these targets never prints its config
    assert "Traceback" not in text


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
    assert "MAVLink signed" in att and "Zenoh authenticated as 'attitude'" in att and "over mutual TLS" in att
    assert "Zenoh authenticated as 'position' (user/password), over mutual TLS" in (out / "position.log").read_text()
    bridge = (out / "bridge.log").read_text()
    assert "MAVLink signed" in bridge and "Zenoh authentication required" in bridge and "access control on" in bridge
    assert "Zenoh router on tls/127.0.0.1:" in bridge and "over mutual TLS (certificate 'bridge'" in bridge
    m = clean["lockstep"][1]
    assert m["zenoh_refused"] == 0 and m["zenoh_sessions"]["tls_accepted"] == {"attitude": 1, "position": 1}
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
    bridge = (tmp_path / "bridge.log").read_text()
    assert "Zenoh UNAUTHENTICATED" in bridge and "plain TCP" in bridge and "Zenoh router on tcp/127.0.0.1:" in bridge
    same_flight(tmp_path, m, "lockstep", clean)  # plain tcp flies what mutual TLS flew, bit for bit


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
    # the identity's password over TLS without its certificate, or with another CA's: refused too
    for how in ("without certificate", "with another CA's certificate"):
        assert z[f"as {identity} {how}"]["refused"] and z[f"as {identity} {how}"]["sent"] == 0, z
    assert z[f"as {identity}"]["refused"] is None and z[f"as {identity}"]["sent"] > 0, z
    assert z[f"as {identity}"]["delivered"] == 0, z  # denied by the ACL: nobody received it
    # the router logged and counted the refusals (apart: they do not fail the run)
    refused = m["zenoh_sessions"]["refused"]
    assert refused.get("tls_no_certificate") == 1 and refused.get("tls_bad_certificate") == 1, refused
    assert refused.get("tls_peer_refused") == 1, refused  # the unauthenticated client refused the router's CA
    assert m["zenoh_refused"] == 3 and m["rejected_inputs"] == 0
    assert "Zenoh session refused (tls_no_certificate)" in (tmp_path / "bridge.log").read_text()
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
