"""A foreign FMU mapped from a file: ``--plant PATH.fmu --plant-map MAP.toml`` on ``sim``, ``run``,
``fmu check`` and the plant service, the config's ``[plant]`` section, and the one-line errors of
bad maps, bad FMUs and paths that do not exist (docs/fmu.md).

The FMU is tests/foreign_fmu.py's: written by hand, independently of plant.fmu.build, with other
names, rpm inputs, deg/s rates, altitude up, start values as the initial state and a ``gyro``
switch (Boolean), ``max_substep`` (Real) and ``n_rotors`` (Integer) set through ``[fmu_params]``.
"""

from __future__ import annotations

import dataclasses
import json
import os
import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from foreign_fmu import FOREIGN_MAP, build_bouncing_ball, build_foreign

from foundation import config as config_mod
from foundation.config import Airframe, Config, ConfigError, Sim
from foundation.state import hover_state
from model import quadrotor
from plant.factory import make_plant
from plant.fmu import FmuError, build_fmu, fmu_main
from plant.fmu.mapping import load_mapping, mapping_from_config, mapping_from_dict
from plant.fmu_plant import FmuPlant
from plant.simulator import BuiltinPlant

AF = Airframe()
SIM = Sim()
SIGMA = 0.8  #: rad/s^2: the disturbance inputs are mapped too (deg/s2 in the FMU)
QC = [sys.executable, "-m", "quadcascade"]


@dataclasses.dataclass(frozen=True)
class Files:
    dir: Path
    fmu: Path
    map: Path
    ball: Path


@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory) -> Files:
    d = tmp_path_factory.mktemp("foreign")
    (d / "map.toml").write_text(FOREIGN_MAP)
    return Files(d, build_foreign(d / "foreign.fmu"), d / "map.toml", build_bouncing_ball(d / "BouncingBall.fmu"))


def qc(*args: str | Path, timeout: float = 300, env: dict[str, str] | None = None,
       cwd: Path | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*QC, *map(str, args)], capture_output=True, text=True, timeout=timeout,
                          env={**os.environ, **(env or {})}, cwd=cwd)


def one_line(r: subprocess.CompletedProcess[str], code: int = 2) -> str:
    """The command failed with ``code`` and one line on stderr (no traceback); that line."""
    assert r.returncode == code, (r.returncode, r.stderr[-2000:])
    assert "Traceback" not in r.stderr and "unexpected" not in r.stderr, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    return lines[0]


def open_loop(plant: FmuPlant | BuiltinPlant, n: int = 2000) -> np.ndarray:
    """A varying motor command from an excited initial state (rates, velocity, yaw)."""
    x0 = hover_state((1.0, -2.0, -3.0), yaw=0.4)
    x0[quadrotor.V] = (0.5, -0.2, 0.1)
    x0[quadrotor.W] = (0.2, -0.1, 0.3)
    plant.reset(x0, 11)
    hover = quadrotor.hover_speeds(AF)
    xs = [plant.state]
    for k in range(n):
        xs.append(plant.step(hover + 40.0 * np.sin(0.013 * k + np.arange(4)) + 15.0 * np.cos(0.071 * k)))
    return np.array(xs)


# --- the foreign FMU is the built-in plant through the map --------------------------------------


