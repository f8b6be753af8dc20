"""The plant FMU: build, validate, run through FmuPlant, agree with the built-in plant, fail clearly.

The FMI 2.0 and FMI 3.0 FMUs are one model, one C core and the same variables, so every test of
a built FMU runs for both (``fmi`` = 2, 3); what differs between the versions (platform folder,
API names, GUID or instantiation token) is in :data:`VERSIONS`.
"""

from __future__ import annotations

import math
import re
import shutil
import subprocess
import zipfile
from collections.abc import Callable
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Literal

import numpy as np
import pytest
from fmpy.validation import validate_fmu

from foundation.config import Airframe, Sim
from foundation.scenarios import FREE_AIR_GROUND_Z
from foundation.state import STATE_NAMES, hover_state
from model import quadrotor
from plant.fmu import FmuError, FmuMapping, build_fmu, check_fmu, fmu_main
from plant.fmu import build as fmu_build
from plant.fmu_plant import FmuPlant
from plant.simulator import BuiltinPlant, Disturbance, Plant, PlantError

AF = Airframe()
SIM = Sim()
SIGMA = 0.8  # rad/s^2
HOVER = quadrotor.motor_speeds(AF, quadrotor.hover_control(AF))

Fmi = Literal[2, 3]
FMI = pytest.mark.parametrize("fmi", [2, 3])
OTHER: dict[int, Fmi] = {2: 3, 3: 2}  #: the other FMI version


@dataclass(frozen=True)
class Version:
    """What differs between an FMI 2.0 and an FMI 3.0 FMU, as the tests see it."""

    platform: str  #: the folder under binaries/
    wrapper: str  #: the FMI wrapper in sources/
    api: str  #: prefix of the FMI function names
    set_real: str  #: the function that sets Real / Float64 values
    instantiate: str
    token: str  #: modelDescription attribute of the GUID / instantiation token
    token_log: str  #: what the FMU's log calls it
    token_report: str  #: what check_fmu's report calls it
    real_type: str  #: the type of every variable


VERSIONS: dict[int, Version] = {
    2: Version("linux64", "fmi2_wrapper.c", "fmi2", "fmi2SetReal", "fmi2Instantiate", "guid", "GUID", "guid",
               "Real"),
    3: Version("x86_64-linux", "fmi3_wrapper.c", "fmi3", "fmi3SetFloat64", "fmi3InstantiateCoSimulation",
               "instantiationToken", "instantiation token", "instantiation token", "Float64"),
}


@dataclass(frozen=True)
class Fmus:
    nominal: Path
    wrench: Path
    variant: Path
    substeps3: Path
    coarse: Path


@pytest.fixture(scope="session")
def fmu_sets(tmp_path_factory: pytest.TempPathFactory) -> Callable[[int], Fmus]:
    """The test FMUs of one FMI version, built on first use (the FMI 3.0 files are ``*3.fmu``)."""
    built: dict[int, Fmus] = {}

    def get(fmi: int) -> Fmus:
        if fmi not in built:
            d = tmp_path_factory.mktemp(f"fmus{fmi}")
            tag = "" if fmi == 2 else str(fmi)
            version: Fmi = 3 if fmi == 3 else 2
            built[fmi] = Fmus(
                nominal=build_fmu(d / f"nominal{tag}.fmu", fmi_version=version),
                wrench=build_fmu(d / f"wrench{tag}.fmu", inputs="wrench", fmi_version=version),
                variant=build_fmu(d / f"variant{tag}.fmu", variant="motorlag_gyro", fmi_version=version),
                substeps3=build_fmu(d / f"sub3{tag}.fmu", dt=0.002, substeps=3, fmi_version=version),
                coarse=build_fmu(d / f"coarse{tag}.fmu", dt=0.0005, fmi_version=version),
            )
        return built[fmi]

    return get


@pytest.fixture
def fmus(fmu_sets: Callable[[int], Fmus], fmi: int) -> Fmus:
    """The test FMUs of the FMI version ``fmi`` the test is parametrised with."""
    return fmu_sets(fmi)


def command(k: int) -> np.ndarray:
    """A varying motor command; every 250th tick one motor is outside [0, omega_max]."""
    w = HOVER + 40.0 * np.sin(0.013 * k + np.arange(4)) + 15.0 * np.cos(0.071 * k)
    if k % 250 == 7:
        w[k % 4] = AF.omega_max + 50.0 if k % 500 == 7 else -20.0
    return w


def x_start() -> np.ndarray:
    x0 = hover_state((1.0, -2.0, -3.0), yaw=0.4)
    x0[quadrotor.V] = (0.5, -0.2, 0.1)
    x0[quadrotor.W] = (0.2, -0.1, 0.3)
    x0[quadrotor.Q] *= 1.0 + 1e-6  # not quite unit: both plants renormalise at reset
    return x0


def run(plant: Plant, n: int, seed: int = 11, x0: np.ndarray | None = None) -> np.ndarray:
    plant.reset(x_start() if x0 is None else x0, seed)
    xs = [plant.state]
    for k in range(n):
        xs.append(plant.step(command(k)))
    return np.array(xs)


def rewrite(src: Path, dst: Path, edit: Callable[[str], str] = lambda s: s,
            keep: Callable[[str], bool] = lambda name: True) -> Path:
    """Copy an FMU, editing its modelDescription.xml and keeping only some members."""
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w") as zout:
        for item in zin.infolist():
            if not keep(item.filename):
                continue
            data = zin.read(item.filename)
            if item.filename == "modelDescription.xml":
                data = edit(data.decode()).encode()
            zout.writestr(item, data)
    return dst


