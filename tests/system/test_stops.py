"""Every way a run stops leaves its record (issue 22): SIGTERM and SIGINT to ``quadcascade run``
stop the services and write ``metrics.json`` (``complete: false``, a verdict), the trajectory
and the ``--json`` output; SIGKILL of the launcher leaves no orphan. Marked slow.

The services' pids come from the launcher's ``pids.json`` in the results folder; a pid counts
as a process of the run while ``/proc/<pid>`` is a live (not zombie) process whose command
line still names one of the service modules (a reused pid is someone else's).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import pytest

from quadcascade.launch import MODULES

pytestmark = pytest.mark.slow

RUN = ["run", "--mode", "realtime", "--scenario", "hover", "--duration", "30", "--json", "--quiet"]
PACKAGES = tuple(m.split(".")[0] for m in MODULES.values())


def service_pids(out: Path) -> list[int]:
    data = json.loads((out / "pids.json").read_text())
    return [pid for pids in data["services"].values() for pid in pids]


def alive(pid: int) -> bool:
    """A live process of the run (not a zombie, still one of ours)."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
        cmdline = Path(f"/proc/{pid}/cmdline").read_bytes().decode(errors="replace").split("\0")
    except (OSError, IndexError):
        return False
    return state != "Z" and any(part in PACKAGES for part in cmdline)


def wait_until(what: str, ok: Callable[[], bool], timeout: float, poll: float = 0.1) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if ok():
            return
        time.sleep(poll)
    pytest.fail(f"{what} after {timeout:g} s")


def spawned(out: Path) -> bool:
    """All four services spawned (their pids recorded)."""
    try:
        return len(service_pids(out)) == 4
    except (OSError, ValueError):
        return False


def started(out: Path) -> bool:
    """All four services spawned and the plant's clock running."""
    log = out / "plant.log"
    return spawned(out) and log.exists() and "clock started" in log.read_text(errors="replace")


def assert_recorded(out: Path, stdout: str, signame: str) -> None:
    m = json.loads(stdout)  # the --json output: exactly one object
    on_disk = json.loads((out / "metrics.json").read_text())
    for rec in (m, on_disk):
        assert rec["complete"] is False
        assert rec["interrupted"] == signame
        assert rec["verdict"]["ok"] is False and rec["verdict"]["reasons"][0]["kind"] == "incomplete"
    assert (out / "plant.npz").exists() and (out / "hover-cascade-realtime.npz").exists()  # the trajectory
    assert not [pid for pid in service_pids(out) if alive(pid)], "a service outlived the launcher"


def test_sigterm_by_timeout_stops_every_service_and_records_the_run(tmp_path: Path) -> None:
    out = tmp_path / "run"
    # timeout sends SIGTERM to the launcher, then again to its own process group
    proc = subprocess.run(["timeout", "--preserve-status", "8", sys.executable, "-m", "quadcascade", *RUN,
                           "--out", str(out)], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 128 + signal.SIGTERM, proc.stderr
    assert "stopped by SIGTERM" in proc.stderr and "Traceback" not in proc.stderr
    assert_recorded(out, proc.stdout, "SIGTERM")


def signal_run(out: Path, args: list[str], ready: Callable[[], bool], sig: int,
               after: float = 0.0) -> tuple[int, str, str]:
    """Start ``quadcascade run``, send ``sig`` ``after`` s once ``ready()``; (exit code, stdout, stderr)."""
    proc = subprocess.Popen([sys.executable, "-m", "quadcascade", *args, "--out", str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        wait_until("the run never got ready", ready, timeout=90, poll=0.02)
        time.sleep(after)
        proc.send_signal(sig)
        stdout, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    return proc.returncode, stdout, stderr


def test_sigint_after_3_s_stops_every_service_and_records_the_run(tmp_path: Path) -> None:
    out = tmp_path / "run"
    rc, stdout, stderr = signal_run(out, RUN, lambda: started(out), signal.SIGINT, after=3.0)
    assert rc == 128 + signal.SIGINT, stderr
    assert "stopped by SIGINT" in stderr and "Traceback" not in stderr
    assert_recorded(out, stdout, "SIGINT")


def test_a_launcher_killed_with_sigkill_leaves_no_orphan(tmp_path: Path) -> None:
    out = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-m", "quadcascade", *RUN, "--out", str(out)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        wait_until("the run never started", lambda: started(out), timeout=90)
        pids = service_pids(out)
        assert all(alive(pid) for pid in pids)
        proc.kill()
        proc.wait(10)
        wait_until(f"orphans left: {[p for p in pids if alive(p)]}", lambda: not any(alive(p) for p in pids),
                   timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
        for pid in service_pids(out) if (out / "pids.json").exists() else ():
            if alive(pid):
                os.killpg(pid, signal.SIGKILL)


def test_a_run_stopped_before_its_first_tick_still_says_how_it_ended(tmp_path: Path) -> None:
    """SIGTERM as soon as the services are spawned: the human summary of a partial record, no traceback."""
    out = tmp_path / "run"
    rc, stdout, stderr = signal_run(out, [a for a in RUN if a != "--json"], lambda: spawned(out), signal.SIGTERM)
    assert rc == 128 + signal.SIGTERM, stderr
    assert "Traceback" not in stderr and "stopped by SIGTERM" in stderr
    assert "results and service logs in" in stdout
    m = json.loads((out / "metrics.json").read_text())
    assert m["complete"] is False and m["interrupted"] == "SIGTERM" and not m["verdict"]["ok"]
    assert not [pid for pid in service_pids(out) if alive(pid)]