def test_the_map_makes_the_foreign_fmu_the_builtin_plant(files: Files) -> None:
    """Open loop: mapped it matches; without the map's [fmu_params] (gyro on, finer sub-steps) it does
    not, so the extra parameters really are set through the map; unmapped it is refused."""
    mapping = load_mapping(files.map)
    xb = open_loop(BuiltinPlant(AF, SIM, SIGMA))
    with FmuPlant(files.fmu, AF, SIM, SIGMA, mapping=mapping, airframe_params=False) as fmu:
        xf = open_loop(fmu)
        assert fmu.get(["alt"])[0] == -xf[-1, 2]  # altitude up
    assert np.max(np.abs(xf - xb)) < 1e-9
    without = dataclasses.replace(mapping, fmu_params={})
    with FmuPlant(files.fmu, AF, SIM, SIGMA, mapping=without, airframe_params=False) as fmu:
        assert np.max(np.abs(open_loop(fmu) - xb)) > 1e-3
    with pytest.raises(FmuError, match=r"foreign\.fmu: not a quadrotor plant: missing input 'omega0'"):
        FmuPlant(files.fmu, AF, SIM)
    # an FMU without disturbance inputs (as the map says): flies undisturbed
    quiet = dataclasses.replace(mapping, disturbance=False)
    with FmuPlant(files.fmu, AF, SIM, 0.0, mapping=quiet, airframe_params=False) as fmu:
        assert fmu.interface.disturbance == ()
        assert np.max(np.abs(open_loop(fmu) - open_loop(BuiltinPlant(AF, SIM, 0.0)))) < 1e-9


def test_sim_flies_the_foreign_fmu_through_plant_map(files: Files, tmp_path: Path) -> None:
    """``quadcascade sim --plant X.fmu --plant-map MAP.toml``: the same flight as the built-in plant."""
    runs = {}
    for name, extra in (("foreign", ["--plant", files.fmu, "--plant-map", files.map]), ("builtin", [])):
        r = qc("sim", *extra, "--disturbance", str(SIGMA), "--json", "--quiet", "--out", tmp_path / name)
        assert r.returncode == 0, r.stderr[-2000:]
        assert json.loads(r.stdout)["plant"] == ("foreign.fmu" if name == "foreign" else "builtin")
        with np.load(tmp_path / name / "step-cascade.npz") as data:
            runs[name] = data["X"]
    dp = np.max(np.abs(runs["foreign"][:, :3] - runs["builtin"][:, :3]))
    assert dp <= 1e-9, dp
    assert runs["foreign"].shape == runs["builtin"].shape


def test_run_flies_the_foreign_fmu_through_plant_map(files: Files, tmp_path: Path) -> None:
    """``quadcascade run --plant X.fmu --plant-map MAP.toml`` (lockstep, four processes) = the built-in
    plant in process."""
    from foundation import scenarios
    from quadcascade import cosim

    r = qc("run", "--plant", files.fmu, "--plant-map", files.map, "--duration", "1.5", "--json", "--quiet",
           "--out", tmp_path / "run")
    assert r.returncode == 0, r.stderr[-2000:]
    assert json.loads(r.stdout)["plant"] == "foreign.fmu"
    with np.load(tmp_path / "run" / "plant.npz") as data:
        X = data["X"]
    ref = cosim.run(Config(), scenarios.get("step"), "cascade", duration=1.5)
    assert X.shape == ref.X.shape
    assert np.max(np.abs(X[:, :3] - ref.X[:, :3])) <= 1e-9


# --- the config's [plant] -----------------------------------------------------------------------


def inline_config(fmu: str = "foreign.fmu") -> str:
    """FOREIGN_MAP as the config's [plant] section: top-level keys under [plant], [x] -> [plant.x]."""
    head, tables = FOREIGN_MAP.split("\n[", 1)
    return (f'[plant]\nfmu = "{fmu}"\n' + head.split("\n", 1)[1] + "\n"
            + re.sub(r"^\[(\w+)\]", r"[plant.\1]", "[" + tables, flags=re.M))


