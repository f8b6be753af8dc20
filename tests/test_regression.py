"""Behaviour pinned across refactors: in-process trajectories bit-identical to stored digests.

The digests were recorded on main before the ground floor moved the files (issue 8): step
(both controllers), the disturbed step (sigma 20, seed 1, both) and the rectangle. They pin the
paper's solvers: IPOPT for the position stage and qpOASES (through CasADi) for the attitude RTI,
named explicitly since the defaults are now the real-time iteration and the compiled DAQP RTI
(issue 11; their own agreement with these runs is tested in test_sqp_rti.py and
test_attitude_compiled.py). The built-in plant's compiled step is the default here: it gives the
CasADi step's trajectories bit for bit.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest

from foundation import scenarios
from foundation.config import Config
from quadcascade import cosim

DIGESTS = json.loads((Path(__file__).parent / "data" / "trajectory_digests.json").read_text())["cases"]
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


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(CASES))
def test_trajectory_bit_identical_to_recorded(name: str) -> None:
    scenario, controller, sigma, seed = CASES[name]
    r = cosim.run(PINNED, scenarios.get(scenario), controller, sigma=sigma, seed=seed)  # type: ignore[arg-type]
    want = DIGESTS[name]
    assert len(r.X) == want["ticks"]
    if _sha(r.X) != want["X_sha256"]:
        stored = np.asarray(want["p_every_500"])
        diff = float(np.max(np.abs(r.X[::500, :3] - stored)))
        pytest.fail(f"{name}: trajectory differs from the recorded one (max |dp| at every 500th tick {diff:.3g} m)")
    assert _sha(r.omega) == want["omega_sha256"]