def rename_var(xml: str, old: str, new: str) -> str:
    out, n = re.subn(f'name="{re.escape(old)}"', f'name="{new}"', xml)
    assert n == 1, (old, n)
    return out


def standard_functions(fmi: int) -> list[str]:
    """The functions the FMI standard's fmi2Functions.h / fmi3Functions.h (shipped inside fmpy)
    declares; for FMI 2.0 those a co-simulation FMU has (the Model Exchange block left out)."""
    import fmpy

    header = Path(fmpy.__file__).parent / "c-code" / f"fmi{fmi}Functions.h"
    if not header.is_file():
        pytest.skip(f"no FMI {fmi} headers in fmpy")
    text = header.read_text()
    if fmi == 2:
        text = re.sub(r"Functions for FMI2 for Model Exchange.*?Functions for FMI2 for Co-Simulation", "", text,
                      flags=re.S)
    return re.findall(rf"^\s*FMI{fmi}_Export\s+fmi{fmi}\w+TYPE\s+(fmi{fmi}\w+);", text, re.M)


# --- building and validating -------------------------------------------------------------------


@FMI
def test_fmus_validate(fmus: Fmus, fmi: int) -> None:
    import fmpy

    v = VERSIONS[fmi]
    other_platform = VERSIONS[OTHER[fmi]].platform
    for path, ident, dt in ((fmus.nominal, "qc_nominal_motors", 0.001), (fmus.wrench, "qc_nominal_wrench", 0.001),
                            (fmus.variant, "qc_motorlag_gyro_motors", 0.001),
                            (fmus.substeps3, "qc_nominal_motors", 0.002)):
        assert validate_fmu(str(path)) == [], path
        with zipfile.ZipFile(path) as zf:
            names = set(zf.namelist())
            xml = zf.read("modelDescription.xml").decode()
        assert {"modelDescription.xml", f"binaries/{v.platform}/{ident}.so", f"sources/{v.wrapper}",
                "sources/qc_step.c", "sources/qc_step.h", "sources/qc_config.h", "sources/qc_core.h"} <= names
        assert not any(n.startswith(f"binaries/{other_platform}/") for n in names)
        assert ("sources/buildDescription.xml" in names) == (fmi == 3)
        assert f'fmiVersion="{fmi}.0"' in xml and f"{v.token}=" in xml
        assert ("guid=" in xml) == (fmi == 2) and ("instantiationToken=" in xml) == (fmi == 3)
        md = fmpy.read_model_description(str(path), validate=True)
        assert md.coSimulation.modelIdentifier == ident and md.modelExchange is None
        assert float(md.defaultExperiment.stepSize) == pytest.approx(dt)
        assert {var.type for var in md.modelVariables} == {v.real_type}
        by_name = {var.name: var for var in md.modelVariables}
        assert [u.variable.name for u in md.outputs][:13] == list(STATE_NAMES)
        assert {u.variable.name for u in md.initialUnknowns} == {var.name for var in md.modelVariables
                                                                 if var.causality == "output"}
        assert by_name["mass"].causality == "parameter" and by_name["mass"].variability == "tunable"
        assert by_name["px_start"].variability == "fixed" and by_name["px"].initial == "calculated"
        assert {u.name for u in md.unitDefinitions} >= {"m", "rad/s", "kg"}
        if fmi == 3:
            assert not md.coSimulation.hasEventMode
            assert float(md.coSimulation.fixedInternalStepSize) == pytest.approx(dt)  # fmpy keeps it a str
            (time,) = [var for var in md.modelVariables if var.causality == "independent"]
            assert time.name == "time" and time.unit == "s"
            assert "s" in {u.name for u in md.unitDefinitions}
            (bc,) = md.buildConfigurations
            assert bc.modelIdentifier == ident
            assert [f for s in bc.sourceFileSets for f in s.sourceFiles] == ["fmi3_wrapper.c", "qc_step.c"]


def test_fmi2_and_fmi3_have_the_same_variables(fmu_sets: Callable[[int], Fmus]) -> None:
    """Same names, value references, causalities and start values in both versions (FMI 3.0: plus time)."""
    import fmpy

    def table(path: Path) -> dict[str, tuple[int, str, str | None, str | None, str | None]]:
        md = fmpy.read_model_description(str(path))
        return {v.name: (v.valueReference, v.causality, v.variability, v.start, v.unit)
                for v in md.modelVariables if v.causality != "independent"}

    for f in fields(Fmus):
        assert table(getattr(fmu_sets(3), f.name)) == table(getattr(fmu_sets(2), f.name)), f.name


@FMI
def test_fmpy_simulates_the_fmu(fmus: Fmus, fmi: int) -> None:
    """A generic FMI importer (fmpy.simulate_fmu) runs it: at the default inputs it hovers; a step
    that is not a multiple of the internal step is refused."""
    import fmpy
    from fmpy.fmi1 import FMICallException

    from plant import fmu_plant

    res = fmpy.simulate_fmu(str(fmus.nominal), stop_time=0.2, output_interval=0.01,
                            start_values={"pz_start": -1.0}, output=["pz", "qw"])
    assert res["time"][-1] == pytest.approx(0.2)
    assert res["pz"][-1] == pytest.approx(-1.0, abs=1e-9)
    assert np.allclose(res["qw"], 1.0)
    res = fmpy.simulate_fmu(str(fmus.variant), stop_time=0.1, output_interval=0.002,
                            start_values={"omega0": 800.0}, output=["wz", "omega_m0"])
    assert res["omega_m0"][-1] > res["omega_m0"][0] and abs(res["wz"][-1]) > 0.0
    logged: list[bytes] = []
    try:
        with pytest.raises(FMICallException, match=f"{VERSIONS[fmi].api}DoStep"):
            fmpy.simulate_fmu(str(fmus.nominal), stop_time=0.01, output_interval=0.0015,
                              logger=lambda *args: logged.append(args[-1]))  # the message is the last argument
    finally:
        fmu_plant._claim_logger()  # FMI 2: fmpy's native log proxy must not keep the test's (soon freed) logger
    assert any(b"not a whole multiple of the internal step" in m for m in logged)


