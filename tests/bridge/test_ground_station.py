"""The bridge's ground-station link (issue 22, docs/gcs.md): rate limits per source and in total
before anything is parsed or relayed, and the answers the bridge gives for the vehicle to what it
refuses (unsigned commands: COMMAND_ACK denied and a STATUSTEXT) or what no part of the vehicle
serves (MAVFTP: a NAK). Real UDP sockets on loopback; the clock is the test's."""

from __future__ import annotations

import argparse
import select
import socket
import time
from typing import Any

import pytest

from bridge import mavlink_mapping as mav
from bridge import relay, security
from bridge.mavlink_codec import MavCodec
from bridge.mavlink_mapping import mavlink
from bridge.relay import GroundStation
from foundation.ratelimit import SourceLimiter, TokenBucket
from foundation.scenarios import get

GCS = mav.Component("gcs", 255, mavlink.MAV_COMP_ID_MISSIONPLANNER, mavlink.MAV_TYPE_GCS,
                    mavlink.MAV_AUTOPILOT_INVALID)


class Clock:
    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


class Station:
    """A GroundStation listening on a free loopback port, and ground stations' sockets talking to it."""

    def __init__(self, trust: list[str] | None = None) -> None:
        self.clock = Clock()
        ns = argparse.Namespace(gcs="udpin:127.0.0.1:0", gcs_key=None, gcs_trust=trust or [])
        self.gs = GroundStation(ns, 1000, get("hover").setpoint, clock=self.clock)
        self.up: list[bytes] = []
        self.gs.put_up = self.up.append
        self.addr = self.gs.conn.link.local_address
        self.socks: list[socket.socket] = []

    def client(self) -> socket.socket:
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", 0))
        s.settimeout(2.0)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        self.socks.append(s)
        return s

    def pump(self) -> int:
        """Every datagram waiting, pass after pass (as the loop would); the messages accepted."""
        n = 0
        time.sleep(0.05)  # loopback: what was sent is queued by now
        while select.select([self.gs.conn.link.fileno()], [], [], 0.0)[0]:
            before = sum(self.gs.heard.values())
            self.gs.poll(self.clock.now)  # the bridge's timer
            n += sum(self.gs.heard.values()) - before
        return n

    def close(self) -> None:
        self.gs.close()
        for s in self.socks:
            s.close()


@pytest.fixture
def st() -> Any:
    s = Station()
    yield s
    s.close()


def replies(sock: socket.socket, want: int) -> list[Any]:
    rx = MavCodec(GCS)
    got: list[Any] = []
    while len(got) < want:
        data, _ = sock.recvfrom(65536)
        got += rx.parse(data)
    return got


def test_token_buckets_allow_the_rate_and_the_burst_and_sources_add_up_to_the_total() -> None:
    b = TokenBucket(10.0, 5.0, 0.0)
    assert sum(b.take(0.0) for _ in range(20)) == 5
    assert sum(b.take(1.0) for _ in range(20)) == 5  # refilled to the burst, no more
    assert sum(b.take(1.25) for _ in range(20)) == 2
    lim = SourceLimiter(10.0, 5.0, 12.0, 12.0, max_sources=3)
    assert [sum(lim.allow(src, 0.0) for _ in range(20)) for src in "abc"] == [5, 5, 2]
    assert lim.sources == 3 and sum(lim.allow(src, 0.0) for src in "defg") == 0 and lim.sources == 3
    with pytest.raises(ValueError):
        SourceLimiter(0.0, 5.0, 1.0, 1.0)


