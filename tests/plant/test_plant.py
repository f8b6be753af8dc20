"""The built-in plant: integer ticks, |q| = 1, the seeded disturbance, bad input."""

from __future__ import annotations

import numpy as np
import pytest

from foundation.config import Config
from foundation.state import hover_state
from model import quadrotor
from plant.simulator import BuiltinPlant, Disturbance, PlantError


def hover_omega(cfg: Config) -> np.ndarray:
    return quadrotor.motor_speeds(cfg.airframe, quadrotor.hover_control(cfg.airframe))


def test_hover_stays_put_and_ticks_count(cfg: Config) -> None:
    p = BuiltinPlant(cfg.airframe, cfg.sim)
    p.reset(hover_state(), seed=0)
    for _ in range(500):
        x = p.step(hover_omega(cfg))
    assert p.tick == 500
    np.testing.assert_allclose(x, hover_state(), atol=1e-12)


def test_quaternion_stays_unit_while_spinning(cfg: Config) -> None:
    p = BuiltinPlant(cfg.airframe, cfg.sim, sigma=5.0)
    x0 = hover_state()
    x0[quadrotor.W] = [3.0, -2.0, 5.0]
    p.reset(x0, seed=3)
    w = hover_omega(cfg) * np.array([1.01, 0.99, 1.0, 1.0])
    for _ in range(2000):
        x = p.step(w)
    assert abs(np.linalg.norm(x[quadrotor.Q]) - 1) < 1e-14


def test_disturbance_is_seeded_and_has_sigma() -> None:
    a, b = Disturbance(2.0, seed=7), Disturbance(2.0, seed=7)
    sa = np.array([a.sample() for _ in range(20000)])
    sb = np.array([b.sample() for _ in range(20000)])
    assert np.array_equal(sa, sb)
    np.testing.assert_allclose(sa.std(axis=0), 2.0, rtol=0.03)
    assert not np.any(Disturbance(0.0).sample())


def test_disturbance_changes_only_the_angular_rates_first(cfg: Config) -> None:
    p = BuiltinPlant(cfg.airframe, cfg.sim, sigma=10.0)
    p.reset(hover_state(), seed=1)
    x = p.step(hover_omega(cfg))
    assert np.linalg.norm(x[quadrotor.W]) > 0
    np.testing.assert_allclose(x[quadrotor.P], 0, atol=1e-9)


def test_bad_commands_and_states_are_rejected(cfg: Config) -> None:
    p = BuiltinPlant(cfg.airframe, cfg.sim)
    p.reset(hover_state(), seed=0)
    with pytest.raises(PlantError, match="not 4 finite motor speeds"):
        p.step(np.array([1.0, np.nan, 1.0, 1.0]))
    with pytest.raises(PlantError, match="not 4 finite motor speeds"):
        p.step(np.ones(3))
    bad = hover_state()
    bad[quadrotor.V][1] = np.inf
    with pytest.raises(PlantError, match="initial state entry vy is inf"):
        p.reset(bad, seed=0)
    with pytest.raises(PlantError, match="sigma"):
        BuiltinPlant(cfg.airframe, cfg.sim, sigma=-1.0)


def test_saturation_is_counted(cfg: Config) -> None:
    p = BuiltinPlant(cfg.airframe, cfg.sim)
    p.reset(hover_state(), seed=0)
    p.step(np.array([2000.0, 0, 0, 0]))
    p.step(hover_omega(cfg))
    assert p.stats.saturated_commands == 1
