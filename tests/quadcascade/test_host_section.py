"""The recorder's host section and verdict (issue 21) from a run's records, synthetic figures: a
realtime run whose services say the host did not keep real time is ``host_overloaded`` first
(exit code 18), the same records of a lockstep run are judged as its flight is."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from foundation import errors
from foundation.config import Config
from foundation.runargs import RunSpec
from foundation.state import hover_state
from foundation.verdict import Verdict, judge
from model import quadrotor
from quadcascade import host, recorder

N = 100  #: plant ticks of the synthetic record (0.1 s)


def service_host(wait: float, throttled: float | None = 0.0) -> dict[str, Any]:
    return {"wall_s": 2.0, "cpu_s": 0.5, "runqueue_wait_s": 2.0 * wait, "runqueue_wait": wait,
            "cgroup": None if throttled is None else {"version": 2, "nr_throttled": 3, "throttled_s": 2.0 * throttled,
                                                      "throttled": throttled}}


def records(folder: Path, *, late_steps: int, worst_ms: float, rtf: float, wait: float, npz: bool = True) -> None:
    """A hovering run's records as the services write them, the plant's host figures as given."""
    folder.mkdir(parents=True, exist_ok=True)
    cfg = Config()
    if npz:
        X = np.tile(hover_state(), (N + 1, 1))
        omega = np.tile(quadrotor.hover_speeds(cfg.airframe), (N, 1))
        np.savez(folder / "plant.npz", X=X, omega=omega, t=np.arange(N + 1) * cfg.sim.dt, ticks=np.arange(N + 1))
    lateness = {"steps": N, "late_steps": late_steps, "late_step_s": 0.002, "worst_late_ms": worst_ms,
                "p99_late_ms": min(worst_ms, 5.0)}
    plant = {"plant": "builtin", "complete": npz, "ticks": N if npz else 40, "ticks_planned": N,
             "realtime_factor": rtf, "wall_s": 0.1 / rtf, "rejected": {},
             "host": {**service_host(wait), "lateness": lateness}}
    (folder / "plant.json").write_text(json.dumps(plant))
    for s in ("attitude", "position"):
        (folder / f"{s}.json").write_text(json.dumps({"service": s, "solves": 1, "rejected": {},
                                                      "host": service_host(0.1, None)}))
    (folder / "bridge.json").write_text(json.dumps({"service": "bridge", "rejected": {}, "stages": {},
                                                    "host": service_host(0.05)}))


@pytest.mark.parametrize(("figures", "needle"), [
    ({"late_steps": 60, "worst_ms": 40.0, "rtf": 1.0, "wait": 0.2}, "60 of 100 plant steps (60 %) ran more than 2 ms"),
    ({"late_steps": 0, "worst_ms": 1.0, "rtf": 0.5, "wait": 0.2}, "real-time factor 0.50"),
    ({"late_steps": 2, "worst_ms": 1500.0, "rtf": 1.0, "wait": 0.2}, "a plant step ran 1500 ms late"),
    ({"late_steps": 0, "worst_ms": 1.0, "rtf": 1.0, "wait": 0.8}, "the plant service spent 80 % of its wall time"),
])
def test_a_realtime_run_on_a_starved_host_is_host_overloaded_first(tmp_path: Path, figures: dict[str, Any],
                                                                    needle: str) -> None:
    records(tmp_path / "rt", **figures)
    m = recorder.finalize(RunSpec(scenario="hover", mode="realtime", duration=0.1), tmp_path / "rt")
    v = Verdict.from_dict(m["verdict"])
    assert v.kind == "host_overloaded" and needle in v.reasons[0].detail, v.summary()
    assert v.exit_code == errors.EXIT_HOST_OVERLOADED
    h = m["host"]
    assert h["judged"] is True and h["realtime_factor"] == figures["rtf"]
    assert h["plant_steps"]["late_steps"] == figures["late_steps"]
    assert set(h["services"]) == {"plant", "attitude", "position", "bridge"}
    assert h["services"]["attitude"]["runqueue_wait"] == 0.1 and h["services"]["attitude"]["cgroup"] is None
    assert json.loads((tmp_path / "rt" / "metrics.json").read_text())["host"] == h
    # the same records of a lockstep run: the host is recorded, not judged; the flight was a clean hover
    records(tmp_path / "ls", **figures)
    m = recorder.finalize(RunSpec(scenario="hover", mode="lockstep", duration=0.1), tmp_path / "ls")
    assert m["verdict"] == {"ok": True, "reasons": []} and m["host"]["judged"] is False


def test_a_realtime_run_whose_host_kept_real_time_is_judged_as_its_flight(tmp_path: Path) -> None:
    records(tmp_path, late_steps=3, worst_ms=12.0, rtf=0.999, wait=0.3)
    m = recorder.finalize(RunSpec(scenario="hover", mode="realtime", duration=0.1), tmp_path)
    assert m["verdict"] == {"ok": True, "reasons": []}
    assert m["host"]["plant_steps"]["worst_late_ms"] == 12.0


def test_a_partial_record_of_a_starved_run_still_says_the_host_first(tmp_path: Path) -> None:
    records(tmp_path, late_steps=30, worst_ms=900.0, rtf=0.4, wait=0.2, npz=False)
    m = recorder.finalize(RunSpec(scenario="hover", mode="realtime", duration=0.1), tmp_path)
    v = Verdict.from_dict(m["verdict"])
    assert v.kinds == ("host_overloaded", "incomplete") and m["complete"] is False
    assert m["host"]["plant_steps"]["worst_late_ms"] == 900.0


def test_records_without_host_figures_give_an_empty_section_and_no_host_reason() -> None:
    section = host.section("realtime", {"realtime_factor": None}, {"position": {"solves": 3}})
    assert section == {"judged": True, "realtime_factor": None, "plant_steps": None, "services": {}}
    f = host.figures(section)
    assert f.realtime and f.steps == 0 and not f.runqueue_wait and f.realtime_factor is None


def test_an_in_process_run_records_its_host_and_is_never_judged_on_it(cfg: Config) -> None:
    starved_process = service_host(0.95, 0.9)
    section = host.in_process(starved_process, simulated_s=10.0, wall_s=40.0)
    assert section["judged"] is False and section["realtime_factor"] == 0.25 and section["plant_steps"] is None
    assert section["services"] == {"sim": starved_process}
    f = host.figures(section)
    assert not f.realtime and f.runqueue_wait == {"sim": 0.95} and f.throttled == {"sim": 0.9}
    assert judge(cfg.verdict, host=f).ok


def test_a_stall_the_fault_harness_made_is_not_the_hosts() -> None:
    """``stop:position:1.5@2`` stalls the position stage's loop for 1.5 s with no CPU: the harness's
    doing, so the verdict's host figures leave that service's stalls out (the others' stay)."""
    from quadcascade import faults
    from quadcascade import host as qhost

    worst = {"where": "select", "wall_s": 1.495, "thread_cpu_s": 0.0001, "process_cpu_s": 0.001, "at_s": 2.66}
    section = {"judged": True, "realtime_factor": 1.0, "plant_steps": None,
               "services": {"position": {"stalls": {"count": 1, "worst": worst}},
                            "bridge": {"stalls": {"count": 1, "worst": worst}}}}
    record = {"injected": [{"fault": "stop:position:1.5@2", "tick": 2000}, {"fault": "loss:0.1", "tick": 0}]}
    stopped = faults.interrupted(record)
    assert stopped == {"position"}
    assert set(qhost.figures(section, stopped).stalls) == {"bridge"}
    assert set(qhost.figures(section).stalls) == {"position", "bridge"}
    assert faults.interrupted({}) == set() and faults.interrupted({"injected": [{"fault": "nonsense"}]}) == set()
