"""Choose the plant: the built-in model or an FMU, by one string (``builtin`` or a path), and its mapping."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

from foundation.config import Config
from foundation.errors import UsageError
from plant.simulator import BuiltinPlant, Plant

if TYPE_CHECKING:
    from plant.fmu.mapping import FmuMapping


def plant_mapping(spec: str, cfg: Config, plant_map: Path | None = None,
                  config_file: Path | None = None) -> FmuMapping | None:
    """The mapping of the FMU plant ``spec``: ``plant_map`` (``--plant-map``) if given, else the
    config's ``[plant]`` mapping (its ``map`` file or inline keys), else None (the identity).
    A map with the built-in plant is a usage error."""
    builtin = spec in ("", "builtin")
    if builtin:
        if plant_map is not None:
            raise UsageError(f"--plant-map {plant_map} needs an FMU plant (--plant PATH.fmu); the built-in "
                             "plant has no mapping")
        return None
    from plant.fmu.mapping import load_mapping, mapping_from_config

    if plant_map is not None:
        return load_mapping(plant_map)
    return mapping_from_config(cfg.plant, config_file)


def make_plant(spec: str, cfg: Config, sigma: float, plant_map: Path | None = None,
               config_file: Path | None = None) -> tuple[Plant, str]:
    """``(plant, name)`` for ``spec`` = ``builtin`` or ``PATH.fmu`` (mapped by ``plant_map`` or the
    config's ``[plant]``, :func:`plant_mapping`); FMU and mapping problems raise FmuError."""
    mapping = plant_mapping(spec, cfg, plant_map, config_file)
    if spec in ("", "builtin"):
        return BuiltinPlant(cfg.airframe, cfg.sim, sigma), "builtin"
    from plant.fmu_plant import FmuPlant

    # the FMU is the vehicle: its own parameter values stand (the config describes the controllers' model)
    return (FmuPlant(Path(spec), cfg.airframe, cfg.sim, sigma, mapping=mapping, airframe_params=False),
            Path(spec).name)


def check_plant(spec: str, cfg: Config, sigma: float, plant_map: Path | None = None,
                config_file: Path | None = None) -> None:
    """Check, before anything starts, that the plant can be made: for an FMU, read it, resolve the
    mapping, instantiate and initialise it once (raises the one-line FmuError of what is wrong)."""
    if spec in ("", "builtin"):
        plant_mapping(spec, cfg, plant_map, config_file)  # a map with the built-in plant is refused
        return
    plant, _ = make_plant(spec, cfg, sigma, plant_map, config_file)
    close = getattr(plant, "close", None)
    if close is not None:
        close()
