"""The flight logs on synthetic records: flight.tlog read back with pymavlink's own reader,
flight.mcap with the ``mcap`` package's reader (not our code), and ``quadcascade log``."""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from pymavlink import mavutil

from bridge import mavlink_mapping as mav
from bridge.mavlink_codec import MavCodec, Signing
from bridge.messages import StateMsg
from bridge.relay import GroundStation
from bridge.tlog import TelemetryLog, frames, type_name
from foundation import hops, scenarios
from foundation.config import Config
from foundation.hops import HopLog
from foundation.state import NX
from quadcascade import cli, flightlog
from quadcascade.result import RunResult

T0_US = 1_760_000_000_000_000  #: a UNIX time, us


def hover(tick: int, dt: float) -> np.ndarray:
    """A state moving along x at 1 m/s, yawing at 0.5 rad/s, 1 m up (NED z = -1)."""
    t, yaw = tick * dt, 0.5 * tick * dt
    x = np.zeros(NX)
    x[0:3] = (t, 0.2, -1.0)
    x[3] = 1.0
    x[6:10] = (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2))
    x[12] = 0.5
    return x


# --------------------------------------------------------------------------------------------
# flight.tlog


def test_frames_splits_a_datagram_of_signed_and_unsigned_frames() -> None:
    plain = MavCodec(mav.ATTITUDE_CTRL)
    signed = MavCodec(mav.ATTITUDE_CTRL, signing=Signing(bytes(range(32)), 7))
    state = StateMsg(5, 0, hover(5, 0.001))
    msgs = mav.gcs_telemetry(state, 1000, scenarios.get("step").setpoint)
    for codec in (plain, signed):
        data = codec.pack(*msgs)
        got = list(frames(data))
        assert [type_name(i) for i, _ in got] == [m.get_type() for m in msgs]
        assert b"".join(f for _, f in got) == data  # whole frames, nothing left over
    data = plain.pack(*msgs)
    assert list(frames(data[:-3])) == list(frames(data))[:-1]  # a cut frame is dropped
    assert list(frames(b"\x00" + data)) == []  # a byte that starts no frame ends the walk


def test_the_tlog_reads_back_with_pymavlinks_reader_counts_times_and_rates(tmp_path: Path) -> None:
    """Two seconds of the ground-station stream at 20 Hz and 1 Hz, stamped by hand: pymavlink reads every
    message back with its stamp."""
    dt_us, setpoint = 1000, scenarios.get("step").setpoint
    codec = MavCodec(mav.ATTITUDE_CTRL)
    log = TelemetryLog(tmp_path / "flight.tlog")
    for i in range(40):  # 20 Hz telemetry of the newest state
        tick = 50 * i
        log.write(codec.pack(*mav.gcs_telemetry(StateMsg(tick, 0, hover(tick, 1e-3)), dt_us, setpoint)),
                  now_us=T0_US + 50_000 * i)
        if i % 20 == 0:
            log.write(MavCodec(mav.BRIDGE).pack(mav.heartbeat(mav.BRIDGE)), now_us=T0_US + 50_000 * i + 10)
    log.close()
    assert log.record()["messages"] == {"HEARTBEAT": 2, "ATTITUDE": 40, "LOCAL_POSITION_NED": 40,
                                        "ATTITUDE_QUATERNION": 40, "GLOBAL_POSITION_INT": 40,
                                        "POSITION_TARGET_LOCAL_NED": 40}
    assert log.record()["span_s"] == pytest.approx(1.95)
    conn = mavutil.mavlink_connection(str(tmp_path / "flight.tlog"))
    seen: dict[str, list[float]] = {}
    boot: list[int] = []
    while (m := conn.recv_match()) is not None:
        seen.setdefault(m.get_type(), []).append(m._timestamp)
        if m.get_type() == "ATTITUDE":
            boot.append(m.time_boot_ms)
            assert m.get_srcSystem() == 1 and m.get_srcComponent() == 1
    conn.close()
    assert {k: len(v) for k, v in seen.items()} == log.record()["messages"]
    att = np.array(seen["ATTITUDE"])
    assert np.abs(att - (T0_US + 50_000 * np.arange(40)) / 1e6).max() < 1e-6  # the stamps (float64 of s)
    assert boot == [50 * i for i in range(40)]  # the states' simulation time
    stats = flightlog.tlog_stats(tmp_path / "flight.tlog")
    assert stats["ATTITUDE 1/1"]["count"] == 40 and stats["HEARTBEAT 1/191"]["count"] == 2
    lines = flightlog.summary(tmp_path / "flight.tlog")
    assert "202 messages of 6 types over 1.95 s" in lines[0]
    row = next(ln for ln in lines if ln.split()[:2] == ["ATTITUDE", "1/1"])
    assert row.split()[2:] == ["40", "20.00"]


