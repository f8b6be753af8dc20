"""The flight logs of a distributed run (docs/logs.md), read back with their formats' own readers:
``flight.tlog`` with pymavlink's ``mavutil.mavlink_connection``, ``flight.mcap`` with the ``mcap``
package's reader, both summarised by ``quadcascade log``. Marked slow: the four services fly.
"""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from pymavlink import mavutil

from bridge import mavlink_mapping as mav
from bridge.tlog import frames
from foundation.config import Config
from foundation.runargs import RunSpec
from quadcascade import flightlog
from quadcascade.launch import run

pytestmark = pytest.mark.slow

DURATION = 3.0


def tlog_messages(path: Path) -> list[tuple[float, object]]:
    """(stamp, message) of every message in a tlog, by pymavlink's reader."""
    conn = mavutil.mavlink_connection(str(path))
    out = []
    while (m := conn.recv_match()) is not None:
        out.append((m._timestamp, m))
    conn.close()
    return out


def tlog_frames(path: Path) -> list[bytes]:
    """The raw frames of a tlog (each after its 8-byte stamp)."""
    data, out, i = path.read_bytes(), [], 0
    while i < len(data):
        got = next(frames(data[i + 8:]), None)
        assert got is not None, f"no frame after the stamp at byte {i}"
        out.append(got[1])
        i += 8 + len(got[1])
    return out


