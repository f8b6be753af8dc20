"""The ground under the plant: the built-in plant and the generated FMUs (FMI 2 and 3) rest, lift off and
touch down alike (one contact model, model.ground), and the plant's record reports the touchdowns."""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from fmpy import read_model_description, simulate_fmu

from bridge.messages import ActuatorMsg
from foundation import scenarios, verdict
from foundation.config import Config
from foundation.scenarios import FREE_AIR_GROUND_Z, Scenario
from foundation.state import NMOTORS, hover_state
from model import ground, quadrotor
from plant import simulator
from plant.fmu import build_fmu, check_fmu, fmu_main
from plant.fmu_plant import FmuPlant
from plant.handler import PlantHandler
from plant.simulator import BuiltinPlant, Disturbance, Plant, PlantError

CFG = Config()
AF, SIM = CFG.airframe, CFG.sim
KINDS = ("builtin", "fmi2", "fmi3")


@pytest.fixture(scope="module")
def fmu_paths(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("ground_fmus")
    return {"fmi2": build_fmu(d / "plant.fmu"), "fmi3": build_fmu(d / "plant3.fmu", fmi_version=3)}


@pytest.fixture(params=KINDS)
def plant(request: pytest.FixtureRequest, fmu_paths: dict[str, Path]) -> Iterator[Plant]:
    if request.param == "builtin":
        yield BuiltinPlant(AF, SIM)
        return
    with FmuPlant(fmu_paths[request.param], AF, SIM) as p:
        yield p


def speeds(thrust: float) -> np.ndarray:
    """Four equal motor speeds giving ``thrust`` (N), no torque."""
    return quadrotor.motor_speeds(AF, np.array([thrust, 0.0, 0.0, 0.0]))


@pytest.mark.parametrize("gz", [0.0, -2.5])
def test_at_rest_with_idle_motors_it_stays_put(plant: Plant, gz: float) -> None:
    """Landed (tilted a little, yawed, anywhere) with the motors idle, then below weight: 5 s without a bit
    moving; the disturbance cannot turn a vehicle that stands on the ground."""
    x0 = hover_state((2.0, -1.0, gz), yaw=0.7)
    plant.reset(x0, seed=3, ground_z=gz)
    x = plant.state
    for k in range(5000):
        got = plant.step(np.zeros(NMOTORS) if k < 2500 else speeds(0.9 * AF.hover_thrust))
        assert got.tobytes() == x.tobytes(), k
    assert plant.ground_z == gz


def test_it_lifts_off_when_the_thrust_exceeds_the_weight(plant: Plant) -> None:
    plant.reset(hover_state((0.0, 0.0, 0.0)), seed=0, ground_z=0.0)
    for _ in range(200):
        x = plant.step(speeds(1.1 * AF.hover_thrust))
    t = 0.2
    assert x[2] == pytest.approx(-0.5 * 0.1 * AF.g * t**2, rel=0.02)  # 10 % above weight: 0.1 g upwards
    assert x[ground.VZ] < 0.0


def test_builtin_and_fmus_touch_down_and_rest_alike(fmu_paths: dict[str, Path]) -> None:
    """A tilted, drifting drop onto the ground and the rest after it: the FMUs fly the built-in plant's
    trajectory bit for bit (the same generated contact after the same RK4)."""
    x0 = hover_state((0.3, 0.2, -0.4), yaw=0.2)
    x0[quadrotor.V] = (0.5, -0.3, 0.8)
    x0[quadrotor.W] = (0.3, -0.2, 0.1)
    runs = []
    plants: list[Plant] = [BuiltinPlant(AF, SIM, sigma=2.0), FmuPlant(fmu_paths["fmi2"], AF, SIM, sigma=2.0),
                           FmuPlant(fmu_paths["fmi3"], AF, SIM, sigma=2.0)]
    for p in plants:
        p.reset(x0, seed=9, ground_z=0.0)
        runs.append(np.array([p.step(speeds(0.5 * AF.hover_thrust)) for _ in range(1500)]))
    assert runs[0][-1, 2] == 0.0 and np.all(runs[0][-1, 3:6] == 0.0)  # it landed and rests
    assert np.array_equal(runs[0], runs[1]) and np.array_equal(runs[0], runs[2])


def drop_scenario(height: float) -> Scenario:
    """Hovering at the origin with the ground ``height`` below it."""
    return dataclasses.replace(scenarios.get("hover"), name="drop", ground_z=height)


def test_a_drop_from_1_m_at_zero_thrust_is_a_hard_landing(plant: Plant) -> None:
    """The plant's record has the touchdown (tick, speed); the verdict says hard_landing (exit code 19)."""
    n = 1000
    h = PlantHandler(CFG, plant, "lockstep", n, seed=0, scenario=drop_scenario(1.0))
    while not h.done:
        h.on_actuator(ActuatorMsg(h.tick, 0, 0, np.zeros(NMOTORS)))
    (tick, speed), = h.rec.touchdowns  # one touchdown; resting after it is none
    t_fall = np.sqrt(2.0 / AF.g)
    assert tick * SIM.dt == pytest.approx(t_fall, abs=2 * SIM.dt)
    assert speed == pytest.approx(AF.g * t_fall, abs=AF.g * SIM.dt)  # 4.43 m/s, within one tick of gravity
    X, _ = h.trajectory()
    assert np.all(X[tick:, 2] == 1.0) and np.all(X[tick:, 3:6] == 0.0)
    v = verdict.judge(CFG.verdict, touchdowns=[(k * SIM.dt, s) for k, s in h.rec.touchdowns])
    assert v.kind == "hard_landing" and v.exit_code == 19 and f"{speed:.3g} m/s at t = " in v.reasons[0].detail


def test_a_gentle_touchdown_is_no_hard_landing(plant: Plant) -> None:
    """From 2 cm, motors idle: 0.63 m/s, below the default 1 m/s."""
    h = PlantHandler(CFG, plant, "lockstep", 200, seed=0, scenario=drop_scenario(0.02))
    while not h.done:
        h.on_actuator(ActuatorMsg(h.tick, 0, 0, np.zeros(NMOTORS)))
    (_, speed), = h.rec.touchdowns
    assert speed == pytest.approx(np.sqrt(2 * AF.g * 0.02), abs=AF.g * SIM.dt)
    assert verdict.judge(CFG.verdict, touchdowns=[(0.0, speed)]).ok


def test_a_landed_scenario_starts_on_the_ground_with_the_motors_idle() -> None:
    h = PlantHandler(CFG, BuiltinPlant(AF, SIM), "realtime", 100, seed=0, scenario=scenarios.get("gcs"))
    assert h.plant.state[2] == scenarios.HOME_GROUND_Z == h.plant.ground_z
    for _ in range(100):  # no command yet: the realtime plant flies its initial one, idle on the ground
        h.advance(0)
    assert not h.rec.touchdowns
    X, omega = h.trajectory()
    assert np.all(omega == 0.0) and np.all(X == X[0])


def test_disarmed_on_the_ground_is_parked_in_the_air_it_is_disarmed() -> None:
    """The plant counts the ticks flown disarmed (the verdict's ``disarmed``) only from above the ground."""
    for scenario, counted in ((scenarios.get("gcs"), 0), (scenarios.get("hover"), 20)):
        h = PlantHandler(CFG, BuiltinPlant(AF, SIM), "lockstep", 20, seed=0, scenario=scenario)
        while not h.done:
            h.on_actuator(ActuatorMsg(h.tick, 0, 0, speeds(AF.hover_thrust)), armed=False)
        assert h.rec.disarms == [0] and h.rec.disarmed_ticks == counted
        assert np.all(h.trajectory()[1] == 0.0)  # the motors idled either way


def test_the_ground_in_free_air_leaves_the_trajectory_bit_for_bit() -> None:
    """The paper's scenarios' ground (10 m below the origin) is evaluated at every step and never reached:
    the plant (compiled, with the contact) flies bit for bit what eq. 3's RK4 step without any ground
    flies, from the same disturbance (the digest tests prove it for the closed loop,
    tests/integration/test_regression.py)."""
    plant = BuiltinPlant(AF, SIM, sigma=5.0)
    free, dist = simulator.free_step(AF, SIM), Disturbance(5.0, 4)
    x = plant.reset(hover_state(), 4, FREE_AIR_GROUND_Z)
    rng = np.random.default_rng(4)
    for k in range(3000):
        w = speeds(AF.hover_thrust * (1.0 + 0.5 * np.sin(k / 100))) + 30.0 * rng.standard_normal(4)
        got = plant.step(w)
        x = np.asarray(free(x, w, dist.sample())).reshape(-1)
        x[quadrotor.Q] /= np.sqrt(x[quadrotor.Q].dot(x[quadrotor.Q]))  # the plant's own renormalisation
        assert got.tobytes() == x.tobytes(), k
    assert abs(x[2]) > 0.5  # it flew (far from its ground)


def test_a_ground_that_is_not_a_number_is_refused_in_one_line(plant: Plant) -> None:
    with pytest.raises(PlantError, match="ground_z = nan m must be a finite number"):
        plant.reset(hover_state(), 0, ground_z=float("nan"))


def test_an_fmu_built_with_its_ground_elsewhere_rests_there(tmp_path: Path) -> None:
    """``quadcascade fmu build --param ground_z=-1.5``: the parameter's start value is the FMU's ground (a
    plant that does not set it, as a foreign tool would not, lands there)."""
    out = tmp_path / "g.fmu"
    assert fmu_main(["build", "--param", "ground_z=-1.5", "-o", str(out)]) == 0
    md = read_model_description(str(out))
    var = next(v for v in md.modelVariables if v.name == "ground_z")
    assert float(var.start) == -1.5 and var.causality == "parameter" and var.min is None
    idle = {f"omega{i}": 0.0 for i in range(4)}  # the inputs' start values are the hover speeds
    res = simulate_fmu(str(out), stop_time=1.0, output_interval=0.01, start_values={"pz_start": -2.0, **idle},
                       output=["pz", "vz"])
    assert res["pz"][-1] == -1.5 and res["vz"][-1] == 0.0  # dropped 0.5 m onto its ground
    assert res["pz"][10] < -1.9  # falling, at first


def test_fmu_check_says_where_the_ground_comes_from(fmu_paths: dict[str, Path]) -> None:
    text = check_fmu(fmu_paths["fmi2"], load=False)
    assert "ground: ground_z (set from the scenario" in text
    assert "ground_z" not in text.split("airframe parameters")[1].splitlines()[0]
