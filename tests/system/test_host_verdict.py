"""The host verdict on real runs (issue 21): a realtime run whose plant the host stalls (SIGSTOP
for 1.5 s mid-run, then SIGCONT; the pid from the launcher's ``pids.json``) is
``host_overloaded`` first, exit code 18, with the stall's figure; a clean realtime run is not.
Marked slow. The figures are printed (a loaded machine's are not asserted beyond the bounds'
meaning: a 1.5 s stall is a step 1.5 s late)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
from helpers import wait_for_line

from foundation import errors
from foundation import verdict as vd

pytestmark = pytest.mark.slow

RUN = ["run", "--mode", "realtime", "--scenario", "hover", "--duration", "5", "--json", "--quiet"]
STALL_S = 1.5


def start(out: Path) -> subprocess.Popen[str]:
    return subprocess.Popen([sys.executable, "-m", "quadcascade", *RUN, "--out", str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def finish(proc: subprocess.Popen[str]) -> tuple[int, dict[str, Any], str]:
    stdout, stderr = proc.communicate(timeout=240)
    return proc.returncode, json.loads(stdout), stderr


def show(what: str, m: dict[str, Any]) -> None:
    h = m["host"]
    print(f"{what}: verdict {[r['kind'] for r in m['verdict']['reasons']] or 'ok'}; real-time factor "
          f"{h['realtime_factor']:.3f}; plant steps {h['plant_steps']}; run-queue wait "
          f"{ {k: round(v['runqueue_wait'] or 0.0, 3) for k, v in h['services'].items()} }")


def test_a_stalled_plant_makes_the_run_host_overloaded_first(tmp_path: Path) -> None:
    proc = start(tmp_path)
    try:
        wait_for_line(tmp_path / "plant.log", "clock started", timeout=120)
        plant = json.loads((tmp_path / "pids.json").read_text())["services"]["plant"][-1]
        time.sleep(2.0)  # mid-run (the run is 5 s of the plant's clock)
        os.kill(plant, signal.SIGSTOP)
        time.sleep(STALL_S)
        os.kill(plant, signal.SIGCONT)
        rc, m, stderr = finish(proc)
    finally:
        if proc.poll() is None:
            proc.kill()
    show("plant stopped 1.5 s", m)
    v = m["verdict"]
    assert v["reasons"] and v["reasons"][0]["kind"] == "host_overloaded", v
    assert rc == errors.EXIT_HOST_OVERLOADED == 18, stderr
    assert "host_overloaded" in stderr and "the host did not keep real time" in v["reasons"][0]["detail"]
    h = m["host"]
    assert h["judged"] is True and m["complete"] is True  # the plant caught up and ran to its end
    assert h["plant_steps"]["worst_late_ms"] > 0.8 * STALL_S * 1e3  # the stall is one step's lateness
    assert h["plant_steps"]["late_steps"] > 0.25 * h["plant_steps"]["steps"]  # the stall and the catch-up
    assert any("a plant step ran" in r["detail"] for r in v["reasons"])
    assert set(h["services"]) == {"plant", "attitude", "position", "bridge"}


def test_a_clean_realtime_run_is_not_host_overloaded(tmp_path: Path) -> None:
    rc, m, stderr = finish(start(tmp_path))
    show("clean", m)
    kinds = [r["kind"] for r in m["verdict"]["reasons"]]
    assert "host_overloaded" not in kinds, m["verdict"]
    h = m["host"]
    assert h["judged"] is True and h["plant_steps"]["steps"] == 5000
    assert all(s["runqueue_wait"] is not None and s["wall_s"] > 0 for s in h["services"].values())
    assert rc == (vd.EXIT_CODES[kinds[0]] if kinds else 0), stderr  # judged as its flight is
