"""The standard-only MAVLink wire (``--wire standard``, docs/wire.md): ODOMETRY and
HIL_ACTUATOR_CONTROLS alone, float32, the LOCKSTEP flag driving lockstep, the end of the run
read from standard messages. The codec tests are quick; the runs are marked slow.
"""

from __future__ import annotations

import json
import math
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from helpers import wait_for_line

from bridge import mavlink_mapping as mav
from bridge.mavlink_codec import MavCodec
from bridge.messages import (
    CONTROL_COMPLETE,
    CONTROL_FAILED,
    QUAT_NORM_TOL,
    RUN_FAILED,
    ActuatorMsg,
    ControlMsg,
    StateMsg,
)
from foundation.config import Config
from foundation.rejects import RejectCounter
from foundation.runargs import RunSpec
from foundation.runend import control_fits
from foundation.scenarios import get
from foundation.state import hover_state
from plant.handler import PlantHandler
from plant.simulator import BuiltinPlant
from quadcascade import cosim, metrics
from quadcascade.launch import Launcher, LaunchError, run

DT_US = 1000
OMEGA_MAX = 1000.0
LOCKSTEP = mav.mavlink.HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP


def moving_state(tick: int = 40) -> StateMsg:
    """A tilted, moving, turning state (every entry non-trivial, so float32 rounding shows)."""
    x = hover_state()
    x[0:3] = (0.123456789, 1.0987654321, -0.5555555555)
    x[3:6] = (0.31415926535, -0.27182818284, 0.1414213562)
    q = np.array([0.97, 0.11, -0.19, 0.1234567])
    x[6:10] = q / np.linalg.norm(q)
    x[10:13] = (0.7071067811, -0.5772156649, 0.3010299957)
    return StateMsg(tick, 0, x)


def wire(msgs: list[Any], sender: mav.Component = mav.PLANT, receiver: mav.Component = mav.ATTITUDE_CTRL,
         counter: RejectCounter | None = None) -> list[Any]:
    """Pack ``msgs`` as ``sender`` into one datagram and parse it as ``receiver`` (allowlisting the sender)."""
    data = MavCodec(sender).pack(*msgs)
    rx = MavCodec(receiver, counter, senders={(sender.system_id, sender.component_id)})
    return rx.parse(data)


# --- what a standard-wire sender sends ----------------------------------------------------------


def test_standard_senders_send_the_standard_message_alone() -> None:
    st = moving_state()
    assert [m.get_type() for m in mav.state_messages(st, DT_US, exact=False)] == ["ODOMETRY"]
    assert [m.get_type() for m in mav.state_messages(st, DT_US)] == ["ODOMETRY", "TUNNEL"]
    cmd = ActuatorMsg(40, 0, 0, np.array([500.0, 510.0, 520.0, 530.0]))
    (hil,) = mav.actuator_messages(cmd, OMEGA_MAX, DT_US, lockstep=True, exact=False)
    assert hil.get_type() == "HIL_ACTUATOR_CONTROLS"
    assert hil.time_usec == 40 * DT_US and hil.flags & LOCKSTEP
    assert hil.mode & mav.mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    (rt,) = mav.actuator_messages(cmd, OMEGA_MAX, DT_US, lockstep=False, exact=False)
    assert not rt.flags & LOCKSTEP


# --- what a standard-wire receiver takes ----------------------------------------------------------


def test_a_standard_receiver_takes_odometry_alone_to_float32_precision() -> None:
    st = moving_state()
    counter = RejectCounter()
    msgs = wire(mav.state_messages(st, DT_US, exact=False), counter=counter)
    (got,) = mav.states_from_messages(msgs, DT_US, counter, exact=False)
    assert got.tick == st.tick and counter.total == 0
    err = np.abs(got.x - st.x)
    assert 0 < err.max() <= 4 * 2.0**-24 * max(1.0, float(np.abs(st.x).max()))  # float32, not exact
    assert abs(np.linalg.norm(got.x[6:10]) - 1.0) < 1e-15  # renormalised in float64
    # float32 rounding moves |q| by ~1e-7, far inside the codec's 1e-3 (which is kept)
    q32 = np.asarray(msgs[0].q, dtype=np.float64)
    assert abs(np.linalg.norm(q32) - 1.0) < 1e-6 < QUAT_NORM_TOL


