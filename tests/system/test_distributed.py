"""The services as real processes on loopback (MAVLink over UDP, Zenoh over TLS). Marked slow.

Each test starts its own four processes on free ports and stops them, whatever happens.
"""

from __future__ import annotations

import json
import os
import random
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from helpers import wait_for_line

from bridge import mavlink_mapping as mav
from bridge.mavlink_codec import MavCodec
from foundation.config import Config
from foundation.runargs import Controller, RunSpec
from foundation.scenarios import get
from quadcascade import cosim, metrics
from quadcascade.launch import Launcher, LaunchError, run

pytestmark = pytest.mark.slow


def no_leftovers(launcher: Launcher) -> None:
    for s, p in launcher.procs.items():
        assert p.poll() is not None, f"{s} still running"
        try:
            os.killpg(p.pid, 0)
        except ProcessLookupError:
            continue
        pytest.fail(f"process group of {s} still exists")


@pytest.fixture()
def launched(tmp_path: Path) -> Iterator[list[Launcher]]:
    started: list[Launcher] = []
    yield started
    for launcher in started:
        launcher.stop()
        no_leftovers(launcher)


@pytest.mark.parametrize(("controller", "duration"), [("cascade", 5.0), ("monolithic", 2.0)])
def test_lockstep_run_equals_the_in_process_run(tmp_path: Path, cfg: Config, controller: Controller,
                                                duration: float) -> None:
    args = RunSpec(scenario="step", controller=controller, mode="lockstep", duration=duration, sigma=5.0, seed=3)
    m = run(args, tmp_path)
    ref = cosim.run(cfg, get("step"), controller, duration=duration, sigma=5.0, seed=3)
    with np.load(tmp_path / "plant.npz") as data:
        X = data["X"]
    assert X.shape == ref.X.shape
    assert np.abs(X - ref.X).max() <= 1e-9  # in fact bit-identical: the same handlers, lossless messages
    assert m["mse_cm2"] == pytest.approx(metrics.mse_cm2(ref.X[:, 0:3], ref.P_ref), rel=1e-12)
    assert m["complete"] and m["motor_limit_violations"] == 0 and not m["missing_services"]
    assert m["latency_ms"]["control"]["n"] > 0