def test_the_ground_station_stream_without_a_ground_station_goes_to_the_log_only(tmp_path: Path) -> None:
    """No --gcs: no socket, and the telemetry, the bridge's heartbeat and the vehicle's gcs/down frames
    are all in the log as component 1 (191 for the bridge's own heartbeat)."""
    log = TelemetryLog(tmp_path / "flight.tlog")
    gs = GroundStation(argparse.Namespace(gcs=None, gcs_key=None), 1000, scenarios.get("step").setpoint, log)
    gs.telemetry([StateMsg(100, 0, hover(100, 1e-3))])
    gs.telemetry([StateMsg(101, 0, hover(101, 1e-3))])  # within 50 ms of the first: not sent
    gs.beat(0.0)
    vehicle = MavCodec(mav.ATTITUDE_CTRL)
    gs.on_down([vehicle.pack(mav.heartbeat(mav.ATTITUDE_CTRL))])
    log.close()
    assert log.record()["messages"] == {"HEARTBEAT": 2, "ATTITUDE": 1, "LOCAL_POSITION_NED": 1,
                                        "ATTITUDE_QUATERNION": 1, "GLOBAL_POSITION_INT": 1,
                                        "POSITION_TARGET_LOCAL_NED": 1}
    conn = mavutil.mavlink_connection(str(tmp_path / "flight.tlog"))
    got = []
    while (m := conn.recv_match()) is not None:
        got.append((m.get_type(), m.get_srcComponent()))
    assert ("HEARTBEAT", 191) in got and ("HEARTBEAT", 1) in got and ("ATTITUDE", 1) in got
    assert gs.relayed["down"] == 1


# --------------------------------------------------------------------------------------------
# flight.mcap


@pytest.fixture()
def record(tmp_path: Path, cfg: Config) -> tuple[RunResult, Path]:
    """One second of a synthetic flight and the stages' records beside it."""
    dt, n = cfg.sim.dt, 1000
    ticks = np.arange(n + 1)
    X = np.array([hover(int(k), dt) for k in ticks])
    omega = np.full((n, 4), 0.5 * cfg.airframe.omega_max) + np.arange(n)[:, None] * 1e-3
    p_ref, _ = scenarios.get("step").setpoint(ticks * dt)
    r = RunResult(scenario="step", controller="cascade", config=cfg, seed=0, sigma=0.0, preview=True, ticks=ticks,
                  t=ticks * dt, X=X, P_ref=p_ref, U=np.zeros((n, 4)), omega=omega)
    cmd_ticks = np.arange(0, n, cfg.ticks_a)
    np.savez(tmp_path / "attitude.npz", ticks=cmd_ticks, U=np.column_stack([np.full(len(cmd_ticks), 9.81),
                                                                             np.zeros((len(cmd_ticks), 3))]))
    samples = np.arange(0, n, cfg.ticks_p)
    N = cfg.position.N
    Xp = np.array([[hover(int(k) + j * cfg.ticks_p, dt) for j in range(N + 1)] for k in samples])
    np.savez(tmp_path / "position.npz", ticks=samples, h=np.full(len(samples), cfg.position.h),
             solve_ms=np.linspace(1, 2, len(samples)), flags=np.zeros(len(samples), dtype=np.int64), X=Xp)
    plant_in, att = HopLog(hops.PLANT_IN), HopLog(hops.ATTITUDE)
    for k in cmd_ticks[1:]:
        plant_in.add(k, 800.0, 20.0)
        att.add(k, 300.0, 10.0, 150.0, 5.0, 5.0)
    plant_in.save(tmp_path / "plant.in.hops.npz")
    att.save(tmp_path / "attitude.hops.npz")
    return r, tmp_path


