"""The run recorder: merges a distributed run's records into ``metrics.json``.

Each service writes its own record into the results folder: the plant ``plant.npz`` (the
trajectory) and ``plant.json``, the attitude stage ``attitude.json`` and ``attitude.npz`` (the
controls it computed), the position stage ``position.json``, the bridge ``bridge.json``.
:func:`finalize` merges them -- the same fields as ``quadcascade sim --json`` plus
``latency_ms``, ``deadline_misses`` and ``host`` (did the host keep real time:
:mod:`quadcascade.host`) -- and writes ``metrics.json``, the trajectory and the plot beside
them, and the flight's time-series log ``flight.mcap`` (:mod:`quadcascade.flightlog`,
docs/logs.md; the bridge wrote the ground-station log ``flight.tlog``). The launcher calls it
after the services stop; ``quadcascade bridge`` (in compose) calls it when the relay has seen the
run end.

The ground-station link's refusals (``rejected.gcs`` of the bridge and the attitude stage:
unsigned commands, replays, malformed frames from whoever reaches the GCS port) are counted
apart (``rejected_gcs``) and do not fail the run: they were refused before they reached the
flight. Every other refused input counts towards ``rejected_inputs`` and the verdict. The Zenoh
sessions the router refused (``bridge.json``'s ``zenoh_sessions``: no certificate, another CA's,
wrong credentials, plain TCP on the TLS port) are ``zenoh_refused``, apart too: a refused session
never reached the flight.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import numpy as np

from foundation import hops, scenarios, verdict
from foundation.errors import RunError
from foundation.runargs import RunSpec
from foundation.scenarios import Setpoint
from foundation.service import write_json
from foundation.setpoints import SetpointPlan
from foundation.stats import summary
from model import quadrotor
from quadcascade import flightlog, host, metrics, report
from quadcascade.faults import interrupted
from quadcascade.faults import load_record as load_faults
from quadcascade.result import RunResult, controls_per_tick

STAGES = ("attitude", "position")
GCS_LINK = "gcs"  #: the key of the ground-station link's refusals in a service's ``rejected``


def _read_json(path: Path) -> dict[str, Any]:
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return {}
    return data if isinstance(data, dict) else {}


def _rejections(stats: dict[str, Any], link: str | None = None) -> int:
    """Inputs a service refused, all reasons (its ``rejected`` counts, possibly nested by link):
    those of every link but the ground station's (``link`` None), or those of ``link``."""
    def total(v: Any) -> int:
        if isinstance(v, dict):
            return sum(total(x) for x in v.values())
        return int(v) if isinstance(v, (int, float)) else 0
    rejected = stats.get("rejected", {})
    if not isinstance(rejected, dict):
        return 0
    if link is not None:
        return total(rejected.get(link, {}))
    return sum(total(v) for k, v in rejected.items() if k != GCS_LINK)


def steered(setpoint: Setpoint, position: dict[str, Any]) -> Setpoint:
    """The set points the run flew: the scenario's, then those a ground station sent that the position
    stage applied (``position.json`` ``setpoints``, each from the sample that took it; docs/gcs.md)."""
    applied = position.get("setpoints") or []
    if not isinstance(applied, list) or not applied:
        return setpoint
    plan = SetpointPlan(setpoint)
    for sp in applied:
        plan.apply(float(sp["t0"]), sp["p"], float(sp["yaw"]), float(sp["speed"]))
    return plan


def load_run(spec: RunSpec, out: Path, plant_name: str = "builtin") -> RunResult:
    """The plant's record in ``out`` (and the attitude stage's controls) as a :class:`RunResult`."""
    try:
        with np.load(out / "plant.npz", allow_pickle=False) as data:
            X, omega, t, ticks = (data[k] for k in ("X", "omega", "t", "ticks"))
    except FileNotFoundError:
        raise RunError(f"no plant record {out / 'plant.npz'} (did the plant write to this folder?)") from None
    try:
        with np.load(out / "attitude.npz", allow_pickle=False) as data:
            U = controls_per_tick(spec.config, len(omega), data["ticks"], data["U"])
    except (OSError, KeyError, ValueError):  # no record of the controller: the wrench the motors produced
        U = np.array([quadrotor.control_from_motor_speeds(spec.config.airframe, w) for w in omega]).reshape(-1, 4)
    p_ref, _ = steered(scenarios.get(spec.scenario).setpoint, _read_json(out / "position.json"))(t)
    return RunResult(scenario=spec.scenario, controller=spec.controller, config=spec.config, seed=spec.seed,
                     sigma=spec.sigma, preview=spec.preview, ticks=ticks, t=t, X=X, P_ref=p_ref, U=U, omega=omega,
                     solve_ms={}, plant_name=plant_name)


