"""Simulation time is an integer tick of the plant step ``[sim] dt``; never accumulated floats.

Tick 0 is the start; the simulation time of tick k is ``k * dt`` seconds, ``k * dt_us``
microseconds. ``h_a`` and ``h_p`` are whole numbers of ticks (:attr:`Config.ticks_a`,
:attr:`Config.ticks_p`, checked by the config).
"""

from __future__ import annotations

from foundation.config import Config, ConfigError


def ticks_for(cfg: Config, duration: float) -> int:
    """Number of plant ticks of a run of ``duration`` seconds."""
    n = round(duration / cfg.sim.dt)
    if n < 1:
        raise ConfigError(f"duration {duration} s is shorter than one plant step ([sim] dt = {cfg.sim.dt} s)")
    return n


#: h_a ticks after each position sample that are forwarded to the position stage too: the states it
#: falls back on when the sample's own state was lost on the way (docs/realtime.md)
SAMPLE_SPARES = 4


def position_input(tick: int, ticks_p: int, ticks_a: int) -> bool:
    """Whether a state of ``tick`` can start a position solve: on the h_a grid, at a position
    sample or within :data:`SAMPLE_SPARES` h_a after it (the bridge forwards only these)."""
    return tick % ticks_a == 0 and tick % ticks_p <= SAMPLE_SPARES * ticks_a


def time_us(tick: int, dt_us: int) -> int:
    """Simulation time of ``tick`` in whole microseconds."""
    return int(tick) * int(dt_us)