def test_a_lockstep_run_writes_both_logs_as_flown(tmp_path: Path, cfg: Config) -> None:
    """A lockstep run with a ground station listening: flight.tlog holds exactly the frames the ground
    station received, at the bridge's rates; flight.mcap one state per tick, one prediction per position
    sample, one command per attitude step."""
    gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gcs.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
    gcs.bind(("127.0.0.1", 0))
    gcs.settimeout(0.2)
    received: list[bytes] = []
    done = threading.Event()

    def listen() -> None:
        while not done.is_set():
            try:
                data = gcs.recv(65535)
            except TimeoutError:
                continue
            received.extend(f for _, f in frames(data))

    listener = threading.Thread(target=listen, daemon=True)
    listener.start()
    out = tmp_path / "run"
    try:
        m = run(RunSpec(scenario="step", mode="lockstep", duration=DURATION), out,
                extra={"bridge": ["--gcs", f"udpout:127.0.0.1:{gcs.getsockname()[1]}"]})
    finally:
        done.set()
        listener.join(5)
        gcs.close()
    assert m["verdict"]["ok"], m["verdict"]
    assert {str(out / flightlog.TLOG), str(out / flightlog.MCAP)} <= set(m["files"])

    # flight.tlog: pymavlink's reader; what the ground station got, frame for frame
    msgs = tlog_messages(out / flightlog.TLOG)
    logged = tlog_frames(out / flightlog.TLOG)
    assert len(msgs) == len(logged) and received == logged
    by: dict[tuple[str, int], list[float]] = {}
    for t, msg in msgs:
        by.setdefault((msg.get_type(), msg.get_srcComponent()), []).append(t)
    counts = {k: len(v) for k, v in by.items()}
    print(f"flight.tlog: {sorted(counts.items())}")
    telemetry = [(name, 1) for name in ("ATTITUDE", "ATTITUDE_QUATERNION", "LOCAL_POSITION_NED",
                                        "POSITION_TARGET_LOCAL_NED")]
    assert len({counts.get(k, 0) for k in telemetry}) == 1 and counts[telemetry[0]] >= 2  # one bundle at a time
    assert counts[("HEARTBEAT", 1)] >= 1 and counts[("SYS_STATUS", 1)] >= 1  # the attitude stage's gcs/down
    assert counts[("HEARTBEAT", mav.BRIDGE.component_id)] >= 1  # the bridge's own
    assert m["logs"]["tlog"]["messages"] == {
        name: sum(n for (t, _), n in counts.items() if t == name) for name in {t for t, _ in counts}}
    for key, hz in (*((k, mav.TELEMETRY_HZ) for k in telemetry), (("HEARTBEAT", mav.BRIDGE.component_id), 1.0)):
        t = by[key]
        if len(t) > 1:  # at most the bridge's rate (its timer keeps to its grid, never faster)
            assert (len(t) - 1) / (t[-1] - t[0]) <= hz * 1.02, (key, len(t), t[-1] - t[0])
    boot = [msg.time_boot_ms for _, msg in msgs if msg.get_type() == "ATTITUDE"]
    assert boot == sorted(boot) and 0 <= boot[0] and boot[-1] <= DURATION * 1000  # the states' simulation time

    # flight.mcap: the mcap package's reader
    with (out / flightlog.MCAP).open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        topics = {c.id: c.topic for c in summary.channels.values()}
        n = {topics[i]: c for i, c in summary.statistics.channel_message_counts.items()}
        first = {}
        for _, channel, message in reader.iter_messages(topics=["/position/prediction", "/vehicle/state"]):
            first.setdefault(channel.topic, []).append((message.log_time, json.loads(message.data)))
    print(f"flight.mcap: {sorted(n.items())}")
    assert set(n) == set(flightlog.TOPICS)
    with np.load(out / "plant.npz") as z:
        X, ticks = z["X"], z["ticks"]
    with np.load(out / "attitude.npz") as z:
        n_cmd = len(z["ticks"])
    with np.load(out / "position.npz") as z:
        pos_ticks = z["ticks"]
    samples = len(range(0, round(DURATION / cfg.sim.dt), cfg.ticks_p))  # the last tick ends the run
    assert n["/vehicle/state"] == n["/vehicle/pose"] == len(X) == int(DURATION / cfg.sim.dt) + 1
    # one prediction per position sample; the run's last tick is a sample too, which the stage may solve
    # or not, as the plant's end of the run reaches it first or after that state (both are right)
    assert n["/position/prediction"] == n["/position/prediction/path"] == m["services"]["position"]["solves"] \
        == len(pos_ticks) in (samples, samples + 1)
    assert list(pos_ticks) == [k * cfg.ticks_p for k in range(len(pos_ticks))]
    assert n["/attitude/command"] == n_cmd == m["solve_ms"]["attitude"]["n"]
    assert summary.statistics.message_start_time == 0
    assert summary.statistics.message_end_time == int(ticks[-1]) * cfg.sim.dt_us * 1000
    state = first["/vehicle/state"]
    assert [s["tick"] for _, s in state] == list(ticks) and state[-1][1]["position"]["y"] == X[-1, 1]
    pred = first["/position/prediction"]
    assert [s["tick"] for _, s in pred] == list(pos_ticks) and len(pred[0][1]["position"]) == cfg.position.N + 1

    # quadcascade log: both summarised
    for name in (flightlog.TLOG, flightlog.MCAP):
        r = subprocess.run([sys.executable, "-m", "quadcascade", "log", str(out / name)], capture_output=True,
                           text=True, timeout=120)
        assert r.returncode == 0, r.stderr
        print(r.stdout)
    assert f"{sum(n.values())} messages on {len(n)} channels" in r.stdout


def test_a_run_without_a_ground_station_still_writes_the_tlog(tmp_path: Path) -> None:
    """No --gcs: the stream is made for the log only (the bridge opens no ground-station socket)."""
    m = run(RunSpec(scenario="hover", mode="lockstep", duration=1.0), tmp_path)
    assert m["verdict"]["ok"], m["verdict"]
    types = {msg.get_type() for _, msg in tlog_messages(tmp_path / flightlog.TLOG)}
    assert {"HEARTBEAT", "ATTITUDE", "LOCAL_POSITION_NED"} <= types
    assert m["logs"]["tlog"]["file"] == flightlog.TLOG and m["logs"]["mcap"]["file"] == flightlog.MCAP
    assert "; ground station" not in (tmp_path / "bridge.log").read_text()
