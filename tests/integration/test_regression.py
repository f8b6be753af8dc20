"""Behaviour pinned across refactors: in-process trajectories bit-identical to stored digests.

The digests were recorded on main before the ground floor moved the files (issue 8): step
(both controllers), the disturbed step (sigma 20, seed 1, both) and the rectangle. They pin the
paper's solvers: IPOPT for the position stage and qpOASES (through CasADi) for the attitude RTI,
named explicitly since the defaults are now the real-time iteration and the compiled DAQP RTI
(issue 11; their own agreement with these runs is tested in test_sqp_rti.py and
test_attitude_compiled.py). The built-in plant's compiled step is the default here: it gives the
CasADi step's trajectories bit for bit.

Bit for bit holds for one set of OpenBLAS kernels: IPOPT's and numpy's linear algebra sum in an
order that depends on the kernels OpenBLAS picks for the CPU (the first digests, recorded on an
AVX-512 machine, differ by 1e-15 m on an AVX2 one). So the runs are made in a child process with
``OPENBLAS_CORETYPE`` set to the generic kernels every x86-64 CPU has (the file's ``coretype``),
and compared with the digests recorded with those kernels.
"""

from __future__ import annotations

import hashlib
import json
import os
import platform
import subprocess
import sys
from typing import Any

import numpy as np
import pytest
from helpers import ROOT

from foundation import scenarios
from foundation.config import Config
from quadcascade import cosim

RECORD = json.loads((ROOT / "tests" / "data" / "trajectory_digests.json").read_text())
CORETYPE = RECORD["coretype"]
DIGESTS = RECORD["cases"][CORETYPE]
CASES = {
    "step-cascade": ("step", "cascade", 0.0, 0),
    "step-monolithic": ("step", "monolithic", 0.0, 0),
    "step-sigma20-seed1-cascade": ("step", "cascade", 20.0, 1),
    "step-sigma20-seed1-monolithic": ("step", "monolithic", 20.0, 1),
    "rectangle-cascade": ("rectangle", "cascade", 0.0, 0),
}


#: the configuration the digests were recorded with: Table 1 and the paper's solvers
PINNED = Config().replace(position={"solver": "ipopt"}, attitude={"solver": "qpoases"})


def _sha(a: np.ndarray) -> str:
    return hashlib.sha256(np.ascontiguousarray(a, dtype="<f8").tobytes()).hexdigest()


def _run(name: str) -> dict[str, Any]:
    scenario, controller, sigma, seed = CASES[name]
    r = cosim.run(PINNED, scenarios.get(scenario), controller, sigma=sigma, seed=seed)  # type: ignore[arg-type]
    return {"ticks": len(r.X), "X_sha256": _sha(r.X), "omega_sha256": _sha(r.omega),
            "p_every_500": r.X[::500, :3].tolist()}


@pytest.fixture(scope="module")
def runs() -> dict[str, dict[str, Any]]:
    """Every case, flown in one child process on the recorded OpenBLAS kernels."""
    if platform.machine() not in ("x86_64", "AMD64"):
        pytest.skip(f"the digests are for x86-64 OpenBLAS kernels; this machine is {platform.machine()}")
    code = ("import json, sys; sys.path[:0] = ['tests', 'tests/integration']; import test_regression as t; "
            "print(json.dumps({n: t._run(n) for n in t.CASES}))")
    env = {**os.environ, "OPENBLAS_CORETYPE": CORETYPE}
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=900,
                       cwd=ROOT)
    assert r.returncode == 0, r.stderr[-2000:]
    return dict(json.loads(r.stdout.strip().splitlines()[-1]))


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(CASES))
def test_trajectory_bit_identical_to_recorded(name: str, runs: dict[str, dict[str, Any]]) -> None:
    got, want = runs[name], DIGESTS[name]
    assert got["ticks"] == want["ticks"]
    if got["X_sha256"] != want["X_sha256"]:
        diff = float(np.max(np.abs(np.asarray(got["p_every_500"]) - np.asarray(want["p_every_500"]))))
        pytest.fail(f"{name}: trajectory differs from the recorded one (OPENBLAS_CORETYPE={CORETYPE}; max |dp| at "
                    f"every 500th tick {diff:.3g} m)")
    assert got["omega_sha256"] == want["omega_sha256"]