def test_config_plant_section_inline_and_map_file(files: Files, tmp_path: Path) -> None:
    """``[plant] fmu`` + inline tables, or ``[plant] map``: paths relative to the config file."""
    sub = files.dir / "configs"
    sub.mkdir(exist_ok=True)
    inline = sub / "inline.toml"
    inline.write_text(inline_config("../foreign.fmu"))
    by_file = sub / "by_file.toml"
    by_file.write_text('[plant]\nfmu = "../foreign.fmu"\nmap = "../map.toml"\n')
    xb = open_loop(BuiltinPlant(AF, SIM, SIGMA))
    for path in (inline, by_file):
        cfg = config_mod.load(path)
        assert Path(cfg.plant.fmu).resolve() == files.fmu.resolve()
        plant, name = make_plant(cfg.plant.fmu, cfg, SIGMA, None, path)
        assert name == "foreign.fmu" and isinstance(plant, FmuPlant)
        with plant:
            assert np.max(np.abs(open_loop(plant) - xb)) < 1e-9
            assert plant.interface.mapping.fmu_params["gyro"] is False
    mp = mapping_from_config(config_mod.load(inline).plant, inline)
    assert mp is not None and mp.source == str(inline) and mp.table("scale") == "[plant.scale]"
    # --plant-map replaces the config's mapping; --plant overrides the config's fmu
    r = qc("sim", "--config", by_file, "--plant", "builtin", "--duration", "0.2", "--json", "--quiet",
           "--out", tmp_path / "b")
    assert r.returncode == 0 and json.loads(r.stdout)["plant"] == "builtin", r.stderr[-2000:]
    r = qc("fmu", "check", files.fmu, "--config", inline, "--no-load")
    assert r.returncode == 0 and f"mapping from {inline}" in r.stdout, r.stderr


def test_sim_with_config_plant_section(files: Files, tmp_path: Path) -> None:
    cfg = files.dir / "fly.toml"
    cfg.write_text('[plant]\nfmu = "foreign.fmu"\nmap = "map.toml"\n')
    r = qc("sim", "--config", cfg, "--duration", "1.2", "--json", "--quiet", "--out", tmp_path / "f")
    assert r.returncode == 0, r.stderr[-2000:]
    assert json.loads(r.stdout)["plant"] == "foreign.fmu"
    r = qc("sim", "--duration", "1.2", "--json", "--quiet", "--out", tmp_path / "b")
    assert r.returncode == 0, r.stderr[-2000:]
    with np.load(tmp_path / "f" / "step-cascade.npz") as f, np.load(tmp_path / "b" / "step-cascade.npz") as b:
        assert np.max(np.abs(f["X"][:, :3] - b["X"][:, :3])) <= 1e-9


@pytest.mark.parametrize(("toml", "message"), [
    ("[plant]\nfmu = 3\n", "[plant] fmu = 3 must be a string (a path)"),
    ("[plant]\nfmux = 'a.fmu'\n", "[plant] has unknown key 'fmux'; known: disturbance, fmu, fmu_params"),
    ("[plant]\ninputs = 'rpm'\n", "[plant] inputs = 'rpm' is invalid: allowed 'auto', 'motors', 'wrench'"),
    ("[plant]\ndisturbance = 1\n", "[plant] disturbance = 1 must be true or false"),
    ("[plant.names]\npx = 1\n", "[plant.names] px = 1 must be a string (the FMU's variable name)"),
    ("[plant.fmu_params]\ngyro = 'off'\n", "[plant.fmu_params] gyro = 'off' must be a number or a boolean"),
    ("[plant]\nmap = 'm.toml'\ninputs = 'motors'\n", "[plant] map = "),
])
def test_bad_config_plant_section(tmp_path: Path, toml: str, message: str) -> None:
    p = tmp_path / "bad.toml"
    p.write_text(toml)
    with pytest.raises(ConfigError) as exc:
        config_mod.load(p)
    assert str(exc.value).startswith(f"{p}: {message}"), str(exc.value)


def test_bad_config_mapping_is_one_line_from_sim(files: Files) -> None:
    """What the names mean is checked against the model and the FMU: one line naming the file and key."""
    cfg = files.dir / "badscale.toml"
    cfg.write_text(inline_config().replace("pz = -1.0", "pz = 0"))
    line = one_line(qc("sim", "--config", cfg, "--out", files.dir / "never"))
    assert line == (f"quadcascade sim: error: {cfg}: [plant.scale] pz = 0 must be finite and nonzero "
                    "(FMU value = scale x model value)")
    cfg.write_text(inline_config().replace('gyro = false', 'gyro = false\nm = "heavy"'))
    line = one_line(qc("sim", "--config", cfg, "--out", files.dir / "never"))
    assert "[plant.fmu_params] m = 'heavy' must be a number or a boolean" in line and str(cfg) in line


