"""The plant as an FMI co-simulation FMU: build it from the one model, check it, run it.

* :mod:`plant.fmu.build` -- :func:`build_fmu`: generate, compile (gcc, cached) and zip an FMI 2.0
  or 3.0 co-simulation FMU of eq. 3 (or a variant) from :mod:`model.quadrotor`.
* :mod:`plant.fmu.cli` -- :func:`check_fmu` (a report of what :class:`plant.fmu_plant.FmuPlant`
  would use, or an :class:`FmuError`) and :func:`fmu_main`, the ``build`` / ``check`` subcommands.
* :mod:`plant.fmu.mapping` -- :func:`load_mapping`: a map file (``--plant-map MAP.toml``,
  docs/fmu.md) as an :class:`FmuMapping`; what the plant needs of an FMU, and the checks.
* :mod:`plant.fmu.bench` -- the per-step cost of the FMU plant against the built-in one.
* :mod:`plant.fmu.__main__` -- ``python -m plant.fmu build ... | check ...``.
"""

from plant.fmu.build import VARIANTS, build_fmu
from plant.fmu.cli import check_fmu, fmu_main
from plant.fmu.mapping import FmuError, FmuInterface, FmuMapping, inspect_fmu, load_mapping

__all__ = ["VARIANTS", "FmuError", "FmuInterface", "FmuMapping", "build_fmu", "check_fmu", "fmu_main",
           "inspect_fmu", "load_mapping"]
