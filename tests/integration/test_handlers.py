"""The services' decisions, stepped without a network: lockstep waits, retransmissions, realtime."""

from __future__ import annotations

import numpy as np
import pytest

from attitude_ctrl.handler import AttitudeHandler
from bridge.messages import ActuatorMsg, SetpointMsg, StateMsg
from foundation.config import Config
from foundation.scenarios import get
from foundation.state import Prediction, hover_state
from model import quadrotor
from plant.handler import PlantHandler
from plant.simulator import BuiltinPlant
from position_ctrl.handler import PositionHandler
from position_ctrl.reference import reference_trajectory


def hover_state_msg(tick: int) -> StateMsg:
    return StateMsg(tick, 0, hover_state())


class SimClock:
    """A realtime receiver's clock, moved by the test: ``at(tick)`` sets it to that tick's time."""

    def __init__(self, dt: float) -> None:
        self.dt, self.t = dt, 0.0

    def __call__(self) -> float:
        return self.t

    def at(self, tick: int) -> int:
        self.t = tick * self.dt
        return tick


@pytest.fixture(scope="module")
def ref0(cfg: Config) -> Prediction:
    pos = PositionHandler(cfg, get("step").setpoint, "lockstep")
    ref = pos.on_state(hover_state_msg(0))
    assert ref is not None
    return ref


def test_position_solves_only_on_its_grid_and_repeats_itself(cfg: Config) -> None:
    pos = PositionHandler(cfg, get("hover").setpoint, "lockstep")
    first = pos.on_state(hover_state_msg(0))
    assert first is not None and first.tick == 0 and first.N == cfg.position.N
    assert pos.on_state(hover_state_msg(0)) is first  # a retransmitted state: the same answer, no new solve
    assert pos.on_state(hover_state_msg(2)) is None
    assert pos.on_state(hover_state_msg(cfg.ticks_p)) is not None
    assert len(pos.solve_ms) == 2


def test_position_realtime_solves_once_per_sample_on_the_attitude_grid(cfg: Config) -> None:
    clock = SimClock(cfg.sim.dt)
    pos = PositionHandler(cfg, get("hover").setpoint, "realtime", clock=clock)
    assert pos.on_state(hover_state_msg(0)) is not None
    assert pos.on_state(hover_state_msg(clock.at(cfg.ticks_p - 2))) is None  # not due yet
    assert pos.on_state(hover_state_msg(clock.at(cfg.ticks_p + 1))) is None  # due, but off the h_a grid
    late = pos.on_state(hover_state_msg(clock.at(cfg.ticks_p + 4)))  # the first one on the grid after the due time
    assert late is not None and late.tick == cfg.ticks_p + 4


def test_attitude_lockstep_waits_for_the_reference_of_the_same_tick(cfg: Config, ref0: Prediction) -> None:
    att = AttitudeHandler(cfg, "cascade", "lockstep")
    assert att.on_state(hover_state_msg(0)) is None  # tick 0 needs the reference computed from state 0
    assert att.waiting_tick == 0
    cmd = att.on_reference(ref0)
    assert isinstance(cmd, ActuatorMsg) and cmd.tick == 0
    assert att.on_state(hover_state_msg(0)) is cmd  # retransmission: the cached command
    nxt = att.on_state(hover_state_msg(cfg.ticks_a))
    assert nxt is not None and nxt.tick == cfg.ticks_a  # between position samples no reference is needed
    for tick in range(2 * cfg.ticks_a, cfg.ticks_p, cfg.ticks_a):
        assert att.on_state(hover_state_msg(tick)) is not None
    assert att.on_state(hover_state_msg(cfg.ticks_p)) is None  # the next sample waits again


def test_attitude_reference_may_arrive_before_the_state(cfg: Config, ref0: Prediction) -> None:
    att = AttitudeHandler(cfg, "cascade", "lockstep")
    assert att.on_reference(ref0) is None
    cmd = att.on_state(hover_state_msg(0))
    assert cmd is not None and cmd.tick == 0


