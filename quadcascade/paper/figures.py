"""The paper's figures from the stored runs (matplotlib, Agg): one PNG per figure, generated, never committed.

Colours as in the paper's Fig. 6: cascade (attitude stage) blue, monolithic (position stage) green;
the reference dotted black. Altitude is -z (NED, docs/conventions.md).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from foundation.runargs import CONTROLLERS
from quadcascade.paper import suite
from quadcascade.paper.suite import Results, Settings

COLOURS = {"cascade": "tab:blue", "monolithic": "tab:green"}
STYLES = {"cascade": "--", "monolithic": "-"}  #: the cascade dashed over the monolithic: they nearly coincide
AXES = ("x", "y", "z")


def _save(fig: Any, path: Path) -> None:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _legend(ax: Any) -> None:
    if ax.get_legend_handles_labels()[0]:  # nothing drawn (every run failed): no legend
        ax.legend(fontsize=8)


def _missing(ax: Any, what: str) -> None:
    ax.text(0.5, 0.5, f"{what}: no finished run", ha="center", va="center", transform=ax.transAxes)


def fig3(s: Settings, res: Results, path: Path) -> None:
    runs = suite.pair_runs(s)
    fig, axs = plt.subplots(3, 1, figsize=(7, 7), sharex=True)
    ref_drawn = False
    for c in CONTROLLERS[::-1]:  # the cascade last, on top
        a = res.arrays(runs[c])
        if a is None:
            continue
        for i, ax in enumerate(axs):
            if not ref_drawn:
                ax.plot(a["t"], a["p_ref"][:, i], "k:", label="reference")
            ax.plot(a["t"], a["p"][:, i], STYLES[c], color=COLOURS[c], label=c)
        ref_drawn = True
    for i, ax in enumerate(axs):
        ax.set_ylabel(f"{AXES[i]} [m]")
        ax.grid(True, alpha=0.3)
    _legend(axs[0])
    axs[-1].set_xlabel("t [s]")
    fig.suptitle("Fig. 3: step response, cascade vs. monolithic (σ = 0)")
    _save(fig, path)


def fig4(s: Settings, res: Results, path: Path) -> None:
    runs = suite.pair_runs(s)
    a, b = res.arrays(runs["monolithic"]), res.arrays(runs["cascade"])
    fig, ax = plt.subplots(figsize=(7, 4))
    if a is None or b is None:
        _missing(ax, "Fig. 4")
    else:
        d = (a["p"] - b["p"]) * 100
        for i, axis in enumerate(AXES):
            ax.plot(a["t"], d[:, i], label=f"{axis}")
        ax.set_ylabel("p_mono − p_casc [cm]")
        _legend(ax)
    ax.set_xlabel("t [s]")
    ax.grid(True, alpha=0.3)
    ax.set_title("Fig. 4: difference between the step responses")
    _save(fig, path)


def fig5(s: Settings, res: Results, path: Path) -> None:
    runs = suite.fig5_runs(s)
    fig, axs = plt.subplots(2, 1, figsize=(7, 6), sharex=True)
    for c in CONTROLLERS:
        traces = [a for a in (res.arrays(r) for (cc, _), r in runs.items() if cc == c) if a is not None]
        if not traces:
            continue
        t, P = traces[0]["t"], np.array([a["p"] for a in traces])
        for ax, i, sign in ((axs[0], 1, 1.0), (axs[1], 2, -1.0)):
            v = sign * P[:, :, i]
            ax.fill_between(t, v.min(axis=0), v.max(axis=0), color=COLOURS[c], alpha=0.2, lw=0)
            for row in v:
                ax.plot(t, row, color=COLOURS[c], lw=0.4, alpha=0.6)
            ax.plot([], [], color=COLOURS[c], label=f"{c} ({len(traces)} runs)")
        axs[0].plot(t, traces[0]["p_ref"][:, 1], "k:")
        axs[1].plot(t, -traces[0]["p_ref"][:, 2], "k:")
    axs[0].set_ylabel("y [m]")
    axs[1].set_ylabel("altitude −z [m]")
    axs[1].set_xlabel("t [s]")
    for ax in axs:
        ax.grid(True, alpha=0.3)
    _legend(axs[0])
    fig.suptitle(f"Fig. 5: step under disturbances, σ = {s.sigma_mc:g} rad/s²; bands: range per time step")
    _save(fig, path)


def fig6(s: Settings, res: Results, path: Path) -> None:
    a = res.arrays(suite.fig6_runs(s)["cascade"])
    fig, axs = plt.subplots(3, 1, figsize=(7, 7), sharex=True)
    if a is None:
        _missing(axs[0], "Fig. 6")
    else:
        for i, (ax, name) in enumerate(zip(axs, ("roll", "pitch", "yaw"), strict=True)):
            ax.step(a["t_position"], a["U_position"][:, i + 1] * 1e3, where="post", color=COLOURS["monolithic"],
                    label="position stage")
            ax.plot(a["t_u"], a["U"][:, i + 1] * 1e3, color=COLOURS["cascade"], lw=0.8, label="attitude stage")
            ax.set_ylabel(f"τ_{name} [mN m]")
            ax.grid(True, alpha=0.3)
        _legend(axs[0])
    axs[-1].set_xlabel("t [s]")
    fig.suptitle(f"Fig. 6: torques of the position and the attitude stage (cascade, step, σ = {s.sigma_mc:g} rad/s²)")
    _save(fig, path)


def _boxes(ax: Any, rows: list[dict[str, Any]], xkey: str, xfmt: str) -> None:
    """Box plots of each row's MSE values, both controllers side by side."""
    width = 0.35
    for j, c in enumerate(CONTROLLERS):
        data = [r[c]["values"] or [np.nan] for r in rows]
        pos = np.arange(len(rows)) + (j - 0.5) * width
        bp = ax.boxplot(data, positions=pos, widths=width * 0.9, patch_artist=True, showfliers=True)
        for box in bp["boxes"]:
            box.set_facecolor(COLOURS[c])
            box.set_alpha(0.5)
        ax.plot([], [], color=COLOURS[c], lw=6, alpha=0.5, label=c)
    ax.set_xticks(np.arange(len(rows)), [format(r[xkey], xfmt) for r in rows])
    ax.set_ylabel("MSE [cm²] (eq. 12)")
    if any(r[c]["values"] for r in rows for c in CONTROLLERS):
        ax.set_yscale("log")
    else:
        _missing(ax, "MSE")
    ax.grid(True, alpha=0.3, axis="y")
    _legend(ax)