def test_a_standard_receiver_refuses_the_exact_tunnel_copies_and_counts_them() -> None:
    st = moving_state()
    counter = RejectCounter()
    msgs = wire(mav.state_messages(st, DT_US, exact=True))  # a sender on the exact wire: ODOMETRY + TUNNEL
    (got,) = mav.states_from_messages(msgs, DT_US, counter, exact=False)
    assert not np.array_equal(got.x, st.x)  # the float32 ODOMETRY, not the float64 copy
    assert np.allclose(got.x, st.x, atol=1e-6)
    assert counter.counts() == {"tunnel": 1}
    # a TUNNEL alone carries nothing on a standard wire
    alone = wire([mav.exact_tunnel(st)])
    assert mav.states_from_messages(alone, DT_US, counter, exact=False) == []
    assert counter.counts() == {"tunnel": 2}
    # the exact wire still prefers the copy: bit-exact
    (exact,) = mav.states_from_messages(msgs, DT_US, RejectCounter())
    assert np.array_equal(exact.x, st.x)


def test_a_standard_plant_takes_hil_actuator_controls_alone_with_the_right_lockstep_flag() -> None:
    omega = np.array([500.0, 510.25, 520.5, 530.75])
    cmd = ActuatorMsg(40, 0, 0, omega)
    counter = RejectCounter()

    def take(msgs: list[Any], lockstep: bool) -> list[ActuatorMsg]:
        return mav.actuators_from_messages(wire(msgs, mav.ATTITUDE_CTRL, mav.PLANT), OMEGA_MAX, DT_US, counter,
                                           exact=False, lockstep=lockstep)

    (got,) = take(mav.actuator_messages(cmd, OMEGA_MAX, DT_US, lockstep=True, exact=False), lockstep=True)
    assert got.tick == 40 and np.allclose(got.omega, omega, rtol=1e-7) and counter.total == 0
    # the exact copy beside it is refused and counted; the HIL_ACTUATOR_CONTROLS is flown
    (got,) = take(mav.actuator_messages(cmd, OMEGA_MAX, DT_US, lockstep=True), lockstep=True)
    assert not np.array_equal(got.omega, omega) and counter.counts() == {"tunnel": 1}
    # a lockstep plant steps only on LOCKSTEP commands; a realtime plant takes none of them
    assert take(mav.actuator_messages(cmd, OMEGA_MAX, DT_US, lockstep=False, exact=False), lockstep=True) == []
    assert take(mav.actuator_messages(cmd, OMEGA_MAX, DT_US, lockstep=True, exact=False), lockstep=False) == []
    assert counter.counts() == {"tunnel": 1, "lockstep": 2}
    (rt,) = take(mav.actuator_messages(cmd, OMEGA_MAX, DT_US, lockstep=False, exact=False), lockstep=False)
    assert rt.tick == 40


