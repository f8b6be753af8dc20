"""``check_fmu`` and the ``build`` / ``check`` subcommands (wired into ``quadcascade fmu ...``)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import NoReturn, TextIO

from foundation import config as config_mod
from foundation import runargs
from foundation.config import Airframe, ConfigError, Sim
from foundation.errors import QuadcascadeError
from model import ground, quadrotor
from plant.fmu.build import VARIANTS, build_fmu
from plant.fmu.mapping import FmuError, FmuMapping, describe_interface, inspect_fmu, load_mapping, mapping_from_config


def check_fmu(path: str | Path, mapping: FmuMapping | None = None, *, load: bool = True) -> str:
    """A human-readable report of what :class:`plant.fmu_plant.FmuPlant` would use from the FMU.

    Checks the archive and model description; with ``load`` it also instantiates and
    initialises the FMU and takes one step of its default step size. Raises :class:`FmuError`
    (one line) if the FMU is not usable as the plant.
    """
    fi = inspect_fmu(path, mapping)
    lines = describe_interface(fi)
    if load:
        from plant.fmu_plant import FmuPlant  # here: plant.fmu_plant imports this package

        step = fi.step_size or 0.001
        try:
            sim = Sim(dt=step)
        except ConfigError:
            sim = Sim()
        af = Airframe()
        with FmuPlant(fi.path, af, sim, mapping=mapping, airframe_params=False) as plant:
            x0 = plant.state
            plant.step(quadrotor.hover_speeds(af))
        lines.append(f"  load test: instantiated, initialised (pz = {x0[2]:g} m, qw = {x0[6]:g}) and "
                     f"stepped once by {sim.dt:g} s: OK")
    return "\n".join(lines)


class _ArgError(Exception):
    pass


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:
        raise _ArgError(message)


def _parser() -> _Parser:
    p = _Parser(prog="quadcascade fmu", description="Build or check a plant FMU (FMI co-simulation).")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)
    b = sub.add_parser("build", help="generate and compile a plant FMU from the model")
    b.add_argument("--inputs", choices=("motors", "wrench"), default="motors",
                   help="input variables: motor speeds omega0..3 (rad/s) or the wrench F, tau_x..z")
    b.add_argument("--fmi", type=int, choices=(2, 3), default=2, help="FMI version (default 2)")
    b.add_argument("--variant", choices=tuple(VARIANTS), default="nominal",
                   help="model: " + "; ".join(f"{k}: {v}" for k, v in VARIANTS.items()))
    b.add_argument("--param", action="extend", nargs="+", default=[], metavar="NAME=VALUE",
                   help="parameter start value, e.g. mass=1.6 (names: "
                        f"{' '.join(quadrotor.parameter_names('motorlag_gyro'))} {ground.GROUND_PARAM})")
    b.add_argument("--dt", type=float, default=0.001, help="fixed internal step, s (default 0.001)")
    b.add_argument("--substeps", type=int, default=1, help="RK4 sub-steps per internal step (default 1)")
    b.add_argument("-o", "--output", required=True, metavar="FILE.fmu", help="where to write the FMU")
    c = sub.add_parser("check", help="check an FMU and report what the plant would use (and the mapping)")
    c.add_argument("path", metavar="PATH.fmu")
    c.add_argument("--plant-map", dest="plant_map", type=Path, metavar="MAP.toml",
                   help="map file of a foreign FMU (docs/fmu.md); shown and checked against the FMU")
    c.add_argument("--config", type=Path, metavar="CONFIG.toml",
                   help="use the mapping of this config's [plant] section (unless --plant-map is given)")
    c.add_argument("--no-load", action="store_true", help="only read the archive, do not load the binary")
    f = sub.add_parser("preflight", help="check the plant the plant service would fly (its flags and environment: "
                       "PLANT_FMU, PLANT_MAP, ...), e.g. before compose starts the services; exit 0 if it can fly")
    runargs.add_run_args(f, service=True)
    return p


def _parse_params(items: list[str], variant: str) -> dict[str, float]:
    known = (*quadrotor.parameter_names(variant), ground.GROUND_PARAM)
    out: dict[str, float] = {}
    for item in items:
        name, sep, text = item.partition("=")
        name = name.strip()
        if not sep or not name:
            raise FmuError(f"--param {item!r}: expected NAME=VALUE")
        if name not in known:
            raise FmuError(f"--param {item!r}: unknown parameter {name!r} for variant {variant!r}; known: "
                           f"{', '.join(known)}")
        try:
            out[name] = float(text)
        except ValueError:
            raise FmuError(f"--param {item!r}: {text!r} is not a number") from None
    return out


def fmu_main(argv: list[str], out: TextIO | None = None) -> int:
    """``build ... -o FILE.fmu`` / ``check PATH.fmu [--plant-map MAP.toml]`` / ``preflight [service flags]``;
    one-line errors on stderr,
    the error's exit code (2: a bad FMU, map or flag). The report goes to ``out`` (default stdout)."""
    out = out if out is not None else sys.stdout
    try:
        args = _parser().parse_args(argv)
    except _ArgError as exc:
        print(f"quadcascade fmu: error: {exc}", file=sys.stderr)
        return 2
    except SystemExit as exc:  # --help
        return int(exc.code or 0) if not isinstance(exc.code, str) else 2
    try:
        if args.command == "build":
            params = _parse_params(args.param, args.variant)
            path = build_fmu(Path(args.output), inputs=args.inputs, fmi_version=args.fmi, variant=args.variant,
                             params=params, dt=args.dt, substeps=args.substeps)
            print(f"built {path} (FMI {args.fmi}.0 co-simulation, variant {args.variant}, {args.inputs} "
                  f"inputs, internal step {args.dt:g} s x {args.substeps} RK4 sub-step(s))", file=out)
        elif args.command == "preflight":
            from plant.factory import check_plant  # here: plant.factory loads plant.fmu_plant, which imports us

            spec = runargs.run_spec(args)
            check_plant(spec.plant, spec.config, spec.sigma, spec.plant_map, spec.config_file)
            what = "the built-in plant" if spec.plant in ("", "builtin") else spec.plant
            mapped = f" mapped by {spec.plant_map}" if spec.plant_map is not None else (
                " mapped by the config's [plant]" if spec.config.plant.map or spec.config.plant.mapping_given
                else "")
            print(f"plant preflight: {what}{mapped}: OK", file=out)
        else:
            mapping = None
            if args.plant_map is not None:
                mapping = load_mapping(args.plant_map)
            elif args.config is not None:
                mapping = mapping_from_config(config_mod.load(args.config).plant, args.config)
            print(check_fmu(Path(args.path), mapping, load=not args.no_load), file=out)
    except QuadcascadeError as exc:
        print(f"quadcascade fmu: error: {' '.join(str(exc).split())}", file=sys.stderr)
        return exc.code
    except OSError as exc:
        print(f"quadcascade fmu: error: {' '.join(str(exc).split())}", file=sys.stderr)
        return 2
    return 0
