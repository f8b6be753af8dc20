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
MIN_SPAN_M = 0.1  #: m, the least span of a position axis (Fig. 3's x stays at 0 up to float noise)


def _save(fig: Any, path: Path) -> None:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _legend(ax: Any) -> None:
    if ax.get_legend_handles_labels()[0]:  # nothing drawn (every run failed): no legend
        ax.legend(fontsize=8)


def _min_span(ax: Any, span: float) -> None:
    """At least ``span`` on the y axis, centred on what is drawn (an axis that stays put shows no float noise)."""
    lo, hi = ax.get_ylim()
    if hi - lo < span:
        mid = (lo + hi) / 2
        ax.set_ylim(mid - span / 2, mid + span / 2)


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
        _min_span(ax, MIN_SPAN_M)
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
    fig, axs = plt.subplots(3, 1, figsize=(7, 8), sharex=True)
    panels = ((axs[0], 0, 1.0, "x [m]"), (axs[1], 1, 1.0, "y [m]"), (axs[2], 2, -1.0, "altitude −z [m]"))
    ref: dict[str, np.ndarray] | None = None
    for layer, c in enumerate(("monolithic", "cascade")):  # the cascade's band and traces over the monolithic's
        traces = [a for a in (res.arrays(r) for (cc, _), r in runs.items() if cc == c) if a is not None]
        if not traces:
            continue
        ref = traces[0]
        t, P = traces[0]["t"], np.array([a["p"] for a in traces])
        for ax, i, sign, _ in panels:
            v = sign * P[:, :, i]
            ax.fill_between(t, v.min(axis=0), v.max(axis=0), color=COLOURS[c], alpha=0.25, lw=0, zorder=2 * layer)
            for row in v:
                ax.plot(t, row, color=COLOURS[c], lw=0.4, alpha=0.6, zorder=2 * layer + 1)
        axs[0].plot([], [], color=COLOURS[c], label=f"{c} ({len(traces)} runs)")
    for ax, i, sign, label in panels:
        if ref is not None:
            ax.plot(ref["t"], sign * ref["p_ref"][:, i], "k:", zorder=5)
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
        _min_span(ax, MIN_SPAN_M)
    axs[-1].set_xlabel("t [s]")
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


def _medians(ax: Any, rows: list[dict[str, Any]], x: list[float]) -> None:
    """Median MSE with its interquartile range, both controllers."""
    for c in CONTROLLERS:
        med = np.array([np.nan if r[c]["median"] is None else r[c]["median"] for r in rows], dtype=float)
        q1 = np.array([np.nan if r[c]["q1"] is None else r[c]["q1"] for r in rows], dtype=float)
        q3 = np.array([np.nan if r[c]["q3"] is None else r[c]["q3"] for r in rows], dtype=float)
        ax.errorbar(x, med, yerr=[med - q1, q3 - med], color=COLOURS[c], marker="o", capsize=3, label=c)
    ax.set_ylabel("MSE [cm²] (median, IQR)")
    ax.set_yscale("log")
    ax.grid(True, alpha=0.3)
    _legend(ax)


def latency(s: Settings, res: Results, path: Path) -> None:
    n = suite.latency_numbers(s, res)
    fig, axs = plt.subplots(1, 2, figsize=(9, 4), sharey=True)
    _medians(axs[0], n["rows"]["delay"], [r["value"] * 1e3 for r in n["rows"]["delay"]])
    axs[0].set_xlabel("reference delay [ms]")
    _medians(axs[1], n["rows"]["loss"], [r["value"] for r in n["rows"]["loss"]])
    axs[1].set_xlabel("reference loss (probability, no delay)")
    fig.suptitle(f"Ours: step MSE vs. the position -> attitude link, σ = {n['sigma']:g} rad/s², {n['seeds']} seeds")
    _save(fig, path)


def inner(s: Settings, res: Results, path: Path) -> None:
    n = suite.inner_numbers(s, res)
    labels = list(dict.fromkeys(r["attitude"] for r in n["rows"]))
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for j, h in enumerate(s.inner_h_ps):
        rows = [r for r in n["rows"] if r["h_p"] == h]
        x = np.arange(len(rows)) + 0.1 * (j - (len(s.inner_h_ps) - 1) / 2)
        ratio = np.array([np.nan if r["paired"]["ratio_median"] is None else r["paired"]["ratio_median"]
                          for r in rows], dtype=float)
        lo = np.array([np.nan if r["paired"]["ci95"][0] is None else r["paired"]["ci95"][0] for r in rows])
        hi = np.array([np.nan if r["paired"]["ci95"][1] is None else r["paired"]["ci95"][1] for r in rows])
        ax.errorbar(x, ratio, yerr=[ratio - lo, hi - ratio], marker="o", capsize=3, ls="none", label=f"h_p {h:g} s")
    ax.axhline(1.0, color="k", lw=0.8)
    ax.axhline(suite.effect.DISTINCT, color="k", lw=0.8, ls=":", label="distinct")
    ax.set_xticks(np.arange(len(labels)), labels)
    ax.set_xlabel("attitude stage of the cascade")
    ax.set_ylabel("monolithic / cascade MSE per seed (median, 95 %)")
    ax.grid(True, alpha=0.3, axis="y")
    _legend(ax)
    ax.set_title(f"Ours: the cascade's gain at short h_p vs. its inner loop, σ = {n['sigma']:g} rad/s²")
    _save(fig, path)


PLOTS: dict[str, Callable[[Settings, Results, Path], None]] = {
    "fig3": fig3, "fig4": fig4, "fig5": fig5, "fig6": fig6, "fig7": fig7, "fig8": fig8, "fig9": fig9,
    "latency": latency, "inner": inner}
FILES = {"fig3": "fig3-step.png", "fig4": "fig4-difference.png", "fig5": "fig5-disturbed-steps.png",
         "fig6": "fig6-torques.png", "fig7": "fig7-mse-vs-sigma.png", "fig8": "fig8-mse-vs-hp.png",
         "fig9": "fig9-rectangle.png", "latency": "ours-latency.png", "inner": "ours-inner-loop.png"}


def draw(name: str, s: Settings, res: Results, out: Path) -> Path | None:
    """Draw figure ``name`` into ``out``; None for a table (Table 2 lives in the report)."""
    if name not in PLOTS:
        return None
    path = out / FILES[name]
    PLOTS[name](s, res, path)
    return path