# --- fmu check shows the mapping ----------------------------------------------------------------


def test_fmu_check_shows_the_mapping(files: Files) -> None:
    r = qc("fmu", "check", files.fmu, "--plant-map", files.map)
    assert r.returncode == 0, r.stderr
    out = r.stdout
    assert f"mapping from {files.map} (FMU value = scale x model value; inputs motors" in out
    rows = {line.split()[0]: line.split() for line in out.splitlines() if line.startswith("    ")}
    assert rows["omega0"] == ["omega0", "rad/s", "rpm0", "9.549296586", "rpm"]
    assert rows["pz"] == ["pz", "m", "alt", "-1", "m"]
    assert rows["wz"] == ["wz", "rad/s", "r", "57.29577951", "deg/s"]
    assert rows["d_x"] == ["d_x", "rad/s2", "dist_p", "57.29577951", "deg/s2"]
    assert rows["mass"] == ["mass", "kg", "m", "1", "kg"]
    assert "initial-state mode: start_values" in out
    assert ("FMU parameters set: gyro = false (Boolean, FMU default true); max_substep = 0.001 (Real, FMU default "
            "0.00025); n_rotors = 4 (Integer, FMU default 4)") in out
    assert "load test: instantiated, initialised" in out
    assert "warning" not in out
    # a forgotten unit: the FMU declares rpm, the map gives no scale -> refused (issue 22), unless trusted
    forgot = files.dir / "forgot.toml"
    forgot.write_text(FOREIGN_MAP.replace('omega1 = "rpm"\n', ""))
    conflict = ("omega1 -> rpm1: the FMU's unit is rpm (scale 9.549296586 from rad/s) but the scale is 1: give "
                "[scale] omega1 = 'rpm'")
    line = one_line(qc("fmu", "check", files.fmu, "--plant-map", forgot, "--no-load"))
    assert line == (f"quadcascade fmu: error: {forgot}: the mapping contradicts the FMU's units: {conflict} (or "
                    "trust_scale = true to fly the scale as given; docs/fmu.md)")
    forgot.write_text("trust_scale = true\n" + FOREIGN_MAP.replace('omega1 = "rpm"\n', ""))
    r = qc("fmu", "check", files.fmu, "--plant-map", forgot, "--no-load")
    assert r.returncode == 0, r.stderr
    assert [ln for ln in r.stdout.splitlines() if "warning" in ln] == [f"  warning (trust_scale): {conflict}"]


BAD_MAPS = [
    (lambda m: "input = 'motors'\n" + m, "unknown key 'input'; known: inputs, initial_state"),
    (lambda m: m.replace('inputs = "motors"', 'inputs = "rpm"'), "inputs = 'rpm' is invalid"),
    (lambda m: m.replace('initial_state = "start_values"', "initial_state = 1"), "initial_state = 1 is invalid"),
    (lambda m: "disturbance = 'yes'\n" + m, "disturbance = 'yes' must be true or false"),
    (lambda m: m.replace('px = "pos_n"', "px = 3"), "[names] px = 3 must be a string (the FMU's variable name)"),
    (lambda m: m.replace('px = "pos_n"', 'pos = "pos_n"'), "[names] pos: unknown model quantity; known: F, Ixx"),
    (lambda m: m.replace('py = "pos_e"', 'py = "pos_n"'), "[names] py = 'pos_n': 'pos_n' is already the FMU "
     "variable of px"),
    (lambda m: m.replace("pz = -1.0", "pz = 0"), "[scale] pz = 0 must be finite and nonzero"),
    (lambda m: m.replace("pz = -1.0", "pz = nan"), "[scale] pz = nan must be finite and nonzero"),
    (lambda m: m.replace("pz = -1.0", 'pz = "rpm"'), "[scale] pz = 'rpm' is not a unit of pz (m); give a number "
     "(FMU value = scale x model value) or one of: m, cm, mm, km, ft, in"),
    (lambda m: m.replace("pz = -1.0", "pz = true"), "[scale] pz = True must be a number"),
    (lambda m: m.replace("gyro = false", "gyro = 'off'"), "[fmu_params] gyro = 'off' must be a finite number or "
     "true/false"),
    (lambda m: m + "[extra]\n", "unknown key 'extra'"),
    (lambda m: m + "[names\n", "not valid TOML"),
]

