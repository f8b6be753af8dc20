"""The system in containers: build without a registry, fly (non-root, hardened, healthy), fault, swap the
FMU, check it before the start, clean up.

Marked ``docker``: not part of the default test run; ``.ci/run`` runs these when a Docker
engine answers (``pytest -m docker``) and says loudly when it does not. The runs are started as
docker-compose.yml documents them: ``up -d``, then ``docker wait`` on the bridge (its exit code is
the run's verdict).
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import time
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from helpers import ROOT, wait_for_line

from foundation.config import Config
from foundation.scenarios import get
from quadcascade import cosim, metrics

pytestmark = [pytest.mark.docker, pytest.mark.slow]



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
    """One compose project (its own name, results folder and FMU folder, its profiles); ``down`` in the end."""

    def __init__(self, tmp: Path, **env: str) -> None:
        self.name = f"qctest{uuid.uuid4().hex[:8]}"
        self.profiles: list[str] = []  #: ``--profile NAME`` for every call (``down`` too: see with_profile)
        self.results = tmp / "results"
        self.results.mkdir()
        self.env = {**os.environ, "RESULTS_DIR": str(self.results), "FMU_DIR": str(tmp / "fmus"),
                    **env}  # the default PEER_TIMEOUT, on a cold cache volume: the solvers come built in the image
        (tmp / "fmus").mkdir(exist_ok=True)

    def run(self, *args: str, timeout: float = 600, check: bool = True) -> subprocess.CompletedProcess[str]:
        r = subprocess.run([*compose_cmd(), "-p", self.name, "-f", str(ROOT / "docker-compose.yml"), *self.profiles,
                            *args],
                           cwd=ROOT, env=self.env, capture_output=True, text=True, timeout=timeout)
        if check:
            assert r.returncode == 0, f"compose {' '.join(args)}: {r.stderr[-3000:]}"
        return r

    def with_profile(self, name: str) -> Project:
        """Every call (``up`` .. ``down``) with ``--profile name``: its services are the project's too."""
        self.profiles += ["--profile", name]
        return self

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


def container(p: Project, service: str) -> str:
    cid = p.run("ps", "-q", service).stdout.strip()
    assert cid, f"no {service} container"
    return cid


def inspect(cid: str) -> dict[str, Any]:
    r = subprocess.run(["docker", "inspect", cid], capture_output=True, text=True, check=True)
    return json.loads(r.stdout)[0]


def health(p: Project) -> dict[str, str]:
    """Each running co-simulation service's health status (``docker inspect``), by service."""
    out = {}
    for svc in ("bridge", "position", "attitude", "plant"):
        state = inspect(container(p, svc))["State"]
        out[svc] = state.get("Health", {}).get("Status", "none") if state["Running"] else "exited"
    return out


def beside_the_host() -> dict[str, str]:
    """``QC_CGROUP_PARENT=/`` where Docker's cgroupfs driver allows it: the containers' CPU weights
    then count against the host's other work (docs/realtime.md); elsewhere Docker's default."""
    r = subprocess.run(["docker", "info", "--format", "{{.CgroupDriver}}"], capture_output=True, text=True)
    return {"QC_CGROUP_PARENT": "/"} if r.stdout.strip() == "cgroupfs" else {}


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


@pytest.fixture(scope="module")
def view_image(image: str) -> str:
    """The view image (``docker/build.sh --view``: the image plus Rerun) for the compose profile "view"."""
    r = subprocess.run(["bash", str(ROOT / "docker" / "build.sh"), "--view"], cwd=ROOT, capture_output=True,
                       text=True, timeout=3600)
    assert r.returncode == 0, r.stderr[-3000:]
    return "quadcascade-view:latest"


