"""bridge.mavlink_mapping / mavlink_codec / mavlink_udp: ODOMETRY / HIL_ACTUATOR_CONTROLS / TUNNEL
round trips, telemetry, run status, garbage rejection, endpoint parsing and the UDP links (loopback)."""

from __future__ import annotations

import math
import socket

import numpy as np
import numpy.typing as npt
import pytest

from bridge import mavlink_codec as mc
from bridge import mavlink_mapping as mm
from bridge import mavlink_udp as mu
from bridge.mavlink_mapping import mavlink
from bridge.messages import (
    CONTROL_COMPLETE,
    CONTROL_FAILED,
    RUN_COMPLETE,
    RUN_FAILED,
    ActuatorMsg,
    ControlMsg,
    StateMsg,
    encode,
)
from bridge.schema import MessageError
from foundation.config import Airframe
from foundation.rejects import RejectCounter
from foundation.runend import control_fits

OMEGA_MAX = Airframe().omega_max
DT_US = 1000
F32 = 2.0**-24  # float32 relative rounding bound (half an ulp)


def random_state(rng: np.random.Generator) -> np.ndarray:
    x = rng.normal(size=13) * np.array([50.0] * 3 + [5.0] * 3 + [1.0] * 4 + [3.0] * 3)
    x[6:10] /= np.linalg.norm(x[6:10])
    return x


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(2024)


@pytest.fixture
def state(rng: np.random.Generator) -> StateMsg:
    return StateMsg(98765, 1_700_000_000_000_000_000, random_state(rng))


@pytest.fixture
def actuator() -> ActuatorMsg:
    return ActuatorMsg(98765, 11, 10, [612.5, 598.25, 640.0, 571.125])


def codec_pair() -> tuple[mc.MavCodec, mc.MavCodec]:
    return mc.MavCodec(mm.PLANT), mc.MavCodec(mm.ATTITUDE_CTRL)


def wire(msgs: list[mm.MAVLinkMessage], tx: mc.MavCodec | None = None,
         rx: mc.MavCodec | None = None) -> list[mm.MAVLinkMessage]:
    """Pack into one datagram and parse it again."""
    tx = tx or mc.MavCodec(mm.PLANT)
    rx = rx or mc.MavCodec(mm.ATTITUDE_CTRL)
    return rx.parse(tx.pack(*msgs))


def assert_f32_close(a_: npt.ArrayLike, b_: npt.ArrayLike, scale: float = 1.0) -> None:
    a, b = np.asarray(a_, dtype=float), np.asarray(b_, dtype=float)
    tol = 4 * F32 * (np.abs(b) + scale)
    assert np.all(np.abs(a - b) <= tol), (a - b, tol)


# ---------------------------------------------------------------------------- ODOMETRY


@pytest.mark.parametrize("frame", [mavlink.MAV_FRAME_BODY_FRD, mavlink.MAV_FRAME_LOCAL_NED])
def test_odometry_round_trip_within_float32(state: StateMsg, frame: int) -> None:
    odo = mm.state_to_odometry(state, DT_US, velocity_frame=frame)
    (m,) = wire([odo])
    assert m.get_type() == "ODOMETRY" and m.get_srcComponent() == mm.PLANT.component_id
    assert m.frame_id == mavlink.MAV_FRAME_LOCAL_NED and m.child_frame_id == frame
    assert m.time_usec == state.tick * DT_US
    assert math.isnan(m.pose_covariance[0]) and math.isnan(m.velocity_covariance[0])
    back = mm.odometry_to_state(m, DT_US)
    assert back.tick == state.tick and back.stamp_ns == 0
    x, y = back.x, state.x
    assert_f32_close(x[0:3], y[0:3])
    assert_f32_close(x[6:10], y[6:10])
    assert_f32_close(x[10:13], y[10:13])
    vscale = float(np.linalg.norm(y[3:6]))
    assert np.allclose(x[3:6], y[3:6], rtol=0, atol=16 * F32 * vscale)  # rotated through float32 q
    assert abs(np.linalg.norm(x[6:10]) - 1.0) < 1e-15  # renormalised


def test_odometry_body_velocity_is_rotated(state: StateMsg) -> None:
    # yaw 90 deg about down: body x (forward) = world y (east)
    x = np.zeros(13)
    x[3:6] = (0.0, 2.0, 0.0)
    x[6:10] = (math.cos(math.pi / 4), 0.0, 0.0, math.sin(math.pi / 4))
    odo = mm.state_to_odometry(StateMsg(1, 0, x), DT_US)
    assert odo.vx == pytest.approx(2.0) and abs(odo.vy) < 1e-12 and abs(odo.vz) < 1e-12