@FMI
def test_wrapper_matches_the_standard_headers(fmus: Fmus, fmi: int, tmp_path: Path) -> None:
    """Our own FMI declarations agree with the standard's headers (shipped inside fmpy), and the
    binary exports every function the standard declares for it (the unsupported ones as stubs)."""
    import ctypes

    import fmpy

    v = VERSIONS[fmi]
    headers = Path(fmpy.__file__).parent / "c-code"
    if not (headers / f"fmi{fmi}Functions.h").is_file() or shutil.which("gcc") is None:
        pytest.skip(f"no FMI {fmi} headers in fmpy or no gcc")
    with zipfile.ZipFile(fmus.nominal) as zf:
        zf.extractall(tmp_path)
    src = tmp_path / "sources"
    for extra in ([], ["-DQC_STANDARD_HEADERS", f"-I{headers}"]):
        proc = subprocess.run(["gcc", "-c", "-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", *extra,
                               f"-I{src}", str(src / v.wrapper), "-o", str(tmp_path / "w.o")],
                              capture_output=True, text=True)
        assert proc.returncode == 0, proc.stderr
    names = standard_functions(fmi)
    assert len(names) > (70 if fmi == 3 else 30) and f"{v.api}DoStep" in names and v.instantiate in names
    lib = ctypes.CDLL(str(tmp_path / "binaries" / v.platform / "qc_nominal_motors.so"))
    missing = [n for n in names if not hasattr(lib, n)]
    assert missing == []
    get_version = getattr(lib, f"{v.api}GetVersion")
    get_version.restype = ctypes.c_char_p
    assert get_version() == f"{fmi}.0".encode()


