"""Compiled CasADi functions (model.codegen) and the built-in plant's compiled step (issue 11)."""

from __future__ import annotations

import os
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from foundation.config import Airframe, Sim
from foundation.state import hover_state
from model import codegen, quadrotor
from plant.fmu.build import build_fmu
from plant.fmu_plant import FmuPlant
from plant.simulator import BuiltinPlant, PlantError

AF, SIM = Airframe(), Sim()
HOVER = quadrotor.hover_speeds(AF)


def commands(n: int) -> np.ndarray:
    """Varying motor commands, some beyond [0, omega_max] (the plant saturates and counts those)."""
    k = np.arange(n)[:, None]
    w = HOVER + 40.0 * np.sin(0.013 * k + np.arange(4)) + 25.0 * np.sin(0.071 * k + 2 * np.arange(4))
    w[::97] = [AF.omega_max + 50.0, -10.0, HOVER[2], HOVER[3]]
    return w


def fly(plant: BuiltinPlant | FmuPlant, n: int, seed: int = 4) -> np.ndarray:
    x0 = hover_state()
    x0[quadrotor.W] = [0.3, -0.2, 0.1]
    plant.reset(x0, seed)
    return np.array([plant.state] + [plant.step(w) for w in commands(n)])


def test_compiled_plant_step_equals_casadis(tmp_path: Path) -> None:
    """The generated step against CasADi's virtual machine on random states, commands and disturbances."""
    for af, sim in ((AF, SIM), (Airframe(mass=2.1, inertia=(0.02, 0.03, 0.05), a=1.3e-5, b=2e-6, c=3e-7),
                                 Sim(dt=0.002, substeps=3))):
        plant = BuiltinPlant(af, sim)
        assert plant._compiled is not None
        rng = np.random.default_rng(7)
        worst = 0.0
        for _ in range(500):
            x = np.r_[rng.standard_normal(6), rng.standard_normal(4), 3 * rng.standard_normal(3)]
            w = af.hover_speed + 200 * rng.standard_normal(4)
            d = 5 * rng.standard_normal(3)
            gz = 0.1 * rng.standard_normal()  # the ground anywhere about the states: in contact or not
            want = np.asarray(plant._step_fn(x, w, d, gz)).reshape(-1)
            got = plant._compiled(x, w, d, np.array([gz]))[0]
            worst = max(worst, float(np.max(np.abs(got - want) / np.maximum(1.0, np.abs(want)))))
        assert worst <= 1e-12


def test_compiled_plant_flies_the_casadi_plants_trajectory_bit_for_bit() -> None:
    n = 3000
    compiled = BuiltinPlant(AF, SIM, sigma=3.0)
    interpreted = BuiltinPlant(AF, SIM, sigma=3.0, compiled=False)
    assert interpreted._compiled is None
    xc, xi = fly(compiled, n), fly(interpreted, n)
    assert np.ptp(xc[:, quadrotor.W], axis=0).max() > 0.1  # it really moved
    np.testing.assert_array_equal(xc, xi)
    assert compiled.stats == interpreted.stats and compiled.stats.saturated_commands > 0


def test_fmu_plant_stays_equal_to_the_builtin_one(tmp_path: Path) -> None:
    """The FMU (its own generated C, renormalising inside) against the compiled built-in plant."""
    n = 2000
    fmu = build_fmu(tmp_path / "plant.fmu", airframe=AF, dt=SIM.dt, substeps=SIM.substeps)
    with FmuPlant(fmu, AF, SIM, sigma=3.0) as fp:
        xf = fly(fp, n)
        saturated = fp.stats.saturated_commands
    builtin = BuiltinPlant(AF, SIM, sigma=3.0)
    xb = fly(builtin, n)
    assert saturated == builtin.stats.saturated_commands > 0
    assert np.max(np.abs(xb - xf)) < 1e-9


def test_plant_still_refuses_bad_commands_and_states() -> None:
    plant = BuiltinPlant(AF, SIM)
    plant.reset(hover_state(), 0)
    for bad in ([np.nan, 1, 1, 1], [np.inf, 1, 1, 1], [1.0, 2.0, 3.0]):
        with pytest.raises(PlantError, match="not 4 finite motor speeds"):
            plant.step(np.array(bad))
    x = hover_state()
    x[quadrotor.W] = [1e200, 0, 0]  # the next state overflows
    plant.reset(x, 0)
    with pytest.raises(PlantError, match="plant state at tick 1"):
        for _ in range(3):
            plant.step(HOVER)