#: maps that are valid TOML and mappings but do not fit the FMU (the FMU's name comes first)
MISFIT_MAPS = [
    (lambda m: m.replace('px = "pos_n"', 'px = "north"'), "foreign.fmu: not a quadrotor plant: missing output "
     "'north' (for 'px') (mapping {map})"),
    (lambda m: m.replace('mass = "m"', 'mass = "m_total"'), "foreign.fmu: not a quadrotor plant: missing parameter "
     "'m_total' (for 'mass') (mapping {map})"),
    (lambda m: m.replace('omega0 = "rpm0"', 'omega0 = "n_rotors"'), "foreign.fmu: not a quadrotor plant: input "
     "'n_rotors' (for 'omega0') has causality 'parameter', expected 'input'"),
    (lambda m: m + "alt = 1\n", "foreign.fmu: {map}: [fmu_params] alt = 1: 'alt' is not a parameter the plant can "
     "set (causality 'output')"),
    (lambda m: m + "thrust_gain = 1\n", "foreign.fmu: {map}: [fmu_params] thrust_gain = 1: the FMU has no variable "
     "'thrust_gain'; its parameters: m, J_xx"),
    (lambda m: m.replace("n_rotors = 4", "n_rotors = 4.5"), "[fmu_params] n_rotors = 4.5: 'n_rotors' is an Integer "
     "parameter: give a whole number"),
    (lambda m: m.replace("gyro = false", "gyro = 2"), "[fmu_params] gyro = 2: 'gyro' is a Boolean parameter: give "
     "true, false, 1 or 0"),
    (lambda m: m.replace("max_substep = 0.001", "max_substep = true"), "[fmu_params] max_substep = True: "
     "'max_substep' is a Real parameter: give a number, not true/false"),
    (lambda m: m.replace("initial_state = \"start_values\"", "initial_state = \"parameters\""),
     "foreign.fmu: not a quadrotor plant: missing initial-state parameter 'px_start'"),
]


