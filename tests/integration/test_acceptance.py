"""Acceptance windows, the plant failsafe, the bounded record, retransmission, shifted fallbacks, overruns.

Unit tests of the decisions (no network): each receiver takes only the ticks it can expect,
and a far-future or stale stamp is rejected and counted by reason, never "newest wins".
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from attitude_ctrl.handler import AttitudeHandler
from bridge.messages import CONTROL_COMPLETE, ActuatorMsg, ControlMsg, StateMsg
from foundation.config import Config
from foundation.impairment import Impairment
from foundation.record import CHUNK, TrajectoryLog
from foundation.scenarios import get
from foundation.state import PREDICTION_LATE, PREDICTION_SHIFTED, PREDICTION_UNCONVERGED, Prediction, hover_state
from foundation.ticks import SAMPLE_SPARES, position_input
from foundation.window import TickWindow
from model import quadrotor
from plant.handler import PlantHandler
from plant.relay import Retransmit
from plant.simulator import BuiltinPlant
from position_ctrl.handler import PositionHandler
from position_ctrl.problem import SolveInfo

FAR = 10_000_000


class Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def st(tick: int) -> StateMsg:
    return StateMsg(tick, 0, hover_state())


# -- the window itself ------------------------------------------------------------------------
def test_window_follows_the_receivers_own_clock() -> None:
    c = Clock()
    w = TickWindow(0.001, 0.1, clock=c)
    assert w.decide(0) == "accept"
    w.accept(0)
    assert w.decide(FAR) == "future"
    c.t = 1.0  # the plant re-sends state 0 until its clock starts, here at t = 1 s
    w.accept(2, now=1.002)
    c.t = 1.5  # half a second after the clock started the sender can be ~500 ticks on, plus the slack
    assert w.decide(590) == "accept" and w.decide(601) == "future"
    w.accept(500)
    assert w.decide(500) == "duplicate" and w.decide(420) == "duplicate"  # retransmissions, not rejections
    assert w.decide(399) == "stale"


def test_a_receiver_slow_to_read_an_input_is_not_locked_out() -> None:
    """The window comes from the fastest arrival: reading one state 300 ms late (a stalled
    receiver) must not make the timely ones after it look like the future."""
    c = Clock()
    w = TickWindow(0.001, 0.1, clock=c)
    w.accept(0)
    w.accept(2, now=0.002)
    w.accept(100, now=0.400)  # state 100 (sent at 0.1 s) read at 0.4 s
    for tick in range(400, 1000, 2):  # then on time again
        c.t = tick * 0.001
        assert w.decide(tick) == "accept"
        w.accept(tick)
    assert w.decide(1000 + 101) == "future"


def test_a_window_whose_anchor_came_late_re_anchors_on_two_agreeing_inputs() -> None:
    """The position stage's first sample state (300) read 250 ms late (its loop stalled): the timely
    600 is beyond the window, refused and counted; the timely 900 agrees with it, so the anchor, not
    the sender, was off: 900 is taken and the window follows the sender again (it used to refuse every
    state for the rest of the run: the position stage lost, the vehicle on its last prediction)."""
    c = Clock()
    w = TickWindow(0.001, 0.1, clock=c)
    w.accept(0)
    w.accept(300, now=0.55)
    c.t = 0.6
    assert w.decide(600) == "future"
    c.t = 0.9
    assert w.decide(900) == "accept" and w.resyncs == 1
    w.accept(900)
    for tick in range(1200, 3000, 300):
        c.t = tick * 0.001
        assert w.decide(tick) == "accept"
        w.accept(tick)
    assert w.decide(3000 + 101) == "future"  # the window is as tight as before


def test_only_agreeing_inputs_near_the_window_re_anchor_it() -> None:
    c = Clock()
    w = TickWindow(0.001, 0.1, clock=c)
    w.accept(0)
    for tick in range(2, 1000, 2):
        c.t = tick * 0.001
        w.accept(tick)
    assert [w.decide(FAR), w.decide(FAR + 1), w.decide(FAR + 2)] == ["future"] * 3  # never near enough
    assert w.decide(1500) == "future"
    assert w.decide(1500 + 300) == "future"  # further past the first than the wall clock allows (none since)
    w.accept(1000)  # a timely input between two beyond the window: they are not in a row
    assert w.decide(1801) == "future" and w.resyncs == 0
    assert w.decide(1000 + 100 + 1001) == "future" and w.decide(2102) == "future"  # over resync beyond it
    assert w.resyncs == 0
    assert TickWindow(0.001, 0.1, max_step=300).resync_ticks == 1000


def test_position_stage_with_a_late_first_sample_flies_on(cfg: Config) -> None:
    """The handler over the window: one refused state (counted), an event, then every sample solved."""
    c = Clock()
    pos = PositionHandler(cfg, get("hover").setpoint, "realtime", clock=c)
    assert pos.on_state(st(0)) is not None
    c.t = cfg.ticks_p * cfg.sim.dt + 0.25  # its first sample state read 250 ms late
    assert pos.on_state(st(cfg.ticks_p)) is not None
    solved = []
    for k in range(2, 8):
        c.t = k * cfg.ticks_p * cfg.sim.dt
        solved.append(pos.on_state(st(k * cfg.ticks_p)) is not None)
    assert solved == [False, True, True, True, True, True] and pos.counter.counts() == {"future": 1}
    assert any("re-anchored" in e for e in pos.events), pos.events


def test_lockstep_window_has_no_clock() -> None:
    w = TickWindow(0.001, 0.1, max_step=300, clock=lambda: 0.0)
    w.accept(0)
    assert w.decide(300) == "accept" and w.decide(301) == "future"  # the plant waits at the next sample


def test_a_joining_receiver_needs_two_consistent_inputs() -> None:
    c = Clock()
    w = TickWindow(0.001, 0.1, clock=c)
    assert w.decide(4000) == "duplicate"  # far from the start: remembered, not taken
    assert w.decide(4000 + FAR) == "duplicate"  # a forged stamp does not confirm it, it replaces the candidate
    c.t = 0.002
    assert w.decide(4002) == "duplicate"  # disagrees with the forged candidate: becomes the candidate
    c.t = 0.004
    assert w.decide(4004) == "accept"


def test_impairment_is_seeded_and_transparent_when_off() -> None:
    off = Impairment[int]()
    assert not off.active and all(off.admit() for _ in range(1000))
    a, b = Impairment[int](0.1, 0.0, 7, "plant"), Impairment[int](0.1, 0.0, 7, "plant")
    drops = [a.admit() for _ in range(2000)]
    assert drops == [b.admit() for _ in range(2000)]
    assert 150 < drops.count(False) < 250
    other = Impairment[int](0.1, 0.0, 7, "attitude")
    assert [other.admit() for _ in range(2000)] != drops  # each receiver draws its own
    c = Clock()
    line = Impairment[int](0.0, 0.005, clock=c)
    line.push(1)
    line.push(2)
    assert line.due() == [] and line.next_due_in() == pytest.approx(0.005)
    c.t = 0.005
    assert line.due() == [1, 2]


# -- the plant ---------------------------------------------------------------------------------
def hover_cmd(cfg: Config, tick: int) -> ActuatorMsg:
    return ActuatorMsg(tick, 0, 0, quadrotor.hover_speeds(cfg.airframe))


def test_plant_rejects_commands_from_the_future_and_the_past(cfg: Config) -> None:
    h = PlantHandler(cfg, BuiltinPlant(cfg.airframe, cfg.sim), "realtime", 1000, 0)
    h.on_actuator(hover_cmd(cfg, 0))
    for _ in range(200):
        h.advance(0)
        if h.tick % cfg.ticks_a == 0 and h.tick < 190:
            h.on_actuator(hover_cmd(cfg, h.tick))
    far = ActuatorMsg(FAR, 0, 0, np.zeros(4))  # the one that used to become the command for the rest of the run
    h.on_actuator(far)
    assert h.counter["future"] == 1
    h.on_actuator(hover_cmd(cfg, 50))  # older than accept_window (0.1 s) behind the plant's own tick
    assert h.counter["stale"] == 1
    h.on_actuator(hover_cmd(cfg, 198))  # a genuine command for a state just published
    assert h.rec.commands == 96 and h.counter.total == 2
    np.testing.assert_array_equal(h._omega, quadrotor.hover_speeds(cfg.airframe))


def test_plant_failsafe_cuts_the_motors_after_the_timeout_and_keeps_recording(cfg: Config) -> None:
    h = PlantHandler(cfg, BuiltinPlant(cfg.airframe, cfg.sim), "realtime", 600, 0)
    h.on_actuator(hover_cmd(cfg, 0))
    for _ in range(100):
        h.advance(0)
        if h.tick % cfg.ticks_a == 0:
            h.on_actuator(hover_cmd(cfg, h.tick))
    last = h.tick  # the attitude stage dies here
    while not h.done:
        h.advance(0)
    h.on_actuator(hover_cmd(cfg, h.tick))  # coming back does not restart the motors: the cut is latched
    timeout = round(cfg.sim.command_timeout / cfg.sim.dt)
    assert h.rec.failsafe_tick is not None and h.rec.failsafe_tick == last + timeout + 1
    assert "failsafe, motors off" in h.rec.events[0] and "command_timeout" in h.rec.failsafe_reason
    X, omega = h.trajectory()
    assert len(X) == 601 and len(omega) == 600  # integrated and recorded to the end
    assert np.all(omega[h.rec.failsafe_tick:] == 0) and np.all(omega[:h.rec.failsafe_tick] > 0)
    assert X[-1, 2] > X[h.rec.failsafe_tick, 2] + 0.1  # falling (z down)


def test_plant_lockstep_never_fails_safe(cfg: Config) -> None:
    h = PlantHandler(cfg, BuiltinPlant(cfg.airframe, cfg.sim), "lockstep", 400, 0)
    while not h.done:
        h.on_actuator(hover_cmd(cfg, h.tick))
    assert h.rec.failsafe_tick is None


def test_the_plant_record_streams_to_disk_in_chunks(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    mem, disk = TrajectoryLog(13, 4), TrajectoryLog(13, 4, tmp_path)
    x0 = rng.normal(size=13)
    mem.append_state(x0)
    disk.append_state(x0)
    n = 2 * CHUNK + 17
    for _ in range(n):
        om, x = rng.normal(size=4), rng.normal(size=13)
        mem.append_step(om, x)
        disk.append_step(om, x)
    assert disk.X._fill < CHUNK and (tmp_path / ".plant.X.f64").stat().st_size == 2 * CHUNK * 13 * 8
    Xm, om_m = mem.arrays()
    Xd, om_d = disk.arrays()
    assert Xm.shape == (n + 1, 13) and om_m.shape == (n, 4)
    np.testing.assert_array_equal(Xm, Xd)
    np.testing.assert_array_equal(om_m, om_d)
    disk.write_npz(tmp_path / "plant.npz", 0.001)
    disk.close()
    assert not (tmp_path / ".plant.X.f64").exists()
    with np.load(tmp_path / "plant.npz") as d:
        np.testing.assert_array_equal(d["X"], Xm)
        np.testing.assert_array_equal(d["omega"], om_m)
        np.testing.assert_array_equal(d["ticks"], np.arange(n + 1))
        np.testing.assert_allclose(d["t"], np.arange(n + 1) * 0.001)


def test_retransmission_adapts_to_the_round_trip_and_backs_off() -> None:
    r = Retransmit()
    assert r.timeout == Retransmit.RTO_START
    for _ in range(50):
        r.answered(0.0008, first_try=True)
    assert r.timeout == Retransmit.RTO_MIN  # a fast loop re-sends after a few ms, not 0.2 s
    r.resent()
    r.resent()
    assert r.timeout == 4 * Retransmit.RTO_MIN
    r.answered(5.0, first_try=False)  # Karn: a retransmitted exchange does not measure the round trip
    assert r.timeout == Retransmit.RTO_MIN
    for _ in range(20):
        r.resent()
    assert r.timeout == Retransmit.RTO_MAX


# -- the attitude stage ------------------------------------------------------------------------
@pytest.fixture(scope="module")
def ref0(cfg: Config) -> Prediction:
    ref = PositionHandler(cfg, get("step").setpoint, "lockstep").on_state(st(0))
    assert ref is not None
    return ref


def test_attitude_lockstep_takes_exactly_the_next_state(cfg: Config, ref0: Prediction) -> None:
    att = AttitudeHandler(cfg, "cascade", "lockstep")
    assert att.on_state(st(FAR)) is None and att.counter["future"] == 1  # used to stall lockstep
    att.on_reference(ref0)
    cmd = att.on_state(st(0))
    assert cmd is not None
    assert att.on_state(st(2 * cfg.ticks_a)) is None and att.counter["future"] == 2  # skips one
    assert att.on_state(st(cfg.ticks_a)) is not None
    assert att.on_reference(Prediction(FAR, 0, ref0.h, ref0.x0, ref0.X, ref0.U, 1.0)) is None
    assert att.counter["future"] == 3 and att.rec.references == 1


def test_attitude_realtime_rejects_far_future_states_and_references(cfg: Config, ref0: Prediction) -> None:
    c = Clock()
    att = AttitudeHandler(cfg, "cascade", "realtime", clock=c)
    att.on_reference(ref0)
    assert att.on_state(st(0)) is not None
    for tick in range(cfg.ticks_a, 100 * cfg.ticks_a, cfg.ticks_a):
        c.t = tick * cfg.sim.dt
        assert att.on_state(st(tick)) is not None
        if tick == 50 * cfg.ticks_a:
            assert att.on_state(st(tick + FAR)) is None  # used to silence control for the rest of the run
            assert att.on_reference(Prediction(tick + FAR, 0, ref0.h, ref0.x0, ref0.X, ref0.U, 1.0)) is None
    assert att.counter.counts() == {"future": 2}
    assert len(att.rec.command_ticks) == 100


# -- the position stage ------------------------------------------------------------------------
def test_position_lockstep_rejects_states_the_plant_cannot_have_reached(cfg: Config) -> None:
    pos = PositionHandler(cfg, get("hover").setpoint, "lockstep")
    assert pos.on_state(st(cfg.ticks_p)) is None and pos.counter["future"] == 1  # before tick 0 was answered
    assert pos.on_state(st(0)) is not None
    assert pos.on_state(st(FAR)) is None and pos.counter["future"] == 2
    assert pos.on_state(st(cfg.ticks_p)) is not None


def _failing(pos: PositionHandler, monkeypatch: pytest.MonkeyPatch) -> None:
    """Make every solve of ``pos`` report what IPOPT reports with max_iter = 1."""
    failed = SolveInfo("Maximum_Iterations_Exceeded", 1, False)
    step = pos.controller.step

    def step_failing(tick: int, x: np.ndarray) -> Prediction:
        pred = step(tick, x)
        pos.controller.ocp.info = failed
        return pred

    monkeypatch.setattr(pos.controller, "step", step_failing)


def test_a_failed_solve_publishes_the_shifted_previous_solution(cfg: Config, monkeypatch: pytest.MonkeyPatch
                                                                  ) -> None:
    pos = PositionHandler(cfg, get("step").setpoint, "lockstep")
    first = pos.on_state(st(0))
    assert first is not None and first.flags == 0
    _failing(pos, monkeypatch)
    nxt = pos.on_state(st(cfg.ticks_p))
    assert nxt is not None and nxt.flags & PREDICTION_SHIFTED and nxt.tick == cfg.ticks_p
    np.testing.assert_array_equal(nxt.X[:-1], first.X[1:])  # one sample on
    np.testing.assert_array_equal(nxt.X[-1], first.X[-1])
    np.testing.assert_array_equal(nxt.U[:-1], first.U[1:])
    assert pos.solver_failures == 1 and "did not converge" in pos.events[0]
    fresh = PositionHandler(cfg, get("step").setpoint, "lockstep")
    _failing(fresh, monkeypatch)
    only = fresh.on_state(st(0))
    assert only is not None and only.flags == PREDICTION_UNCONVERGED  # nothing to shift: flagged iterate


def test_position_solves_slower_than_h_p_are_overruns(cfg: Config, monkeypatch: pytest.MonkeyPatch) -> None:
    # a solver made slow here (its reported solve time), not a real one: the behaviour holds on any machine
    clock = Clock()
    pos = PositionHandler(cfg, get("step").setpoint, "realtime", clock=clock)
    step = pos.controller.step
    slow_ms = {cfg.ticks_p: 2e3 * cfg.position.h}  # tick -> reported solve time: twice h_p

    def slow(tick: int, x: np.ndarray) -> Prediction:
        return dataclasses.replace(step(tick, x), solve_ms=slow_ms.get(tick, 0.1))

    monkeypatch.setattr(pos.controller, "step", slow)
    first = pos.on_state(st(0))
    assert first is not None and first.flags == 0 and pos.overruns == 0
    clock.t = cfg.position.h
    late = pos.on_state(st(cfg.ticks_p))
    assert late is not None and late.flags & PREDICTION_LATE and pos.overruns == 1
    assert "longer than h_p" in pos.events[-1] and pos.solver_failures == 0  # slow, but it delivers
    clock.t = 2 * cfg.position.h
    nxt = pos.on_state(st(2 * cfg.ticks_p))
    assert nxt is not None and nxt.flags == 0 and pos.overruns == 1
    lockstep = PositionHandler(cfg, get("step").setpoint, "lockstep")
    monkeypatch.setattr(lockstep.controller, "step", slow)
    assert lockstep.on_state(st(0)) is not None
    timed = lockstep.on_state(st(cfg.ticks_p))
    assert timed is not None and timed.flags == 0 and lockstep.overruns == 0  # lockstep has no clock to overrun


def test_the_position_stage_gets_its_samples_and_four_spares_and_ends_with_the_plant(cfg: Config) -> None:
    tp, ta = cfg.ticks_p, cfg.ticks_a
    forwarded = [k for k in range(2 * tp + 20) if position_input(k, tp, ta)]
    assert forwarded == [s + j * ta for s in (0, tp, 2 * tp) for j in range(SAMPLE_SPARES + 1)]
    pos = PositionHandler(cfg, get("hover").setpoint, "lockstep")
    assert pos.on_state(st(0)) is not None and pos.on_state(st(SAMPLE_SPARES * ta)) is None
    planned = tp - ta  # the run ends before the next sample: the newest state the stage has is h_p behind
    assert planned > SAMPLE_SPARES * ta + pos.window.slack_ticks
    assert pos.end_fits(ControlMsg(planned, CONTROL_COMPLETE, planned), planned) is None
    beyond = tp + ta  # the plant cannot pass tick tp without this stage's answer
    assert pos.end_fits(ControlMsg(beyond, CONTROL_COMPLETE, beyond), beyond) is not None


def test_a_position_stage_restarted_too_late_takes_the_runs_end_without_a_rejection(cfg: Config) -> None:
    """Restarted mid-flight, the run ends before it took a state: the completion at the planned end
    ends it (an event, no rejected input); any other word is still refused."""
    planned = 40 * cfg.ticks_p
    pos = PositionHandler(cfg, get("step").setpoint, "realtime")
    assert pos.end_fits(ControlMsg(planned - 10, CONTROL_COMPLETE, planned), planned) is not None  # not the end
    assert pos.end_fits(ControlMsg(planned, CONTROL_COMPLETE, planned + 1), planned) is not None  # another run
    assert pos.end_fits(ControlMsg(planned, CONTROL_COMPLETE, planned), planned) is None
    assert "before this stage took a state" in pos.events[-1]
    lockstep = PositionHandler(cfg, get("step").setpoint, "lockstep")
    assert lockstep.end_fits(ControlMsg(planned, CONTROL_COMPLETE, planned), planned) is not None