def test_odometry_conversion_errors(state: StateMsg) -> None:
    odo = mm.state_to_odometry(state, DT_US)
    odo.frame_id = mavlink.MAV_FRAME_GLOBAL
    with pytest.raises(MessageError, match="frame"):
        mm.odometry_to_state(odo, DT_US)
    odo = mm.state_to_odometry(state, DT_US)
    odo.child_frame_id = mavlink.MAV_FRAME_LOCAL_ENU
    with pytest.raises(MessageError, match="child_frame_id"):
        mm.odometry_to_state(odo, DT_US)
    odo = mm.state_to_odometry(state, DT_US)
    odo.time_usec += 1
    with pytest.raises(MessageError, match="multiple"):
        mm.odometry_to_state(odo, DT_US)
    with pytest.raises(ValueError):
        mm.state_to_odometry(state, DT_US, velocity_frame=mavlink.MAV_FRAME_GLOBAL)


# ---------------------------------------------------------------------------- exact TUNNEL


def test_exact_tunnel_state_is_bit_identical(state: StateMsg) -> None:
    msgs = wire(mm.state_messages(state, DT_US))
    assert [m.get_type() for m in msgs] == ["ODOMETRY", "TUNNEL"]
    back = mm.state_from_messages(msgs, DT_US)
    assert back is not None and encode(back) == encode(state)  # includes stamp_ns
    only_odo = mm.state_from_messages(msgs[:1], DT_US)
    assert only_odo is not None and only_odo != state and only_odo.tick == state.tick


def test_exact_tunnel_survives_mavlink2_zero_truncation() -> None:
    x = np.zeros(13)
    x[6] = 1.0  # hover at the origin: the encoding ends in zero bytes, which MAVLink 2 drops
    s = StateMsg(0, 0, x)
    data = mc.MavCodec(mm.PLANT).pack(mm.exact_tunnel(s))
    assert len(data) < 12 + 5 + 128
    back = mm.state_from_messages(mc.MavCodec(mm.BRIDGE).parse(data), DT_US)
    assert back is not None and encode(back) == encode(s)


def test_exact_tunnel_actuator_is_bit_identical(actuator: ActuatorMsg) -> None:
    msgs = wire(mm.actuator_messages(actuator, OMEGA_MAX, DT_US, lockstep=True))
    assert [m.get_type() for m in msgs] == ["HIL_ACTUATOR_CONTROLS", "TUNNEL"]
    back = mm.actuator_from_messages(msgs, OMEGA_MAX, DT_US)
    assert back is not None and encode(back) == encode(actuator)


def test_state_from_messages_prefers_newest_then_exact(rng: np.random.Generator) -> None:
    old = StateMsg(10, 0, random_state(rng))
    new = StateMsg(11, 0, random_state(rng))
    msgs = wire([mm.exact_tunnel(old), mm.state_to_odometry(new, DT_US), mm.state_to_odometry(old, DT_US)])
    got = mm.state_from_messages(msgs, DT_US)
    assert got is not None and got.tick == 11  # newer ODOMETRY beats older exact
    assert mm.state_from_messages([], DT_US) is None
    assert mm.state_from_messages(wire([mm.heartbeat(mm.PLANT)]), DT_US) is None


def test_tunnel_carries_no_reference() -> None:
    with pytest.raises(TypeError):
        mm.exact_tunnel("not a message")  # type: ignore[arg-type]


# ---------------------------------------------------------------------------- HIL_ACTUATOR_CONTROLS


def test_hil_actuator_round_trip_within_float32(actuator: ActuatorMsg) -> None:
    hil = mm.actuator_to_hil(actuator, OMEGA_MAX, DT_US, lockstep=True)
    (m,) = wire([hil], mc.MavCodec(mm.ATTITUDE_CTRL), mc.MavCodec(mm.PLANT))
    assert m.get_type() == "HIL_ACTUATOR_CONTROLS" and m.time_usec == actuator.tick * DT_US
    assert m.mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED and mm.hil_armed(m)
    assert m.flags & mavlink.HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP and mm.hil_lockstep(m)
    assert all(0.0 <= c <= 1.0 for c in m.controls[:4]) and m.controls[4:] == [0.0] * 12
    back = mm.hil_to_actuator(m, OMEGA_MAX, DT_US)
    assert back.tick == actuator.tick
    err = np.abs(back.omega - actuator.omega)
    assert np.all(err <= OMEGA_MAX * 2.0**-25 * 1.01), err  # documented resolution
    assert back.omega.shape == (4,) and back.stamp_ns == back.state_stamp_ns == 0  # HIL carries no stamps
    not_lockstep = wire([mm.actuator_to_hil(actuator, OMEGA_MAX, DT_US, armed=False)])[0]
    assert not mm.hil_lockstep(not_lockstep) and not mm.hil_armed(not_lockstep)


