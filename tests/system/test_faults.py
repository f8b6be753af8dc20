"""The fault table of docs/verdicts.md: one test per row, through the command line users type.

Each case runs ``quadcascade run ... --inject FAULT`` (or ``sim``) as a subprocess and checks
the verdict, the exit code and that nothing was lost (the plant's record and metrics.json
are written). Realtime cases have loose bounds: these machines are shared and noisy. Marked
slow.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from helpers import flight_kinds, rejected_by

from foundation import errors
from foundation.config import Config
from foundation.verdict import EXIT_CODES

pytestmark = pytest.mark.slow

LOCKSTEP_S = "3"
REALTIME_S = "5"


def quadcascade(out: Path, *args: str, timeout: float = 300) -> tuple[int, dict[str, Any], str]:
    """Run the CLI; (exit code, the run's metrics.json, stderr)."""
    r = subprocess.run([sys.executable, "-m", "quadcascade", *args, "--out", str(out), "--json"],
                       capture_output=True, text=True, timeout=timeout)
    assert "Traceback" not in r.stderr, r.stderr[-3000:]
    if args[0] == "sim":  # in process: the trajectory, the metrics and the plot it lists
        m = json.loads(r.stdout)
        assert m["files"] and all(Path(f).exists() for f in m["files"])
        return r.returncode, m, r.stderr
    path = out / "metrics.json"
    assert path.exists(), f"no metrics.json (rc {r.returncode}): {r.stderr[-2000:]}"  # nothing lost
    m = json.loads(path.read_text())
    assert (out / "plant.npz").exists()
    assert json.loads(r.stdout) == m  # --json prints the metrics
    return r.returncode, m, r.stderr


def run(out: Path, mode: str, *args: str) -> tuple[int, dict[str, Any], str]:
    return quadcascade(out, "run", "--mode", mode, "--duration", LOCKSTEP_S if mode == "lockstep" else REALTIME_S,
                       *args)


def kinds(m: dict[str, Any]) -> list[str]:
    return list(dict.fromkeys(r["kind"] for r in m["verdict"]["reasons"]))


def trajectory(out: Path) -> np.ndarray:
    with np.load(out / "plant.npz") as d:
        return np.asarray(d["X"])


@pytest.fixture(scope="module")
def clean_lockstep(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, Any]]:
    out = tmp_path_factory.mktemp("clean-lockstep")
    rc, m, _ = run(out, "lockstep")
    assert rc == 0 and m["verdict"] == {"ok": True, "reasons": []} and m["complete"]
    return out, m


