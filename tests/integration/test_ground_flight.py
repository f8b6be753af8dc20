"""Flights from the ground, in process: the scripted ``hop`` (take-off, hover, landing) and ``gcs`` parked."""

from __future__ import annotations

import re

import numpy as np
import pytest

from foundation import scenarios
from foundation.config import Config
from quadcascade import cosim, metrics, report


@pytest.fixture(scope="module")
def hop() -> cosim.RunResult:
    return cosim.run(Config(), scenarios.get("hop"), "cascade")


def test_hop_takes_off_hovers_and_lands_softly(hop: cosim.RunResult) -> None:
    r, dt = hop, Config().sim.dt
    z = r.X[:, 2]
    at = {s: round(s / dt) for s in (0.5, 3.5, 4.5, 12.0)}
    assert z[0] == 0.0 and np.all(z[: at[0.5]] > -0.01)  # from the ground (the preview sees the climb coming)
    assert np.all(np.abs(z[at[3.5]:at[4.5]] + scenarios.HOP_HEIGHT) < 0.05)  # hovering 1 m above home
    assert z.max() <= 0.0  # never below the ground
    landed = int(np.argmax((z == 0.0) & (np.arange(len(z)) > at[4.5])))  # back on the ground
    assert 8.0 <= landed * dt <= 9.5
    assert np.all(z[landed:] == 0.0) and np.all(r.X[landed:] == r.X[-1])  # and rests there
    assert np.all(np.abs(r.omega[landed + 300:]) < 1e-6)  # the motors idle (rad/s) from the next sample on
    assert len(r.touchdowns) >= 1 and max(v for _, v in r.touchdowns) < 0.5  # a soft landing
    assert np.max(np.linalg.norm(r.X[:, 0:2], axis=1)) < 0.01  # straight up and down
    v = metrics.judge(r)
    assert v.ok, v.summary()
    summary = metrics.summarize(r)
    assert summary["touchdowns"] == [{"t": t, "speed_m_s": s} for t, s in r.touchdowns]
    hardest = max(r.touchdowns, key=lambda ts: ts[1])
    line = rf"touchdowns +{len(r.touchdowns)} \(hardest {hardest[1]:.3g} m/s at t = {hardest[0]:.3f} s\)"
    assert re.search(line, report.table(summary))


def test_gcs_in_process_stays_parked_with_the_motors_idle() -> None:
    """The gcs scenario on its own (no ground station): landed at home, its set point home on the ground:
    the position stage predicts the rest (no solve), the motors idle, nothing moves."""
    r = cosim.run(Config(), scenarios.get("gcs"), "cascade", duration=3.0)
    assert np.all(r.X == r.X[0]) and r.X[0, 2] == scenarios.HOME_GROUND_Z
    assert np.all(np.abs(r.omega) < 1e-6) and not r.touchdowns
    assert metrics.judge(r).ok


def test_a_hard_landing_fails_the_run() -> None:
    """The same hop judged with a stricter touchdown bound than it flew: hard_landing, exit code 19."""
    r = cosim.run(Config().replace(verdict={"max_touchdown_speed": 0.01}), scenarios.get("hop"), "cascade")
    v = metrics.judge(r)
    assert v.kind == "hard_landing" and v.exit_code == 19


def test_hop_with_the_monolithic_controller_lands_as_well() -> None:
    r = cosim.run(Config(), scenarios.get("hop"), "monolithic")
    assert r.X[:, 2].min() < -0.95 and r.X[-1, 2] == 0.0 and np.all(r.X[-1, 3:6] == 0.0)
    assert max(v for _, v in r.touchdowns) < 0.5
    assert metrics.judge(r).ok


def _landing(descent_start: float) -> scenarios.Scenario:
    """``hop``, its descent started ``descent_start`` s into the run (the phase of the landing against h_p)."""
    return scenarios.Scenario("landing", descent_start + 7.0, scenarios.hop_setpoint(descent_start),
                              "hop, its descent at another phase",
                              ground_z=scenarios.HOME_GROUND_Z, landed=True)


@pytest.mark.parametrize("phase", [k * 0.025 for k in range(12)])
def test_a_landing_at_any_phase_of_h_p_touches_down_once_and_stays(phase: float) -> None:
    """The set point reaches the ground anywhere between two position samples (h_p = 0.3 s): the vehicle
    touches down softly and stays. Before the attitude stage's land detector (attitude_ctrl.handler,
    "Touchdown") a touchdown between two nodes with the plan's braking thrust on bounced it, higher at
    each bounce: at the phases 0.25-0.4 s up to 0.9 m, touchdowns at 1.5-1.7 m/s."""
    cfg = Config()
    start = scenarios.HOP_LAND + phase
    r = cosim.run(cfg, _landing(start), "cascade")
    z, dt = r.X[:, 2], cfg.sim.dt
    first = next(t for t, _ in r.touchdowns if t > start)  # the landing's first touchdown
    k = round(first / dt)
    assert z[k:].min() > -0.001, f"bounced {-z[k:].min():.3f} m off the ground"  # a micrometre lift at most
    assert max(v for t, v in r.touchdowns if t >= first) < 0.5  # ArduCopter's final descent, LAND_SPEED
    assert np.all(z[k + 10:] == 0.0) and np.all(r.omega[k + 2:] == 0.0)  # on the ground, idle from the next command
    assert metrics.judge(r).ok
