"""What is being flown: the run's flags, declared once for the CLI, the services and the launcher.

:func:`add_run_args` adds the flags, :func:`run_spec` validates the parsed flags into a
:class:`RunSpec` (one-line :class:`~foundation.errors.UsageError` for bad values), and
:meth:`RunSpec.flags` turns a spec back into the same flags (the launcher starts the
services with them). The services take their defaults from the environment (the compose
file sets ``SCENARIO``, ``CONTROLLER``, ``RUN_MODE`` ...); the CLI does not.
"""

from __future__ import annotations

import argparse
import math
import os
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, cast, get_args

from foundation import config as config_mod
from foundation.errors import UsageError
from foundation.impairment import Impairment
from foundation.scenarios import SCENARIOS

RunMode = Literal["lockstep", "realtime"]
Controller = Literal["cascade", "monolithic"]
Wire = Literal["exact", "standard"]
RUN_MODES: tuple[RunMode, ...] = get_args(RunMode)
CONTROLLERS: tuple[Controller, ...] = get_args(Controller)
WIRES: tuple[Wire, ...] = get_args(Wire)


# -- argparse types: one-line errors for bad numbers ------------------------------------------
def nonneg_float(text: str) -> float:
    """A finite number >= 0."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not (v >= 0 and math.isfinite(v)):
        raise argparse.ArgumentTypeError(f"{text!r} must be a finite number >= 0")
    return v


def pos_float(text: str) -> float:
    """A finite number > 0."""
    v = nonneg_float(text)
    if v == 0:
        raise argparse.ArgumentTypeError(f"{text!r} must be > 0")
    return v


def whole_number(low: int) -> Callable[[str], int]:
    """An argparse type: a whole number >= ``low``."""
    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
        if v < low:
            raise argparse.ArgumentTypeError(f"{text!r} must be >= {low}")
        return v
    return parse


def probability(text: str) -> float:
    """A probability in [0, 1)."""
    v = nonneg_float(text)
    if v >= 1:
        raise argparse.ArgumentTypeError(f"{text!r} must be a probability in [0, 1)")
    return v


def _env(name: str, use_env: bool) -> str | None:
    v = os.environ.get(name) if use_env else None
    return v if v not in (None, "") else None


def _env_number(name: str, kind: type, use_env: bool) -> float | int | None:
    v = _env(name, use_env)
    if v is None:
        return None
    try:
        return cast(float | int, kind(v))
    except ValueError:
        raise UsageError(f"environment variable {name}={v!r} is not a {'whole ' if kind is int else ''}number") \
            from None


@dataclass(frozen=True)
class RunSpec:
    """What is being flown; every service of one run gets the same."""

    scenario: str = "step"
    controller: Controller = "cascade"
    mode: RunMode = "lockstep"
    duration: float | None = None  #: s; None: the scenario's
    sigma: float = 0.0  #: rad/s^2, eq. 13-14
    seed: int = 0
    preview: bool = True
    config_file: Path | None = None
    config: config_mod.Config = field(default_factory=config_mod.Config)
    plant: str = "builtin"  #: ``builtin`` or the path of a plant FMU
    plant_map: Path | None = None  #: TOML file mapping a foreign FMU's variables (``--plant-map``)
    wire: Wire = "exact"  #: MAVLink wire: ``exact`` (float64 TUNNEL copies) or ``standard`` (ODOMETRY/HIL only)
    out: Path | None = None
    peer_timeout: float = 10.0  #: s
    linger: float = 0.0  #: s
    loss: float = 0.0  #: fault harness: probability that a receiver drops an input (seeded by ``seed``)
    delay_ms: float = 0.0  #: fault harness: every receiver delays every input this long, ms

    @property
    def run_duration(self) -> float:
        """The duration actually flown, s."""
        return SCENARIOS[self.scenario].duration if self.duration is None else self.duration

    def flags(self, out: Path | None = None, *, plant: bool = False) -> list[str]:
        """The service flags that describe this spec (``--out`` = ``out`` if given)."""
        f = ["--scenario", self.scenario, "--controller", self.controller, "--run-mode", self.mode,
             "--disturbance", repr(self.sigma), "--seed", str(self.seed), "--peer-timeout", repr(self.peer_timeout)]
        folder = out if out is not None else self.out
        if folder is not None:
            f += ["--out", str(folder)]
        if self.duration is not None:
            f += ["--duration", repr(self.duration)]
        if not self.preview:
            f.append("--no-preview")
        if self.config_file is not None:
            f += ["--config", str(self.config_file)]
        if self.linger:
            f += ["--linger", repr(self.linger)]
        if plant:
            f += ["--plant", self.plant]
            if self.plant_map is not None:
                f += ["--plant-map", str(self.plant_map)]
        if self.wire != "exact":
            f += ["--wire", self.wire]
        if self.loss:
            f += ["--inject-loss", repr(self.loss)]
        if self.delay_ms:
            f += ["--inject-delay", repr(self.delay_ms)]
        return f

    def impairment(self, receiver: str) -> Impairment[Any]:
        """The ``loss`` / ``delay_ms`` of this run at one receiver (seeded by the run's seed and its name)."""
        return Impairment(self.loss, self.delay_ms / 1e3, self.seed, receiver)


def add_run_args(p: argparse.ArgumentParser, *, service: bool = False, controller: bool = True,
                 plant: bool = True, distributed: bool = False, wire: bool | None = None,
                 out_help: str = "results folder (trajectory, metrics, logs)") -> None:
    """The flags that describe a run. ``service``: the services' set (defaults from the
    environment, ``--run-mode``, ``--peer-timeout``, ``--linger``); otherwise the CLI's
    (``distributed`` adds ``--peer-timeout``, for ``quadcascade run``)."""
    env = service
    wire = (service or distributed) if wire is None else wire
    g = p.add_argument_group("run")
    g.add_argument("--scenario", choices=sorted(SCENARIOS), default=_env("SCENARIO", env) or "step")
    if controller:
        g.add_argument("--controller", choices=CONTROLLERS, default=_env("CONTROLLER", env) or "cascade")
    g.add_argument("--duration", type=pos_float, default=_env_number("DURATION", float, env),
                   help="seconds (default: the scenario's)")
    g.add_argument("--disturbance", type=nonneg_float, default=_env_number("DISTURBANCE", float, env) or 0.0,
                   metavar="SIGMA", help="std. dev. of the angular-acceleration disturbance, rad/s^2 (eq. 13-14)")
    g.add_argument("--seed", type=whole_number(0), default=_env_number("SEED", int, env) or 0,
                   help="seed of the disturbance (a whole number >= 0)")
    g.add_argument("--config", type=Path, help="TOML file overriding Table 1's defaults")
    g.add_argument("--no-preview", action="store_true",
                   help="the position stage sees only the current set point, not the future ones")
    if plant:
        g.add_argument("--plant", default=_env("PLANT_FMU", env), metavar="builtin|PATH.fmu",
                       help="the built-in model or a plant FMU (default: the config's [plant] fmu, else builtin)"
                       + (" (env PLANT_FMU)" if env else ""))
        plant_map = _env("PLANT_MAP", env)
        g.add_argument("--plant-map", dest="plant_map", type=Path, default=Path(plant_map) if plant_map else None,
                       metavar="MAP.toml", help="how a foreign FMU's variables map onto the model (docs/fmu.md)"
                       + (" (env PLANT_MAP)" if env else ""))
    if wire:
        g.add_argument("--wire", choices=WIRES, default=_env("WIRE", env) or "exact",
                       help="MAVLink between plant and flight controller: exact (float64 TUNNEL copies beside the "
                       "standard messages, bit-exact) or standard (ODOMETRY + HIL_ACTUATOR_CONTROLS only, float32)"
                       + (" (env WIRE)" if env else ""))
    results = _env("RESULTS", env)
    g.add_argument("--out", type=Path, default=Path(results) if results else None, help=out_help)
    if service:
        g.add_argument("--run-mode", dest="run_mode", choices=RUN_MODES, default=_env("RUN_MODE", env) or "lockstep")
    if service or distributed:
        g.add_argument("--peer-timeout", type=pos_float, default=_env_number("PEER_TIMEOUT", float, env) or 10.0,
                       help="s to wait for a peer before giving up (default 10)")
    if service:
        g.add_argument("--linger", type=nonneg_float, default=_env_number("LINGER", float, env) or 0.0,
                       metavar="S", help="after the run, stay up S seconds (or until SIGINT/SIGTERM) before "
                       "exiting: for docker compose, where the first service to exit stops the others (env LINGER)")
        f = p.add_argument_group("fault injection (quadcascade run --inject loss:P / delay:MS sets these)")
        f.add_argument("--inject-loss", dest="inject_loss", type=probability, metavar="P",
                       default=_env_number("INJECT_LOSS", float, env) or 0.0,
                       help="drop each received datagram / sample with probability P, seeded (env INJECT_LOSS)")
        f.add_argument("--inject-delay", dest="inject_delay", type=nonneg_float, metavar="MS",
                       default=_env_number("INJECT_DELAY_MS", float, env) or 0.0,
                       help="delay each received datagram / sample by MS ms (env INJECT_DELAY_MS)")


def run_spec(ns: argparse.Namespace, *, mode: str | None = None) -> RunSpec:
    """Validate the parsed run flags into a :class:`RunSpec` (one-line errors).

    ``mode`` overrides ``--run-mode`` (the CLI's ``run`` has ``--mode``; ``sim`` is lockstep).
    """
    cfg = config_mod.load(ns.config)
    mode = mode or getattr(ns, "run_mode", None) or "lockstep"
    if mode not in RUN_MODES:
        raise UsageError(f"run mode {mode!r} is invalid: allowed {', '.join(RUN_MODES)}")
    controller = getattr(ns, "controller", "cascade")
    if controller not in CONTROLLERS:
        raise UsageError(f"controller {controller!r} is invalid: allowed {', '.join(CONTROLLERS)}")
    if ns.scenario not in SCENARIOS:
        raise UsageError(f"unknown scenario {ns.scenario!r}; known: {', '.join(SCENARIOS)}")
    for name in ("duration", "disturbance", "peer_timeout", "linger"):
        v = getattr(ns, name, None)
        if v is not None and not (math.isfinite(v) and v >= 0 and (v > 0 or name in ("disturbance", "linger"))):
            raise UsageError(f"--{name.replace('_', '-')} {v} must be a finite number "
                             f"{'>= 0' if name in ('disturbance', 'linger') else '> 0'}")
    if ns.seed < 0:  # a flag is checked by its type; a default from the environment (SEED) here
        raise UsageError(f"--seed {ns.seed} must be a whole number >= 0")
    wire = getattr(ns, "wire", "exact")
    if wire not in WIRES:
        raise UsageError(f"wire {wire!r} is invalid: allowed {', '.join(WIRES)}")
    return RunSpec(scenario=ns.scenario, controller=cast(Controller, controller), mode=cast(RunMode, mode),
                   duration=ns.duration, sigma=ns.disturbance, seed=ns.seed, preview=not ns.no_preview,
                   config_file=ns.config, config=cfg, plant=getattr(ns, "plant", None) or cfg.plant.fmu,
                   plant_map=getattr(ns, "plant_map", None), wire=cast(Wire, wire), out=ns.out,
                   peer_timeout=getattr(ns, "peer_timeout", 10.0), linger=getattr(ns, "linger", 0.0),
                   loss=getattr(ns, "inject_loss", 0.0), delay_ms=getattr(ns, "inject_delay", 0.0))
