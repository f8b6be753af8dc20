"""The solvers of both stages are strategies found by name: the modules there are and the config's choices agree."""

from __future__ import annotations

import pytest

from attitude_ctrl import rti
from foundation import strategies
from foundation.config import AttitudeStage, PositionStage
from position_ctrl import ocp


@pytest.mark.parametrize(("package", "stage"), [(ocp.SOLVERS, PositionStage), (rti.SOLVERS, AttitudeStage)])
def test_every_solver_module_is_a_config_choice_and_back(package: str, stage: type) -> None:
    choices = stage.__dataclass_fields__["solver"].metadata["choices"]
    assert strategies.names(package) == tuple(sorted(choices))


def test_an_unknown_solver_names_those_there_are() -> None:
    there_are = ", ".join(strategies.names(ocp.SOLVERS))
    assert {"fatrop", "ipopt", "sqp_rti"} <= set(strategies.names(ocp.SOLVERS))
    with pytest.raises(ValueError, match=f"no solver 'osqp'; there are {there_are}$"):
        strategies.solver(ocp.SOLVERS, "osqp")
