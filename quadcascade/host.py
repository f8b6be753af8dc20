"""The ``host`` section of a distributed run's ``metrics.json``: did the host keep real time?

Each service's end-of-run record carries what it measured of its host (``host``:
:mod:`foundation.host`; the plant's also its steps' lateness). :func:`section` gathers them:

* ``judged``: whether the host verdict applies (realtime runs only: lockstep does not need
  real time, and its figures are recorded for what they are worth);
* ``realtime_factor``: simulated / wall time of the plant's clock;
* ``plant_steps``: the plant's step lateness (``steps``, ``late_steps`` later than
  ``late_step_s``, ``worst_late_ms``, ``p99_late_ms``; None in lockstep);
* ``services``: each service's ``wall_s``, ``cpu_s``, ``runqueue_wait_s`` / ``runqueue_wait``
  (share of its wall time) and ``cgroup`` (throttling: ``nr_throttled``, ``throttled_s``,
  ``throttled``), None where the host does not give them, and ``stalls``: its loop's stalls
  (``count``, ``total_s``, the ``worst`` with ``where``, ``wall_s``, ``at_s`` and the CPU its
  thread and its process used in it; :class:`foundation.host.Stalls`).

:func:`figures` turns the section into the verdict's :class:`foundation.verdict.HostFigures`;
:func:`in_process` is the section of a ``sim`` run (recorded, never judged).
"""

from __future__ import annotations

from collections.abc import Collection, Mapping
from typing import Any

from foundation.verdict import HostFigures


def section(mode: str, plant: Mapping[str, Any], services: Mapping[str, Mapping[str, Any]]) -> dict[str, Any]:
    """The ``host`` section from the plant's record and the other services' (by name)."""
    records = {"plant": plant, **services}
    per_service: dict[str, Any] = {}
    for name, rec in records.items():
        host = rec.get("host") if isinstance(rec, Mapping) else None
        if isinstance(host, Mapping):
            per_service[name] = {k: v for k, v in host.items() if k != "lateness"}
    plant_host = plant.get("host")
    lateness = plant_host.get("lateness") if isinstance(plant_host, Mapping) else None
    return {"judged": mode == "realtime", "realtime_factor": plant.get("realtime_factor"),
            "plant_steps": lateness if isinstance(lateness, Mapping) else None, "services": per_service}


def in_process(figures: Mapping[str, Any], simulated_s: float, wall_s: float) -> dict[str, Any]:
    """The ``host`` section of an in-process run (``sim``): never judged (it needs no real time), its
    process's figures (:meth:`foundation.host.Meter.figures`) and its speed as a real-time factor."""
    return {"judged": False, "realtime_factor": simulated_s / wall_s if wall_s > 0 else None, "plant_steps": None,
            "services": {"sim": dict(figures)}}


def _share(v: Any) -> float | None:
    return float(v) if isinstance(v, (int, float)) else None


def figures(host: Mapping[str, Any], interrupted: Collection[str] = ()) -> HostFigures:
    """The verdict's figures from a :func:`section`; ``interrupted``: the services the fault harness
    stopped, killed or restarted (:func:`quadcascade.faults.interrupted`), whose stalls it made."""
    steps = host.get("plant_steps") or {}
    services = host.get("services") or {}
    wait = {n: w for n, s in services.items() if (w := _share(s.get("runqueue_wait"))) is not None}
    throttled = {n: t for n, s in services.items()
                 if isinstance(s.get("cgroup"), Mapping) and (t := _share(s["cgroup"].get("throttled"))) is not None}
    stalls = {n: s["stalls"]["worst"] for n, s in services.items() if n not in interrupted
              and isinstance(s.get("stalls"), Mapping) and isinstance(s["stalls"].get("worst"), Mapping)}
    return HostFigures(realtime=bool(host.get("judged")), realtime_factor=_share(host.get("realtime_factor")),
                       steps=int(steps.get("steps", 0)), late_steps=int(steps.get("late_steps", 0)),
                       late_step_s=float(steps.get("late_step_s", 0.0)),
                       worst_late_s=float(steps.get("worst_late_ms", 0.0)) / 1e3,
                       p99_late_s=float(steps.get("p99_late_ms", 0.0)) / 1e3, runqueue_wait=wait,
                       throttled=throttled, stalls=stalls)