def test_the_view_profile_serves_the_viewer_and_records_the_flight(
        tmp_path: Path, project: list[Project], view_image: str) -> None:
    """``GCS=udpout:view:14550 docker-compose --profile view up -d`` as docker-compose.yml documents it: the
    web viewer answers on 127.0.0.1 while the vehicle flies, the view records the flight (poses from the
    bridge's ground-station stream, every prediction from Zenoh as the observer, the records and the
    verdict once written) in flight.rrd, read back with Rerun's own reader; the flight's verdict is ok."""
    import socket
    import urllib.request

    from quadcascade import view
    from quadcascade.launch import free_ports

    web, grpc = free_ports(socket.SOCK_STREAM, 2)
    p = Project(tmp_path, SCENARIO="step", DURATION="6", RUN_MODE="realtime",
                GCS="udpout:view:14550", VIEW_PORT=str(web), VIEW_GRPC_PORT=str(grpc), VIEW_LINGER="1",
                **beside_the_host()).with_profile("view")
    project.append(p)
    p.run("up", "-d", timeout=900)
    info = inspect(container(p, "view"))
    assert info["Config"]["Image"] == view_image and info["HostConfig"]["CpuShares"] == 1024
    assert info["HostConfig"]["ReadonlyRootfs"] is True and info["HostConfig"]["CapDrop"] == ["ALL"]
    published = {k: [b["HostIp"] for b in v] for k, v in info["HostConfig"]["PortBindings"].items()}
    assert published == {f"{web}/tcp": ["127.0.0.1"], f"{grpc}/tcp": ["127.0.0.1"]}, published
    wait_for_line(p.results / "logs" / "plant.log", "clock started", timeout=120)
    with urllib.request.urlopen(f"http://127.0.0.1:{web}/", timeout=10) as r:  # the viewer, while it flies
        page = r.read().decode(errors="replace")
    assert r.status == 200 and "<html" in page.lower(), page[:500]
    rc = bridge_exit(p)
    m = json.loads((p.results / "metrics.json").read_text())
    assert rc == "0", m["verdict"]
    view_rc = subprocess.run(["docker", "wait", container(p, "view")], capture_output=True, text=True,
                             timeout=180).stdout.strip()
    log = p.run("logs", "view").stdout
    assert view_rc == "0" and "Traceback" not in log, log[-3000:]
    assert f"http://127.0.0.1:{web}/" in log and "no ground-station stream" not in log, log[-3000:]
    ticks = view.rrd_ticks(p.results / view.RRD)
    poses = ticks["/world/ned/vehicle"]
    # 6 s at the stream's 20 Hz of the wall clock: at least 2 a second of flight, each tick once, in order
    assert poses == sorted(set(poses)) and len(poses) >= 12, len(poses)
    assert ticks["/world/ned/setpoint"] and ticks["/world/ned/trail"]
    with np.load(p.results / "position.npz") as z:
        sent = sorted(int(k) for k in z["ticks"])
    assert sent and ticks["/world/ned/prediction"] == sent  # every prediction the position stage sent
    cfg = Config()
    every = max(1, round(1.0 / (view.POSE_HZ * cfg.sim.dt)))
    assert [k for k in ticks["/motors/omega_0"] if k >= 0] == list(range(0, round(6.0 / cfg.sim.dt), every))
    assert [k for k in ticks["/latency/control_us"] if k >= 0]  # realtime: the plant's hop records
    assert view.rrd_texts(p.results / view.RRD, "/verdict") == ["verdict ok"]


def test_compose_up_flies_the_step_in_realtime(tmp_path: Path, project: list[Project]) -> None:
    p = Project(tmp_path, SCENARIO="step", DURATION="5", RUN_MODE="realtime")
    project.append(p)
    p.run("up", "-d", timeout=900)
    rc = bridge_exit(p)
    assert rc == "0", (p.results / "logs" / "bridge.log").read_text()[-2000:]
    m = json.loads((p.results / "metrics.json").read_text())
    lockstep = in_process_mse(5.0)
    assert m["complete"] and m["mode"] == "realtime"
    assert abs(m["mse_cm2"] - lockstep) / lockstep < 0.25, (m["mse_cm2"], lockstep)
    assert m["latency_ms"]["control"]["n"] > 0 and m["latency_ms"]["control"]["median"] > 0
    assert m["latency_ms"]["reference"]["n"] > 0
    # a cold start compiled nothing: every library the run loaded was built into the image
    cache = subprocess.run(["docker", "run", "--rm", "--user", "0:0", "-v", f"{p.name}_qc-cache:/cache",
                            "quadcascade:latest", "find", "/cache", "-name", "*.so"], capture_output=True, text=True)
    assert cache.returncode == 0 and cache.stdout.strip() == "", (cache.stdout, cache.stderr)
    for f in ("plant.npz", "step-cascade-realtime.png", "events.log", "logs/plant.log", "logs/attitude.log",
              "logs/position.log", "logs/bridge.log"):
        assert (p.results / f).exists(), f
    p.down()
    assert p.leftovers() == []


