"""The live view (quadcascade.view): what ``sim --view`` streams, read back with Rerun's own reader; the
view only reads (the run flies the same); its bad input is one line."""

from __future__ import annotations

import json
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from foundation import scenarios
from foundation.config import Config
from quadcascade import cosim, flightlog, view


def qc(*args: str, timeout: float = 300) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "quadcascade", *args], capture_output=True, text=True,
                          timeout=timeout)


@pytest.mark.slow
def test_sim_view_streams_every_entity_at_its_rate(tmp_path: Path, cfg: Config) -> None:
    port = view.free_port()
    r = qc("sim", "--scenario", "step", "--duration", "2", "--view", str(port), "--out", str(tmp_path), "--json")
    assert r.returncode == 0, r.stderr
    assert f"live view at http://127.0.0.1:{port}/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A" in r.stderr
    m = json.loads(r.stdout)
    rrd = tmp_path / view.RRD
    assert str(rrd) in m["files"]
    ticks = view.rrd_ticks(rrd)
    every = max(1, round(1.0 / (view.POSE_HZ * cfg.sim.dt)))
    assert every * cfg.sim.dt == pytest.approx(1.0 / view.POSE_HZ)
    n = round(2.0 / cfg.sim.dt)  # ticks flown; the runner observes the states 0 .. n-1
    kept = list(range(0, n, every))
    for entity in ("/world/ned/vehicle", "/world/ned/setpoint", "/world/ned/attitude_reference",
                   *(f"/motors/omega_{i}" for i in range(4)), "/motors/limit_max", "/motors/limit_min"):
        assert [k for k in ticks[entity] if k >= 0] == kept, entity  # 25 Hz of simulation time, none missing
    assert ticks["/world/ned/trail"] == kept[1:]  # from the second pose on
    # every prediction the position stage made, at its sample's tick
    assert ticks["/world/ned/prediction"] == list(range(0, n, cfg.ticks_p))
    assert len(ticks["/world/ned/prediction"]) == m["solve_ms"]["position"]["n"]
    assert ticks["/world/ned/vehicle/body"] == [-1] and ticks["/world/ned/vehicle/axes"] == [-1]  # the model, static
    assert ticks["/verdict"] == [n] and view.rrd_texts(rrd, "/verdict") == ["verdict ok"]
    times = [t for _, t in view.rrd_rows(rrd)["/world/ned/vehicle"]]
    assert np.allclose(np.diff(times), 1.0 / view.POSE_HZ)  # the sim_time timeline: 25 Hz
    lines = flightlog.summary(rrd)  # quadcascade log flight.rrd
    assert lines[0].startswith(f"{rrd}: Rerun recording, ") and lines[0].endswith("sim time 0.000 .. 2.000 s")
    row = next(ln.split() for ln in lines if ln.split()[0] == "/world/ned/vehicle")
    assert row[1:] == [str(len(kept)), "0", f"{view.POSE_HZ:.2f}"]


def test_the_view_only_reads_the_run_flies_the_same(tmp_path: Path, cfg: Config) -> None:
    sc = scenarios.get("step")
    plain = cosim.run(cfg, sc, duration=0.6)
    v = view.View(cfg, web_port=None, rrd=tmp_path / view.RRD)
    seen = cosim.run(cfg, sc, duration=0.6, observe=view.SimFeed(v, sc.setpoint))
    v.close()
    assert np.array_equal(plain.X, seen.X) and np.array_equal(plain.U, seen.U)
    assert np.array_equal(plain.omega, seen.omega)
    assert v.counts["pose"] == len(range(0, len(plain.X) - 1, v.every)) and v.counts["prediction"] >= 2


def test_a_view_port_in_use_or_out_of_range_is_one_line(tmp_path: Path) -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        r = qc("sim", "--duration", "0.2", "--view", str(port), "--out", str(tmp_path))
        assert r.returncode == 2 and r.stderr.strip().count("\n") == 0, r.stderr
        assert f"port {port} on 127.0.0.1 is in use" in r.stderr
        r = qc("run", "--duration", "0.2", "--view", str(port), "--out", str(tmp_path))
        assert r.returncode == 2 and "is in use" in r.stderr and r.stderr.strip().count("\n") == 0, r.stderr
    r = qc("sim", "--view", "0")
    assert r.returncode == 2 and "argument --view: port 0 is out of range 1..65535" in r.stderr
    r = qc("run", "--view", "9091", "--gcs", "--out", str(tmp_path))
    assert r.returncode == 2 and "give --view or --gcs, not both" in r.stderr and r.stderr.strip().count("\n") == 0
