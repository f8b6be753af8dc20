"""The plant as an FMI co-simulation FMU: build it from the one model, check it, run it.

* :func:`build_fmu` -- generate, compile (gcc, cached) and zip an FMI 2.0 or 3.0 co-simulation FMU of
  eq. 3 (or a variant) from :mod:`model.quadrotor`.
* :func:`check_fmu` -- a report of what :class:`plant.fmu_plant.FmuPlant` would use, or an
  :class:`FmuError`.
* :func:`fmu_main` -- the ``build`` / ``check`` subcommands for the CLI.
* :func:`load_mapping` -- a map file (``--plant-map MAP.toml``, docs/fmu.md) as an :class:`FmuMapping`.
"""

from plant.fmu.build import VARIANTS, build_fmu
from plant.fmu.cli import check_fmu, fmu_main
from plant.fmu.mapping import FmuError, FmuInterface, FmuMapping, inspect_fmu, load_mapping

__all__ = ["VARIANTS", "FmuError", "FmuInterface", "FmuMapping", "build_fmu", "check_fmu", "fmu_main",
           "inspect_fmu", "load_mapping"]