def test_compose_runs_non_root_hardened_and_healthy_and_results_belong_to_qc_uid(
        tmp_path: Path, project: list[Project]) -> None:
    """QC_UID/QC_GID: every service runs as that user (CI runs as root) and ./results ends up theirs;
    the healthchecks pass during the run; read-only root, no capabilities, no new privileges."""
    uid = gid = 4321
    p = Project(tmp_path, SCENARIO="hover", DURATION="8", RUN_MODE="realtime", QC_UID=str(uid), QC_GID=str(gid))
    project.append(p)
    fly_detached(p, 1.0)
    status = health(p)
    assert status == dict.fromkeys(status, "healthy"), status
    ps = p.run("ps").stdout
    assert ps.count("(healthy)") >= 4, ps
    for svc in ("bridge", "position", "attitude", "plant"):
        info = inspect(container(p, svc))
        host = info["HostConfig"]
        assert info["Config"]["User"] == f"{uid}:{gid}", (svc, info["Config"]["User"])
        assert host["ReadonlyRootfs"] is True and host["CapDrop"] == ["ALL"] and not host["CapAdd"], svc
        assert "no-new-privileges:true" in host["SecurityOpt"], svc
        assert "exec" in host["Tmpfs"]["/tmp"], "the compiled solvers load from /tmp: it must allow exec"
        assert host["CpuShares"] == {"plant": 4096, "attitude": 4096, "position": 2048, "bridge": 2048}[svc], \
            (svc, host["CpuShares"])
    init = inspect(p.run("ps", "-a", "-q", "init").stdout.strip())
    caps = sorted(c.removeprefix("CAP_") for c in init["HostConfig"]["CapAdd"])
    assert init["Config"]["User"] == "0:0" and init["HostConfig"]["CapDrop"] == ["ALL"], init["Config"]["User"]
    assert caps == ["CHOWN", "DAC_OVERRIDE", "FOWNER"], caps
    assert bridge_exit(p) == "0", (p.results / "logs" / "bridge.log").read_text()[-2000:]
    assert json.loads((p.results / "metrics.json").read_text())["complete"]
    owners = {(f.stat().st_uid, f.stat().st_gid) for f in [p.results, *p.results.rglob("*")]}
    assert owners == {(uid, gid)}, owners
    plant_log = (p.results / "logs" / "plant.log").read_text()
    assert "error" not in plant_log.lower()


def test_up_builds_once_pulls_nothing_and_a_bad_fmu_stops_it_before_any_service_starts(
        tmp_path: Path, project: list[Project]) -> None:
    """No registry: `up` on an image name that does not exist yet builds it once (the init service) and
    pulls nothing; the check service then refuses the FMU, so no co-simulation container is made."""
    tag = f"qctest-{uuid.uuid4().hex[:8]}:latest"
    (tmp_path / "fmus").mkdir(exist_ok=True)
    (tmp_path / "fmus" / "broken.fmu").write_text("not a zip archive")
    p = Project(tmp_path, QC_IMAGE=tag, PLANT_FMU="/fmus/broken.fmu")
    project.append(p)
    try:
        r = p.run("up", "-d", timeout=900, check=False)
        out = r.stdout + r.stderr
        assert r.returncode != 0, out[-3000:]
        assert out.count("Building init") == 1 and "Building " not in out.replace("Building init", ""), out[-3000:]
        assert "Pulling" not in out and "pull access denied" not in out, out[-3000:]
        logs = p.run("logs", "check").stdout
        assert "broken.fmu" in logs and "Traceback" not in logs, logs
        check = inspect(p.run("ps", "-a", "-q", "check").stdout.strip())
        assert check["State"]["ExitCode"] != 0 and check["Config"]["Image"] == tag
        for svc in ("bridge", "position", "attitude", "plant"):
            assert p.run("ps", "-a", "-q", svc).stdout.strip() == "", f"{svc} was created although the FMU is bad"
    finally:
        p.down()
        subprocess.run(["docker", "rmi", tag], capture_output=True)


