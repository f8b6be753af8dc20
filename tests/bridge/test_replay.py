"""No replay across runs (issue 22): a fresh receiver accepts a signed stream only from a timestamp
after its own start, so a command captured in one run and sent into the next, with the same key,
is refused and counted (``mavlink_replay``); the old rule accepted any stream at most 60 s older."""

from __future__ import annotations

import os
import time

import pytest

from bridge import mavlink_codec as mc
from bridge import mavlink_mapping as mm
from bridge.mavlink_mapping import mavlink

GCS = mm.Component("gcs", 255, mavlink.MAV_COMP_ID_MISSIONPLANNER, mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID)
FORCED_DISARM = mavlink.MAVLink_command_long_message(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0.0, 21196.0,
                                                     0, 0, 0, 0, 0)
#: through pymavlink's parser (COMMAND_LONG) and through the hot path (HIL_ACTUATOR_CONTROLS, a FAST_IDS message)
MESSAGES = {"command": FORCED_DISARM,
            "actuator": mavlink.MAVLink_hil_actuator_controls_message(1, [0.5] * 16, 0, 0)}


def receiver(key: bytes) -> mc.MavCodec:
    return mc.MavCodec(mm.BRIDGE, signing=mc.Signing(key, 0))


def later() -> None:
    """Let the signing clock (10 us steps) move on."""
    time.sleep(0.002)


@pytest.mark.parametrize("kind", sorted(MESSAGES))
def test_a_signed_frame_captured_in_one_run_is_refused_by_the_next(kind: str) -> None:
    key = os.urandom(32)
    first_run = receiver(key)
    later()
    sender = mc.MavCodec(GCS, signing=mc.Signing(key, 7))
    captured = sender.pack(MESSAGES[kind])
    assert len(first_run.parse(captured)) == 1  # accepted where it was sent
    later()
    next_run = receiver(key)  # the same key (the ground-station key, compose's kept vehicle key)
    assert next_run.parse(captured) == []
    assert next_run.counter["mavlink_replay"] == 1 and next_run.counter.accepted == 0
    later()
    fresh = mc.MavCodec(GCS, signing=mc.Signing(key, 7)).pack(MESSAGES[kind])  # the ground station of this run
    assert len(next_run.parse(fresh)) == 1
    assert next_run.parse(captured) == [] and next_run.counter["mavlink_replay"] == 2  # still older than its stream


@pytest.mark.parametrize("kind", sorted(MESSAGES))
def test_a_stream_that_starts_before_the_receiver_is_refused_however_recent(kind: str) -> None:
    key = os.urandom(32)
    rx = receiver(key)
    forger = mavlink.MAVLink(None, GCS.system_id, GCS.component_id)  # pymavlink's own signer: any timestamp
    sg = forger.signing
    sg.secret_key, sg.link_id, sg.sign_outgoing = key, 7, True
    sg.timestamp = rx.since - 30 * 100_000  # 30 s before the receiver started: the old 60 s rule took it
    assert rx.parse(MESSAGES[kind].pack(forger)) == [] and rx.counter["mavlink_replay"] == 1
    sg.timestamp = rx.since + 1  # the same stream from just after the receiver's start: accepted
    assert len(rx.parse(MESSAGES[kind].pack(forger))) == 1