def test_realtime_run_tracks_like_lockstep_and_reports_latency(tmp_path: Path, cfg: Config) -> None:
    r = subprocess.run([sys.executable, "-m", "quadcascade", "run", "--scenario", "step", "--mode", "realtime",
                        "--json", "--out", str(tmp_path)], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    m = json.loads(r.stdout)
    lockstep = metrics.mse_cm2(*(lambda x: (x.X[:, 0:3], x.P_ref))(cosim.run(cfg, get("step"), "cascade")))
    assert abs(m["mse_cm2"] - lockstep) / lockstep < 0.25, (m["mse_cm2"], lockstep)
    for k in ("control", "reference"):
        lat = m["latency_ms"][k]
        assert lat["n"] > 0 and 0 < lat["median"] <= lat["p90"] <= lat["p99"] <= lat["max"]
    print(f"realtime step: control latency median {m['latency_ms']['control']['median']:.3f} ms, "
          f"{m['deadline_misses']} deadline misses (figures for bench-wire, not asserted)")
    assert isinstance(m["deadline_misses"], int) and m["mode"] == "realtime"
    assert m["solve_ms"]["attitude"]["n"] > 1000


def test_killing_the_position_stage_in_realtime_keeps_the_vehicle_flying(
        tmp_path: Path, launched: list[Launcher]) -> None:
    args = RunSpec(scenario="step", mode="realtime", duration=7.0)
    launcher = Launcher(args, tmp_path)
    launched.append(launcher)
    launcher.start()
    wait_for_line(tmp_path / "plant.log", "clock started")
    time.sleep(2.5)  # after the step (t = 1 s), while the vehicle is on its way
    launcher.kill("position")
    launcher.wait(90)
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert m["complete"] and m["missing_services"] == ["position"]
    with np.load(tmp_path / "plant.npz") as data:
        X = data["X"]
    assert len(X) == 7001
    final = X[-1, 0:3]
    assert np.linalg.norm(final - [0.0, 1.0, 0.0]) < 0.1  # held the last position the prediction reached
    assert np.abs(X[:, 2]).max() < 0.3 and np.abs(X[-1000:, 3:6]).max() < 0.05  # level, not falling
    events = (tmp_path / "events.log").read_text()
    assert "no reference for" in events and "flying the last prediction" in events
    assert launcher.procs["attitude"].returncode == 0 and launcher.procs["plant"].returncode == 0


def garbage(kind: str) -> bytes:
    rng = random.Random(kind)
    codec = MavCodec(mav.Component("fuzz", 7, 200, 0, 8))
    if kind == "random":
        return bytes(rng.getrandbits(8) for _ in range(rng.randint(1, 300)))
    if kind == "truncated":
        return codec.pack(mav.heartbeat(mav.PLANT))[:7]
    if kind == "nan_actuator":
        m = mav.mavlink.MAVLink_hil_actuator_controls_message(0, [float("nan")] * 16, 0, 0)
        return codec.pack(m)
    if kind == "nan_odometry":
        m = mav.mavlink.MAVLink_odometry_message(0, 1, 12, float("nan"), 0, 0, [1, 0, 0, 0], 0, 0, 0, 0, 0, 0,
                                                 [float("nan")] * 21, [float("nan")] * 21, 0, 0, 100)
        return codec.pack(m)
    raise ValueError(kind)


def test_malformed_datagrams_are_rejected_without_disturbing_the_run(
        tmp_path: Path, cfg: Config, launched: list[Launcher]) -> None:
    args = RunSpec(scenario="step", mode="lockstep", duration=2.0)
    launcher = Launcher(args, tmp_path)
    launched.append(launcher)
    launcher.start()
    wait_for_line(tmp_path / "bridge.log", "telemetry from the plant")
    sent = 0
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        for _ in range(20):
            for kind in ("random", "truncated", "nan_actuator", "nan_odometry"):
                for port in (launcher.ports["plant"], launcher.ports["attitude"]):
                    s.sendto(garbage(kind), ("127.0.0.1", port))
                    sent += 1
            time.sleep(0.02)
    launcher.wait(120)
    plant = json.loads((tmp_path / "plant.json").read_text())
    attitude = json.loads((tmp_path / "attitude.json").read_text())
    rejected = sum(plant["rejected"].values()) + sum(attitude["rejected"]["mavlink"].values())
    assert rejected >= sent * 3 // 4  # random bytes that happen to hold no frame count once per datagram
    assert plant["rejected"] and attitude["rejected"]["mavlink"]
    with np.load(tmp_path / "plant.npz") as data:
        X = data["X"]
    ref = cosim.run(cfg, get("step"), "cascade", duration=2.0)
    assert np.array_equal(X, ref.X)  # not disturbed at all


def test_a_dead_peer_in_lockstep_ends_the_run_with_a_clear_error(
        tmp_path: Path, launched: list[Launcher]) -> None:
    args = RunSpec(scenario="step", mode="lockstep", duration=20.0, peer_timeout=2.0)
    launcher = Launcher(args, tmp_path)
    launched.append(launcher)
    launcher.start()
    wait_for_line(tmp_path / "bridge.log", "telemetry from the plant")
    time.sleep(1.0)
    launcher.kill("attitude", signal.SIGKILL)  # the launcher ignores this exit: the plant must notice
    with pytest.raises(LaunchError, match=r"plant service exited with code 3: .*no actuator command for tick \d+ "
                                          r"from the attitude stage within 2 s"):
        launcher.wait(60)
    assert "Traceback" not in (tmp_path / "plant.log").read_text()


def test_sigint_stops_every_service_cleanly_and_keeps_what_was_written(
        tmp_path: Path, launched: list[Launcher]) -> None:
    launcher = Launcher(RunSpec(scenario="step", mode="lockstep", duration=30.0), tmp_path)
    launched.append(launcher)
    launcher.start()
    wait_for_line(tmp_path / "bridge.log", "telemetry from the plant")
    time.sleep(1.5)
    codes = launcher.stop(grace=10.0)
    assert codes["plant"] == 0 and codes["attitude"] == 0 and codes["position"] == 0  # nobody needed the SIGKILL (-9)
    assert codes["bridge"] == 4  # the run did not end: no metrics, and the bridge says so
    plant = json.loads((tmp_path / "plant.json").read_text())
    assert plant["interrupted"] and not plant["complete"] and 0 < plant["ticks"] < 30000
    with np.load(tmp_path / "plant.npz") as data:
        assert len(data["X"]) == plant["ticks"] + 1
    for s in ("plant", "attitude", "position", "bridge"):
        assert "Traceback" not in (tmp_path / f"{s}.log").read_text()