def test_monolithic_passes_the_first_control_through_and_holds_it(cfg: Config, ref0: Prediction) -> None:
    att = AttitudeHandler(cfg, "monolithic", "lockstep")
    att.on_reference(ref0)
    cmd = att.on_state(hover_state_msg(0))
    assert cmd is not None
    np.testing.assert_array_equal(att.rec.U[-1], ref0.U[0])
    np.testing.assert_array_equal(cmd.omega, quadrotor.motor_speeds(cfg.airframe, ref0.U[0]))
    for tick in range(cfg.ticks_a, cfg.ticks_a * 10, cfg.ticks_a):
        assert att.on_state(hover_state_msg(tick)) is not None
    later = att.on_state(hover_state_msg(cfg.ticks_a * 10))
    assert later is not None
    np.testing.assert_array_equal(att.rec.U[-1], ref0.U[0])
    np.testing.assert_array_equal(later.omega, cmd.omega)
    assert len(att.rec.solve_ms) == 0
    assert att.rec.command_ticks.tolist() == list(range(0, cfg.ticks_a * 11, cfg.ticks_a))


def test_attitude_realtime_starts_with_a_reference_and_reports_its_loss(cfg: Config, ref0: Prediction) -> None:
    clock = SimClock(cfg.sim.dt)
    att = AttitudeHandler(cfg, "cascade", "realtime", clock=clock)
    assert att.on_state(hover_state_msg(0)) is None  # no reference yet: no command (the plant waits)
    first = att.on_reference(ref0)
    assert first is not None
    assert att.on_state(hover_state_msg(0)) is first  # the plant re-sends state 0 if the answer was lost
    assert att.on_state(hover_state_msg(clock.at(1))) is None  # off the h_a grid
    for tick in range(2, 3 * cfg.ticks_p, cfg.ticks_a):  # references stopped coming
        cmd = att.on_state(hover_state_msg(clock.at(tick)))
        assert cmd is not None and np.all(np.isfinite(cmd.omega))
    assert any("no reference for" in e for e in att.rec.events)
    assert att.rec.lost_since_tick == 2 * cfg.ticks_p and att.rec.max_reference_age_s > 2 * cfg.position.h
    beyond = att.on_state(hover_state_msg(clock.at(cfg.ticks_p * (cfg.position.N + 3))))  # past the prediction
    assert beyond is not None and np.all(np.isfinite(beyond.omega))
    att.finish(cfg.ticks_p * (cfg.position.N + 3))
    assert att.rec.hold_s == pytest.approx((cfg.ticks_p * (cfg.position.N + 1)) * cfg.sim.dt)
    assert att.rec.silent_since_tick == 0  # no reference since the first: the position stage is lost


def test_plant_lockstep_steps_only_on_the_awaited_command(cfg: Config) -> None:
    plant = BuiltinPlant(cfg.airframe, cfg.sim)
    h = PlantHandler(cfg, plant, "lockstep", n_ticks=5, seed=0)
    omega = quadrotor.motor_speeds(cfg.airframe, quadrotor.hover_control(cfg.airframe))
    assert h.on_actuator(ActuatorMsg(3, 0, 0, omega)) is None and h.counter["future"] == 1  # not published yet
    s = h.on_actuator(ActuatorMsg(0, 0, 0, omega))
    assert s is not None and s.tick == cfg.ticks_a  # the command is held for h_a
    assert h.on_actuator(ActuatorMsg(0, 0, 0, omega)) is None and h.rec.stale_commands == 1  # a duplicate
    h.on_actuator(ActuatorMsg(2, 0, 0, omega))
    last = h.on_actuator(ActuatorMsg(4, 0, 0, omega))
    assert last is None and h.done and h.tick == 5  # the last period is cut at the end of the run
    X, om = h.trajectory()
    assert X.shape == (6, 13) and om.shape == (5, 4)


