"""One run of the suite on a worker: fly it, measure it, keep what the figures need.

:func:`execute` never raises for a run that fails: the error and its traceback become a
``failed`` :class:`Outcome`, so that one bad run is recorded and the rest of the suite goes on.
A worker whose code differs from the client's (another checkout, another numpy or CasADi)
fails every run it is given with a message saying so, instead of storing numbers under a key
that claims other code.
"""

from __future__ import annotations

import os
import socket
import time
import traceback
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from foundation import scenarios
from foundation.errors import RunError
from foundation.state import P
from quadcascade import cosim, metrics
from quadcascade.paper.spec import PaperRun, code_version
from quadcascade.result import RunResult

DONE = "done"
FAILED = "failed"


@dataclass
class Outcome:
    """What a run left: its store record (plain JSON data) and its arrays (empty when it failed)."""

    key: str
    record: dict[str, Any]
    arrays: dict[str, np.ndarray] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return bool(self.record["status"] == DONE)


def worker_name() -> str:
    return f"{socket.gethostname()}:{os.getpid()}"


def failed(run: PaperRun, error: str, tb: str = "", worker: str | None = None) -> Outcome:
    """The outcome of a run that raised (or was lost with its worker)."""
    return Outcome(run.key, {"key": run.key, "status": FAILED, "spec": run.canonical(), "label": run.label(),
                             "error": error, "traceback": tb, "worker": worker or worker_name()})


def execute(run: PaperRun) -> Outcome:
    """Fly ``run`` (``quadcascade.cosim.run``), summarise it (``quadcascade.metrics.summarize``, with its
    verdict) and keep its trace; a raised error becomes a failed outcome."""
    t0 = time.perf_counter()
    try:
        mine = code_version()
        if run.code != mine:
            raise RunError(f"this worker runs code version {mine}, the run was specified for {run.code} "
                           f"(install the same quadcascade, numpy and CasADi on every worker)")
        s = run.run
        r = cosim.run(s.config, scenarios.get(s.scenario), s.controller, duration=s.duration, sigma=s.sigma,
                      seed=s.seed, preview=s.preview, ref_delay=run.ref_delay, ref_loss=run.ref_loss)
        m = metrics.summarize(r)
        arrays = trace(run, r)
    except Exception as exc:  # every failure of a run is recorded; none stops the suite
        return failed(run, f"{type(exc).__name__}: {exc}", traceback.format_exc())
    return Outcome(run.key, {"key": run.key, "status": DONE, "spec": run.canonical(), "label": run.label(),
                             "metrics": m, "worker": worker_name(), "wall_s": time.perf_counter() - t0},
                   arrays)


def trace(run: PaperRun, r: RunResult) -> dict[str, np.ndarray]:
    """What the figures read of a run: positions and set points every ``trace_dt``, every solve time, and
    (``controls``) both stages' controls."""
    idx = np.arange(0, len(r.t), run.trace_ticks)
    out = {"t": r.t[idx], "p": r.X[idx][:, P], "p_ref": r.P_ref[idx],
           **{f"solve_ms_{stage}": np.asarray(ms, dtype=float) for stage, ms in r.solve_ms.items()}}
    if run.controls:
        cfg = run.run.config
        held = np.arange(0, len(r.U), cfg.ticks_a)  # the controller's control changes on the h_a grid only
        out["t_u"], out["U"] = r.t[held], r.U[held]
        out["t_position"], out["U_position"] = position_controls(run, r)
    return out


def position_controls(run: PaperRun, r: RunResult) -> tuple[np.ndarray, np.ndarray]:
    """``(t, U0)``: the first control of every position-stage solution of ``r`` (the attitude stage's
    control reference until the next one; the monolithic controller's command).

    The run does not keep them, so the position stage is replayed on the run's own states at its
    sample ticks: a lockstep run hands it exactly those states (bit for bit), in the same order, so the
    replay solves the same problems from the same warm starts and returns the same solutions.
    """
    from position_ctrl.controller import PositionController

    s = run.run
    sc = scenarios.get(s.scenario)
    ctrl = PositionController(s.config, sc.setpoint, s.preview, sc.near_ground_z)
    ticks = np.arange(len(r.solve_ms["position"])) * s.config.ticks_p
    U0 = np.array([ctrl.step(int(k), r.X[k]).U[0] for k in ticks]).reshape(-1, 4)
    return ticks * s.config.sim.dt, U0