def _reasons(plant: dict[str, Any], att: dict[str, Any], services: dict[str, dict[str, Any]]
             ) -> tuple[str | None, tuple[str, ...], tuple[str, ...]]:
    """(incomplete, failsafe, stages lost) as the services reported them."""
    incomplete = None if plant.get("complete") else (
        f"the plant stopped at tick {plant.get('ticks', 0)} of {plant.get('ticks_planned', '?')}"
        + (f": {plant['failure']}" if plant.get("failure") else "") if plant else
        "the plant left no record (plant.json): it did not start, or was killed")
    fs = plant.get("failsafe")
    failsafe = (f"the plant cut the motors at t = {fs.get('t', 0):.3f} s: {fs.get('reason', '')}",) \
        if isinstance(fs, dict) else ()
    lost = [f"{s} stage never reported" for s in STAGES if s not in services and s != "position"]
    ref_lost = att.get("reference_lost")
    held = (f"no reference after t = {ref_lost.get('t', 0):.3f} s: the attitude stage flew its last prediction "
            f"to the end ({att.get('hold_s', 0):.2f} s held)") if isinstance(ref_lost, dict) else ""
    if "position" not in services:
        lost.append("position stage never reported" + (f"; {held}" if held else ""))
    elif held:
        lost.append(f"the position stage fell silent: {held}")
    return incomplete, failsafe, tuple(lost)


def _disarmed(plant: dict[str, Any]) -> tuple[str, ...]:
    """The plant's report of ticks flown with the motors idled because the flight controller was disarmed."""
    d = plant.get("disarmed")
    if not isinstance(d, dict) or not d.get("ticks"):
        return ()
    at = ", ".join(f"{t:.3f}" for t in d.get("disarmed_at", [])) or "?"
    back = d.get("armed_at", [])
    return (f"the flight controller was disarmed at t = {at} s: the plant idled the motors for {d.get('s', 0):.3f} s"
            + (f" (armed again at t = {', '.join(f'{t:.3f}' for t in back)} s)" if back else ""),)


def _touchdowns(plant: dict[str, Any]) -> list[tuple[float, float]]:
    """The plant's record of touchdowns as ``(t s, vertical speed m/s)``."""
    out = plant.get("touchdowns")
    if not isinstance(out, list):
        return []
    return [(float(d.get("t", 0.0)), float(d.get("speed_m_s", 0.0))) for d in out if isinstance(d, dict)]


def _logs(r: RunResult, m: dict[str, Any], folder: Path, bridge: dict[str, Any]) -> dict[str, Any]:
    """Write ``flight.mcap``; what went into it and into the bridge's ``flight.tlog`` (``metrics.json`` ``logs``)."""
    start = time.perf_counter()
    try:
        counts = flightlog.write_mcap(folder / flightlog.MCAP, r, folder, m.get("events", []), m.get("verdict"))
        mcap: dict[str, Any] = {"file": flightlog.MCAP, "messages": counts,
                                "write_s": round(time.perf_counter() - start, 3)}  # a figure, after the flight
    except (OSError, ValueError, RuntimeError, ImportError) as exc:  # the run's record stands without it
        print(f"[recorder] {flightlog.MCAP} not written: {exc}", flush=True)
        mcap = {"file": None, "error": str(exc)}
    return {"mcap": mcap, "tlog": bridge.get("tlog")}