def test_a_third_party_plant_built_with_plain_pymavlink_is_understood() -> None:
    """ODOMETRY as another simulator would write it: its own MAVLink instance, velocity in the
    world frame (child_frame_id LOCAL_NED), float32 values, covariances unknown."""
    from pymavlink.dialects.v20 import common as pm

    st = moving_state(1234)
    x = st.x
    out = pm.MAVLink(None, srcSystem=1, srcComponent=pm.MAV_COMP_ID_USER1)
    odo = pm.MAVLink_odometry_message(1234 * DT_US, pm.MAV_FRAME_LOCAL_NED, pm.MAV_FRAME_LOCAL_NED,
                                      *x[0:3], list(x[6:10]), *x[3:6], *x[10:13],
                                      [math.nan] + [0.0] * 20, [math.nan] + [0.0] * 20, 0, 0, 100)
    data = odo.pack(out)
    counter = RejectCounter()
    msgs = MavCodec(mav.ATTITUDE_CTRL, counter, senders={(1, pm.MAV_COMP_ID_USER1)}).parse(data)
    (got,) = mav.states_from_messages(msgs, DT_US, counter, exact=False)
    assert got.tick == 1234 and counter.total == 0 and np.allclose(got.x, x, atol=1e-6)
    # its time_usec must be a tick
    odo.time_usec += 1
    msgs = MavCodec(mav.ATTITUDE_CTRL, counter).parse(odo.pack(out))
    assert mav.states_from_messages(msgs, DT_US, counter, exact=False) == [] and counter.counts() == {"tick": 1}


# --- the end of the run on a standard wire --------------------------------------------------------


class Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def test_the_state_of_the_last_tick_completes_the_run_and_nothing_else_does() -> None:
    planned, slack = 5000, 100
    rc = mav.RunControl(False, planned, clock=Clock())
    counter = RejectCounter()
    last = moving_state(planned)
    msgs = wire([*mav.state_messages(last, DT_US, exact=False), mav.run_end_heartbeat(mav.PLANT)])
    states = mav.states_from_messages(msgs, DT_US, counter, exact=False)
    (ctl,) = rc.controls(msgs, states, counter)
    assert (ctl.tick, ctl.kind, ctl.planned) == (planned, CONTROL_COMPLETE, planned)
    assert control_fits(ctl, planned, planned - 2, slack) is None  # the receiver was at the last state
    # a forged "last state" early in the run does not fit the run (counted "control" by the receiver)
    assert control_fits(ctl, planned, 1000, slack) is not None
    # neither does a run-control TUNNEL on a standard wire: refused and counted
    forged = wire(mav.control_messages(ControlMsg(planned, CONTROL_COMPLETE, planned)))
    assert rc.controls(forged, [], counter) == [] and counter.counts() == {"tunnel": 1}
    # the other states end nothing
    mid = moving_state(2000)
    msgs = wire(mav.state_messages(mid, DT_US, exact=False))
    assert rc.controls(msgs, mav.states_from_messages(msgs, DT_US, counter, exact=False), counter) == []


def test_a_poweroff_heartbeat_fails_the_run_only_if_the_plant_then_falls_silent() -> None:
    clock = Clock()
    planned = 5000
    rc = mav.RunControl(False, planned, grace=1.0, clock=clock)
    counter = RejectCounter()
    st = moving_state(2000)
    states = mav.states_from_messages(wire(mav.state_messages(st, DT_US, exact=False)), DT_US, exact=False)
    assert rc.controls([], states, counter, newest=2000) == []
    off = wire([mav.run_end_heartbeat(mav.PLANT)])
    assert mav.is_run_end_heartbeat(off[0]) and not mav.is_run_end_heartbeat(wire([mav.heartbeat(mav.PLANT)])[0])
    # a forged POWEROFF while the plant goes on: revoked by its next state, counted
    assert rc.controls(off, [], counter) == []
    clock.t += 0.5
    assert rc.controls([], states, counter) == [] and counter.counts() == {"control": 1}
    clock.t += 5.0
    assert rc.controls([], [], counter) == []  # silence alone is the peer timeout's business
    # the plant's POWEROFF, then silence: failed at the newest state it sent
    assert rc.controls(off, [], counter) == []
    clock.t += 0.99
    assert rc.controls([], [], counter) == []
    clock.t += 0.02
    (ctl,) = rc.controls([], [], counter, newest=2000)
    assert (ctl.tick, ctl.kind, ctl.planned) == (2000, CONTROL_FAILED, planned)
    assert control_fits(ctl, planned, 2000, 100) is None
    # on the exact wire the ControlMsg TUNNEL is the word, the heartbeat means nothing
    exact = mav.RunControl(True, planned, clock=clock)
    msgs = wire([*mav.control_messages(ControlMsg(planned, CONTROL_COMPLETE, planned)),
                 mav.run_end_heartbeat(mav.PLANT)])
    (c,) = exact.controls(msgs, [], counter)
    assert c.kind == CONTROL_COMPLETE
    clock.t += 10
    assert exact.controls([], [], counter) == []


