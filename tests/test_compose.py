"""The system in containers: build without a registry, fly, fault, swap the FMU, clean up.

Marked ``docker``: not part of the default test run; ``.ci/run`` runs these when a Docker
engine answers (``pytest -m docker``) and says loudly when it does not.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import time
import uuid
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from helpers import wait_for_line

from foundation.config import Config
from foundation.scenarios import get
from quadcascade import cosim, metrics

pytestmark = [pytest.mark.docker, pytest.mark.slow]

ROOT = Path(__file__).resolve().parents[1]


def compose_cmd() -> list[str]:
    if subprocess.run(["docker", "compose", "version"], capture_output=True).returncode == 0:
        return ["docker", "compose"]
    if shutil.which("docker-compose"):
        return ["docker-compose"]
    pytest.fail("neither 'docker compose' nor 'docker-compose' is installed")


@pytest.fixture(scope="module")
def image() -> str:
    """Build the image the registry-free way (Docker's cache makes a second build quick)."""
    r = subprocess.run(["bash", str(ROOT / "docker" / "build.sh")], cwd=ROOT, capture_output=True, text=True,
                       timeout=3600)
    assert r.returncode == 0, r.stderr[-3000:]
    return "quadcascade:latest"


class Project:
    """One compose project (its own name, results folder and FMU folder); ``down`` in the end."""

    def __init__(self, tmp: Path, **env: str) -> None:
        self.name = f"qctest{uuid.uuid4().hex[:8]}"
        self.results = tmp / "results"
        self.results.mkdir()
        self.env = {**os.environ, "RESULTS_DIR": str(self.results), "FMU_DIR": str(tmp / "fmus"),
                    "PEER_TIMEOUT": "60", **env}
        (tmp / "fmus").mkdir(exist_ok=True)

    def run(self, *args: str, timeout: float = 600, check: bool = True) -> subprocess.CompletedProcess[str]:
        r = subprocess.run([*compose_cmd(), "-p", self.name, "-f", str(ROOT / "docker-compose.yml"), *args],
                           cwd=ROOT, env=self.env, capture_output=True, text=True, timeout=timeout)
        if check:
            assert r.returncode == 0, f"compose {' '.join(args)}: {r.stderr[-3000:]}"
        return r

    def down(self) -> None:
        self.run("down", "-v", "--remove-orphans", "-t", "5", check=False)

    def leftovers(self) -> list[str]:
        label = f"com.docker.compose.project={self.name}"
        out = []
        for kind in (["ps", "-a"], ["network", "ls"], ["volume", "ls"]):
            r = subprocess.run(["docker", *kind, "-q", "--filter", f"label={label}"], capture_output=True, text=True)
            out += r.stdout.split()
        return out


@pytest.fixture()
def project(tmp_path: Path, image: str) -> Iterator[list[Project]]:
    made: list[Project] = []
    yield made
    for p in made:
        p.down()
        assert p.leftovers() == [], f"compose down left {p.leftovers()}"


def fly_detached(p: Project, seconds: float) -> None:
    """``up -d``, then wait until the plant's clock has run ``seconds`` (about)."""
    p.run("up", "-d", timeout=300)
    wait_for_line(p.results / "logs" / "plant.log", "clock started", timeout=120)
    time.sleep(seconds)


def bridge_exit(p: Project) -> str:
    """``docker wait`` on the bridge container: its exit code, the run's verdict."""
    bridge = p.run("ps", "-q", "bridge").stdout.strip()
    return subprocess.run(["docker", "wait", bridge], capture_output=True, text=True, timeout=300).stdout.strip()


def in_process_mse(duration: float) -> float:
    r = cosim.run(Config(), get("step"), "cascade", duration=duration)
    return metrics.mse_cm2(r.X[:, 0:3], r.P_ref)


def test_compose_up_flies_the_step_in_realtime(tmp_path: Path, project: list[Project]) -> None:
    p = Project(tmp_path, SCENARIO="step", DURATION="5", RUN_MODE="realtime")
    project.append(p)
    p.run("up", "--exit-code-from", "bridge", timeout=900)
    m = json.loads((p.results / "metrics.json").read_text())
    lockstep = in_process_mse(5.0)
    assert m["complete"] and m["mode"] == "realtime"
    assert abs(m["mse_cm2"] - lockstep) / lockstep < 0.25, (m["mse_cm2"], lockstep)
    assert m["latency_ms"]["control"]["n"] > 0 and m["latency_ms"]["control"]["median"] > 0
    assert m["latency_ms"]["reference"]["n"] > 0
    for f in ("plant.npz", "step-cascade-realtime.png", "events.log", "logs/plant.log", "logs/attitude.log",
              "logs/position.log", "logs/bridge.log"):
        assert (p.results / f).exists(), f
    p.down()
    assert p.leftovers() == []


def test_stopping_the_position_container_holds_and_restarting_resumes(
        tmp_path: Path, project: list[Project]) -> None:
    p = Project(tmp_path, SCENARIO="step", DURATION="14", RUN_MODE="realtime")
    project.append(p)
    fly_detached(p, 3.0)
    p.run("stop", "-t", "5", "position")
    wait_for_line(p.results / "events.log", "no reference for", timeout=30)
    time.sleep(2.0)
    p.run("start", "position")
    rc = bridge_exit(p)
    assert rc == "0", (p.results / "logs" / "bridge.log").read_text()[-2000:]
    m = json.loads((p.results / "metrics.json").read_text())
    assert m["complete"]
    events = (p.results / "events.log").read_text()
    assert "flying the last prediction" in events and "reference back" in events
    assert m["final_error_cm"] < 5.0
    plant_log = (p.results / "logs" / "plant.log").read_text()
    assert "error" not in plant_log.lower()


def test_the_fmu_is_swapped_through_compose(tmp_path: Path, project: list[Project]) -> None:
    from plant.fmu.build import build_fmu

    (tmp_path / "fmus").mkdir(exist_ok=True)
    build_fmu(tmp_path / "fmus" / "variant.fmu", variant="motorlag_gyro", params={"mass": 1.65})
    p = Project(tmp_path, SCENARIO="step", DURATION="3", RUN_MODE="realtime", PLANT_FMU="/fmus/variant.fmu")
    project.append(p)
    p.run("up", "--exit-code-from", "bridge", timeout=600)
    m = json.loads((p.results / "metrics.json").read_text())
    assert m["plant"] == "variant.fmu" and m["complete"]


def test_killing_the_attitude_container_fails_safe_and_the_bridge_says_so(
        tmp_path: Path, project: list[Project]) -> None:
    """The fault table's kill:attitude row, by hand as docker-compose.yml documents it."""
    p = Project(tmp_path, SCENARIO="step", DURATION="6", RUN_MODE="realtime")
    project.append(p)
    fly_detached(p, 2.0)
    p.run("kill", "attitude")
    rc = bridge_exit(p)
    m = json.loads((p.results / "metrics.json").read_text())
    kinds = [r["kind"] for r in m["verdict"]["reasons"]]
    assert rc == "11" and kinds[0] == "failsafe", (rc, m["verdict"])
    assert m["complete"] and m["failsafe"]["t"] > 1.5
    with np.load(p.results / "plant.npz") as d:
        omega = d["omega"]
    assert np.all(omega[m["failsafe"]["tick"]:] == 0)
    assert "failsafe, motors off" in (p.results / "logs" / "plant.log").read_text()
