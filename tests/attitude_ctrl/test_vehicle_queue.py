"""The ground station's share of the attitude stage's 2 ms loop (issue 22, docs/gcs.md): the bounded
gcs/up queue, the per-pass quota and the paced parameter lists of :mod:`attitude_ctrl.vehicle`.

The clock is the test's (``now`` in s): every bound is a count, never a time measured here.
"""

from __future__ import annotations

from typing import Any

import pytest

from attitude_ctrl import vehicle
from attitude_ctrl.vehicle import GCS_PACE_S, GCS_PER_PASS, GCS_QUEUE, PARAM_LIST_S, Vehicle, VehicleQueue
from bridge import mavlink_mapping as mav
from bridge.mavlink_codec import MavCodec
from bridge.mavlink_mapping import mavlink
from foundation.config import Config

GCS = mav.Component("gcs", 255, mavlink.MAV_COMP_ID_MISSIONPLANNER, mavlink.MAV_TYPE_GCS,
                    mavlink.MAV_AUTOPILOT_INVALID)
OTHER = mav.Component("qgc", 254, mavlink.MAV_COMP_ID_MISSIONPLANNER, mavlink.MAV_TYPE_GCS,
                      mavlink.MAV_AUTOPILOT_INVALID)
TICK_S = 0.002  #: one pass per attitude tick (h_a)


def up(m: Any, sender: mav.Component = GCS, signed: bool = False) -> bytes:
    """The gcs/up payload the bridge makes of ``m``."""
    return bytes([mav.UP_SIGNED if signed else 0]) + MavCodec(sender).pack(m)


LIST = up(mavlink.MAVLink_param_request_list_message(1, 1))


def values(downs: list[bytes]) -> list[Any]:
    rx = MavCodec(GCS)
    return [m for d in downs for m in rx.parse(d)]


@pytest.fixture
def v() -> Vehicle:
    return Vehicle(Config())