def test_hil_controls_are_clipped_and_range_checked(actuator: ActuatorMsg) -> None:
    over = ActuatorMsg(1, 0, 0, [2000.0, 0.0, 500.0, 1000.0])
    hil = mm.actuator_to_hil(over, OMEGA_MAX, DT_US)
    assert hil.controls[:4] == [1.0, 0.0, 0.5, 1.0]
    hil.controls[2] = 1.5
    with pytest.raises(MessageError, match="outside"):
        mm.hil_to_actuator(hil, OMEGA_MAX, DT_US)


# ---------------------------------------------------------------------------- telemetry / heartbeat


def test_gcs_telemetry(state: StateMsg) -> None:
    att, lpos = wire(mm.telemetry(state, DT_US))
    assert att.get_type() == "ATTITUDE_QUATERNION" and lpos.get_type() == "LOCAL_POSITION_NED"
    assert att.time_boot_ms == state.tick * DT_US // 1000 == lpos.time_boot_ms
    assert_f32_close([att.q1, att.q2, att.q3, att.q4], state.x[6:10])
    assert_f32_close([att.rollspeed, att.pitchspeed, att.yawspeed], state.x[10:13])
    assert_f32_close([lpos.x, lpos.y, lpos.z], state.x[0:3])
    assert_f32_close([lpos.vx, lpos.vy, lpos.vz], state.x[3:6])


def test_heartbeats() -> None:
    hb = {c.name: wire([mm.heartbeat(c, armed=True)], mc.MavCodec(c))[0] for c in
          (mm.PLANT, mm.ATTITUDE_CTRL, mm.BRIDGE)}
    a = hb["attitude_ctrl"]
    assert a.type == mavlink.MAV_TYPE_QUADROTOR and a.autopilot == mavlink.MAV_AUTOPILOT_PX4
    assert a.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED and a.get_srcComponent() == 1
    assert hb["plant"].autopilot == mavlink.MAV_AUTOPILOT_INVALID and hb["plant"].base_mode == 0
    assert hb["bridge"].type == mavlink.MAV_TYPE_ONBOARD_CONTROLLER
    assert len({m.get_srcComponent() for m in hb.values()}) == 3
    assert {m.get_srcSystem() for m in hb.values()} == {1}
    assert mm.heartbeat(mm.ATTITUDE_CTRL).system_status == mavlink.MAV_STATE_STANDBY


def test_run_control_travels_as_a_validated_message_not_statustext() -> None:
    planned = 5000
    sent = [ControlMsg(planned, CONTROL_COMPLETE, planned), ControlMsg(1234, CONTROL_FAILED, planned)]
    got = mm.controls_from_messages(wire([mm.heartbeat(mm.PLANT), *mm.control_messages(sent[0]),
                                          *mm.control_messages(sent[1])]))
    assert got == sent and [c.text for c in got] == [RUN_COMPLETE, RUN_FAILED]
    # a STATUSTEXT saying the same is no run control any more
    text = mavlink.MAVLink_statustext_message(mavlink.MAV_SEVERITY_INFO, RUN_COMPLETE.encode(), 0, 0)
    assert mm.controls_from_messages(wire([text])) == []
    # the receiver checks it against the run it flies
    assert control_fits(sent[0], planned, planned - 2, 100) is None
    assert "ends at tick" in str(control_fits(ControlMsg(1000, CONTROL_COMPLETE, planned), planned, 1000, 100))
    assert "newest state" in str(control_fits(sent[0], planned, 1000, 100))  # forged early completion
    assert "planned" in str(control_fits(ControlMsg(planned, CONTROL_COMPLETE, 7), planned, planned, 100))
    assert control_fits(sent[1], planned, 1230, 100) is None
    assert "newest state" in str(control_fits(sent[1], planned, None, 100))


def test_sequence_numbers_increase() -> None:
    tx = mc.MavCodec(mm.PLANT)
    seqs = [wire([mm.heartbeat(mm.PLANT)], tx)[0].get_seq() for _ in range(300)]
    assert seqs[:3] == [0, 1, 2] and seqs[256] == 0


# ---------------------------------------------------------------------------- garbage


