"""The layering of Fig. 2, checked in a fresh interpreter: which of our packages each entry loads.

(``lint-imports`` checks the static import graph in CI; this checks what actually gets loaded.)
"""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

OURS = ("foundation", "plant", "position_ctrl", "attitude_ctrl", "bridge", "quadcascade")


def loaded(module: str) -> tuple[set[str], set[str]]:
    """(our top-level packages, selected third-party packages) loaded by ``import module``."""
    code = (f"import sys, json; import {module}; "
            "print(json.dumps(sorted({m.split('.')[0] for m in sys.modules})))")
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True).stdout
    top = set(json.loads(out))
    return top & set(OURS), top & {"casadi", "zenoh", "pymavlink", "fmpy", "matplotlib"}


@pytest.mark.parametrize(("module", "allowed"), [
    ("position_ctrl.node", {"foundation", "bridge", "plant", "position_ctrl"}),
    ("attitude_ctrl.node", {"foundation", "bridge", "plant", "attitude_ctrl"}),
    ("plant.node", {"foundation", "bridge", "plant"}),
    ("bridge.gateway", {"foundation", "bridge"}),
])
def test_service_entry_loads_only_its_layers(module: str, allowed: set[str]) -> None:
    ours, _ = loaded(module)
    assert module.split(".")[0] in ours
    assert ours <= allowed, f"import {module} loads {sorted(ours - allowed)}"


def test_stage_services_load_not_the_other_stage() -> None:
    assert "attitude_ctrl" not in loaded("position_ctrl.node")[0]
    assert "position_ctrl" not in loaded("attitude_ctrl.node")[0]
    assert not {"position_ctrl", "attitude_ctrl"} & loaded("plant.node")[0]


def test_decoding_a_message_needs_no_casadi() -> None:
    ours, third = loaded("bridge.messages")
    assert ours == {"foundation", "bridge"}
    assert "casadi" not in third and "zenoh" not in third and "pymavlink" not in third


def test_ground_floor_loads_nothing_of_ours_above_it() -> None:
    for m in ("foundation.config", "foundation.runargs", "foundation.service", "foundation.stats",
              "foundation.state", "foundation.ticks", "foundation.scenarios", "foundation.errors"):
        ours, third = loaded(m)
        assert ours == {"foundation"}, (m, ours)
        assert not third, (m, third)