@FMI
def test_build_is_cached(fmi: Fmi, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    cache = tmp_path / "cache"
    calls: list[list[str]] = []
    real = fmu_build._run_gcc

    def counting(cmd: list[str], cwd: Path) -> None:
        calls.append(cmd)
        real(cmd, cwd)

    monkeypatch.setattr(fmu_build, "_run_gcc", counting)
    a = build_fmu(tmp_path / "a.fmu", cache_dir=cache, fmi_version=fmi)
    b = build_fmu(tmp_path / "b.fmu", cache_dir=cache, fmi_version=fmi)
    assert len(calls) == 1 and VERSIONS[fmi].wrapper in calls[0]
    assert a.read_bytes() == b.read_bytes()  # deterministic archive
    assert "-ffast-math" not in calls[0] and "-O2" in calls[0]
    build_fmu(tmp_path / "c.fmu", cache_dir=cache, params={"mass": 1.7}, fmi_version=fmi)  # other start value
    assert len(calls) == 2
    build_fmu(tmp_path / "d.fmu", cache_dir=cache, fmi_version=OTHER[fmi])  # the other version: another binary
    assert len(calls) == 3 and VERSIONS[OTHER[fmi]].wrapper in calls[2]


def test_build_rejects_bad_arguments(tmp_path: Path) -> None:
    with pytest.raises(FmuError, match="unknown FMU variant"):
        build_fmu(tmp_path / "x.fmu", variant="nope")
    with pytest.raises(FmuError, match="unknown FMU parameter 'tau_motor'"):
        build_fmu(tmp_path / "x.fmu", params={"tau_motor": 0.1})
    with pytest.raises(FmuError, match="mass = -1"):
        build_fmu(tmp_path / "x.fmu", params={"mass": -1.0})
    with pytest.raises(FmuError, match="needs inputs='motors'"):
        build_fmu(tmp_path / "x.fmu", variant="motorlag_gyro", inputs="wrench")
    with pytest.raises(FmuError, match="dt"):
        build_fmu(tmp_path / "x.fmu", dt=0.0)
    with pytest.raises(FmuError, match=r"unsupported FMI version 4: allowed 2, 3"):
        build_fmu(tmp_path / "x.fmu", fmi_version=4)  # type: ignore[arg-type]


def test_step_function_is_the_builtin_model() -> None:
    """The FMU's CasADi step (runtime parameters) is the built-in plant's step, at any airframe."""
    for af, sim in ((AF, SIM), (Airframe(mass=2.1, inertia=(0.02, 0.03, 0.05), a=1.3e-5, b=2e-6, c=3e-7),
                                 Sim(dt=0.002, substeps=2))):
        builtin = BuiltinPlant(af, sim)
        fn = fmu_build.step_function("motors", "nominal", sim.dt, sim.substeps, af.g)
        p = [af.mass, *af.inertia, af.a, af.b, af.c, FREE_AIR_GROUND_Z]  # the ground's height comes last
        rng = np.random.default_rng(3)
        for _ in range(50):
            x = x_start() + 0.1 * rng.standard_normal(quadrotor.NX)
            w = HOVER + 50 * rng.standard_normal(4)
            d = rng.standard_normal(3)
            xb = np.asarray(builtin._step_fn(x, w, d, FREE_AIR_GROUND_Z)).reshape(-1)
            xb[quadrotor.Q] /= np.linalg.norm(xb[quadrotor.Q])
            xf = np.asarray(fn(x, w, d, p)).reshape(-1)
            assert np.max(np.abs(xb - xf)) < 1e-14


# --- FmuPlant against the built-in plant ---------------------------------------------------------


@FMI
def test_open_loop_matches_builtin(fmus: Fmus, fmi: int, fmu_sets: Callable[[int], Fmus]) -> None:
    n = 2000
    builtin = BuiltinPlant(AF, SIM, sigma=SIGMA)
    with FmuPlant(fmus.nominal, AF, SIM, sigma=SIGMA) as fmu:
        assert fmu.interface.fmi_version == f"{fmi}.0" and fmu.interface.is_fmi3 == (fmi == 3)
        xb, xf = run(builtin, n), run(fmu, n)
        assert fmu.tick == n and fmu.stats.steps == n
        assert fmu.stats.saturated_commands == builtin.stats.saturated_commands > 0
        if fmi == 3:
            assert fmu.get(["time"])[0] == pytest.approx(n * SIM.dt)
    assert np.max(np.abs(xb[:, quadrotor.P] - xf[:, quadrotor.P])) < 1e-9
    assert np.max(np.abs(xb - xf)) < 1e-9
    assert np.ptp(xb[:, quadrotor.P], axis=0).max() > 0.5  # it really moved
    assert np.allclose(np.linalg.norm(xf[:, quadrotor.Q], axis=1), 1.0, atol=1e-15)
    with FmuPlant(fmu_sets(OTHER[fmi]).nominal, AF, SIM, sigma=SIGMA) as other:
        assert np.array_equal(run(other, n), xf)  # the same compiled step as the other version's FMU


@pytest.mark.slow
@FMI
@pytest.mark.parametrize("controller", ["cascade", "monolithic"])
def test_closed_loop_matches_builtin(fmus: Fmus, fmi: int, controller: str) -> None:
    """Flying the step scenario with disturbance: FMU plant = built-in plant to 1e-9 m."""
    from foundation import scenarios
    from foundation.config import Config
    from quadcascade import cosim

    cfg = Config()
    scenario = scenarios.get("step")
    kw = {"duration": 2.0, "sigma": 2.0, "seed": 3}
    rb = cosim.run(cfg, scenario, controller,  # type: ignore[arg-type]
                   plant=BuiltinPlant(cfg.airframe, cfg.sim, 2.0), **kw)
    with FmuPlant(fmus.nominal, cfg.airframe, cfg.sim, 2.0) as fmu:
        rf = cosim.run(cfg, scenario, controller, plant=fmu, plant_name=f"fmu{fmi}", **kw)  # type: ignore[arg-type]
    assert np.ptp(rb.X[:, quadrotor.P], axis=0).max() > 0.5
    assert np.max(np.abs(rb.X[:, quadrotor.P] - rf.X[:, quadrotor.P])) < 1e-9
    assert np.max(np.abs(rb.X - rf.X)) < 1e-9


@pytest.mark.slow
def test_fmu_plant_through_the_services(fmu_sets: Callable[[int], Fmus], tmp_path: Path) -> None:
    """``quadcascade run --plant X.fmu`` (lockstep, separate processes) = the built-in plant in process."""
    import json
    import sys

    from foundation import scenarios
    from foundation.config import Config
    from quadcascade import cosim

    fmus = fmu_sets(2)
    r = subprocess.run([sys.executable, "-m", "quadcascade", "run", "--duration", "1.5", "--plant", str(fmus.variant),
                        "--json", "--out", str(tmp_path / "variant")], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    assert json.loads(r.stdout)["plant"] == "variant.fmu"
    r = subprocess.run([sys.executable, "-m", "quadcascade", "run", "--duration", "1.5", "--plant", str(fmus.nominal),
                        "--json", "--out", str(tmp_path / "nominal")], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    with np.load(tmp_path / "nominal" / "plant.npz") as data:
        X = data["X"]
    cfg = Config()
    ref = cosim.run(cfg, scenarios.get("step"), "cascade", duration=1.5)
    assert np.max(np.abs(X - ref.X)) < 1e-9


def test_sim_rejects_a_bad_fmu_in_one_line(tmp_path: Path) -> None:
    import sys

    bad = tmp_path / "notes.fmu"
    bad.write_text("not a zip")
    r = subprocess.run([sys.executable, "-m", "quadcascade", "sim", "--plant", str(bad), "--out", str(tmp_path)],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and "notes.fmu" in r.stderr


@FMI
def test_other_airframe_same_binary(fmus: Fmus, fmi: int) -> None:
    """Parameters are set at run time: the nominal FMU is any airframe."""
    af = Airframe(mass=1.9, inertia=(0.017, 0.012, 0.03), a=1.2e-5, b=1.5e-6, c=2e-7)
    builtin = BuiltinPlant(af, SIM, sigma=SIGMA)
    with FmuPlant(fmus.nominal, af, SIM, sigma=SIGMA) as fmu:
        assert np.max(np.abs(run(builtin, 800) - run(fmu, 800))) < 1e-9


@FMI
def test_wrench_fmu_matches_builtin(fmus: Fmus, fmi: int) -> None:
    builtin = BuiltinPlant(AF, SIM, sigma=SIGMA)
    with FmuPlant(fmus.wrench, AF, SIM, sigma=SIGMA) as fmu:
        assert fmu.interface.input_kind == "wrench"
        assert np.max(np.abs(run(builtin, 1000) - run(fmu, 1000))) < 1e-9


@FMI
def test_substeps_and_coarse_plant_grid(fmus: Fmus, fmi: int) -> None:
    """Internal RK4 sub-steps match the built-in plant's; a plant tick of 2 internal steps works."""
    sim = Sim(dt=0.002, substeps=3)
    builtin = BuiltinPlant(AF, sim, sigma=SIGMA)
    with FmuPlant(fmus.substeps3, AF, sim, sigma=SIGMA) as fmu:
        assert np.max(np.abs(run(builtin, 500) - run(fmu, 500))) < 1e-9
    # FMU internal step 0.5 ms, plant tick 1 ms: one doStep = two internal steps
    builtin_fine = BuiltinPlant(AF, Sim(dt=0.0005))
    with FmuPlant(fmus.coarse, AF, SIM) as fmu:
        fmu.reset(x_start(), 0)
        builtin_fine.reset(x_start(), 0)
        for k in range(300):
            xf = fmu.step(command(k))
            builtin_fine.step(command(k))
            xb = builtin_fine.step(command(k))
        assert np.max(np.abs(xb - xf)) < 1e-9


@FMI
def test_reset_reproduces_without_reinstantiating(fmus: Fmus, fmi: int, monkeypatch: pytest.MonkeyPatch) -> None:
    with FmuPlant(fmus.nominal, AF, SIM, sigma=SIGMA) as fmu:
        first = run(fmu, 600, seed=5)
        component = fmu._fmu.component if fmu._fmu else None
        monkeypatch.setattr(fmu._fmu, "instantiate", lambda *a, **k: pytest.fail("re-instantiated"))
        second = run(fmu, 600, seed=5)
        other_seed = run(fmu, 600, seed=6)
        assert (fmu._fmu.component if fmu._fmu else None) == component
        assert fmu.tick == 600 and fmu.stats.steps == 600
        x0 = hover_state((0.0, 0.0, -5.0))
        assert np.array_equal(fmu.reset(x0, 0), x0) and fmu.tick == 0
    assert np.array_equal(first, second)
    assert not np.array_equal(first, other_seed)
    with FmuPlant(fmus.nominal, AF, SIM, sigma=SIGMA) as fresh:
        assert np.array_equal(run(fresh, 600, seed=5), first)


@FMI
def test_state_before_reset_and_bad_commands(fmus: Fmus, fmi: int) -> None:
    with FmuPlant(fmus.nominal, AF, SIM) as fmu:
        assert np.array_equal(fmu.state, hover_state())
        with pytest.raises(PlantError, match="not 4 finite motor speeds"):
            fmu.step(np.array([1.0, np.nan, 1.0, 1.0]))
        with pytest.raises(PlantError, match="quaternion"):
            fmu.reset(np.zeros(quadrotor.NX), 0)
        with pytest.raises(PlantError, match="13"):
            fmu.reset(np.zeros(5), 0)


@FMI
def test_mapping_table_other_names_and_units(fmus: Fmus, fmi: int, tmp_path: Path) -> None:
    """A 'third-party' FMU: renamed variables, motor speeds in rpm (thrust coefficients per rpm^2),
    and a quaternion sign convention q -> -q; through the mapping it is the same plant."""
    rpm = 60.0 / (2.0 * math.pi)
    renames = {**{s: f"body.{s}" for s in STATE_NAMES}, **{f"{s}_start": f"body.{s}0" for s in STATE_NAMES},
               **{f"omega{i}": f"rotor{i}.n_rpm" for i in range(4)},
               "d_x": "dist.x", "d_y": "dist.y", "d_z": "dist.z", "mass": "m_total",
               "a": "k_thrust", "b": "k_roll", "c": "k_yaw"}

    def edit(xml: str) -> str:
        for old, new in renames.items():
            xml = rename_var(xml, old, new)
        return xml

    third = rewrite(fmus.nominal, tmp_path / "third.fmu", edit)
    assert validate_fmu(str(third)) == []
    with pytest.raises(FmuError, match="missing input 'omega0'"):
        FmuPlant(third, AF, SIM)
    # the renamed FMU still declares rad/s on its rotor inputs (only the names changed), so the rpm
    # scales contradict its units: flown as given on the user's word (trust_scale), as a mapping must say
    mapping = FmuMapping(names=renames, trust_scale=True,
                         scale={**{f"omega{i}": rpm for i in range(4)}, "a": rpm**-2, "b": rpm**-2,
                                "c": rpm**-2, "qw": -1.0, "qx": -1.0, "qy": -1.0, "qz": -1.0})
    builtin = BuiltinPlant(AF, SIM, sigma=SIGMA)
    with FmuPlant(third, AF, SIM, sigma=SIGMA, mapping=mapping) as fmu:
        assert fmu.interface.airframe_params["mass"].name == "m_total"
        xf = run(fmu, 1500)
        q_fmu = fmu.get(["body.qw", "body.qx", "body.qy", "body.qz"])
    xb = run(builtin, 1500)
    assert np.max(np.abs(xb - xf)) < 1e-9
    assert np.allclose(q_fmu, -xf[-1, quadrotor.Q])
    report = check_fmu(third, mapping)
    assert "omega0 -> rotor0.n_rpm [rad/s] x9.5493" in report


@FMI
def test_mapping_initial_state_as_start_values(fmus: Fmus, fmi: int) -> None:
    mapping = FmuMapping(initial_state="start_values")
    with pytest.raises(FmuError, match=r"output 'px' has initial='calculated'"):
        FmuPlant(fmus.nominal, AF, SIM, mapping=mapping)
    with pytest.raises(FmuError, match="unknown name 'bogus'"):
        FmuMapping(names={"bogus": "x"})
    with pytest.raises(FmuError, match="scale"):
        FmuMapping(scale={"px": 0.0})


# --- clear errors --------------------------------------------------------------------------------


def test_not_a_zip(tmp_path: Path) -> None:
    bad = tmp_path / "plant.fmu"
    bad.write_text("this is not an FMU")
    with pytest.raises(FmuError, match=r"^plant\.fmu: not an FMU: the file is not a zip archive$"):
        FmuPlant(bad, AF, SIM)
    with pytest.raises(FmuError, match="does not exist"):
        check_fmu(tmp_path / "missing.fmu")
    empty = tmp_path / "empty.fmu"
    with zipfile.ZipFile(empty, "w") as zf:
        zf.writestr("readme.txt", "hello")
    with pytest.raises(FmuError, match=r"no modelDescription\.xml"):
        check_fmu(empty)


@FMI
def test_no_binary_for_this_platform(fmus: Fmus, fmi: int, tmp_path: Path) -> None:
    platform = re.escape(VERSIONS[fmi].platform)
    nobin = rewrite(fmus.nominal, tmp_path / "nobin.fmu", keep=lambda n: not n.startswith("binaries/"))
    with pytest.raises(FmuError, match=rf"no binary for this platform \({platform}\).*binaries found: none"):
        FmuPlant(nobin, AF, SIM)

    def windows_only(name: str) -> bool:
        return not name.startswith("binaries/")

    win = tmp_path / "win.fmu"
    rewrite(fmus.nominal, win, keep=windows_only)
    with zipfile.ZipFile(win, "a") as zf:
        zf.writestr("binaries/win64/qc_nominal_motors.dll", b"MZ")
    with pytest.raises(FmuError, match="binaries found: win64"):
        check_fmu(win)
    if fmi == 3:  # FMI 3.0 binaries must be under the platform tuple, not the FMI 2.0 folder
        in_linux64 = tmp_path / "linux64.fmu"
        with zipfile.ZipFile(fmus.nominal) as zin, zipfile.ZipFile(in_linux64, "w") as zout:
            for item in zin.infolist():
                data = zin.read(item.filename)
                zout.writestr(item.filename.replace("binaries/x86_64-linux/", "binaries/linux64/"), data)
        with pytest.raises(FmuError, match=r"no binary for this platform \(x86_64-linux\).*binaries found: linux64"):
            FmuPlant(in_linux64, AF, SIM)


@FMI
def test_unsupported_version_and_no_cosimulation(fmus: Fmus, fmi: int, tmp_path: Path) -> None:
    for bad in ("1.0", "4.0"):
        other = rewrite(fmus.nominal, tmp_path / f"v{bad}.fmu",
                        lambda s, bad=bad: s.replace(f'fmiVersion="{fmi}.0"', f'fmiVersion="{bad}"'))
        with pytest.raises(FmuError, match=rf"unsupported FMI version '{re.escape(bad)}'.*supports FMI 2\.0, 3\.0"):
            check_fmu(other)

    def model_exchange(xml: str) -> str:
        xml = re.sub(r"<CoSimulation ", "<ModelExchange ", xml)
        return xml.replace("</CoSimulation>", "</ModelExchange>")

    me = rewrite(fmus.nominal, tmp_path / "me.fmu", model_exchange)
    with pytest.raises(FmuError, match=r"me\.fmu: ModelExchange only; quadcascade needs an FMI CoSimulation interface"):
        check_fmu(me)
    if fmi == 3:
        def scheduled(xml: str) -> str:
            xml = re.sub(r"<CoSimulation ", "<ScheduledExecution ", xml)
            return xml.replace("</CoSimulation>", "</ScheduledExecution>")

        se = rewrite(fmus.nominal, tmp_path / "se.fmu", scheduled)
        with pytest.raises(FmuError, match=r"se\.fmu: ScheduledExecution only; quadcascade needs an FMI CoSimulation "
                           "interface") as exc:
            check_fmu(se)
        assert "ModelExchange only" not in str(exc.value)
    broken = rewrite(fmus.nominal, tmp_path / "broken.fmu", lambda s: s[: len(s) // 2])
    with pytest.raises(FmuError, match=r"invalid modelDescription\.xml"):
        check_fmu(broken)


@FMI
def test_not_a_quadrotor(fmus: Fmus, fmi: int, tmp_path: Path) -> None:
    renamed = rewrite(fmus.nominal, tmp_path / "renamed.fmu", lambda s: rename_var(s, "vz", "v_down"))
    with pytest.raises(FmuError, match=r"^renamed\.fmu: not a quadrotor plant: missing output 'vz'$"):
        FmuPlant(renamed, AF, SIM)
    local = rewrite(fmus.nominal, tmp_path / "local.fmu",
                    lambda s: s.replace('name="px" valueReference="0" description="position north (world x)" '
                                        'causality="output"',
                                        'name="px" valueReference="0" description="position north (world x)" '
                                        'causality="local"'))
    with pytest.raises(FmuError, match="output 'px' has causality 'local', expected 'output'"):
        check_fmu(local)
    no_dist = rewrite(fmus.nominal, tmp_path / "nodist.fmu", lambda s: rename_var(s, "d_y", "gust"))
    with pytest.raises(FmuError, match="missing input 'd_y'"):
        check_fmu(no_dist)
    # without disturbance inputs it runs only if declared so, and only with sigma = 0
    mapping = FmuMapping(disturbance=False)
    with FmuPlant(no_dist, AF, SIM, mapping=mapping) as fmu:
        fmu.step(HOVER)
    with pytest.raises(FmuError, match="no disturbance inputs"):
        FmuPlant(no_dist, AF, SIM, sigma=0.1, mapping=mapping)
    if fmi == 3:  # FMI 3.0 has more real types than Float64; the plant needs Float64 scalars
        f32 = rewrite(fmus.nominal, tmp_path / "f32.fmu",
                      lambda s: re.sub(r'<Float64 (name="omega2" [^>]*)/>', r"<Float32 \1/>", s))
        with pytest.raises(FmuError, match="input 'omega2' is of type Float32, expected Float64"):
            check_fmu(f32)


@FMI
def test_dostep_error_includes_the_fmu_log(fmus: Fmus, fmi: int) -> None:
    """Plant tick 1.5 ms on an FMU with a 1 ms internal step: fmi2DoStep / fmi3DoStep fails and says why."""
    with FmuPlant(fmus.nominal, AF, Sim(dt=0.0015)) as fmu, pytest.raises(FmuError) as info:
        fmu.step(HOVER)
    msg = str(info.value)
    assert "\n" not in msg and msg.startswith(f"{fmus.nominal.name}: ")
    assert f"{VERSIONS[fmi].api}DoStep failed at tick 0" in msg and "status ERROR" in msg
    assert "FMU log:" in msg and "not a whole multiple of the internal step 0.001 s" in msg


@FMI
def test_instantiate_error_includes_the_fmu_log(fmus: Fmus, fmi: int, tmp_path: Path) -> None:
    """A modelDescription whose GUID / instantiation token is not the binary's: instantiating refuses
    and says why."""
    v = VERSIONS[fmi]

    def other_token(xml: str) -> str:
        return re.sub(rf'{v.token}="\{{[^}}]*\}}"', f'{v.token}="{{00000000-0000-0000-0000-000000000000}}"', xml)

    wrong = rewrite(fmus.nominal, tmp_path / "token.fmu", other_token)
    with pytest.raises(FmuError, match=rf"{v.instantiate} failed; FMU log: \[ERROR\] .*{v.token_log} "
                                       r"\{00000000-0000-0000-0000-000000000000\} does not match"):
        FmuPlant(wrong, AF, SIM)


@FMI
def test_initialisation_error_includes_the_fmu_log(fmus: Fmus, fmi: int) -> None:
    with pytest.raises(FmuError, match=rf"{VERSIONS[fmi].set_real}.*FMU log: .*parameter mass = -2 must be > 0"):
        FmuPlant(fmus.nominal, AF, SIM, params={"mass": -2.0})
    with pytest.raises(FmuError, match="no parameter 'tau_motor'"):
        FmuPlant(fmus.nominal, AF, SIM, params={"tau_motor": 0.1})
    with FmuPlant(fmus.nominal, AF, SIM) as fmu, pytest.raises(FmuError, match="no Real variable 'nope'"):
        fmu.get(["nope"])


@FMI
def test_logs_go_to_the_right_plant(fmu_sets: Callable[[int], Fmus], fmi: int) -> None:
    """Plants of both FMI versions in one process, and fmpy's own loggers registered in between:
    each error carries its own FMU's messages."""
    import fmpy

    own, other = fmu_sets(fmi).nominal, fmu_sets(OTHER[fmi]).nominal
    good = FmuPlant(own, AF, SIM)
    bad = FmuPlant(own, AF, Sim(dt=0.0007))
    bad_other = FmuPlant(other, AF, Sim(dt=0.0009))
    fmpy.simulate_fmu(str(own), stop_time=0.01)  # FMI 2: registers fmpy's logger with the native proxy
    fmpy.simulate_fmu(str(other), stop_time=0.01)
    good.step(HOVER)
    with pytest.raises(FmuError, match=rf"{VERSIONS[fmi].api}DoStep.*0\.0007 s is not a whole multiple"):
        bad.step(HOVER)
    with pytest.raises(FmuError, match=rf"{VERSIONS[OTHER[fmi]].api}DoStep.*0\.0009 s is not a whole multiple"):
        bad_other.step(HOVER)
    assert good.log == [] and bad.log == [] and bad_other.log == []
    for p in (good, bad, bad_other):
        p.close()
    with pytest.raises(FmuError, match="closed"):
        good.step(HOVER)


# --- the variant -------------------------------------------------------------------------------


@FMI
def test_variant_runs_and_matches_its_model(fmus: Fmus, fmi: int) -> None:
    n = 1000
    fn = fmu_build.step_function("motors", "motorlag_gyro", SIM.dt, SIM.substeps, AF.g)
    p = [AF.mass, *AF.inertia, AF.a, AF.b, AF.c, 0.03, FREE_AIR_GROUND_Z]
    with FmuPlant(fmus.variant, AF, SIM, sigma=SIGMA, params={"tau_motor": 0.03}) as fmu:
        assert fmu.interface.motor_initial
        xf = run(fmu, n)
        motors = fmu.get(["omega_m0", "omega_m1", "omega_m2", "omega_m3"])
    dist = Disturbance(SIGMA, 11)
    x = np.concatenate([xf[0], HOVER])
    stats_cmds = []
    for k in range(n):
        w = np.clip(command(k), 0.0, AF.omega_max)
        stats_cmds.append(w)
        x = np.asarray(fn(x, w, dist.sample(), p)).reshape(-1)
    assert np.max(np.abs(x[: quadrotor.NX] - xf[-1])) < 1e-9
    assert np.max(np.abs(x[quadrotor.NX:] - motors)) < 1e-9
    # the motors lag the command, and the variant differs from the nominal plant
    assert np.max(np.abs(motors - stats_cmds[-1])) > 1.0
    assert np.max(np.abs(run(BuiltinPlant(AF, SIM, sigma=SIGMA), n) - xf)) > 1e-3


def test_variant_gyroscopic_term() -> None:
    """With I = diag(1, 2, 3) the gyroscopic term -Omega x (I Omega) shows in the angular rates."""
    f = fmu_build.plant_ode("motors", "motorlag_gyro", AF.g)
    x = np.zeros(quadrotor.NX + 4)
    x[quadrotor.Q] = (1.0, 0.0, 0.0, 0.0)
    x[quadrotor.W] = (1.0, 2.0, 3.0)
    p = [1.0, 1.0, 2.0, 3.0, AF.a, AF.b, AF.c, 0.02, FREE_AIR_GROUND_Z]
    xdot = np.asarray(f(x, np.zeros(4), np.zeros(3), p)).reshape(-1)
    omega = np.array([1.0, 2.0, 3.0])
    expected = -np.cross(omega, np.array([1.0, 2.0, 3.0]) * omega) / np.array([1.0, 2.0, 3.0])
    assert np.allclose(xdot[quadrotor.W], expected)


# --- check_fmu and the CLI -----------------------------------------------------------------------


@FMI
def test_check_report(fmus: Fmus, fmi: int) -> None:
    v = VERSIONS[fmi]
    report = check_fmu(fmus.variant)
    for part in (f"FMI {fmi}.0 co-simulation", "qc_motorlag_gyro_motors", f"{v.token_report} {{",
                 f"binary for {v.platform}: yes", "inputs (motors): omega0 [rad/s]", "tau_motor = 0.02 s (tunable)",
                 "mass = 1.5 kg", "step size: 0.001 s", "load test", "OK"):
        assert part in report, part
    assert ("fixed internal step: 0.001 s" in report) == (fmi == 3)


@FMI
def test_cli(fmi: int, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    v = VERSIONS[fmi]
    version = [] if fmi == 2 else ["--fmi", str(fmi)]  # FMI 2.0 is the default
    out = tmp_path / "cli.fmu"
    assert fmu_main(["build", *version, "--inputs", "wrench", "--param", "mass=1.6", "Izz=0.03", "--dt", "0.002",
                     "-o", str(out)]) == 0
    text = capsys.readouterr().out
    assert out.is_file() and "built" in text and f"FMI {fmi}.0 co-simulation" in text
    assert fmu_main(["check", str(out)]) == 0
    text = capsys.readouterr().out
    assert "mass = 1.6 kg" in text and "Izz = 0.03" in text and "step size: 0.002 s" in text

    out = tmp_path / "cli_variant.fmu"
    assert fmu_main(["build", *version, "--variant", "motorlag_gyro", "--param", "mass=1.6", "tau_motor=0.03",
                     "--dt", "0.002", "-o", str(out)]) == 0
    text = capsys.readouterr().out
    assert out.is_file() and "built" in text and f"FMI {fmi}.0 co-simulation" in text
    assert validate_fmu(str(out)) == []
    assert fmu_main(["check", str(out)]) == 0
    report = capsys.readouterr().out
    for part in (f"FMI {fmi}.0 co-simulation", "qc_motorlag_gyro_motors", f"{v.token_report} {{",
                 f"binary for {v.platform}: yes", "inputs (motors): omega0 [rad/s]", "mass = 1.6 kg",
                 "tau_motor = 0.03 s (tunable)", "step size: 0.002 s", "load test", "OK"):
        assert part in report, part
    assert ("fixed internal step: 0.002 s" in report) == (fmi == 3)
    assert fmu_main(["check", "--no-load", str(out)]) == 0
    assert "load test" not in capsys.readouterr().out


def test_cli_errors_are_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "cli.fmu"
    junk = tmp_path / "junk.fmu"
    junk.write_text("nope")
    for argv, code, pattern in (
        (["check", str(junk)], 2, "not a zip archive"),
        (["check", str(tmp_path)], 2, "is a directory, not an .fmu file"),
        (["check", str(junk), "--plant-map", str(tmp_path / "none.toml")], 2, "map file .*none.toml' does not exist"),
        (["build", "--param", "mass=heavy", "-o", str(out)], 2, "is not a number"),
        (["build", "--param", "tau_motor=0.1", "-o", str(out)], 2, "unknown parameter 'tau_motor'"),
        (["build", "--fmi", "4", "-o", str(out)], 2, "invalid choice"),
        (["build", "--variant", "nope", "-o", str(out)], 2, "invalid choice"),
        (["frobnicate"], 2, "invalid choice"),
    ):
        assert fmu_main(argv) == code, argv
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "Traceback" not in err and re.search(pattern, err), (argv, err)


@FMI
def test_bench_runs(fmi: Fmi) -> None:
    from plant.fmu.bench import bench_fmu

    res = bench_fmu(n_steps=500, fmi_version=fmi)
    assert res["fmu"]["median_us"] > 0 and res["builtin"]["median_us"] > 0 and res["ratio"] > 0