def finalize(spec: RunSpec, out: Path | None = None) -> dict[str, Any]:
    """Merge the services' records in ``out`` (default ``spec.out``) into ``metrics.json``; return it.

    Whatever happened, it writes a ``metrics.json`` with a verdict: without a plant record it is
    a partial one (``complete: false``, no MSE, verdict ``incomplete``).
    """
    folder = Path(out if out is not None else spec.out or ".")
    plant = _read_json(folder / "plant.json")
    bridge = _read_json(folder / "bridge.json")
    heard = bridge.get("stages", {}) if isinstance(bridge.get("stages"), dict) else {}
    services: dict[str, dict[str, Any]] = {}
    for s in STAGES:  # each stage's own file; the copy the bridge heard on Zenoh if there is none
        data = _read_json(folder / f"{s}.json") or heard.get(s) or {}
        if data:
            services[s] = data
    att, pos = services.get("attitude", {}), services.get("position", {})
    rejected = sum(_rejections(d) for d in (*services.values(), plant, bridge))
    rejected_gcs = sum(_rejections(d, GCS_LINK) for d in (*services.values(), bridge))
    sessions: dict[str, Any] = bridge.get("zenoh_sessions") or {}
    if not isinstance(sessions, dict):
        sessions = {}
    zenoh_refused = int(sessions.get("refused_total", 0) or 0)
    incomplete, failsafe, lost = _reasons(plant, att, services)
    run_counts = verdict.Counts(position_solves=int(pos.get("solves", 0)),
                                solver_failures=int(pos.get("solver_failures", 0)),
                                attitude_steps=int(att.get("solve_ms", {}).get("n", 0) or 0),
                                qp_failures=int(att.get("qp_failures", 0)), overruns=int(pos.get("overruns", 0)),
                                rejected_inputs=rejected)
    faults = load_faults(folder)
    host_section = host.section(spec.mode, plant, {**services, **({"bridge": bridge} if bridge else {})})
    host_figures = host.figures(host_section, interrupted(faults))
    if not (folder / "plant.npz").exists():
        v = verdict.judge(spec.config.verdict, counts=run_counts, incomplete=incomplete or "no plant record",
                          failsafe=failsafe, stages_lost=lost, disarmed=_disarmed(plant),
                          touchdowns=_touchdowns(plant), host=host_figures)
        m: dict[str, Any] = {"scenario": spec.scenario, "controller": spec.controller, "mode": spec.mode,
                             "complete": False, "mse_cm2": None, "samples": 0, "verdict": v.to_dict(),
                             "rejected_inputs": rejected, "rejected_gcs": rejected_gcs,
                             "zenoh_refused": zenoh_refused, "zenoh_sessions": sessions, "faults": faults,
                             "plant_stats": plant, "host": host_section,
                             "services": services, "missing_services": sorted(set(STAGES) - set(services)),
                             "files": []}
        write_json(folder / "metrics.json", m)
        return m
    r = load_run(spec, folder, plant.get("plant", "builtin"))
    r.touchdowns = _touchdowns(plant)
    r.qp_failures = run_counts.qp_failures
    r.motor_limit_violations = int(att.get("motor_limit_violations", 0))
    r.position_solver_failures = run_counts.solver_failures
    m = metrics.summarize(r, judged=metrics.judge(r, run_counts=run_counts, incomplete=incomplete,
                                                 failsafe=failsafe, stages_lost=lost,
                                                 disarmed=_disarmed(plant), host=host_figures))
    m["rejected_inputs"] = rejected
    m["rejected_gcs"] = rejected_gcs
    m["gcs_trust"] = bridge.get("gcs_trust", [])  # the addresses let steer unsigned (--gcs-trust)
    m["zenoh_refused"] = zenoh_refused  # sessions the router refused (bridge.sessions_log): not the flight's
    m["zenoh_sessions"] = sessions
    m["position_overruns"] = run_counts.overruns
    none = summary([])
    m["mode"] = spec.mode
    m["solve_ms"] = {"position": pos.get("solve_ms", att.get("position_solve_ms", none))}
    if spec.controller == "cascade":
        m["solve_ms"]["attitude"] = att.get("solve_ms", none)
    m["latency_ms"] = {"control": plant.get("latency_ms", {}).get("control", none),
                       "reference": att.get("latency_ms", {}).get("reference", none)}
    m["deadline_misses"] = plant.get("deadline_misses", 0)
    m["hops_us"] = hops.breakdown(folder)  # realtime: where the control latency goes (None in lockstep)
    m["complete"] = plant.get("complete", False)
    m["realtime_factor"] = plant.get("realtime_factor")
    m["host"] = host_section
    m["wall_s"] = plant.get("wall_s", m["wall_s"])
    m["failsafe"] = plant.get("failsafe")
    m["attitude_hold_s"] = att.get("hold_s", 0.0)
    m["events"] = [*plant.get("events", []), *att.get("events", []), *pos.get("events", [])]
    m["faults"] = faults
    m["services"] = {**services, **({"bridge": {k: v for k, v in bridge.items() if k != "stages"}} if bridge else {})}
    m["plant_stats"] = plant
    m["missing_services"] = sorted(set(STAGES) - set(services))
    paths = report.write_run(r, m, folder, stem=f"{spec.scenario}-{spec.controller}-{spec.mode}")
    m["logs"] = _logs(r, m, folder, bridge)
    m["files"] = [str(p) for p in paths] + [str(folder / f) for f in (flightlog.MCAP, flightlog.TLOG)
                                            if (folder / f).exists()]
    write_json(folder / "metrics.json", m)
    return m