def test_a_flood_is_limited_per_source_before_it_is_parsed_and_counted_apart(st: Station) -> None:
    flood, other = st.client(), st.client()
    frame = MavCodec(GCS).pack(mavlink.MAVLink_param_request_list_message(1, 1))
    for _ in range(1000):
        flood.sendto(frame, st.addr)
    assert st.pump() == relay.GCS_BURST and len(st.up) == relay.GCS_BURST
    assert st.gs.counter["gcs_rate_limited"] == 1000 - relay.GCS_BURST
    assert st.gs.conn.codec.counter.accepted == relay.GCS_BURST  # the dropped ones were never parsed
    for _ in range(50):  # another source has its own share
        other.sendto(frame, st.addr)
    assert st.pump() == 50
    st.clock.now += 1.0  # a second later: the rate's worth more
    for _ in range(500):
        flood.sendto(frame, st.addr)
    assert st.pump() == relay.GCS_RATE
    assert st.gs.bytes["in"] == 1550 * len(frame) and st.gs.relayed["up"] == len(st.up)
    # several frames in one datagram count one each
    st.clock.now += 100.0
    flood.sendto(frame * 300, st.addr)
    assert st.pump() == relay.GCS_BURST
    # a pass takes at most GCS_PER_PASS datagrams; the rest wait in the socket for the next pass
    st.clock.now += 100.0
    for _ in range(relay.GCS_PER_PASS + 10):
        flood.sendto(b"\xfe\x00", st.addr)  # junk: limited first, then refused by the parser
    time.sleep(0.05)
    st.gs.recv()
    assert select.select([st.gs.conn.link.fileno()], [], [], 0.0)[0]


def test_many_sources_add_up_to_the_total_limit(st: Station) -> None:
    frame = MavCodec(GCS).pack(mavlink.MAVLink_param_request_read_message(1, 1, b"AF_MASS", -1))
    socks = [st.client() for _ in range(6)]
    for _ in range(60):
        for s in socks:
            s.sendto(frame, st.addr)
    assert st.pump() == relay.GCS_TOTAL_BURST
    assert st.gs.counter["gcs_rate_limited"] == 360 - relay.GCS_TOTAL_BURST


