"""Writing runs to disk (npz with metadata, metrics JSON, PNG plots) and printing tables."""

from __future__ import annotations

import json
import platform
from pathlib import Path
from typing import Any

import numpy as np

from foundation.verdict import Verdict
from quadcascade import __version__
from quadcascade.result import RunResult


def versions() -> dict[str, str]:
    import casadi

    return {"quadcascade": __version__, "python": platform.python_version(), "numpy": np.__version__,
            "casadi": casadi.__version__}  # type: ignore[attr-defined]  # not in casadi's bundled stubs


def metadata(r: RunResult) -> dict[str, Any]:
    return {"scenario": r.scenario, "controller": r.controller, "plant": r.plant_name, "seed": r.seed,
            "disturbance_sigma_rad_s2": r.sigma, "preview": r.preview, "config": r.config.to_dict(),
            "versions": versions(),
            "columns": {"X": ["px", "py", "pz", "vx", "vy", "vz", "qw", "qx", "qy", "qz", "wx", "wy", "wz"],
                        "U": ["F", "tau_x", "tau_y", "tau_z"],
                        "omega": ["omega0", "omega1", "omega2", "omega3"],
                        "P_ref": ["px", "py", "pz"]},
            "units": {"t": "s", "X": "m, m/s, 1, rad/s (world NED / body FRD)", "U": "N, N m",
                      "omega": "rad/s", "P_ref": "m"}}


def save_npz(r: RunResult, path: Path) -> None:
    """Trajectory with its metadata as JSON in the ``meta`` entry (no pickles)."""
    np.savez_compressed(path, ticks=r.ticks, t=r.t, X=r.X, P_ref=r.P_ref, U=r.U, omega=r.omega,
                        meta=np.array(json.dumps(metadata(r))))


def load_npz(path: Path) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    with np.load(path, allow_pickle=False) as data:
        arrays = {k: data[k] for k in data.files if k != "meta"}
        meta = json.loads(str(data["meta"]))
    return arrays, meta


