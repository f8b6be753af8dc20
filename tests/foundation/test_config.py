"""Parameters: Table 1 defaults, TOML overrides, and clear rejection of bad values."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from foundation import config as cm
from foundation.config import Config, ConfigError


def test_defaults_are_table_1(cfg: Config) -> None:
    af, pos, att = cfg.airframe, cfg.position, cfg.attitude
    assert (af.mass, af.inertia, af.omega_max) == (1.5, (0.014, 0.014, 0.024), 1000.0)
    assert (af.a, af.b, af.c) == (1.086e-5, 1.738e-6, 1.515e-7)
    assert (pos.N, pos.h, att.N, att.h) == (30, 0.3, 5, 0.002)
    assert pos.Q == (1, 1, 100, 0, 0, 0, 1, 0.05, 0.05, 0.05)
    assert pos.Q_N == (0.1, 0.1, 0.1) and pos.R == (1e-5,) * 4
    assert att.Q == (0, 5, 5, 5) and att.R == (1e-3,) * 4
    assert (cfg.ticks_a, cfg.ticks_p) == (2, 300)


def test_toml_overrides_subset(tmp_path: Path) -> None:
    p = tmp_path / "c.toml"
    p.write_text("[airframe]\nmass = 1.65\n[position]\nh = 0.2\n")
    c = cm.load(p)
    assert c.airframe.mass == 1.65 and c.position.h == 0.2 and c.ticks_p == 200
    assert c.airframe.a == 1.086e-5  # untouched fields keep Table 1


@pytest.mark.parametrize(
    ("toml", "needle"),
    [
        ("[airframe]\nmass = -1\n", "[airframe] mass = -1.0 is out of range: allowed [0.001, 1000] kg"),
        ("[airframe]\nmass = nan\n", "[airframe] mass = nan is out of range"),
        ("[airframe]\nmass = 'heavy'\n", "[airframe] mass = 'heavy' is not a number"),
        ("[airframe]\ninertia = [0.1, 0.1]\n", "[airframe] inertia has 2 values, expected 3 values"),
        ("[airframe]\ninertia = [0.1, -0.1, 0.1]\n", "[airframe] inertia[1] = -0.1 is out of range"),
        ("[airframe]\nomega_max = 100\n", "[airframe] cannot hover"),
        ("[position]\nN = 2.5\n", "[position] N = 2.5 must be a whole number"),
        ("[position]\nQ = [1, 1, 1]\n", "[position] Q has 3 values, expected 10 values"),
        ("[position]\nsolver = 'snopt'\n", "[position] solver = 'snopt' is invalid: allowed one of 'ipopt'"),
        ("[position]\nh = 0.0005\n", "[position] h = 0.0005 s must be a whole multiple of [sim] dt"),
        ("[attitude]\nR = [0, 1, 1, 1]\n", "[attitude] R[0] = 0.0 is out of range: allowed [1e-12, 1e+06]"),
        ("[sim]\nsubsteps = 0\n", "[sim] substeps = 0 is out of range: allowed [1, 1000]"),
        ("[airframe]\nmas = 1\n", "[airframe] has unknown field 'mas'"),
        ("[wind]\nspeed = 1\n", "unknown config section [wind]"),
        ("[airframe\n", "is not valid TOML"),
    ],
)
def test_bad_values_are_rejected_with_field_and_range(tmp_path: Path, toml: str, needle: str) -> None:
    p = tmp_path / "bad.toml"
    p.write_text(toml)
    with pytest.raises(ConfigError) as exc:
        cm.load(p)
    assert needle in str(exc.value)


#: values that make the model non-finite or absurd, each refused by the config check with one line
ABSURD = [
    ("[airframe]\ninertia = [1e-300, 0.014, 0.024]\n",
     "[airframe] inertia[0] = 1e-300 is out of range: allowed [1e-06, 1000] kg m^2"),
    ("[position]\nQ = [inf, 1, 100, 0, 0, 0, 1, 0.05, 0.05, 0.05]\n",
     "[position] Q[0] = inf is out of range: allowed [0, 1e+06]"),
    ("[position]\nQ = [1e300, 1, 100, 0, 0, 0, 1, 0.05, 0.05, 0.05]\n",
     "[position] Q[0] = 1e+300 is out of range: allowed [0, 1e+06]"),
    ("[position]\nh = 0.301\n", "[position] h = 0.301 s must be a whole multiple of [attitude] h = 0.002 s"),
]


@pytest.mark.parametrize(("toml", "message"), [
    *ABSURD,
    ("[airframe]\nmass = 1e-300\n", "[airframe] mass = 1e-300 is out of range: allowed [0.001, 1000] kg"),
    ("[airframe]\nomega_max = 1e300\n",
     "[airframe] omega_max = 1e+300 is out of range: allowed [1, 100000] rad/s"),
    ("[airframe]\na = 1e-300\n", "[airframe] a = 1e-300 is out of range: allowed [1e-12, 1] N s^2 rad^-2"),
    ("[airframe]\na = 1.0\nc = 1e-7\n",
     "[airframe] a = 1.0 is more than 1e+06 times c = 1e-07: the mixer matrix M would be ill-conditioned"),
    ("[airframe]\ng = 1e300\n", "[airframe] g = 1e+300 is out of range: allowed [0, 100] m/s^2"),
    ("[position]\nQ_N = [0.1, 0.1, 1e300]\n", "[position] Q_N[2] = 1e+300 is out of range: allowed [0, 1e+06]"),
    ("[position]\nR = [1e-5, 1e-300, 1e-5, 1e-5]\n",
     "[position] R[1] = 1e-300 is out of range: allowed [1e-12, 1e+06]"),
    ("[attitude]\nQ = [0, 5, 5, 1e300]\n", "[attitude] Q[3] = 1e+300 is out of range: allowed [0, 1e+06]"),
    ("[attitude]\nh = 0.007\n", "[position] h = 0.3 s must be a whole multiple of [attitude] h = 0.007 s"),
    ("[position]\nh = 0.001\n", "[position] h = 0.001 s must be a whole multiple of [attitude] h = 0.002 s"),
    ("[verdict]\nmax_tilt_deg = 0\n", "[verdict] max_tilt_deg = 0.0 is out of range: allowed (0, 180] deg"),
    ("[verdict]\nmax_solver_failures = 2\n",
     "[verdict] max_solver_failures = 2.0 is out of range: allowed [0, 1] fraction"),
    ("[verdict]\nmax_rejected_inputs = 1.5\n",
     "[verdict] max_rejected_inputs = 1.5 must be a whole number; allowed [0, 1e+12]"),
])
def test_absurd_values_are_refused_by_the_config_check(tmp_path: Path, toml: str, message: str) -> None:
    p = tmp_path / "bad.toml"
    p.write_text(toml)
    with pytest.raises(ConfigError) as exc:
        cm.load(p)
    assert str(exc.value) == message


@pytest.mark.parametrize(("toml", "message"), ABSURD)
def test_cli_refuses_absurd_values_in_one_line(tmp_path: Path, toml: str, message: str) -> None:
    p = tmp_path / "bad.toml"
    p.write_text(toml)
    r = subprocess.run([sys.executable, "-m", "quadcascade", "sim", "--config", str(p), "--out", str(tmp_path)],
                       capture_output=True, text=True, timeout=120)
    assert (r.returncode, r.stdout) == (2, "")
    assert r.stderr.strip().splitlines() == [f"quadcascade sim: error: {message}"]


def test_sane_airframes_are_still_accepted() -> None:
    """Table 1, the FMU's unit airframe and the test airframes lie inside the new bounds."""
    cm.Airframe(mass=1.0, inertia=(1.0, 1.0, 1.0), a=1.0, b=1.0, c=1.0, g=0.0)
    cm.Airframe(mass=2.1, inertia=(0.02, 0.03, 0.05), a=1.3e-5, b=2e-6, c=3e-7)
    cm.Airframe(mass=0.027, inertia=(1.4e-5, 1.4e-5, 2.2e-5), a=2.88e-8, b=9.4e-10, c=7.2e-10,
                omega_max=2600.0)  # a Crazyflie-sized vehicle
    c = cm.from_dict({"position": {"h": 0.2}, "attitude": {"h": 0.004}, "sim": {"dt": 0.0005}})
    assert (c.ticks_a, c.ticks_p) == (8, 400)


def test_missing_file() -> None:
    with pytest.raises(ConfigError, match="does not exist"):
        cm.load("/nonexistent/quadcascade.toml")


def test_cli_rejects_bad_config_in_one_line(tmp_path: Path) -> None:
    p = tmp_path / "bad.toml"
    p.write_text("[attitude]\nN = 0\n")
    r = subprocess.run([sys.executable, "-m", "quadcascade", "sim", "--config", str(p), "--out", str(tmp_path)],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2
    assert r.stdout == ""
    assert r.stderr.strip().splitlines() == [
        "quadcascade sim: error: [attitude] N = 0 is out of range: allowed [1, 200]"]


def test_replace_validates(cfg: Config) -> None:
    assert cfg.replace(position={"h": 0.1}).ticks_p == 100
    with pytest.raises(ConfigError):
        cfg.replace(position={"h": -0.1})