def test_an_unsigned_arm_is_denied_with_a_reason_and_mavftp_is_not_supported(st: Station) -> None:
    gcs = st.client()
    arm = mavlink.MAVLink_command_long_message(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
    gcs.sendto(MavCodec(GCS).pack(arm), st.addr)
    st.pump()
    ack, text = replies(gcs, 2)
    assert (ack.get_srcSystem(), ack.get_srcComponent()) == (1, 1)  # the vehicle's answer
    assert (ack.command, ack.result, ack.target_system, ack.target_component) == \
        (mavlink.MAV_CMD_COMPONENT_ARM_DISARM, mavlink.MAV_RESULT_DENIED, GCS.system_id, GCS.component_id)
    assert text.get_type() == "STATUSTEXT" and "unsigned" in text.text and text.severity == \
        mavlink.MAV_SEVERITY_WARNING
    assert st.up == [] and st.gs.counter.counts() == {"mavlink_unsigned_command": 1}
    # a second one within GCS_TEXT_S: the ACK only; after it, a STATUSTEXT again
    cmd_int = mavlink.MAVLink_command_int_message(1, 1, 0, mavlink.MAV_CMD_DO_REPOSITION, 0, 0, 0, 0, 0, 0, 0, 0, 0)
    gcs.sendto(MavCodec(GCS).pack(cmd_int), st.addr)
    st.pump()
    [ack] = replies(gcs, 1)
    assert (ack.command, ack.result) == (mavlink.MAV_CMD_DO_REPOSITION, mavlink.MAV_RESULT_DENIED)
    st.clock.now += relay.GCS_TEXT_S
    gcs.sendto(MavCodec(GCS).pack(arm), st.addr)
    st.pump()
    assert [m.get_type() for m in replies(gcs, 2)] == ["COMMAND_ACK", "STATUSTEXT"]
    # MAVFTP (MAVProxy's parameter download opens @PARAM/param.pck): NAK "unknown command", not relayed
    req = bytearray(251)
    req[0:2] = (7).to_bytes(2, "little")
    req[2], req[3], req[4] = 0, 4, 16  # session 0, OpenFileRO, 16 bytes of name
    req[12:28] = b"@PARAM/param.pck"
    gcs.sendto(MavCodec(GCS).pack(mavlink.MAVLink_file_transfer_protocol_message(0, 1, 1, list(req))), st.addr)
    st.pump()
    [nak] = replies(gcs, 1)
    p = bytes(nak.payload)
    assert (nak.get_srcSystem(), nak.get_srcComponent(), nak.target_system, nak.target_component) == \
        (1, 1, GCS.system_id, GCS.component_id)
    assert (int.from_bytes(p[0:2], "little"), p[2], p[3], p[4], p[5], p[12]) == \
        (8, 0, mav.FTP_OP_NAK, 1, 4, mav.FTP_ERR_UNKNOWN_COMMAND)
    # a query the vehicle serves on no link (MAVProxy's GET_HOME_POSITION): UNSUPPORTED, no STATUSTEXT
    st.clock.now += relay.GCS_TEXT_S
    home = mavlink.MAVLink_command_long_message(1, 1, mavlink.MAV_CMD_GET_HOME_POSITION, 0, 0, 0, 0, 0, 0, 0, 0)
    gcs.sendto(MavCodec(GCS).pack(home), st.addr)
    st.pump()
    [ack] = replies(gcs, 1)
    assert (ack.command, ack.result) == (mavlink.MAV_CMD_GET_HOME_POSITION, mavlink.MAV_RESULT_UNSUPPORTED)
    assert st.up == [] and st.gs.answered == {"command_denied": 3, "command_unsupported": 1, "statustext": 2,
                                              "ftp_nak": 1}
    assert st.gs.counter.counts() == {"mavlink_unsigned_command": 3}  # MAVFTP and queries answered, not refused
    st.clock.now += relay.GCS_TEXT_S  # another vehicle-moving message: refused, counted, explained
    gcs.sendto(MavCodec(GCS).pack(mavlink.MAVLink_set_mode_message(1, 1, 0)), st.addr)
    st.pump()
    [text] = replies(gcs, 1)
    assert "SET_MODE denied" in text.text and st.gs.counter.counts() == {"mavlink_unsigned_command": 4}
    assert st.gs.record()["gcs_heard"] == {"COMMAND_LONG": 3, "COMMAND_INT": 1, "FILE_TRANSFER_PROTOCOL": 1}
    gcs.settimeout(0.3)
    with pytest.raises(TimeoutError):  # nothing more: the UNSUPPORTED came alone
        replies(gcs, 1)


def test_a_trusted_address_steers_unsigned_every_other_is_denied_and_counted() -> None:
    """``--gcs-trust`` (issue 23): the frames of a trusted address go up marked trusted, commands and
    all; the same command from another port of the host is denied and counted, as ever."""
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    probe.bind(("127.0.0.1", 0))
    port = probe.getsockname()[1]
    probe.close()
    st = Station([f"127.0.0.1:{port}"])
    try:
        assert "TRUSTED to steer unsigned: 127.0.0.1:" + str(port) in st.gs.describe()
        trusted = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        trusted.bind(("127.0.0.1", port))
        st.socks.append(trusted)
        other = st.client()
        takeoff = mavlink.MAVLink_command_long_message(1, 1, mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, float("nan"),
                                                       0, 0, float("nan"))
        count = mavlink.MAVLink_mission_count_message(1, 1, 2)
        trusted.sendto(MavCodec(GCS).pack(takeoff, count), st.addr)
        st.pump()
        assert [u[0] for u in st.up] == [mav.UP_TRUSTED, mav.UP_TRUSTED] and st.gs.counter.counts() == {}
        assert [m.get_type() for m in MavCodec(GCS).parse(st.up[0][1:])] == ["COMMAND_LONG"]
        other.sendto(MavCodec(GCS).pack(takeoff, count), st.addr)
        st.pump()
        assert len(st.up) == 2 and st.gs.counter.counts() == {"mavlink_unsigned_command": 2}
        assert sorted(m.get_type() for m in replies(other, 2)) == ["COMMAND_ACK", "STATUSTEXT"]
        rec = st.gs.record()
        assert rec["gcs_trust"] == [f"127.0.0.1:{port}"] and rec["gcs_trusted"] == {"datagrams": 1, "relayed": 2}
    finally:
        st.close()


@pytest.mark.parametrize(("text", "want"), [("127.0.0.1", ("127.0.0.1", None)), ("10.0.0.2:14550", ("10.0.0.2", 14550)),
                                            ("::1", ("::1", None)), ("[::1]:14550", ("::1", 14550))])
def test_trusted_addresses_are_ip_addresses(text: str, want: tuple[str, int | None]) -> None:
    assert security.parse_trust(text) == want


@pytest.mark.parametrize("text", ["localhost", "127.0.0.1:0", "127.0.0.1:99999", "1.2.3", "[::1]x"])
def test_a_trusted_address_that_is_none_is_a_usage_error(text: str) -> None:
    with pytest.raises(security.TrustError):
        security.parse_trust(text)
