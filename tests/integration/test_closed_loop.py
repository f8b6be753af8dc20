"""Closed-loop behaviour of the paper's scenarios (sec. 6), in process. Marked slow."""

from __future__ import annotations

import numpy as np
import pytest

from foundation.config import Config
from foundation.runargs import CONTROLLERS
from foundation.scenarios import RECT_CORNERS, RECT_SIDE, RECT_SPEED, RECT_START, get
from model import quadrotor
from quadcascade import cosim, metrics
from quadcascade.result import RunResult

pytestmark = pytest.mark.slow

#: disturbance used for the paper's central claim (rad/s^2 std. dev. per 1 ms plant step)
SIGMA = 20.0


@pytest.fixture(scope="module")
def step_runs(cfg: Config) -> dict[str, RunResult]:
    return {c: cosim.run(cfg, get("step"), c) for c in CONTROLLERS}


def test_both_controllers_settle_at_the_target(step_runs: dict[str, RunResult]) -> None:
    for r in step_runs.values():
        final = r.X[-1, quadrotor.P]
        np.testing.assert_allclose(final, [0.0, 1.0, 0.0], atol=0.02)
        assert np.abs(r.X[-1, quadrotor.V]).max() < 0.05
        # settled: the last second stays within 3 cm of the target
        last = r.t >= r.t[-1] - 1.0
        assert np.abs(r.X[last, 1] - 1.0).max() < 0.03


def test_cascade_and_monolithic_agree_without_disturbance(step_runs: dict[str, RunResult]) -> None:
    casc, mono = (metrics.mse_cm2(step_runs[c].X[:, 0:3], step_runs[c].P_ref) for c in ("cascade", "monolithic"))
    assert abs(casc - mono) / mono < 0.05
    assert metrics.max_diff_cm(step_runs["cascade"], step_runs["monolithic"]) < 3.0
    assert 20 < casc < 400  # a real step response, not a trivial one


def test_every_applied_control_satisfies_the_motor_limits(step_runs: dict[str, RunResult], cfg: Config) -> None:
    for r in step_runs.values():
        assert r.motor_limit_violations == 0
        excess = max(quadrotor.motor_limit_excess(cfg.airframe, u) for u in r.U)
        assert excess < 1e-6
        assert np.all((r.omega >= 0) & (r.omega <= cfg.airframe.omega_max))
    assert step_runs["cascade"].qp_failures == 0


def test_same_command_twice_is_bit_identical(cfg: Config, step_runs: dict[str, RunResult]) -> None:
    again = cosim.run(cfg, get("step"), "cascade")
    assert np.array_equal(again.X, step_runs["cascade"].X)
    assert np.array_equal(again.U, step_runs["cascade"].U)
    disturbed = [cosim.run(cfg, get("step"), "cascade", sigma=5.0, seed=4, duration=1.5) for _ in range(2)]
    assert np.array_equal(disturbed[0].X, disturbed[1].X)
    other_seed = cosim.run(cfg, get("step"), "cascade", sigma=5.0, seed=5, duration=1.5)
    assert not np.array_equal(other_seed.X, disturbed[0].X)


def test_cascade_rejects_disturbances_better(cfg: Config) -> None:
    """The paper's central claim (Fig. 5, 7): lower median MSE under angular-acceleration noise."""
    res = {c: [metrics.mse_cm2(r.X[:, 0:3], r.P_ref)
               for r in (cosim.run(cfg, get("step"), c, sigma=SIGMA, seed=s) for s in range(5))]
           for c in CONTROLLERS}
    med = {c: float(np.median(v)) for c, v in res.items()}
    assert med["cascade"] < 0.75 * med["monolithic"], med


def test_rectangle_tracks_all_four_corners(cfg: Config) -> None:
    r = cosim.run(cfg, get("rectangle"), "cascade")
    edge = RECT_SIDE / RECT_SPEED
    for i, corner in enumerate(RECT_CORNERS[1:], start=1):
        t_corner = RECT_START + i * edge
        near = np.abs(r.t - t_corner) <= 1.0
        dist = np.linalg.norm(r.X[near][:, 0:3] - corner, axis=1)
        assert dist.min() < 0.15, (i, dist.min())
    m = metrics.summarize(r)
    assert m["mse_cm2"] < 50 and m["motor_limit_violations"] == 0


def test_an_unimpaired_reference_link_is_the_lockstep_run(cfg: Config, step_runs: dict[str, RunResult]) -> None:
    """The realtime semantics of the attitude stage with a perfect link give the lockstep run."""
    for controller in CONTROLLERS:
        r = cosim.run(cfg, get("step"), controller, ref_delay=1e-9)
        assert np.array_equal(r.X, step_runs[controller].X)


def test_the_cascade_tolerates_reference_delay_that_breaks_the_monolithic_controller(
        cfg: Config, step_runs: dict[str, RunResult]) -> None:
    """What latency does to a cascade: 60 ms between the stages cost the cascade nothing."""
    base = {c: metrics.mse_cm2(r.X[:, 0:3], r.P_ref) for c, r in step_runs.items()}
    late = {c: cosim.run(cfg, get("step"), c, ref_delay=0.06) for c in CONTROLLERS}
    mse = {c: metrics.mse_cm2(r.X[:, 0:3], r.P_ref) for c, r in late.items()}
    assert abs(mse["cascade"] - base["cascade"]) / base["cascade"] < 0.1, mse
    assert mse["monolithic"] > 3 * base["monolithic"], mse
    assert np.linalg.norm(late["cascade"].X[-1, 0:3] - [0, 1, 0]) < 0.02


def test_lost_references_are_seeded_and_survived(cfg: Config, step_runs: dict[str, RunResult]) -> None:
    runs = [cosim.run(cfg, get("step"), "cascade", ref_loss=0.3, seed=s) for s in (1, 1, 2)]
    assert runs[0].refs_lost > 0 and np.array_equal(runs[0].X, runs[1].X)
    assert runs[2].refs_lost != runs[0].refs_lost or not np.array_equal(runs[2].X, runs[0].X)
    base = metrics.mse_cm2(step_runs["cascade"].X[:, 0:3], step_runs["cascade"].P_ref)
    for r in runs:
        assert metrics.mse_cm2(r.X[:, 0:3], r.P_ref) < 1.5 * base
        assert np.linalg.norm(r.X[-1, 0:3] - [0, 1, 0]) < 0.05


def test_a_tick_without_a_command_is_counted_and_flown_as_the_failsafe(cfg: Config,
                                                                       monkeypatch: pytest.MonkeyPatch) -> None:
    """Issue 24: a reference the wire rejects leaves the lockstep attitude stage without a command; the
    run holds the last one for [sim] command_timeout, then cuts the motors, and ends in a verdict."""
    carry = cosim.MemoryWire.carry_reference
    monkeypatch.setattr(cosim.MemoryWire, "carry_reference",
                        lambda self, msg: None if msg.tick == 600 else carry(self, msg))
    r = cosim.run(cfg, get("step"), "cascade", duration=1.5)
    assert r.missed_commands > 0 and "motors cut at t = 0.850 s" in r.failsafe
    cut = round(0.85 / cfg.sim.dt)
    np.testing.assert_array_equal(r.omega[cut:], 0.0)
    assert np.all(r.omega[:cut] > 0)
    v = metrics.summarize(r)["verdict"]
    assert not v["ok"] and v["reasons"][0]["kind"] == "failsafe"