def plot_runs(runs: list[RunResult], path: Path, title: str) -> None:
    """Positions vs. set point (paper Fig. 3 / 9); a Y-Z view when the scenario leaves the y axis."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    yz = any(np.ptp(r.P_ref[:, 2]) > 0 for r in runs)
    ncols = 2 if yz else 1
    fig = plt.figure(figsize=(10 if yz else 7, 7))
    styles = {"cascade": "tab:blue", "monolithic": "tab:green"}
    for i, axis in enumerate("xyz"):
        ax = fig.add_subplot(3, ncols, i * ncols + 1)
        ax.plot(runs[0].t, runs[0].P_ref[:, i], "k:", label="reference")
        for r in runs:
            ax.plot(r.t, r.X[:, i], color=styles.get(r.controller), label=r.controller)
        ax.set_ylabel(f"{axis} [m]")
        ax.grid(True, alpha=0.3)
        if i == 0:
            ax.legend(loc="best", fontsize=8)
        if i == 2:
            ax.set_xlabel("t [s]")
    if yz:
        ax = fig.add_subplot(1, 2, 2)
        ax.plot(runs[0].P_ref[:, 1], -runs[0].P_ref[:, 2], "k:", label="reference")
        for r in runs:
            ax.plot(r.X[:, 1], -r.X[:, 2], color=styles.get(r.controller), label=r.controller)
        ax.set_xlabel("y [m]")
        ax.set_ylabel("altitude -z [m]")
        ax.set_aspect("equal")
        ax.grid(True, alpha=0.3)
        ax.legend(loc="best", fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_run(r: RunResult, metrics: dict[str, Any], out: Path, stem: str | None = None) -> list[Path]:
    """npz + metrics JSON + plot into ``out``; returns the paths written."""
    out.mkdir(parents=True, exist_ok=True)
    stem = stem or f"{r.scenario}-{r.controller}"
    paths = [out / f"{stem}.npz", out / f"{stem}.json", out / f"{stem}.png"]
    save_npz(r, paths[0])
    paths[1].write_text(json.dumps(metrics, indent=2) + "\n")
    plot_runs([r], paths[2], f"{r.scenario}, {r.controller}: MSE {metrics['mse_cm2']:.1f} cm²")
    return paths


def table(metrics: dict[str, Any]) -> str:
    """A readable summary of one run's metrics."""
    axis = metrics["mse_axis_cm2"]
    lines = [
        f"scenario {metrics['scenario']}  controller {metrics['controller']}  plant {metrics['plant']}  "
        f"duration {metrics['duration_s']:.3f} s  sigma {metrics['disturbance_sigma']:g} rad/s²  "
        f"seed {metrics['seed']}",
        f"  MSE (eq. 12, all samples x 3 axes)  {metrics['mse_cm2']:10.3f} cm²",
        f"  MSE per axis x / y / z              {axis['x']:10.3f} / {axis['y']:.3f} / {axis['z']:.3f} cm²",
        f"  mean squared distance               {metrics['sq_dist_cm2']:10.3f} cm²",
        f"  final position error                {metrics['final_error_cm']:10.3f} cm",
        f"  controls outside the motor limits   {metrics['motor_limit_violations']:10d}",
    ]
    if metrics.get("qp_failures"):
        lines.append(f"  attitude QP failures                {metrics['qp_failures']:10d}")
    if metrics.get("position_solver_failures"):
        lines.append(f"  position solves not converged       {metrics['position_solver_failures']:10d}")
    if metrics.get("rejected_references"):
        lines.append(f"  references refused by the attitude  {metrics['rejected_references']:10d}")
    touchdowns = metrics.get("touchdowns")
    if touchdowns:
        hardest = max(touchdowns, key=lambda d: d["speed_m_s"])
        lines.append(f"  touchdowns                          {len(touchdowns):10d} (hardest "
                     f"{hardest['speed_m_s']:.3g} m/s at t = {hardest['t']:.3f} s)")
    link = metrics.get("reference_link")
    if link:
        lines.append(f"  reference link: delay {link['delay_s'] * 1e3:g} ms, loss {link['loss']:g} "
                     f"({link['lost']} lost)")
    lines.append("  compute time per iteration [ms]     median       Q1       Q3      min      max      n")
    for stage, s in metrics["solve_ms"].items():
        if not s.get("n"):
            lines.append(f"    {stage:32s} (none)")
            continue
        lines.append(f"    {stage:32s} {s['median']:8.3f} {s['q1']:8.3f} {s['q3']:8.3f} {s['min']:8.3f} "
                     f"{s['max']:8.3f} {s['n']:6d}")
    if "verdict" in metrics:
        lines += verdict_lines(Verdict.from_dict(metrics["verdict"]))
    return "\n".join(lines)


def verdict_lines(v: Verdict) -> list[str]:
    """The verdict for a human: ``ok``, or NOT OK with its exit code and one line per reason."""
    if v.ok:
        return ["  verdict                             ok"]
    return [f"  verdict                             NOT OK: {', '.join(v.kinds)} (exit code {v.exit_code})",
            *(f"    {r.kind}: {r.detail}" for r in v.reasons)]


def latency_table(m: dict[str, Any]) -> str:
    """Latency figures of a distributed run (ms)."""
    def fmt(v: Any) -> str:
        return "     -" if v is None else f"{v:8.3f}"

    lines = [f"  mode {m.get('mode')}  real-time factor {m.get('realtime_factor') or 0:.2f}  "
             f"deadline misses {m.get('deadline_misses', 0)}",
             "  latency [ms]                            median   p90      p99      max      n"]
    for k, label in (("control", "state sent -> command at the plant"),
                     ("reference", "position publish -> attitude")):
        s = m.get("latency_ms", {}).get(k, {})
        lines.append(f"    {label:34s} {fmt(s.get('median'))} {fmt(s.get('p90'))} {fmt(s.get('p99'))} "
                     f"{fmt(s.get('max'))} {s.get('n', 0):6d}")
    for e in m.get("events", []):
        lines.append(f"  event: {e}")
    return "\n".join(lines)