# --- closed loop over the standard wire (processes) -----------------------------------------------


def quadcascade_run(out: Path, *args: str) -> dict[str, Any]:
    r = subprocess.run([sys.executable, "-m", "quadcascade", "run", "--scenario", "step", "--json", "--quiet",
                        "--out", str(out), *args], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, (args, r.stdout[-2000:], r.stderr[-2000:])
    m: dict[str, Any] = json.loads(r.stdout)
    return m


def trajectory(out: Path) -> np.ndarray:
    with np.load(out / "plant.npz") as data:
        return np.asarray(data["X"])


def rejected(out: Path) -> dict[str, Any]:
    """Every service's rejected inputs (all must be empty on a clean run)."""
    plant = json.loads((out / "plant.json").read_text())["rejected"]
    att = json.loads((out / "attitude.json").read_text())["rejected"]
    bridge = json.loads((out / "bridge.json").read_text())["rejected"]
    return {"plant": plant, **{f"attitude.{k}": v for k, v in att.items()}, **{f"bridge.{k}": v for k, v in
                                                                               bridge.items()}}


@pytest.fixture(scope="module")
def plant_fmu(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from plant.fmu import build_fmu

    return Path(build_fmu(tmp_path_factory.mktemp("fmu") / "nominal.fmu"))


@pytest.mark.slow
@pytest.mark.parametrize("plant", ["builtin", "fmu"])
@pytest.mark.parametrize("controller", ["cascade", "monolithic"])
def test_lockstep_on_the_standard_wire_flies_the_step_like_the_exact_wire(
        tmp_path: Path, controller: str, plant: str, request: pytest.FixtureRequest) -> None:
    plant_arg = str(request.getfixturevalue("plant_fmu")) if plant == "fmu" else "builtin"
    common = ("--mode", "lockstep", "--controller", controller, "--plant", plant_arg)
    exact = quadcascade_run(tmp_path / "exact", *common, "--wire", "exact")
    std = quadcascade_run(tmp_path / "standard", *common, "--wire", "standard")
    for m in (exact, std):
        assert m["complete"] and m["verdict"]["ok"] and not m["missing_services"], m["verdict"]
    assert abs(std["mse_cm2"] - exact["mse_cm2"]) <= 1e-3 * exact["mse_cm2"], (std["mse_cm2"], exact["mse_cm2"])
    X_exact, X_std = trajectory(tmp_path / "exact"), trajectory(tmp_path / "standard")
    assert X_std.shape == X_exact.shape == (5001, 13)
    assert 0 < np.abs(X_std - X_exact).max() < 1e-4  # the float32 wire really flew, and flew the same
    for name, counts in rejected(tmp_path / "standard").items():
        assert not counts, (name, counts)
    log = (tmp_path / "standard" / "plant.log").read_text()
    assert "standard wire" in log and ("nominal.fmu plant" in log) == (plant == "fmu")


@pytest.mark.slow
def test_realtime_on_the_standard_wire_with_an_fmu_plant(tmp_path: Path, cfg: Config, plant_fmu: Path) -> None:
    m = quadcascade_run(tmp_path, "--mode", "realtime", "--wire", "standard", "--plant", str(plant_fmu))
    assert m["complete"] and m["verdict"]["ok"], m["verdict"]
    ref = cosim.run(cfg, get("step"), "cascade")
    lockstep = metrics.mse_cm2(ref.X[:, 0:3], ref.P_ref)
    assert abs(m["mse_cm2"] - lockstep) / lockstep < 0.25, (m["mse_cm2"], lockstep)
    assert json.loads((tmp_path / "bridge.json").read_text())["status"] == "quadcascade: run complete"
    control = m["latency_ms"]["control"]  # measured by the plant from its own stamps (no echo on this wire)
    commands = m["plant_stats"]["commands"]  # how many the machine kept up with is a figure, not a test
    print(f"standard wire, FMU plant: {commands} commands of {m['samples'] // cfg.ticks_a} states, control "
          f"latency median {control['median']:.3f} ms")
    assert control["n"] >= commands - 1 > 0 and control["median"] > 0, control  # every command timed (the first
    # may answer the initial state, re-sent before the clock started)


def test_the_plant_times_a_command_that_echoes_no_stamp_from_its_own_record(cfg: Config) -> None:
    h = PlantHandler(cfg, BuiltinPlant(cfg.airframe, cfg.sim), "realtime", 1000, 0)
    omega = np.full(4, 400.0)
    h.on_actuator(ActuatorMsg(0, 0, 0, omega), 1)
    sent: dict[int, int] = {}
    for _ in range(300):  # 0.3 s: far beyond the accept window, so the record wraps around
        out = h.advance(10_000 + h.tick * 1_000_000)
        if out is not None:
            sent[out.tick] = out.stamp_ns
    newest = max(sent)
    h.on_actuator(ActuatorMsg(newest, 0, 0, omega), sent[newest] + 700_000)  # standard wire: no echo
    h.on_actuator(ActuatorMsg(newest - cfg.ticks_a, 0, 0, omega), sent[newest] + 900_000)  # a duplicate: no time
    assert list(h.rec.control_latency_ms) == [pytest.approx(0.7)]
    old = min(sent)
    assert h.sent_ns(ActuatorMsg(old + cfg.ticks_a, 0, 0, omega)) == 0  # overwritten: not guessed
    assert h.sent_ns(ActuatorMsg(newest, 0, sent[newest] - 5, omega)) == sent[newest] - 5  # an echo wins


@pytest.mark.slow
def test_a_plant_that_stops_early_fails_the_run_promptly_on_the_standard_wire(tmp_path: Path) -> None:
    spec = RunSpec(scenario="step", mode="lockstep", duration=60.0, wire="standard", peer_timeout=30.0)
    launcher = Launcher(spec, tmp_path)
    try:
        launcher.start()
        wait_for_line(tmp_path / "bridge.log", "telemetry from the plant")
        time.sleep(1.0)
        launcher.kill("plant", signal.SIGTERM)  # it stops the normal way: POWEROFF, no last state
        t0 = time.monotonic()
        while launcher.procs["bridge"].poll() is None and time.monotonic() - t0 < 20:
            time.sleep(0.05)
        took = time.monotonic() - t0
        assert launcher.procs["bridge"].returncode == 4, (tmp_path / "bridge.log").read_text()[-2000:]
        assert took < 10, took  # POWEROFF + 1 s of silence, not the 30 s peer timeout
        assert json.loads((tmp_path / "bridge.json").read_text())["status"] == RUN_FAILED
        launcher.procs["attitude"].wait(20)
        assert "the plant reports the run failed" in (tmp_path / "attitude.log").read_text()
    finally:
        launcher.stop()


@pytest.mark.slow
def test_a_forged_end_of_the_run_stops_nothing_on_the_standard_wire(tmp_path: Path, cfg: Config) -> None:
    """Unsigned (``insecure``), so the forgeries reach the run-control checks: an ODOMETRY of
    the last tick and a POWEROFF heartbeat, from the plant's ids, early in the run."""
    import socket

    duration = 3.0
    n = round(duration / cfg.sim.dt)
    launcher = Launcher(RunSpec(scenario="step", mode="lockstep", duration=duration, wire="standard"), tmp_path,
                        insecure=True)
    udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        launcher.start()
        wait_for_line(tmp_path / "bridge.log", "telemetry from the plant")
        time.sleep(0.3)
        forger = MavCodec(mav.PLANT)
        for _ in range(5):
            for data in (forger.pack(*mav.state_messages(StateMsg(n, 0, hover_state()), cfg.sim.dt_us, exact=False)),
                         forger.pack(mav.run_end_heartbeat(mav.PLANT))):
                for service in ("attitude", "bridge"):
                    udp.sendto(data, ("127.0.0.1", launcher.ports[service]))
            time.sleep(0.02)
        assert launcher.wait(180) == 0, (tmp_path / "bridge.log").read_text()[-2000:]
    finally:
        udp.close()
        launcher.stop()
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert m["complete"] and json.loads((tmp_path / "plant.json").read_text())["ticks"] == n
    assert [r["kind"] for r in m["verdict"]["reasons"]] == ["rejected_input"]
    for service in ("attitude", "bridge"):
        counts = json.loads((tmp_path / f"{service}.json").read_text())["rejected"]["mavlink"]
        assert counts.get("control", 0) >= 2, (service, counts)  # the forged last state and POWEROFF


@pytest.mark.slow
def test_a_flight_controller_in_the_other_mode_is_refused_and_named(tmp_path: Path) -> None:
    """A lockstep plant and a realtime flight controller: every command lacks the LOCKSTEP flag."""
    spec = RunSpec(scenario="step", mode="lockstep", duration=2.0, wire="standard", peer_timeout=4.0)
    with pytest.raises(LaunchError, match="without the LOCKSTEP flag: is it in --mode lockstep"):
        run(spec, tmp_path, extra={"attitude": ["--run-mode", "realtime"]}, timeout=120)
    plant = json.loads((tmp_path / "plant.json").read_text())
    assert plant["rejected"].get("lockstep", 0) > 0 and plant["commands"] == 0 and plant["ticks"] == 0


# A plant another team could have written: plain pymavlink and sockets for the wire, nothing of
# this project's MAVLink code; the project's plant model only as its physics.
THIRD_PARTY_PLANT = textwrap.dedent('''
    import math, socket, sys, time
    import numpy as np
    from pymavlink.dialects.v20 import common as pm

    def arg(name):
        return sys.argv[sys.argv.index(name) + 1]

    def addr(endpoint):
        _, host, port = endpoint.split(":")
        return host, int(port)

    dt_us, ticks_a, n, omega_max = (float(arg(k)) for k in ("--dt-us", "--ticks-a", "--ticks", "--omega-max"))
    dt_us, ticks_a, n = int(dt_us), int(ticks_a), int(n)
    from foundation.config import Config          # physics only
    from foundation.state import hover_state
    from plant.simulator import BuiltinPlant
    cfg = Config()
    plant = BuiltinPlant(cfg.airframe, cfg.sim, 0.0)
    plant.reset(hover_state(), 0)

    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(addr(arg("--mavlink-listen")))
    rx.settimeout(0.05)
    peers = [addr(arg("--mavlink-attitude")), addr(arg("--mavlink-telemetry"))]
    mav = pm.MAVLink(None, srcSystem=1, srcComponent=pm.MAV_COMP_ID_USER1)
    parser = pm.MAVLink(None)
    parser.robust_parsing = True
    nan_cov = [math.nan] + [0.0] * 20

    def send(*msgs):
        data = b"".join(m.pack(mav) for m in msgs)
        for p in peers:
            rx.sendto(data, p)

    def odometry(tick, x):  # velocity in the world frame: child_frame_id LOCAL_NED
        return pm.MAVLink_odometry_message(tick * dt_us, pm.MAV_FRAME_LOCAL_NED, pm.MAV_FRAME_LOCAL_NED,
                                           *x[0:3], list(x[6:10]), *x[3:6], *x[10:13], nan_cov, nan_cov,
                                           0, pm.MAV_ESTIMATOR_TYPE_UNKNOWN, 100)

    def heartbeat(status):
        return pm.MAVLink_heartbeat_message(pm.MAV_TYPE_QUADROTOR, pm.MAV_AUTOPILOT_INVALID, 0, 0, status, 3)

    X = [plant.state.copy()]
    tick, sent, started = 0, 0.0, time.monotonic()
    while tick < n:
        if time.monotonic() - sent > 0.05:  # (re-)send the state this plant waits at
            send(odometry(tick, plant.state), heartbeat(pm.MAV_STATE_ACTIVE))
            sent = time.monotonic()
        if time.monotonic() - started > 120:
            sys.exit("no command")
        try:
            data = rx.recv(65535)
        except socket.timeout:
            continue
        for m in parser.parse_buffer(data) or []:
            if (m.get_type() == "HIL_ACTUATOR_CONTROLS" and m.time_usec == tick * dt_us
                    and m.flags & pm.HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP):
                omega = np.clip(np.array(m.controls[:4], dtype=float), 0, 1) * omega_max
                for _ in range(min(ticks_a, n - tick)):
                    X.append(plant.step(omega).copy())
                tick += min(ticks_a, n - tick)
                sent = 0.0
                break
    for _ in range(3):  # the end of the run: the state of the last tick, and POWEROFF
        send(odometry(tick, plant.state), heartbeat(pm.MAV_STATE_POWEROFF))
        time.sleep(0.05)
    np.save(arg("--out") + "/thirdparty.npy", np.array(X))
''')


@pytest.mark.slow
def test_a_third_party_standard_only_plant_flies_a_lockstep_run(tmp_path: Path, cfg: Config) -> None:
    duration = 2.0
    spec = RunSpec(scenario="step", mode="lockstep", duration=duration, wire="standard")
    script = tmp_path / "thirdparty_plant.py"
    script.write_text(THIRD_PARTY_PLANT)
    out = tmp_path / "run"
    launcher = Launcher(spec, out, insecure=True)
    plant_args = launcher.commands["plant"][3:]  # after `python -m plant`: the endpoints and the run's flags
    n = round(duration / cfg.sim.dt)
    launcher.commands["plant"] = [sys.executable, str(script), *plant_args, "--dt-us", str(cfg.sim.dt_us),
                                  "--ticks-a", str(cfg.ticks_a), "--ticks", str(n),
                                  "--omega-max", repr(cfg.airframe.omega_max)]
    try:
        launcher.start()
        deadline = time.monotonic() + 180
        while launcher.procs["bridge"].poll() is None and time.monotonic() < deadline:
            time.sleep(0.1)
        assert launcher.procs["bridge"].returncode == 0, (out / "bridge.log").read_text()[-2000:]
        assert launcher.procs["plant"].wait(20) == 0, (out / "plant.log").read_text()[-2000:]
        launcher.procs["attitude"].wait(20)
    finally:
        launcher.stop()
    X = np.load(out / "thirdparty.npy")
    ref = cosim.run(cfg, get("step"), "cascade", duration=duration)
    assert X.shape == ref.X.shape == (n + 1, 13)
    assert np.abs(X - ref.X).max() < 1e-4
    mse, mse_ref = metrics.mse_cm2(X[:, 0:3], ref.P_ref), metrics.mse_cm2(ref.X[:, 0:3], ref.P_ref)
    assert abs(mse - mse_ref) <= 1e-3 * mse_ref, (mse, mse_ref)
    att = json.loads((out / "attitude.json").read_text())
    assert att["commands"] == n // cfg.ticks_a and not any(att["rejected"].values()), att["rejected"]
    assert json.loads((out / "bridge.json").read_text())["status"] == "quadcascade: run complete"
