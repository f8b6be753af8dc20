"""Flights from the ground as four processes in lockstep: the same trajectories as in process. Marked slow."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from foundation.config import Config
from foundation.runargs import RunSpec
from foundation.scenarios import get
from quadcascade import cosim
from quadcascade.launch import run

pytestmark = pytest.mark.slow


def test_hop_in_lockstep_equals_the_in_process_hop(tmp_path: Path, cfg: Config) -> None:
    """Take-off, hover and landing from the ground over the wires: bit for bit the in-process flight, the
    same touchdowns in plant.json, verdict ok."""
    m = run(RunSpec(scenario="hop", controller="cascade", mode="lockstep"), tmp_path)
    ref = cosim.run(cfg, get("hop"), "cascade")
    with np.load(tmp_path / "plant.npz") as data:
        X = data["X"]
    assert X.shape == ref.X.shape and X.tobytes() == ref.X.tobytes()
    plant = json.loads((tmp_path / "plant.json").read_text())
    assert [(d["t"], d["speed_m_s"]) for d in plant["touchdowns"]] == ref.touchdowns
    assert m["touchdowns"] == [{"t": t, "speed_m_s": s} for t, s in ref.touchdowns]
    assert m["verdict"]["ok"], m["verdict"]


def test_gcs_in_lockstep_stays_parked(tmp_path: Path) -> None:
    """The gcs scenario without a ground station: landed, its set point home on the ground: the position
    stage predicts the rest, the motors idle, nothing moves (verdict ok)."""
    m = run(RunSpec(scenario="gcs", controller="cascade", mode="lockstep", duration=3.0), tmp_path)
    with np.load(tmp_path / "plant.npz") as data:
        X, omega = data["X"], data["omega"]
    assert np.all(X == X[0]) and X[0, 2] == 0.0 and np.all(np.abs(omega) < 1e-6)
    plant = json.loads((tmp_path / "plant.json").read_text())
    assert not plant["touchdowns"]
    assert m["verdict"]["ok"], m["verdict"]