def test_random_bytes_are_rejected_and_counted(rng: np.random.Generator) -> None:
    rx = mc.MavCodec(mm.ATTITUDE_CTRL)
    for n in (1, 10, 100, 280, 1000):
        for _ in range(20):
            assert rx.parse(rng.bytes(n)) == []
    assert rx.counter.accepted == 0 and rx.counter.total >= 100
    assert set(rx.counter.counts()) <= set(mc.MAVLINK_REJECT_REASONS)


def test_truncated_frame(state: StateMsg) -> None:
    tx, rx = codec_pair()
    data = tx.pack(*mm.state_messages(state, DT_US))
    for cut in (1, 5, 50):
        assert [m.get_type() for m in rx.parse(data[:-cut])] == ["ODOMETRY"]
    assert rx.counter["mavlink_truncated"] == 3
    assert rx.parse(data[:8]) == [] and rx.counter["mavlink_truncated"] == 4
    # the truncated tail does not leak into the next datagram
    assert [m.get_type() for m in rx.parse(data)] == ["ODOMETRY", "TUNNEL"]


def test_bad_crc(state: StateMsg) -> None:
    tx, rx = codec_pair()
    frame = bytearray(tx.pack(mm.state_to_odometry(state, DT_US)))
    frame[-1] ^= 0x5A
    assert rx.parse(bytes(frame)) == [] and rx.counter["mavlink_crc"] == 1
    frame = bytearray(tx.pack(mm.state_to_odometry(state, DT_US)))
    frame[20] ^= 0x01  # a payload bit
    assert rx.parse(bytes(frame)) == [] and rx.counter["mavlink_crc"] == 2


def test_garbage_around_valid_frames(state: StateMsg) -> None:
    tx, rx = codec_pair()
    hb, tun = tx.pack(mm.heartbeat(mm.PLANT)), tx.pack(mm.exact_tunnel(state))
    data = b"\x00\x01garbage" + hb + b"\x11\x22" + tun
    assert [m.get_type() for m in rx.parse(data)] == ["HEARTBEAT", "TUNNEL"]
    assert rx.counter["mavlink_garbage"] == 2


def test_unknown_message_id_is_rejected() -> None:
    tx, rx = codec_pair()
    frame = bytearray(tx.pack(mm.heartbeat(mm.PLANT)))
    frame[7:10] = (60000).to_bytes(3, "little")  # not in the common dialect
    assert rx.parse(bytes(frame)) == [] and rx.counter["mavlink_unknown_id"] == 1


def _odometry(**kw: object) -> mm.MAVLinkMessage:
    args: dict[str, object] = dict(time_usec=0, frame_id=1, child_frame_id=12, x=0.0, y=0.0, z=0.0,
                                   q=[1.0, 0.0, 0.0, 0.0], vx=0.0, vy=0.0, vz=0.0, rollspeed=0.0,
                                   pitchspeed=0.0, yawspeed=0.0, pose_covariance=[math.nan] + [0.0] * 20,
                                   velocity_covariance=[math.nan] + [0.0] * 20)
    args.update(kw)
    return mavlink.MAVLink_odometry_message(**args)


@pytest.mark.parametrize(("bad", "reason"), [
    (dict(x=math.nan), "mavlink_nonfinite"),
    (dict(vz=math.inf), "mavlink_nonfinite"),
    (dict(yawspeed=-math.inf), "mavlink_nonfinite"),
    (dict(q=[1.0, 0.0, math.nan, 0.0]), "mavlink_nonfinite"),
    (dict(q=[1.1, 0.0, 0.0, 0.0]), "mavlink_quaternion"),
    (dict(q=[0.0, 0.0, 0.0, 0.0]), "mavlink_quaternion"),
])
def test_invalid_field_values_are_rejected(bad: dict[str, object], reason: str) -> None:
    tx, rx = codec_pair()
    assert rx.parse(tx.pack(_odometry(**bad))) == []
    assert rx.counter[reason] == 1 and rx.counter.total == 1