def read_mcap(path: Path) -> tuple[dict[str, tuple[str, str]], dict[str, list[tuple[int, bytes]]]]:
    """Topic -> (schema name, message encoding) and topic -> [(log time, data)], by the mcap package's reader."""
    channels: dict[str, tuple[str, str]] = {}
    messages: dict[str, list[tuple[int, bytes]]] = {}
    with path.open("rb") as f:
        for schema, channel, message in make_reader(f).iter_messages():
            channels[channel.topic] = (schema.name if schema else "", channel.message_encoding)
            messages.setdefault(channel.topic, []).append((message.log_time, message.data))
    return channels, messages


def test_the_mcap_has_every_channel_and_a_message_per_sample_at_its_tick(record: tuple[RunResult, Path],
                                                                         cfg: Config) -> None:
    r, folder = record
    events = ["tick 250 (t = 0.250 s): the flight controller was disarmed", "the plant reports: complete"]
    counts = flightlog.write_mcap(folder / "flight.mcap", r, folder, events, {"ok": True, "reasons": []})
    channels, messages = read_mcap(folder / "flight.mcap")
    assert set(channels) == set(flightlog.TOPICS)
    assert {t: len(v) for t, v in messages.items()} == counts
    assert channels["/vehicle/pose"] == ("foxglove.PoseInFrame", "protobuf")
    assert channels["/position/prediction/path"] == ("foxglove.SceneUpdate", "protobuf")
    assert channels["/events"] == ("foxglove.Log", "protobuf")
    assert channels["/vehicle/state"] == ("quadcascade.State", "json")
    n_ticks, n_cmd, n_pos = len(r.ticks), len(r.ticks[:-1:cfg.ticks_a]), len(range(0, 1000, cfg.ticks_p))
    assert counts["/vehicle/state"] == counts["/vehicle/pose"] == counts["/setpoint"] == n_ticks
    assert counts["/tf"] == n_ticks + 1  # and the static world -> ned
    assert counts["/plant/motors"] == n_ticks - 1
    assert counts["/attitude/command"] == n_cmd and counts["/latency"] == n_cmd - 1
    assert counts["/position/prediction"] == counts["/position/prediction/path"] == n_pos == 4  # one per sample
    assert counts["/events"] == 3  # two events and the verdict
    dt_ns = cfg.sim.dt_us * 1000
    state = messages["/vehicle/state"]
    assert [t for t, _ in state] == [k * dt_ns for k in r.ticks]  # log times from the ticks
    s = json.loads(state[500][1])
    assert s["tick"] == 500 and s["position"] == {"x": r.X[500, 0], "y": r.X[500, 1], "z": r.X[500, 2]}
    assert s["attitude"]["yaw"] == pytest.approx(0.25) and s["attitude"]["roll"] == pytest.approx(0.0, abs=1e-12)
    pred = [json.loads(d) for _, d in messages["/position/prediction"]]
    assert [p["tick"] for p in pred] == [0, cfg.ticks_p, 2 * cfg.ticks_p, 3 * cfg.ticks_p]
    assert len(pred[1]["position"]) == cfg.position.N + 1 and pred[1]["position"][1]["x"] == pytest.approx(
        (cfg.ticks_p + cfg.ticks_p) * cfg.sim.dt)
    assert [t for t, _ in messages["/events"]] == [250 * dt_ns, 1000 * dt_ns, 1000 * dt_ns]  # no tick: at the end
    lat = json.loads(messages["/latency"][0][1])
    assert lat == {"tick": cfg.ticks_a, "t": cfg.ticks_a * cfg.sim.dt, "control_us": 820.0,
                   "attitude_arrive_us": 300.0, "attitude_compute_us": 150.0}