@pytest.mark.parametrize(("edit", "message"), BAD_MAPS + MISFIT_MAPS)
def test_bad_maps_are_one_line_errors(files: Files, tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                      edit: object, message: str) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text(edit(FOREIGN_MAP))  # type: ignore[operator]
    assert fmu_main(["check", str(files.fmu), "--plant-map", str(bad), "--no-load"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    assert err.startswith("quadcascade fmu: error: "), err
    assert message.format(map=bad) in err, err
    assert str(bad) in err or "not valid TOML" in err, err  # the map file is named


def test_sim_with_a_bad_map_is_one_line(files: Files, tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text(FOREIGN_MAP.replace("pz = -1.0", "pz = 0"))
    line = one_line(qc("sim", "--plant", files.fmu, "--plant-map", bad, "--out", tmp_path / "out"))
    assert line == f"quadcascade sim: error: {bad}: [scale] pz = 0 must be finite and nonzero (FMU value = scale x " \
                   "model value)"
    line = one_line(qc("sim", "--plant-map", files.map, "--out", tmp_path / "out"))
    assert "--plant-map" in line and "needs an FMU plant" in line
    assert not (tmp_path / "out").exists()


# --- run checks the FMU and the mapping before any service starts --------------------------------


@pytest.mark.parametrize("case", ["ball", "misfit", "init-fails", "directory", "missing-map", "no-disturbance"])
def test_run_checks_the_plant_before_any_service_starts(files: Files, tmp_path: Path, case: str) -> None:
    out = tmp_path / "run"
    bad = tmp_path / "bad.toml"
    args: list[str | Path] = {"ball": ["--plant", files.ball],
                              "misfit": ["--plant", files.fmu, "--plant-map", bad],
                              "init-fails": ["--plant", files.fmu, "--plant-map", bad],
                              "directory": ["--plant", files.dir],
                              "missing-map": ["--plant", files.fmu, "--plant-map", tmp_path / "none.toml"],
                              "no-disturbance": ["--plant", files.fmu, "--plant-map", bad, "--disturbance", "1"]}[case]
    bad.write_text(FOREIGN_MAP.replace('vz = "vel_d"', 'vz = "vel_down"') if case == "misfit"
                   else "disturbance = false\n" + FOREIGN_MAP if case == "no-disturbance"
                   else FOREIGN_MAP.replace("n_rotors = 4", "n_rotors = 6"))
    t0 = time.monotonic()
    line = one_line(qc("run", *args, "--out", out))
    took = time.monotonic() - t0
    expected = {"ball": "BouncingBall.fmu: not a quadrotor plant: missing input 'omega0' (needs motor inputs "
                        "omega0, omega1, omega2, omega3 or wrench inputs F, tau_x, tau_y, tau_z)",
                "misfit": f"foreign.fmu: not a quadrotor plant: missing output 'vel_down' (for 'vz') (mapping {bad})",
                "init-fails": "foreign.fmu: initialising the FMU failed in fmi2ExitInitializationMode with status "
                              "ERROR; FMU log: [ERROR] error: n_rotors must be 4",
                "directory": f"FMU '{files.dir}' is a directory, not an .fmu file",
                "missing-map": f"map file '{tmp_path / 'none.toml'}' does not exist",
                "no-disturbance": "foreign.fmu: the FMU has no disturbance inputs (its mapping says disturbance = "
                                  "false), so sigma = 1 rad/s^2 cannot be applied"}[case]
    assert line == f"quadcascade run: error: {expected}", line
    assert not out.exists()  # no service started: no logs, no records, not even the folder
    assert took < 30, took  # not a run that waits for the services (under load the interpreter start is slow)


# --- the plant service, and paths inside a container --------------------------------------------


def test_plant_service_errors_are_user_errors(files: Files, tmp_path: Path) -> None:
    """FmuError in the plant service is a user error (exit code 2, ``[plant] error: ...``), never
    'unexpected'; inside a container a host path gets a hint (QC_FMU_HOST_DIR, set by compose)."""
    r = qc("plant", "--duration", "0.1", "--out", tmp_path / "o", env={"PLANT_FMU": str(files.ball)})
    assert one_line(r).startswith("[plant] error: BouncingBall.fmu: not a quadrotor plant: missing input 'omega0'")
    r = qc("plant", "--duration", "0.1", "--out", tmp_path / "o",
           env={"PLANT_FMU": "fmus/variant.fmu", "QC_FMU_HOST_DIR": "./fmus"}, cwd=tmp_path)
    assert one_line(r) == ("[plant] error: FMU PLANT_FMU=fmus/variant.fmu does not exist inside the container; the "
                           "host folder ./fmus is mounted at /fmus: give PLANT_FMU=/fmus/variant.fmu")
    r = qc("plant", "--duration", "0.1", "--out", tmp_path / "o", cwd=tmp_path,
           env={"PLANT_FMU": str(files.fmu), "PLANT_MAP": "fmus/map.toml", "QC_FMU_HOST_DIR": "./fmus"})
    assert one_line(r) == ("[plant] error: map file PLANT_MAP=fmus/map.toml does not exist inside the container; the "
                           "host folder ./fmus is mounted at /fmus: give PLANT_MAP=/fmus/map.toml")
    # without the container variable: the plain message
    r = qc("sim", "--plant", "fmus/variant.fmu", "--out", tmp_path / "o", cwd=tmp_path)
    assert one_line(r) == "quadcascade sim: error: FMU 'fmus/variant.fmu' does not exist"


def test_fmu_preflight_checks_what_the_plant_service_would_fly(files: Files) -> None:
    """``quadcascade fmu preflight``: the plant service's flags and environment (compose can run it
    before it starts the services)."""
    r = qc("fmu", "preflight", env={"PLANT_FMU": str(files.fmu), "PLANT_MAP": str(files.map)})
    assert (r.returncode, r.stdout) == (0, f"plant preflight: {files.fmu} mapped by {files.map}: OK\n"), r.stderr
    r = qc("fmu", "preflight", env={"PLANT_FMU": "", "PLANT_MAP": ""})
    assert (r.returncode, r.stdout) == (0, "plant preflight: the built-in plant: OK\n"), r.stderr
    r = qc("fmu", "preflight", env={"PLANT_FMU": str(files.ball)})
    assert one_line(r).startswith("quadcascade fmu: error: BouncingBall.fmu: not a quadrotor plant")
    r = qc("fmu", "preflight", "--plant", files.fmu)  # unmapped, the foreign FMU does not fit
    assert "foreign.fmu: not a quadrotor plant: missing input 'omega0'" in one_line(r)


def test_a_scale_that_contradicts_the_fmus_unit_is_refused_by_check_sim_and_run(tmp_path: Path) -> None:
    """``[scale] wx = "deg/s"`` on an FMU whose rate outputs are in rad/s (issue 22: it flew 12.6 cm
    off with verdict ok): one line and exit 2 from ``fmu check``, ``sim`` and ``run`` (before any
    service starts), in a map file and in the config's ``[plant]``; ``trust_scale = true`` flies it."""
    fmu = build_fmu(tmp_path / "nominal.fmu")
    wrong = tmp_path / "wrong.toml"
    wrong.write_text('[scale]\nwx = "deg/s"\n')
    conflict = ("the mapping contradicts the FMU's units: wx: the FMU's unit is rad/s (scale 1 from rad/s) but the "
                "scale is 57.29577951: give {table} wx = 'rad/s' (or trust_scale = true{where} to fly the scale as "
                "given; docs/fmu.md)")
    expected = f"{wrong}: " + conflict.format(table="[scale]", where="")
    out = tmp_path / "out"
    for cmd in (["fmu", "check", fmu, "--no-load"], ["sim", "--duration", "0.1", "--out", out],
                ["run", "--duration", "0.1", "--out", out]):
        plant = [] if cmd[0] == "fmu" else ["--plant", fmu]
        line = one_line(qc(*cmd, *plant, "--plant-map", wrong))
        assert line == f"quadcascade {cmd[0]}: error: {expected}", line
    assert not out.exists()  # nothing flew, no service started
    cfg = tmp_path / "wrong-config.toml"
    cfg.write_text(f'[plant]\nfmu = "{fmu}"\n[plant.scale]\nwx = "deg/s"\n')
    line = one_line(qc("sim", "--config", cfg, "--duration", "0.1", "--out", out))
    assert line == f"quadcascade sim: error: {cfg}: " + conflict.format(table="[plant.scale]", where=" in [plant]")
    wrong.write_text('trust_scale = true\n[scale]\nwx = "deg/s"\n')
    r = qc("fmu", "check", fmu, "--plant-map", wrong, "--no-load")
    assert r.returncode == 0, r.stderr
    assert "  warning (trust_scale): wx: the FMU's unit is rad/s" in r.stdout
    with pytest.raises(ConfigError, match="trust_scale = 'yes' must be true or false"):
        config_mod.from_dict({"plant": {"trust_scale": "yes"}})
    with pytest.raises(FmuError, match="trust_scale = 1 must be true or false"):
        mapping_from_dict({"trust_scale": 1}, "map.toml")


def test_built_fmus_need_no_map_and_an_empty_map_is_the_identity(tmp_path: Path) -> None:
    fmu = build_fmu(tmp_path / "nominal.fmu")
    empty = tmp_path / "empty.toml"
    empty.write_text("# nothing to map\n")
    mp = load_mapping(empty)
    assert mp.is_default and mp.source == str(empty)
    plant, _ = make_plant(str(fmu), Config(), 0.0, empty)
    with plant as p:  # type: ignore[attr-defined]
        assert p.interface.input_kind == "motors"
