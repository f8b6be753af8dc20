"""Metrics of a run: eq. 12's MSE, per-axis MSE, motor-limit violations, compute-time statistics.

MSE reading (docs/conventions.md): eq. 12 with ``a`` and ``b`` the stacked positions and set
points of **all plant samples** (ticks 0..n) **and all three axes**, so ``n`` counts
sample-axis pairs; reported in cm^2 as ``mse_cm2``. ``sq_dist_cm2`` is the mean *squared
distance* (the sum over the axes, = 3 x ``mse_cm2``); the paper's 179/180 cm^2 for the step
match this second reading (see the README).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from plant import model
from quadcascade.cosim import MOTOR_LIMIT_TOL, RunResult

AXES = ("x", "y", "z")


def mse_cm2(p: np.ndarray, p_ref: np.ndarray) -> float:
    """Eq. 12 over all samples and axes, in cm^2."""
    return float(np.mean((p - p_ref) ** 2) * 1e4)


def timing_stats(ms: list[float]) -> dict[str, float | None]:
    """median, Q1, Q3, min, max (ms) and the count, as in Table 2 (None where there are none)."""
    if not ms:
        return {"median": None, "q1": None, "q3": None, "min": None, "max": None, "n": 0}
    a = np.asarray(ms)
    q1, med, q3 = np.percentile(a, [25, 50, 75])
    return {"median": float(med), "q1": float(q1), "q3": float(q3), "min": float(a.min()),
            "max": float(a.max()), "n": int(a.size)}


def motor_limit_violations(r: RunResult) -> int:
    """Controls (as computed, before the mixer saturates them) outside eq. 5d's motor box."""
    return int(sum(model.motor_limit_excess(r.config.airframe, u) > MOTOR_LIMIT_TOL for u in r.U))


def summarize(r: RunResult) -> dict[str, Any]:
    """The metrics of one run as plain data (the ``--json`` object of ``quadcascade sim``)."""
    p = r.X[:, model.P]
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
        "motor_limit_violations": motor_limit_violations(r),
        "qp_failures": r.qp_failures,
        "rejected_references": r.refs_rejected,
        "solve_ms": {stage: timing_stats(ms) for stage, ms in r.solve_ms.items()},
        "wall_s": r.wall_s,
    }
    if r.ref_delay or r.ref_loss:
        out["reference_link"] = {"delay_s": r.ref_delay, "loss": r.ref_loss, "lost": r.refs_lost}
    return out


def max_diff_cm(a: RunResult, b: RunResult) -> float:
    """Largest distance between the two runs' positions at the same tick, cm."""
    n = min(len(a.t), len(b.t))
    return float(np.max(np.linalg.norm(a.X[:n, model.P] - b.X[:n, model.P], axis=1)) * 100)
