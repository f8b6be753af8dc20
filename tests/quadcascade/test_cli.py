"""The command line as a user runs it: JSON on stdout, files in --out, one-line errors."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from foundation import errors
from quadcascade import report


def qc(*args: str, timeout: float = 300) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "quadcascade", *args], capture_output=True, text=True,
                          timeout=timeout)


@pytest.mark.slow
def test_sim_json_is_one_object_with_the_metrics(tmp_path: Path) -> None:
    r = qc("sim", "--scenario", "step", "--controller", "cascade", "--duration", "2", "--json",
           "--out", str(tmp_path))
    assert r.returncode == 0, r.stderr
    lines = r.stdout.strip().splitlines()
    assert len(lines) == 1
    m = json.loads(lines[0])
    for key in ("scenario", "controller", "duration_s", "mse_cm2", "mse_axis_cm2", "motor_limit_violations"):
        assert key in m
    assert m["duration_s"] == 2.0 and set(m["mse_axis_cm2"]) == {"x", "y", "z"}
    assert m["verdict"] == {"ok": True, "reasons": []}
    assert m["host"]["judged"] is False and m["host"]["plant_steps"] is None  # recorded, never judged
    assert m["host"]["services"]["sim"]["wall_s"] > 0 and m["host"]["realtime_factor"] > 0
    for stage in ("position", "attitude"):
        assert set(m["solve_ms"][stage]) >= {"median", "q1", "q3", "min", "max"}
    assert "qpOASES" not in r.stdout
    arrays, meta = report.load_npz(tmp_path / "step-cascade.npz")
    assert meta["config"]["position"]["N"] == 30 and meta["seed"] == 0 and "casadi" in meta["versions"]
    assert arrays["X"].shape == (2001, 13)
    err = arrays["X"][:, 0:3] - arrays["P_ref"]
    assert np.mean(err**2) * 1e4 == pytest.approx(m["mse_cm2"], rel=1e-12)
    assert (tmp_path / "step-cascade.png").stat().st_size > 10_000


@pytest.mark.slow
def test_compare_reports_both_and_the_difference(tmp_path: Path) -> None:
    r = qc("compare", "--scenario", "step", "--duration", "2", "--json", "--out", str(tmp_path))
    assert r.returncode == 0, r.stderr
    m = json.loads(r.stdout)
    assert set(m["mse_cm2"]) == {"cascade", "monolithic"}
    assert 0 <= m["max_diff_cm"] < 3
    assert m["verdict"] == m["cascade"]["verdict"] == m["monolithic"]["verdict"] == {"ok": True, "reasons": []}
    assert (tmp_path / "step-compare.png").exists()


@pytest.mark.slow
def test_monolithic_table_and_no_preview(tmp_path: Path) -> None:
    r = qc("sim", "--controller", "monolithic", "--duration", "1.5", "--no-preview", "--out", str(tmp_path))
    assert r.returncode == 0, r.stderr
    assert "MSE (eq. 12" in r.stdout and "position" in r.stdout and "attitude" not in r.stdout
    assert r.stdout.splitlines()[-2].split() == ["verdict", "ok"]
    assert json.loads((tmp_path / "step-monolithic.json").read_text())["preview"] is False


@pytest.mark.slow
def test_a_clean_sim_is_ok_and_exits_0(tmp_path: Path) -> None:
    r = qc("sim", "--quiet", "--out", str(tmp_path))
    assert r.returncode == 0, r.stderr
    assert "  verdict                             ok\n" in r.stdout
    assert json.loads((tmp_path / "step-cascade.json").read_text())["verdict"] == {"ok": True, "reasons": []}


@pytest.mark.slow
def test_a_diverging_sim_says_so_and_exits_non_zero(tmp_path: Path) -> None:
    """Issue 9: the monolithic controller with 100 ms between the stages diverges (MSE ~8e5 cm²)."""
    r = qc("sim", "--controller", "monolithic", "--ref-delay", "100", "--json", "--quiet", "--out", str(tmp_path))
    assert r.returncode == errors.EXIT_DIVERGED != 0, r.stderr
    lines = r.stdout.strip().splitlines()
    assert len(lines) == 1
    v = json.loads(lines[0])["verdict"]
    assert v["ok"] is False and v["reasons"][0]["kind"] == "diverged"
    assert "max_position_error_m = 2 m" in v["reasons"][0]["detail"]
    assert {r["kind"] for r in v["reasons"]} >= {"diverged", "solver_failures"}
    assert json.loads((tmp_path / "step-monolithic.json").read_text())["verdict"] == v
    assert "quadcascade sim: run not ok (diverged" in r.stderr and "Traceback" not in r.stderr


@pytest.mark.slow
def test_compare_exits_non_zero_when_either_run_is_not_ok(tmp_path: Path) -> None:
    r = qc("compare", "--ref-delay", "100", "--quiet", "--out", str(tmp_path))
    assert r.returncode == errors.EXIT_DIVERGED, r.stderr
    assert r.stdout.count("  verdict ") == 2
    assert "verdict                             ok" in r.stdout  # the cascade copes
    assert "NOT OK: diverged" in r.stdout and "quadcascade compare: run not ok (diverged" in r.stderr
    assert "monolithic: position" in r.stderr


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["sim", "--disturbance", "nan"], "must be a finite number >= 0"),
        (["sim", "--duration", "-1"], "must be a finite number >= 0"),
        (["sim", "--scenario", "loop"], "invalid choice: 'loop'"),
        (["sim", "--config", "/nonexistent.toml"], "config file '/nonexistent.toml' does not exist"),
    ],
)
def test_bad_input_gives_one_line_and_exit_2(args: list[str], needle: str, tmp_path: Path) -> None:
    r = qc(*args, "--out", str(tmp_path))
    assert r.returncode == 2
    assert needle in r.stderr
    assert "Traceback" not in r.stderr


def test_params_lists_every_parameter() -> None:
    r = qc("params")
    assert r.returncode == 0
    assert "[airframe] mass" in r.stdout and "kg" in r.stdout and "[attitude] N" in r.stdout


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--seed", "-5"], "argument --seed: '-5' must be >= 0"),
        (["--gcs", "udpout:127.0.0.1"], "MAVLink endpoint 'udpout:127.0.0.1' must have exactly HOST:PORT"),
        (["--gcs", "tcp:127.0.0.1:14550"], "MAVLink endpoint 'tcp:127.0.0.1:14550': unsupported kind 'tcp'"),
        (["--gcs", "udpout:127.0.0.1:70000"], "MAVLink endpoint 'udpout:127.0.0.1:70000': port 70000 outside"),
        (["--config", "{binary}"], "config file '{binary}' is not a TOML file: not UTF-8 text"),
    ],
)
def test_run_checks_every_flag_and_file_before_any_service_starts(args: list[str], needle: str,
                                                                  tmp_path: Path) -> None:
    """One line naming the flag or file and exit 2, before anything starts (issue 22: these started
    all four services and exited 4)."""
    binary = tmp_path / "config.toml"
    binary.write_bytes(bytes(range(256)))  # not UTF-8, not TOML
    args = [a.format(binary=binary) for a in args]
    out = tmp_path / "run"
    for command in (["run", "--mode", "realtime"], ["sim"]) if "--gcs" not in args else (["run"],):
        r = qc(*command, *args, "--out", str(out), timeout=60)
        assert r.returncode == errors.EXIT_USAGE, r.stderr
        lines = r.stderr.strip().splitlines()
        assert len(lines) == 1 and needle.format(binary=binary) in lines[0], r.stderr
        assert lines[0].startswith(f"quadcascade {command[0]}: error: ")
        assert not out.exists()  # nothing started: no logs, not even the folder
