"""Per-step cost of :class:`plant.fmu_plant.FmuPlant` against :class:`plant.simulator.BuiltinPlant`
(its compiled step, the default, and CasADi's evaluation of the same step, ``compiled=False``).

Run ``python -m plant.fmu.bench [N_STEPS] [FMI_VERSION]``. Both plants step the same varying motor command
with a nonzero disturbance in the same process; each ``step`` call is timed with
``time.perf_counter_ns``.
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path
from typing import Any, Literal

import numpy as np

from foundation.config import Airframe, Sim
from foundation.state import hover_state
from model import quadrotor
from plant.fmu.build import build_fmu
from plant.fmu_plant import FmuPlant
from plant.simulator import BuiltinPlant, Plant


def _time_steps(plant: Plant, commands: np.ndarray) -> np.ndarray:
    plant.reset(hover_state(), 0)
    out = np.empty(len(commands))
    clock = time.perf_counter_ns
    for k, w in enumerate(commands):
        t0 = clock()
        plant.step(w)
        out[k] = clock() - t0
    return out / 1000.0  # microseconds


def _summary(us: np.ndarray) -> dict[str, float]:
    return {"median_us": float(np.median(us)), "p99_us": float(np.percentile(us, 99)),
            "min_us": float(us.min()), "max_us": float(us.max())}


def bench_fmu(n_steps: int = 5000, fmu: Path | None = None, fmi_version: Literal[2, 3] = 2) -> dict[str, Any]:
    """Time ``n_steps`` plant steps of each plant; returns per-step statistics in µs and the ratio
    of the medians (FMU / built-in). Builds (or takes from the cache) the nominal FMU of FMI
    version ``fmi_version`` if ``fmu`` is not given."""
    af, sim = Airframe(), Sim()
    hover = quadrotor.hover_speeds(af)
    k = np.arange(n_steps)[:, None]
    commands = hover + 5.0 * np.sin(0.01 * k + np.arange(4))
    with tempfile.TemporaryDirectory(prefix="qc_bench_") as tmp:
        path = fmu or build_fmu(Path(tmp) / "plant.fmu", airframe=af, dt=sim.dt, substeps=sim.substeps,
                                fmi_version=fmi_version)
        builtin = BuiltinPlant(af, sim, sigma=0.1)
        casadi = BuiltinPlant(af, sim, sigma=0.1, compiled=False)
        with FmuPlant(path, af, sim, sigma=0.1) as fmu_plant:
            for p in (fmu_plant, builtin, casadi):  # warm-up
                _time_steps(p, commands[: min(200, n_steps)])
            t_fmu = _time_steps(fmu_plant, commands)
            t_builtin = _time_steps(builtin, commands)
            t_casadi = _time_steps(casadi, commands)
    res_fmu, res_builtin, res_casadi = _summary(t_fmu), _summary(t_builtin), _summary(t_casadi)
    return {"n_steps": n_steps, "fmu": res_fmu, "builtin": res_builtin, "builtin_casadi": res_casadi,
            "ratio": res_fmu["median_us"] / res_builtin["median_us"],
            "ratio_casadi_to_compiled": res_casadi["median_us"] / res_builtin["median_us"]}


def main(argv: list[str]) -> int:
    n = int(argv[0]) if argv else 5000
    version: Literal[2, 3] = 3 if len(argv) > 1 and argv[1] == "3" else 2
    res = bench_fmu(n, fmi_version=version)
    print(f"plant step cost over {res['n_steps']} steps (µs, FMI {version}.0 FMU): median / p99 / min / max")
    for name in ("fmu", "builtin", "builtin_casadi"):
        r = res[name]
        print(f"  {name:14s} {r['median_us']:8.2f} {r['p99_us']:8.2f} {r['min_us']:8.2f} {r['max_us']:9.2f}")
    print(f"  ratio FmuPlant / BuiltinPlant (compiled step, medians): {res['ratio']:.2f}")
    print(f"  ratio BuiltinPlant CasADi step / compiled step (medians): {res['ratio_casadi_to_compiled']:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
