"""Metrics of a run: eq. 12's MSE, per-axis MSE, motor-limit violations, compute-time statistics, verdict.

MSE reading (docs/conventions.md): eq. 12 with ``a`` and ``b`` the stacked positions and set
points of **all plant samples** (ticks 0..n) **and all three axes**, so ``n`` counts
sample-axis pairs; reported in cm^2 as ``mse_cm2``. ``sq_dist_cm2`` is the mean *squared
distance* (the sum over the axes, = 3 x ``mse_cm2``); the paper's 179/180 cm^2 for the step
match this second reading (see the README).

``verdict`` is :func:`foundation.verdict.judge` of the run against its ``[verdict]`` bounds
(docs/verdicts.md): ``{"ok": bool, "reasons": [{"kind", "detail"}, ...]}``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from foundation import verdict
from foundation.state import P
from foundation.stats import summary
from quadcascade.result import RunResult

AXES = ("x", "y", "z")


def mse_cm2(p: np.ndarray, p_ref: np.ndarray) -> float:
    """Eq. 12 over all samples and axes, in cm^2."""
    return float(np.mean((p - p_ref) ** 2) * 1e4)


def counts(r: RunResult) -> verdict.Counts:
    """The counters of an in-process run that its verdict weighs."""
    return verdict.Counts(position_solves=len(r.solve_ms.get("position", [])),
                          solver_failures=r.position_solver_failures,
                          attitude_steps=len(r.solve_ms.get("attitude", [])), qp_failures=r.qp_failures,
                          rejected_inputs=r.refs_rejected)


def judge(r: RunResult, *, run_counts: verdict.Counts | None = None, incomplete: str | None = None,
          failsafe: tuple[str, ...] = (), stages_lost: tuple[str, ...] = (),
          disarmed: tuple[str, ...] = (), host: verdict.HostFigures | None = None) -> verdict.Verdict:
    """The verdict of ``r``: its trajectory against its set points and ``[verdict]`` bounds, and its counters
    (:func:`counts` unless given; a distributed run passes what its services reported, and what
    they measured of their host: ``host``, judged in realtime runs only)."""
    return verdict.judge(r.config.verdict, t=r.t, states=r.X, setpoints=r.P_ref,
                         counts=counts(r) if run_counts is None else run_counts, incomplete=incomplete,
                         failsafe=failsafe or ((r.failsafe,) if r.failsafe else ()), stages_lost=stages_lost,
                         disarmed=disarmed, touchdowns=r.touchdowns, host=host)


def summarize(r: RunResult, judged: verdict.Verdict | None = None) -> dict[str, Any]:
    """The metrics of one run as plain data (the ``--json`` object of ``quadcascade sim``); the
    verdict is :func:`judge` of ``r`` unless given (a distributed run passes its services' counts)."""
    p = r.X[:, P]
    err = p - r.P_ref
    out: dict[str, Any] = {
        "scenario": r.scenario,
        "controller": r.controller,
        "plant": r.plant_name,
        "duration_s": float(r.t[-1]),
        "samples": len(r.t),
        "disturbance_sigma": r.sigma,
        "seed": r.seed,
        "preview": r.preview,
        "mse_cm2": mse_cm2(p, r.P_ref),
        "mse_axis_cm2": {a: float(np.mean(err[:, i] ** 2) * 1e4) for i, a in enumerate(AXES)},
        "sq_dist_cm2": float(np.mean(np.sum(err**2, axis=1)) * 1e4),
        "final_error_cm": float(np.linalg.norm(err[-1]) * 100),
        "motor_limit_violations": r.motor_limit_violations,
        "qp_failures": r.qp_failures,
        "rejected_references": r.refs_rejected,
        "position_solver_failures": r.position_solver_failures,
        "missed_commands": r.missed_commands,
        "touchdowns": [{"t": t, "speed_m_s": v} for t, v in r.touchdowns],
        "solve_ms": {stage: summary(ms) for stage, ms in r.solve_ms.items()},
        "wall_s": r.wall_s,
    }
    if r.ref_delay or r.ref_loss:
        out["reference_link"] = {"delay_s": r.ref_delay, "loss": r.ref_loss, "lost": r.refs_lost}
    out["verdict"] = (judge(r) if judged is None else judged).to_dict()
    return out


def max_diff_cm(a: RunResult, b: RunResult) -> float:
    """Largest distance between the two runs' positions at the same tick, cm."""
    n = min(len(a.t), len(b.t))
    return float(np.max(np.linalg.norm(a.X[:n, P] - b.X[:n, P], axis=1)) * 100)