def test_nan_covariance_is_allowed_and_other_messages_checked() -> None:
    tx, rx = codec_pair()
    assert len(rx.parse(tx.pack(_odometry()))) == 1
    hil = mavlink.MAVLink_hil_actuator_controls_message(0, [0.5, math.nan] + [0.0] * 14, 128, 0)
    att = mavlink.MAVLink_attitude_quaternion_message(0, 0.5, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    assert rx.parse(tx.pack(hil, att)) == []
    assert rx.counter["mavlink_nonfinite"] == 1 and rx.counter["mavlink_quaternion"] == 1


def test_corrupt_exact_tunnel_is_rejected(state: StateMsg) -> None:
    tx, rx = codec_pair()
    tun = mm.exact_tunnel(state)
    tun.payload[3] = 7  # unknown version
    assert rx.parse(tx.pack(tun)) == [] and rx.counter["mavlink_tunnel"] == 1
    assert "version" in rx.counter.last


def test_parse_never_raises_on_mutations(state: StateMsg, rng: np.random.Generator) -> None:
    tx, rx = codec_pair()
    data = tx.pack(*mm.state_messages(state, DT_US, gcs=True))
    for _ in range(300):
        b = bytearray(data)
        for i in rng.integers(0, len(b), size=int(rng.integers(1, 4))):
            b[int(i)] = int(rng.integers(0, 256))
        rx.parse(bytes(b[: int(rng.integers(0, len(b) + 1))]))
    assert rx.counter.total > 0


# ---------------------------------------------------------------------------- endpoints / UDP


@pytest.mark.parametrize(("text", "expected"), [
    ("udpin:127.0.0.1:14560", ("udpin", "127.0.0.1", 14560)),
    ("udpout:localhost:14550", ("udpout", "localhost", 14550)),
    ("udp:0.0.0.0:14540", ("udpin", "0.0.0.0", 14540)),
    ("UDPIN:[::1]:5000", ("udpin", "::1", 5000)),
    ("udpin:0.0.0.0:0", ("udpin", "0.0.0.0", 0)),
])
def test_parse_endpoint(text: str, expected: tuple[str, str, int]) -> None:
    ep = mu.parse_endpoint(text)
    assert ep == expected and (ep.kind, ep.host, ep.port) == expected


def test_udpout_reaches_a_listener() -> None:
    assert mu.udpout(mu.DEFAULT_PLANT_LISTEN) == "udpout:127.0.0.1:14560"
    assert mu.parse_endpoint(mu.udpout("udpin:[::1]:5000")) == ("udpout", "::1", 5000)


@pytest.mark.parametrize(("text", "match"), [
    ("127.0.0.1:14560", "unsupported kind"),
    ("tcp:127.0.0.1:5760", "only UDP"),
    ("udpin:127.0.0.1", "HOST:PORT"),
    ("udpin::14560", "no host"),
    ("udpout:host:abc", "not a number"),
    ("udpout:host:0", "outside"),
    ("udpin:host:70000", "outside"),
    ("udpin:[::1:5", "IPv6"),
    ("udpin", "malformed"),
])
def test_parse_endpoint_errors(text: str, match: str) -> None:
    with pytest.raises(mu.EndpointError, match=match):
        mu.parse_endpoint(text)


def test_udp_request_reply_loopback(state: StateMsg, actuator: ActuatorMsg) -> None:
    with mu.MavConnection("udpin:127.0.0.1:0", mm.ATTITUDE_CTRL) as att:
        port = att.link.local_address[1]
        with mu.MavConnection(f"udpout:127.0.0.1:{port}", mm.PLANT) as plant:
            assert att.recv(0.0) == []  # nothing yet; poll does not block
            assert not att.send(mm.heartbeat(mm.ATTITUDE_CTRL))  # no peer known yet
            assert plant.send(*mm.state_messages(state, DT_US))
            got = mm.state_from_messages(att.recv(2.0), DT_US)
            assert got == state
            assert att.send(*mm.actuator_messages(actuator, OMEGA_MAX, DT_US))  # reply to last sender
            cmd = mm.actuator_from_messages(plant.poll(2.0), OMEGA_MAX, DT_US)
            assert cmd == actuator
            # garbage datagram on the same socket is counted, not raised
            raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            try:
                raw.sendto(b"\xfd\x09garbage", ("127.0.0.1", port))
            finally:
                raw.close()
            assert att.recv(2.0) == [] and att.counter.total == 1


def test_udp_recv_timeout_is_honoured() -> None:
    import time

    with mu.UdpLink("udpin:127.0.0.1:0") as link:
        t0 = time.perf_counter()
        assert link.recv(0.05) is None
        assert 0.04 <= time.perf_counter() - t0 < 1.0


def test_udpout_to_closed_port_does_not_raise() -> None:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    with mu.UdpLink(f"udpout:127.0.0.1:{port}") as link:
        link.send(b"x")
        assert link.recv(0.05) is None
        link.send(b"x")


def test_udpin_port_in_use_is_a_clear_error() -> None:
    with mu.UdpLink("udpin:127.0.0.1:0") as a:
        port = a.local_address[1]
        with pytest.raises(mu.EndpointError, match="cannot open"):
            mu.UdpLink(f"udpin:127.0.0.1:{port}")


def test_counter_can_be_shared() -> None:
    c = RejectCounter()
    rx = mc.MavCodec(mm.BRIDGE, c)
    rx.parse(b"\x00\x00")
    assert c.total == 1 and rx.counter is c