def test_the_mcap_is_the_same_bytes_for_the_same_record(record: tuple[RunResult, Path]) -> None:
    r, folder = record
    flightlog.write_mcap(folder / "a.mcap", r, folder)
    flightlog.write_mcap(folder / "b.mcap", r, folder)
    assert read_mcap(folder / "a.mcap") == read_mcap(folder / "b.mcap")


def test_an_mcap_without_the_stages_records_has_the_plants_channels(record: tuple[RunResult, Path]) -> None:
    r, folder = record
    for f in ("attitude.npz", "position.npz", "plant.in.hops.npz", "attitude.hops.npz"):
        (folder / f).unlink()
    counts = flightlog.write_mcap(folder / "flight.mcap", r, folder)
    assert set(counts) == {"/tf", "/vehicle/pose", "/vehicle/state", "/setpoint", "/plant/motors"}


# --------------------------------------------------------------------------------------------
# quadcascade log FILE


def test_log_summarises_an_mcap(record: tuple[RunResult, Path], capfd: pytest.CaptureFixture[str]) -> None:
    r, folder = record
    counts = flightlog.write_mcap(folder / "flight.mcap", r, folder)
    assert cli.main(["log", str(folder / "flight.mcap")]) == 0
    out = capfd.readouterr().out.splitlines()
    assert f"{sum(counts.values())} messages on {len(counts)} channels, log time 0.000 .. 1.000 s" in out[0]
    rows = {ln.split()[0]: ln.split()[1:] for ln in out[2:]}
    assert rows["/position/prediction"] == ["quadcascade.Prediction", "json", "4"]
    assert rows["/vehicle/pose"] == ["foxglove.PoseInFrame", "protobuf", "1001"]


@pytest.mark.parametrize(("name", "content", "says"), [
    ("missing.tlog", None, "no such file"),
    ("flight.csv", b"a,b\n", "unknown log kind '.csv'"),
    ("junk.mcap", b"{not an mcap}", "cannot read it as mcap"),
    ("junk.tlog", b"\x00" * 64, "no MAVLink messages"),
    ("empty.tlog", b"", "no MAVLink messages"),
])
def test_log_refuses_a_bad_file_in_one_line_with_exit_2(tmp_path: Path, capfd: pytest.CaptureFixture[str],
                                                        name: str, content: bytes | None, says: str) -> None:
    path = tmp_path / name
    if content is not None:
        path.write_bytes(content)
    assert cli.main(["log", str(path)]) == 2
    err = capfd.readouterr().err
    assert err.count("\n") == 1 and err.startswith("quadcascade log: error: ") and says in err, err


def test_signed_frames_are_logged_as_sent_and_read_back_without_the_key(tmp_path: Path) -> None:
    """--gcs-key: the stream is signed; the tlog keeps the signatures, and a reader without the key reads it."""
    codec = MavCodec(mav.ATTITUDE_CTRL, signing=Signing(bytes(range(32)), 3))
    log = TelemetryLog(tmp_path / "flight.tlog")
    for i in range(5):
        log.write(codec.pack(*mav.gcs_telemetry(StateMsg(i, 0, hover(i, 1e-3)), 1000, scenarios.get("step").setpoint)),
                  now_us=T0_US + i)
    log.close()
    conn = mavutil.mavlink_connection(str(tmp_path / "flight.tlog"))
    got = []
    while (m := conn.recv_match()) is not None:
        got.append(m.get_type())
    assert got == list(mav.TELEMETRY) * 5
    data, i, flags = (tmp_path / "flight.tlog").read_bytes(), 0, []
    while i < len(data):  # the records: 8 bytes of time, then the frame as sent (its signature kept)
        _, frame = next(frames(data[i + 8:]))
        flags.append(frame[2])
        i += 8 + len(frame)
    assert len(flags) == 5 * len(mav.TELEMETRY) and all(f & 0x01 for f in flags)
