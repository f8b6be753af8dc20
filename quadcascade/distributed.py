"""The metrics of a distributed run: the plant's record merged with the stages' statistics.

The plant writes ``plant.npz`` / ``plant.json``; the attitude and position stages publish
their statistics over Zenoh (and write ``attitude.json`` / ``position.json``). The bridge
(or the launcher) calls :func:`finalize`, which writes ``metrics.json`` -- the same fields as
``quadcascade sim --json`` plus ``latency_ms`` and ``deadline_misses`` -- and the trajectory
and plot beside it.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from bridge import service
from quadcascade import metrics, report, scenarios
from quadcascade.cosim import RunResult


def load_run(spec: service.RunSpec, out: Path, plant_name: str = "builtin") -> RunResult:
    """The plant's record in ``out`` as a :class:`RunResult` (no solve times)."""
    try:
        with np.load(out / "plant.npz", allow_pickle=False) as data:
            X, omega, U, t, ticks = (data[k] for k in ("X", "omega", "U", "t", "ticks"))
    except FileNotFoundError:
        raise service.ServiceError(f"no plant record {out / 'plant.npz'} (did the plant write to this folder?)",
                                   service.EXIT_RUNTIME) from None
    scenario = scenarios.get(spec.scenario)
    p_ref, _ = scenario.setpoint(t)
    return RunResult(scenario=spec.scenario, controller=spec.controller, config=spec.config, seed=spec.seed,
                     sigma=spec.sigma, preview=spec.preview, ticks=ticks, t=t, X=X, P_ref=p_ref, U=U, omega=omega,
                     solve_ms={}, plant_name=plant_name)


def finalize(spec: service.RunSpec, services: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """Merge everything into ``metrics.json`` (and trajectory + plot) in ``spec.out``; return it."""
    assert spec.out is not None
    out = Path(spec.out)
    plant = json.loads((out / "plant.json").read_text()) if (out / "plant.json").exists() else {}
    r = load_run(spec, out, plant.get("plant", "builtin"))
    m = metrics.summarize(r)
    att, pos = services.get("attitude", {}), services.get("position", {})
    m["mode"] = spec.mode
    m["solve_ms"] = {"position": pos.get("solve_ms", att.get("position_solve_ms", metrics.timing_stats([])))}
    if spec.controller == "cascade":
        m["solve_ms"]["attitude"] = att.get("solve_ms", metrics.timing_stats([]))
    m["qp_failures"] = att.get("qp_failures", 0)
    m["latency_ms"] = {"control": plant.get("latency_ms", {}).get("control", service.percentiles([])),
                       "reference": att.get("latency_ms", {}).get("reference", service.percentiles([]))}
    m["deadline_misses"] = plant.get("deadline_misses", 0)
    m["complete"] = plant.get("complete", False)
    m["realtime_factor"] = plant.get("realtime_factor")
    m["wall_s"] = plant.get("wall_s", m["wall_s"])
    m["events"] = att.get("events", [])
    m["services"] = {k: v for k, v in services.items()}
    m["plant_stats"] = plant
    m["missing_services"] = sorted({"attitude", "position"} - set(services))
    paths = report.write_run(r, m, out, stem=f"{spec.scenario}-{spec.controller}-{spec.mode}")
    m["files"] = [str(p) for p in paths]
    service.write_json(out / "metrics.json", m)
    return m