def test_a_parameter_list_is_paced_and_a_repeat_while_it_is_sent_neither_restarts_nor_doubles_it(v: Vehicle) -> None:
    n = len(v.params)
    assert v.receive(LIST, now=0.0) == [] and v.listing  # nothing at once: the values come paced
    downs = []
    for k in range(10):
        if k < 3:
            assert v.receive(LIST, now=k * GCS_PACE_S) == []  # repeats while the list is being sent
        chunk = v.paced(k * GCS_PACE_S)
        if chunk is not None:
            downs.append(chunk)
            assert len(values([chunk])) <= vehicle.PARAMS_PER_DATAGRAM
    got = values(downs)
    assert [m.param_index for m in got] == list(range(n)) and {m.param_count for m in got} == {n}
    assert len(downs) == -(-n // vehicle.PARAMS_PER_DATAGRAM) and not v.listing
    # asked again once it was sent, before PARAM_LIST_S: once more, PARAM_LIST_S after the first start
    v.receive(LIST, now=0.5)
    v.receive(LIST, now=0.6)
    assert v.paced(0.7) is None and v.listing
    again = [c for t in (PARAM_LIST_S, PARAM_LIST_S + 0.01, PARAM_LIST_S + 0.02, PARAM_LIST_S + 0.03)
             if (c := v.paced(t)) is not None]
    assert [m.param_index for m in values(again)] == list(range(n))
    assert v.paced(10.0) is None and not v.listing  # done and its time passed: forgotten
    assert v.handled["PARAM_REQUEST_LIST"] == 6 and v.counter.total == 0


def test_sources_get_a_list_each_up_to_a_bound_and_share_the_pace(v: Vehicle) -> None:
    n = len(v.params)
    v.receive(LIST, now=0.0)
    v.receive(up(mavlink.MAVLink_param_request_list_message(1, 0), OTHER), now=0.0)
    chunks = [c for k in range(20) if (c := v.paced(k * GCS_PACE_S)) is not None]
    assert all(len(values([c])) <= vehicle.PARAMS_PER_DATAGRAM for c in chunks)
    got = values(chunks)
    assert len(got) == 2 * n and sorted(m.param_index for m in got) == sorted(list(range(n)) * 2)
    for system in range(vehicle.MAX_PARAM_LISTS + 3):  # many senders at once: at most MAX_PARAM_LISTS lists
        sender = mav.Component("g", 100 + system, 190, mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID)
        v.receive(up(mavlink.MAVLink_param_request_list_message(1, 1), sender), now=5.0)
    assert v.counter.counts() == {"gcs_busy": 3}
    # once those lists are sent and their time has passed, new sources are served again
    while v.paced(5.0) is not None:
        pass
    v.receive(up(mavlink.MAVLink_param_request_list_message(1, 1), OTHER), now=5.0 + PARAM_LIST_S)
    assert v.counter.counts() == {"gcs_busy": 3} and v.listing


def test_the_queue_is_bounded_and_each_pass_answers_a_quota(v: Vehicle) -> None:
    out: list[bytes] = []
    q = VehicleQueue(v, out.append)
    read = up(mavlink.MAVLink_param_request_read_message(1, 1, b"AF_MASS", -1))
    q.push([read] * (GCS_QUEUE + 30))
    assert len(q.inbox) == GCS_QUEUE and v.counter.counts() == {"gcs_queue_full": 30}
    q.serve(0.0, 10)
    assert q.served == GCS_PER_PASS and len(out) == GCS_PER_PASS and len(q.inbox) == GCS_QUEUE - GCS_PER_PASS
    passes = 1
    while q.inbox:
        q.serve(passes * TICK_S, 10)
        passes += 1
    assert passes == -(-GCS_QUEUE // GCS_PER_PASS) and len(out) == GCS_QUEUE


def test_a_flood_of_parameter_lists_costs_a_bounded_share_and_sends_what_one_list_a_second_needs(v: Vehicle) -> None:
    """Issue 22's flood at the vehicle (2000 PARAM_REQUEST_LIST/s for 5 s, as many as the bridge
    would let through and more): each pass answers at most GCS_PER_PASS payloads and one paced
    payload; the values out are at most one list a second (the parameter protocol's own need)."""
    out: list[bytes] = []
    q = VehicleQueue(v, out.append)
    n, seconds = len(v.params), 5
    per_pass = []
    bytes_in = 0
    for k in range(round(seconds / TICK_S)):
        now = k * TICK_S
        q.push([LIST] * 4)  # 2000/s at one pass per 2 ms
        bytes_in += 4 * len(LIST)
        before, served = len(out), q.served
        q.serve(now, k)
        per_pass.append((q.served - served, len(out) - before))
    assert max(p for p, _ in per_pass) <= GCS_PER_PASS and max(o for _, o in per_pass) <= 1
    got = values(out)
    assert {m.get_type() for m in got} == {"PARAM_VALUE"}
    lists = len(got) / n
    assert lists <= seconds / PARAM_LIST_S + 1, lists  # one list a second at most, whatever the requests
    assert sorted(m.param_index for m in got[:n]) == list(range(n))  # the first is complete
    bytes_out = sum(map(len, out))
    print(f"\nflood at the vehicle: {bytes_in} B in, {bytes_out} B out ({bytes_out / bytes_in:.2f}), "
          f"{lists:g} lists, queue-full drops {v.counter['gcs_queue_full']}")
    assert bytes_out < bytes_in


def test_mavftp_and_unsigned_commands_are_answered(v: Vehicle) -> None:
    req = bytearray(251)
    req[0:2] = (41).to_bytes(2, "little")
    req[2], req[3] = 3, 4  # session 3, OpenFileRO
    [nak] = values(v.receive(up(mavlink.MAVLink_file_transfer_protocol_message(0, 1, 1, list(req)))))
    p = bytes(nak.payload)
    assert (nak.target_system, nak.target_component) == (GCS.system_id, GCS.component_id)
    assert (int.from_bytes(p[0:2], "little"), p[2], p[3], p[4], p[5], p[12]) == \
        (42, 3, mav.FTP_OP_NAK, 1, 4, mav.FTP_ERR_UNKNOWN_COMMAND)
    arm = mavlink.MAVLink_command_long_message(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
    ack, text = values(v.receive(up(arm)))
    assert ack.result == mavlink.MAV_RESULT_DENIED and "unsigned" in text.text