def test_compose_build_builds_the_one_image_without_variables(image: str) -> None:
    env = {k: v for k, v in os.environ.items() if k not in ("BASE_IMAGE", "DEPS_IMAGE", "QC_IMAGE")}
    r = subprocess.run([*compose_cmd(), "-f", str(ROOT / "docker-compose.yml"), "build"], cwd=ROOT, env=env,
                       capture_output=True, text=True, timeout=900)
    out = r.stdout + r.stderr
    assert r.returncode == 0, out[-3000:]
    built = re.findall(r"^Building (\w+)", out, re.M)
    assert built == ["init"], (built, out[-2000:])


def test_init_refuses_the_default_uid_for_another_users_folder(tmp_path: Path, image: str) -> None:
    """QC_UID unset and the project folder someone else's: one line saying to export QC_UID, no run."""
    folder = tmp_path / "proj"
    folder.mkdir()
    shutil.copy(ROOT / "docker-compose.yml", folder / "docker-compose.yml")
    os.chown(folder, 4321, 4321)
    p = Project(tmp_path)
    p.env.pop("QC_UID", None)
    p.env.pop("QC_GID", None)
    try:
        r = subprocess.run([*compose_cmd(), "-p", p.name, "-f", str(folder / "docker-compose.yml"), "up", "-d"],
                           cwd=folder, env=p.env, capture_output=True, text=True, timeout=600)
        assert r.returncode != 0
        logs = subprocess.run([*compose_cmd(), "-p", p.name, "-f", str(folder / "docker-compose.yml"), "logs", "init"],
                              cwd=folder, env=p.env, capture_output=True, text=True).stdout
        assert "export QC_UID=$(id -u) QC_GID=$(id -g)" in logs and "uid 4321" in logs, logs
    finally:
        subprocess.run([*compose_cmd(), "-p", p.name, "-f", str(folder / "docker-compose.yml"), "down", "-v", "-t",
                        "5"], cwd=folder, env=p.env, capture_output=True)
    assert p.leftovers() == []


def test_stopping_the_position_container_holds_and_restarting_resumes(
        tmp_path: Path, project: list[Project]) -> None:
    # the flight outlasts the restart: a restarted position stage needs 5-10 s on a loaded 2-core
    # host to come back (container start, imports, Zenoh session; its solver is in the image)
    p = Project(tmp_path, SCENARIO="step", DURATION="24", RUN_MODE="realtime", **beside_the_host())
    project.append(p)
    fly_detached(p, 3.0)
    p.run("stop", "-t", "5", "position")
    wait_for_line(p.results / "events.log", "no reference for", timeout=30)
    time.sleep(2.0)
    p.run("start", "position")
    rc = bridge_exit(p)
    m = json.loads((p.results / "metrics.json").read_text())
    assert rc == "0", (m["verdict"], m.get("rejected"), (p.results / "events.log").read_text()[-3000:])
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
    p.run("up", "-d", timeout=600)
    assert bridge_exit(p) == "0", (p.results / "logs" / "bridge.log").read_text()[-2000:]
    m = json.loads((p.results / "metrics.json").read_text())
    assert m["plant"] == "variant.fmu" and m["complete"]
    assert "variant.fmu" in p.run("logs", "check").stdout


def test_a_bad_plant_map_stops_compose_before_any_service_starts(tmp_path: Path, project: list[Project]) -> None:
    """PLANT_MAP goes through the check service (`quadcascade fmu check --plant-map`) before the run."""
    from plant.fmu.build import build_fmu

    (tmp_path / "fmus").mkdir(exist_ok=True)
    build_fmu(tmp_path / "fmus" / "variant.fmu")
    (tmp_path / "fmus" / "map.toml").write_text("this is = = not toml\n")
    p = Project(tmp_path, PLANT_FMU="/fmus/variant.fmu", PLANT_MAP="/fmus/map.toml")
    project.append(p)
    r = p.run("up", "-d", timeout=600, check=False)
    assert r.returncode != 0
    logs = p.run("logs", "check").stdout
    assert "map.toml" in logs and "TOML" in logs and "Traceback" not in logs, logs
    assert p.run("ps", "-a", "-q", "bridge").stdout.strip() == ""


def test_killing_the_attitude_container_fails_safe_and_the_bridge_says_so(
        tmp_path: Path, project: list[Project]) -> None:
    """The fault table's kill:attitude row, by hand as docker-compose.yml documents it."""
    p = Project(tmp_path, SCENARIO="step", DURATION="6", RUN_MODE="realtime", **beside_the_host())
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