def fig7(s: Settings, res: Results, path: Path) -> None:
    n = suite.fig7_numbers(s, res)
    fig, ax = plt.subplots(figsize=(7, 4.5))
    _boxes(ax, n["rows"], "sigma", "g")
    ax.set_xlabel("disturbance σ [rad/s²]")
    ax.set_title(f"Fig. 7: step MSE vs. disturbance ({s.seeds} seeds per point, 1 at σ = 0)")
    _save(fig, path)


def fig8(s: Settings, res: Results, path: Path) -> None:
    n = suite.fig8_numbers(s, res)
    rows = sorted(n["rows"], key=lambda r: -r["h_p"])
    fig, ax = plt.subplots(figsize=(7, 4.5))
    _boxes(ax, rows, "h_p", "g")
    ax.set_xlabel(f"position sampling time h_p [s] (N_p h_p = {n['horizon_s']:g} s)")
    ax.set_title(f"Fig. 8: step MSE vs. h_p, σ = {n['sigma']:g} rad/s², {n['seeds']} seeds per point")
    _save(fig, path)


def fig9(s: Settings, res: Results, path: Path) -> None:
    runs = suite.fig9_runs(s)
    fig, ax = plt.subplots(figsize=(6, 6))
    ref_drawn = False
    for c in CONTROLLERS[::-1]:  # the cascade last, on top
        a = res.arrays(runs[c])
        if a is None:
            continue
        if not ref_drawn:
            ax.plot(a["p_ref"][:, 1], -a["p_ref"][:, 2], "k:", label="reference")
            ref_drawn = True
        ax.plot(a["p"][:, 1], -a["p"][:, 2], STYLES[c], color=COLOURS[c], label=c)
    if not ref_drawn:
        _missing(ax, "Fig. 9")
    ax.set_xlabel("y [m]")
    ax.set_ylabel("altitude −z [m]")
    ax.set_aspect("equal")
    ax.grid(True, alpha=0.3)
    _legend(ax)
    ax.set_title(f"Fig. 9: rectangle in the Y-Z plane ({s.rectangle_duration:g} s)")
    _save(fig, path)


PLOTS: dict[str, Callable[[Settings, Results, Path], None]] = {
    "fig3": fig3, "fig4": fig4, "fig5": fig5, "fig6": fig6, "fig7": fig7, "fig8": fig8, "fig9": fig9}
FILES = {"fig3": "fig3-step.png", "fig4": "fig4-difference.png", "fig5": "fig5-disturbed-steps.png",
         "fig6": "fig6-torques.png", "fig7": "fig7-mse-vs-sigma.png", "fig8": "fig8-mse-vs-hp.png",
         "fig9": "fig9-rectangle.png"}


def draw(name: str, s: Settings, res: Results, out: Path) -> Path | None:
    """Draw figure ``name`` into ``out``; None for a table (Table 2 lives in the report)."""
    if name not in PLOTS:
        return None
    path = out / FILES[name]
    PLOTS[name](s, res, path)
    return path