@pytest.fixture(scope="module")
def clean_realtime(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    out = tmp_path_factory.mktemp("clean-realtime")
    rc, m, _ = run(out, "realtime")
    assert rc == 0 and m["verdict"]["ok"] and m["complete"], m["verdict"]
    return m


def test_clean_runs_are_ok_in_lockstep_and_realtime(clean_lockstep: tuple[Path, dict[str, Any]],
                                                   clean_realtime: dict[str, Any]) -> None:
    for m in (clean_lockstep[1], clean_realtime):
        assert m["rejected_inputs"] == 0 and m["failsafe"] is None and m["missing_services"] == []


def test_monolithic_with_a_100_ms_reference_delay_diverges(tmp_path: Path) -> None:
    rc, m, err = quadcascade(tmp_path, "sim", "--controller", "monolithic", "--ref-delay", "100", "--quiet")
    assert kinds(m)[0] == "diverged" and rc == errors.EXIT_DIVERGED
    assert "run not ok (diverged" in err


def test_killing_the_attitude_stage_fails_safe(tmp_path: Path, cfg: Config) -> None:
    rc, m, err = run(tmp_path, "realtime", "--inject", "kill:attitude@2")
    assert rc == errors.EXIT_FAILSAFE and kinds(m)[0] == "failsafe", m["verdict"]
    assert "run not ok (failsafe" in err
    assert "stage_lost" in kinds(m) and m["complete"]  # the plant flew (fell) to the end, recording
    killed = m["faults"]["injected"][0]["tick"]
    cut = m["failsafe"]["tick"]
    timeout_ticks = round(cfg.sim.command_timeout / cfg.sim.dt)
    assert killed < cut <= killed + timeout_ticks + 50  # within command_timeout (+ the injector's reaction)
    with np.load(tmp_path / "plant.npz") as d:
        omega = d["omega"]
    assert len(omega) == int(float(REALTIME_S) / cfg.sim.dt)
    assert np.all(omega[cut:] == 0) and np.all(omega[:killed] > 0)  # motors off from then on
    assert "failsafe" in (tmp_path / "plant.log").read_text()


def test_killing_the_position_stage_loses_it(tmp_path: Path) -> None:
    rc, m, _ = run(tmp_path, "realtime", "--inject", "kill:position@2")
    assert rc == errors.EXIT_STAGE_LOST and kinds(m) == ["stage_lost"], m["verdict"]
    assert "flew its last prediction to the end" in m["verdict"]["reasons"][0]["detail"]
    assert m["attitude_hold_s"] > 1.0 and m["complete"]


def test_a_restarted_position_stage_is_back_and_the_run_is_ok(tmp_path: Path) -> None:
    # 8 s: the restarted stage needs its start-up (Zenoh, the solver) before it is back
    rc, m, _ = run(tmp_path, "realtime", "--duration", "8", "--inject", "kill:position@2",
                   "--inject", "restart:position@3")
    assert rc == 0 and m["verdict"]["ok"], m["verdict"]
    assert any("reference back" in e for e in m["events"])
    assert 0.5 < m["attitude_hold_s"] < 4.5
    assert m["final_error_cm"] < 10.0  # tracking resumed: at the set point at the end


def test_a_stopped_position_stage_is_held_over_and_comes_back(tmp_path: Path) -> None:
    rc, m, _ = run(tmp_path, "realtime", "--inject", "stop:position:1.5@2")
    assert rc == 0 and m["verdict"]["ok"], m["verdict"]
    assert any("no reference for" in e for e in m["events"]) and any("reference back" in e for e in m["events"])
    assert 0.5 < m["attitude_hold_s"] < 2.5


def test_a_delay_at_every_receiver_shows_in_the_latency(tmp_path: Path, clean_realtime: dict[str, Any]) -> None:
    _, m, _ = run(tmp_path, "realtime", "--inject", "delay:5")
    assert m["complete"], m["verdict"]
    # the state waits 5 ms at the attitude stage, the command 5 ms at the plant
    assert m["latency_ms"]["control"]["median"] > clean_realtime["latency_ms"]["control"]["median"] + 8.0
    assert m["deadline_misses"] > clean_realtime["deadline_misses"]


#: forgery -> {service: the rejection reasons it must count}
FORGED = {
    "actuator-future": {"plant": {"future"}},
    "state-future": {"attitude": {"future"}, "position": {"future"}},
    "reference-future": {"attitude": {"future"}},
    "control-complete": {"attitude": {"control"}, "position": {"control"}, "bridge": {"control"}},
}


@pytest.mark.parametrize("forgery", list(FORGED))
def test_forgeries_are_rejected_and_change_nothing_in_lockstep(
        tmp_path: Path, forgery: str, clean_lockstep: tuple[Path, dict[str, Any]]) -> None:
    rc, m, _ = run(tmp_path, "lockstep", "--inject", f"forge:{forgery}@1")
    assert rc == errors.EXIT_REJECTED_INPUT and kinds(m) == ["rejected_input"], m["verdict"]
    assert m["complete"] and m["faults"]["injected"][0]["t"] >= 1.0
    for service, reasons in FORGED[forgery].items():
        assert reasons <= set(rejected_by(m, service)), (service, rejected_by(m, service))
    assert np.array_equal(trajectory(tmp_path), trajectory(clean_lockstep[0]))  # bit-identical


@pytest.mark.parametrize("forgery", list(FORGED))
def test_forgeries_are_rejected_and_change_nothing_in_realtime(
        tmp_path: Path, forgery: str, clean_realtime: dict[str, Any]) -> None:
    rc, m, _ = run(tmp_path, "realtime", "--inject", f"forge:{forgery}@1")
    assert rc == errors.EXIT_REJECTED_INPUT and kinds(m) == ["rejected_input"], m["verdict"]
    assert m["complete"]
    for service, reasons in FORGED[forgery].items():
        assert reasons <= set(rejected_by(m, service)), (service, rejected_by(m, service))
    assert abs(m["mse_cm2"] - clean_realtime["mse_cm2"]) < 0.05 * clean_realtime["mse_cm2"]


def test_ten_percent_loss_in_lockstep_is_bit_identical_and_resent(
        tmp_path: Path, clean_lockstep: tuple[Path, dict[str, Any]]) -> None:
    # behaviour only: how much slower the re-sends make the run is a figure for bench-wire, not a test
    rc, m, _ = run(tmp_path, "lockstep", "--inject", "loss:0.1")
    assert rc == 0 and m["complete"], m["verdict"]
    assert np.array_equal(trajectory(tmp_path), trajectory(clean_lockstep[0]))
    resends = m["plant_stats"]["resends"]
    ratio = m["wall_s"] / clean_lockstep[1]["wall_s"]
    print(f"lockstep with 10 % loss: {sum(resends.values())} re-sends, wall {m['wall_s']:.2f} s vs clean "
          f"{clean_lockstep[1]['wall_s']:.2f} s (x{ratio:.2f})")
    assert sum(resends.values()) > 100  # the loss was real


def test_ten_percent_loss_in_realtime_never_deadlocks(tmp_path: Path) -> None:
    completed = 0
    for seed in range(10):
        out = tmp_path / f"seed{seed}"
        rc, m, err = quadcascade(out, "run", "--mode", "realtime", "--duration", "3", "--seed", str(seed),
                                 "--inject", "loss:0.1")
        assert m["complete"], (seed, m["verdict"], err[-1500:])
        flight = flight_kinds(m)  # a starved host's verdict stands apart
        # what to look at if it fails (a one-off in CI: the plant's failsafe 250 ms without a valid command)
        why = (seed, m["verdict"], m["events"][-12:], {s: rejected_by(m, s) for s in ("plant", "attitude")},
               {s: v.get("host", {}).get("stalls") for s, v in m["services"].items()})
        assert flight in ([], ["rejected_input"]) or flight[0] == "stage_lost", why
        assert (rc == 0) == m["verdict"]["ok"], why
        completed += 1
        ages = m["services"]["attitude"]["max_reference_age_s"]
        assert ages < 2.0  # reference gaps bounded by the stage's period plus retransmission, not seconds
    assert completed == 10


def test_unconverged_position_solves_are_counted_and_named(tmp_path: Path) -> None:
    conf = tmp_path / "max_iter.toml"
    conf.write_text('[position]\nsolver = "ipopt"\nmax_iter = 1\n')  # IPOPT: Maximum_Iterations_Exceeded
    rc, m, _ = run(tmp_path / "run", "realtime", "--config", str(conf))
    assert "solver_failures" in kinds(m), m["verdict"]
    pos = m["services"]["position"]
    assert pos["solver_failures"] >= pos["solves"] - 1 > 5
    assert any("did not converge" in e for e in pos["events"])
    assert rc == EXIT_CODES[kinds(m)[0]]


def test_a_crashing_service_is_named_with_its_own_error_and_the_partial_record_kept(tmp_path: Path) -> None:
    # a disturbance of 1e200 rad/s^2 makes the plant's state non-finite at the first step: the plant fails
    r = subprocess.run([sys.executable, "-m", "quadcascade", "run", "--duration", "2", "--disturbance", "1e200",
                        "--out", str(tmp_path)], capture_output=True, text=True, timeout=300)
    assert r.returncode == errors.EXIT_RUNTIME and "Traceback" not in r.stderr
    line = r.stderr.strip().splitlines()[-1]
    assert "plant service exited with code 4" in line and "[plant] error:" in line and "not finite" in line
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert not m["complete"] and kinds(m)[0] == "incomplete" and "not finite" in m["verdict"]["reasons"][0]["detail"]
    assert (tmp_path / "plant.npz").exists()