def test_plant_realtime_counts_deadline_misses_and_holds(cfg: Config) -> None:
    plant = BuiltinPlant(cfg.airframe, cfg.sim)
    h = PlantHandler(cfg, plant, "realtime", n_ticks=100, seed=0)
    omega = quadrotor.motor_speeds(cfg.airframe, quadrotor.hover_control(cfg.airframe))
    h.on_actuator(ActuatorMsg(0, 0, 0, omega))
    for _ in range(10):
        h.advance(0)
    h.on_actuator(ActuatorMsg(2, 0, 0, omega))  # arrives at tick 10: far too late
    h.on_actuator(ActuatorMsg(2, 0, 0, omega))  # duplicate
    assert h.rec.deadline_misses == 1 and h.rec.stale_commands == 1
    assert h.rec.held_ticks > 0


def test_resampling_ahead_of_the_next_step_changes_no_command(cfg: Config) -> None:
    """The attitude service resamples the next step's reference after each command
    (``prepare_next``); a flight so gives the commands of the in-process runner's (resampled
    when first needed), bit for bit."""
    step = get("step")

    def fly(prepare: bool) -> list[bytes]:
        plant_h = PlantHandler(cfg, BuiltinPlant(cfg.airframe, cfg.sim), "lockstep", 2 * cfg.ticks_p + 40, 0)
        pos = PositionHandler(cfg, step.setpoint, "lockstep")
        att = AttitudeHandler(cfg, "cascade", "lockstep")
        out = []
        st: StateMsg | None = plant_h.state_msg()
        while st is not None:
            ref = pos.on_state(st)
            if ref is not None:
                att.on_reference(ref)
            cmd = att.on_state(st)
            assert cmd is not None
            out.append(cmd.omega.tobytes())
            if prepare:
                att.prepare_next()
            st = plant_h.on_actuator(cmd)
        return out

    with_prepare = fly(True)
    assert len(with_prepare) > cfg.ticks_p // cfg.ticks_a  # across a new reference
    assert with_prepare == fly(False)


def test_a_ground_station_set_point_applies_at_the_first_sample_at_or_after_its_tick(cfg: Config) -> None:
    """The vehicle's SetpointMsg (docs/gcs.md): kept until its sample, in tick order, checked again
    against the envelope; the reference then leads to it (the preview's last point nearer it)."""
    pos = PositionHandler(cfg, get("hover").setpoint, "lockstep")
    tp = cfg.ticks_p
    assert pos.on_state(hover_state_msg(0)) is not None
    pos.on_setpoint(SetpointMsg(tp + 1, 0, np.array([1.0, 0.0, -1.0]), 0.0, 1.0))  # between two samples
    pos.on_setpoint(SetpointMsg(tp + 1, 0, np.array([5.0, 0.0, -1.0]), 0.0, 1.0))  # the same seq again: stale
    pos.on_setpoint(SetpointMsg(tp, 1, np.array([20.0, 0.0, -1.0]), 0.0, 1.0))  # outside the box
    pos.on_setpoint(SetpointMsg(50 * tp, 2, np.array([0.0, 1.0, -1.0]), 0.0, 1.0))  # far beyond the window
    assert pos.counter.counts() == {"stale": 1, "envelope": 1, "future": 1}
    assert pos.on_state(hover_state_msg(tp)) is not None and pos.setpoints == []  # tick tp < tp + 1: not yet
    ref = pos.on_state(hover_state_msg(2 * tp))
    assert ref is not None and [s["tick"] for s in pos.setpoints] == [2 * tp]
    t0 = 2 * tp * cfg.sim.dt
    assert np.allclose(pos.plan.at(t0)[0], 0.0) and np.allclose(pos.plan.at(t0 + 10.0)[0], (1.0, 0.0, -1.0))
    # the reference moves towards it at 1 m/s (the preview of the solve at 2 tp: N h_p = 9 s ahead)
    X_ref, _ = reference_trajectory(pos.plan, t0, cfg.position.N, cfg.position.h, cfg.airframe)
    assert np.allclose(X_ref[0, :3], 0.0) and np.allclose(X_ref[2, :3], 0.6 * np.array([1, 0, -1]) / np.sqrt(2))
    assert np.allclose(X_ref[-1, :3], (1.0, 0.0, -1.0))