def _square() -> ca.Function:
    x = ca.SX.sym("x", 3)
    return ca.Function("qc_test_square", [x], [ca.vertcat(x[0] * x[1], ca.sin(x[2]), ca.sumsqr(x))])


def test_library_is_cached_by_source_hash(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    calls: list[list[str]] = []
    real = codegen.run_gcc

    def counting(cmd: list[str], cwd: Path) -> None:
        calls.append(cmd)
        real(cmd, cwd)

    monkeypatch.setattr(codegen, "run_gcc", counting)
    a = codegen.compile_functions("qc_test", [_square()], cache_dir=tmp_path)
    b = codegen.compile_functions("qc_test", [_square()], cache_dir=tmp_path)
    assert a == b and a.is_file() and len(calls) == 1
    assert "-ffp-contract=off" in calls[0] and "-ffast-math" not in calls[0]
    x = ca.SX.sym("x", 3)
    other = ca.Function("qc_test_square", [x], [ca.vertcat(x[0] + x[1], ca.sin(x[2]), ca.sumsqr(x))])
    c = codegen.compile_functions("qc_test", [other], cache_dir=tmp_path)
    assert c != a and len(calls) == 2
    f = codegen.load(a, [_square()])["qc_test_square"]
    np.testing.assert_allclose(f(np.array([2.0, 3.0, 0.5]))[0], [6.0, np.sin(0.5), 13.25], rtol=1e-15)


def test_default_cache_follows_xdg(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    so = codegen.compile_functions("qc_test_xdg", [_square()])
    assert so.is_relative_to(tmp_path / "quadcascade" / "compiled")


def test_compile_errors_are_one_line(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    with pytest.raises(codegen.CompileError, match=r"gcc failed .*error"):
        codegen.compile_library("bad.so", {"bad.c": "int f( {"}, ["bad.c"], "k", tmp_path)
    monkeypatch.setattr(codegen.shutil, "which", lambda name: None)
    with pytest.raises(codegen.CompileError, match="gcc not found"):
        codegen.compile_library("other.so", {"o.c": "int g(void) { return 0; }"}, ["o.c"], "k2", tmp_path)


def test_compiled_function_buffers(tmp_path: Path) -> None:
    so = codegen.compile_functions("qc_test", [_square()], cache_dir=tmp_path)
    f, g = (codegen.load(so, [_square()])["qc_test_square"] for _ in range(2))
    f.inputs[0][:] = [1.0, 2.0, 0.0]
    g.share_inputs(f)
    assert g.run() == 0 and g.outputs[0][0] == 2.0 and f.outputs[0][0] == 0.0  # own outputs, shared inputs
    x = ca.SX.sym("x", 2)
    h = codegen.build("qc_test_two", [ca.Function("qc_test_two", [x], [x * 2])], cache_dir=tmp_path)["qc_test_two"]
    with pytest.raises(codegen.CompileError, match="sizes differ"):
        h.share_inputs(f)
    y = ca.SX.sym("y", ca.Sparsity.diag(2))
    with pytest.raises(codegen.CompileError, match="not dense"):
        codegen.build("qc_test_sparse", [ca.Function("qc_test_sparse", [y], [y])], cache_dir=tmp_path)


def test_hpipm_patch_fills_the_unset_options_and_drops_absent_bounds() -> None:
    text = ("p.nbx = nx;\n  p.nbu = nu;\n  p.hpipm_options.square_root_alg = 1;\n  p.hpipm_options.mode = 1;\n"
            "  p.hpipm_options.memsize = 0;\n")
    out = codegen._patch_hpipm(text, "controls", {"square_root_alg": "0"})
    assert "p.nbx = zeros;" in out and "p.nbu = nu;" in out
    assert "p.hpipm_options.square_root_alg = 0;" in out and "square_root_alg = 1" not in out
    for field in ("dual_gap_max", "lam0_min", "t0_min", "t0_init", "update_fact_exit"):
        assert f"p.hpipm_options.{field} =" in out
    assert "p.nbu = zeros;" in codegen._patch_hpipm(text, "none", {})
    assert codegen._patch_hpipm("int f(void);", "none", {}) == "int f(void);"  # no HPIPM call: untouched
    with pytest.raises(codegen.CompileError, match="generator changed"):
        codegen._patch_hpipm("p.hpipm_options.memsize = 0;", "controls", {})
    with pytest.raises(ValueError, match="hpipm_bounds"):
        codegen.generate("x", [_square()], hpipm_bounds="some")


def _clear_memos() -> None:
    from attitude_ctrl.solvers import daqp
    from plant import simulator
    from position_ctrl.solvers import sqp_rti

    for memo in (simulator._compiled_step, daqp._compiled_rti, sqp_rti._libraries):
        memo.cache_clear()


def test_without_a_compiler_the_same_functions_run_in_casadi(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                             capsys: pytest.CaptureFixture[str]) -> None:
    """No gcc (as in the slim container image): the plant step, the attitude RTI and the SQP-RTI are the
    same functions evaluated by CasADi; the plant and the attitude RTI agree with the compiled ones bit
    for bit, the position stage to HPIPM's tolerance (CasADi's own HPIPM call, see test_sqp_rti.py)."""
    from attitude_ctrl.rti import AttitudeRTI
    from foundation import scenarios
    from foundation.config import Config
    from position_ctrl.ocp import PositionOCP
    from position_ctrl.reference import reference_trajectory

    cfg = Config()
    X_ref, U_ref = reference_trajectory(scenarios.get("step").setpoint, 0.9, 30, 0.3, cfg.airframe)
    xa0 = np.r_[1.0, 0, 0, 0, 0.2, -0.1, 0.05]
    Xa = np.tile([np.cos(0.15), 0.6 * np.sin(0.15), 0.8 * np.sin(0.15), 0, 0, 0, 0], (6, 1))
    Ua = np.tile(quadrotor.hover_control(AF), (5, 1))

    def everything() -> tuple[object, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        _clear_memos()
        plant = BuiltinPlant(AF, SIM, sigma=3.0)
        att = AttitudeRTI(cfg.airframe, cfg.attitude)
        pos = PositionOCP(cfg.airframe, cfg.position)
        pred = pos.step(hover_state(), X_ref, U_ref)
        sols = [att.step(xa0, Xa, Ua)]
        for _ in range(5):
            sols.append(att.step(sols[-1].X[1], Xa, Ua))
        return (type(att.solver.compiled), fly(plant, 300), pred.X, np.array([s.U for s in sols]),
                np.array([s.X for s in sols]))

    try:
        with monkeypatch.context() as m:
            m.setattr(codegen.shutil, "which", lambda name: None)
            assert codegen.compile_functions("qc_test", [_square()], cache_dir=tmp_path) is None
            f = codegen.build("qc_test", [_square()], cache_dir=tmp_path)["qc_test_square"]
            assert isinstance(f, codegen.InterpretedFunction)
            np.testing.assert_array_equal(f(np.array([2.0, 3.0, 0.5]))[0], [6.0, np.sin(0.5), 13.25])
            interpreted = everything()
        assert capsys.readouterr().err.count("gcc not found") <= 1  # said once per process at most
        compiled = everything()
    finally:
        _clear_memos()
    assert interpreted[0] is codegen.InterpretedFunction and compiled[0] is codegen.CompiledFunction
    np.testing.assert_array_equal(compiled[1], interpreted[1])  # the plant
    np.testing.assert_allclose(compiled[2], interpreted[2], rtol=0, atol=1e-7)  # the position prediction
    np.testing.assert_array_equal(compiled[3], interpreted[3])  # the attitude RTI, 6 steps
    np.testing.assert_array_equal(compiled[4], interpreted[4])


def test_a_library_built_beforehand_is_found_read_only_and_never_rebuilt(tmp_path: Path,
                                                                         monkeypatch: pytest.MonkeyPatch) -> None:
    """``quadcascade prebuild --out DIR`` lays DIR out as $XDG_CACHE_HOME; with $QC_PREBUILT_CACHE=DIR
    a run whose own cache is empty loads that library (no compiler run, nothing written)."""
    src = {"o.c": "int g(void) { return 7; }"}
    built = codegen.compile_library("o.so", src, ["o.c"], "key1", tmp_path / "pre" / "quadcascade" / "compiled")
    own = tmp_path / "own" / "quadcascade" / "compiled"
    monkeypatch.setenv(codegen.PREBUILT_ENV, f"{tmp_path / 'nothing'}{os.pathsep}{tmp_path / 'pre'}")

    def no_compiler(cmd: list[str], cwd: Path) -> None:
        raise AssertionError(f"compiled again: {cmd}")

    assert codegen.compile_library("o.so", src, ["o.c"], "key1", own, run=no_compiler) == built
    assert not own.exists()
    other = codegen.compile_library("o.so", src, ["o.c"], "key2", own)  # another key: built in the own cache
    assert other.parent.parent == own and other.is_file()
