"""The paper's experiments (section 6, Table 2): which runs each figure needs, and its numbers.

Each figure (:data:`FIGURES`) maps its settings to a dict of labelled runs (:class:`PaperRun`),
reads the stored outcomes of those runs into plain numbers, and states the paper's claims
next to ours (:class:`Claim`). Figures that need the same run share it: the key is the run,
not the figure (Fig. 3, 4 share their pair; Fig. 5 is Fig. 7's column at ``sigma_mc``, and
Fig. 8's column at the configured ``h_p``).

Settings (docs/paper.md): the **full** suite is the paper's (50 seeds per point, 200 runs per
controller for Table 2, the scenarios' own durations); ``--quick`` keeps every figure with
3 seeds, h_p 0.3 and 0.15 s for Fig. 8, 3 Table 2 runs, a 2.5 s step and 7 s of the rectangle.
A disturbance-free run does not depend on its seed, so a sigma = 0 point is one run per
controller, not one per seed.

Numbers that are measured (compute times) sit under keys named ``measured``; everything else
is a deterministic function of the runs' specifications and the code.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from foundation import scenarios
from foundation.config import Config
from foundation.errors import UsageError
from foundation.runargs import CONTROLLERS, Controller, RunSpec
from foundation.stats import summary
from quadcascade.bench import PAPER_TABLE2
from quadcascade.paper.spec import PaperRun, paper_solvers, solvers
from quadcascade.paper.store import Store

TRACE_DT = 0.01  #: s, spacing of the stored positions of the Monte-Carlo runs (plots only; MSEs use every tick)
MEASURED = "measured"  #: the key under which compute times (not deterministic) are reported
STAGES = ("monolithic", "cascade position", "cascade attitude")  #: Table 2's rows

# readings of docs/conventions.md (and docs/paper.md) the comparisons depend on
R_MSE = "conventions: MSE (eq. 12)"
R_DIST = "conventions: Disturbance (eq. 13-14)"
R_RESAMPLE = "conventions: Resampling (eq. 8)"
R_RTI = "conventions: The attitude RTI; paper.md: Fig. 6"
R_SCEN = "conventions: Scenarios"
R_TIME = "conventions: Time; paper.md: Table 2"
R_HP = "conventions: Disturbance (eq. 13-14); paper.md: Fig. 8"


@dataclass(frozen=True)
class Settings:
    """What the suite flies (the full suite is the paper's; ``quick`` a reduced one for CI)."""

    suite: str  #: "full" or "quick"
    config: Config  #: Table 1 unless --config; the position solver is the suite's "default solver"
    step_duration: float  #: s
    rectangle_duration: float  #: s
    seeds: int  #: seeds per Monte-Carlo point (Fig. 5, 7, 8)
    sigmas: tuple[float, ...]  #: rad/s^2, Fig. 7
    sigma_mc: float  #: rad/s^2, Fig. 5 and Fig. 8
    h_ps: tuple[float, ...]  #: s, Fig. 8 (N_p scaled to keep the configured horizon N_p h_p)
    table2_runs: int  #: disturbance-free step runs per controller and solver
    table2_configs: tuple[tuple[str, Config], ...]  #: (solvers, config): the paper's solvers and the configured

    @property
    def horizon_s(self) -> float:
        return self.config.position.N * self.config.position.h

    def to_dict(self) -> dict[str, Any]:
        return {"suite": self.suite, "solvers": solvers(self.config), "h_p": self.config.position.h,
                "N_p": self.config.position.N, "step_duration_s": self.step_duration,
                "rectangle_duration_s": self.rectangle_duration, "seeds": self.seeds, "sigmas": list(self.sigmas),
                "sigma_mc": self.sigma_mc, "h_ps": list(self.h_ps), "table2_runs": self.table2_runs,
                "table2_solvers": [label for label, _ in self.table2_configs]}


def make_settings(config: Config, *, quick: bool = False, seeds: int | None = None,
                  sigmas: Sequence[float] | None = None) -> Settings:
    """The full (or quick) suite for ``config``; ``seeds`` / ``sigmas`` override those of Fig. 5, 7, 8."""
    n = (3 if quick else 50) if seeds is None else seeds
    if n < 1:
        raise UsageError(f"--seeds {n} must be >= 1")
    default = (0.0, 20.0, 40.0) if quick else (0.0, 5.0, 10.0, 20.0, 40.0)
    sig = tuple(float(v) for v in (default if sigmas is None else sigmas))
    if not sig or any(not (math.isfinite(v) and v >= 0) for v in sig):
        raise UsageError(f"--sigmas {list(sig)} must be finite numbers >= 0 (rad/s^2)")
    s = Settings(suite="quick" if quick else "full", config=config,
                 step_duration=2.5 if quick else scenarios.get("step").duration,
                 rectangle_duration=7.0 if quick else scenarios.get("rectangle").duration,
                 seeds=n, sigmas=tuple(sorted(set(sig))), sigma_mc=20.0,
                 h_ps=(0.3, 0.15) if quick else (0.3, 0.2, 0.1, 0.05), table2_runs=3 if quick else 200,
                 table2_configs=tuple({solvers(c): c for c in (paper_solvers(config), config)}.items()))
    for h in s.h_ps:
        hp_config(s, h)  # a h_p the config cannot sample fails here, before anything runs
    return s


def hp_config(s: Settings, h_p: float) -> Config:
    """The config with position sampling time ``h_p`` and N_p scaled to keep the horizon (Fig. 8)."""
    return s.config.replace(position={"h": h_p, "N": max(1, round(s.horizon_s / h_p))})


def _run(s: Settings, scenario: str, controller: Controller, *, duration: float, sigma: float = 0.0, seed: int = 0,
         config: Config | None = None, rep: int = 0, trace_dt: float = TRACE_DT, controls: bool = False) -> PaperRun:
    spec = RunSpec(scenario=scenario, controller=controller, duration=duration, sigma=sigma, seed=seed,
                   config=s.config if config is None else config)
    return PaperRun(spec, rep=rep, trace_dt=trace_dt, controls=controls)


def _seeds(s: Settings, sigma: float) -> range:
    """The seeds of a Monte-Carlo point; a disturbance-free run does not depend on its seed."""
    return range(s.seeds) if sigma > 0 else range(1)


# -- the runs of each figure ------------------------------------------------------------------------
def pair_runs(s: Settings) -> dict[Any, PaperRun]:
    """Fig. 3 and 4: the disturbance-free step, both controllers, every tick stored."""
    return {c: _run(s, "step", c, duration=s.step_duration, trace_dt=s.config.sim.dt) for c in CONTROLLERS}


def fig5_runs(s: Settings) -> dict[Any, PaperRun]:
    return {(c, seed): _run(s, "step", c, duration=s.step_duration, sigma=s.sigma_mc, seed=seed)
            for c in CONTROLLERS for seed in _seeds(s, s.sigma_mc)}


def fig6_runs(s: Settings) -> dict[Any, PaperRun]:
    """One of Fig. 5's disturbed steps (seed 0), with the controls of both stages."""
    return {"cascade": _run(s, "step", "cascade", duration=s.step_duration, sigma=s.sigma_mc, controls=True)}


def fig7_runs(s: Settings) -> dict[Any, PaperRun]:
    return {(sigma, c, seed): _run(s, "step", c, duration=s.step_duration, sigma=sigma, seed=seed)
            for sigma in s.sigmas for c in CONTROLLERS for seed in _seeds(s, sigma)}


def fig8_runs(s: Settings) -> dict[Any, PaperRun]:
    return {(h, c, seed): _run(s, "step", c, duration=s.step_duration, sigma=s.sigma_mc, seed=seed,
                               config=hp_config(s, h))
            for h in s.h_ps for c in CONTROLLERS for seed in _seeds(s, s.sigma_mc)}


def table2_runs(s: Settings) -> dict[Any, PaperRun]:
    """The repetitions, the controllers interleaved (the order they are flown in: they share the machine alike)."""
    return {(label, c, rep): _run(s, "step", c, duration=s.step_duration, rep=rep, config=cfg)
            for label, cfg in s.table2_configs for rep in range(s.table2_runs) for c in CONTROLLERS}


def fig9_runs(s: Settings) -> dict[Any, PaperRun]:
    return {c: _run(s, "rectangle", c, duration=s.rectangle_duration) for c in CONTROLLERS}


# -- reading the store ------------------------------------------------------------------------------
class Results:
    """The stored outcomes of the suite's runs."""

    def __init__(self, store: Store) -> None:
        self.store = store

    def metrics(self, run: PaperRun) -> dict[str, Any] | None:
        """The run's metrics (with its verdict), or None if it failed or never ran."""
        rec = self.store.record(run.key)
        return rec["metrics"] if rec is not None and self.store.done(run.key) else None

    def arrays(self, run: PaperRun) -> dict[str, np.ndarray] | None:
        return self.store.arrays(run.key) if self.store.done(run.key) else None

    def wall_s(self, run: PaperRun) -> float:
        rec = self.store.record(run.key)
        return float(rec.get("wall_s", 0.0)) if rec is not None else 0.0

    def verdicts(self, runs: Mapping[Any, PaperRun]) -> dict[str, Any]:
        """How many of ``runs`` are ok, not ok (by most severe reason) and failed (no outcome)."""
        ok, missing = 0, 0
        not_ok: dict[str, int] = {}
        for run in {r.key: r for r in runs.values()}.values():
            m = self.metrics(run)
            if m is None:
                missing += 1
            elif m["verdict"]["ok"]:
                ok += 1
            else:
                kind = m["verdict"]["reasons"][0]["kind"]
                not_ok[kind] = not_ok.get(kind, 0) + 1
        return {"ok": ok, "not_ok": not_ok, "failed": missing}

    def distribution(self, runs: Sequence[PaperRun], key: str = "mse_cm2") -> dict[str, Any]:
        """The summary of ``key`` over the finished ones of ``runs`` (with the values, in run order)."""
        values = [m[key] for m in map(self.metrics, runs) if m is not None]
        return {**summary(values), "values": values, "failed": len(runs) - len(values)}


# -- claims -----------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Claim:
    """One claim of the paper next to our number; ``holds`` is None where the paper states no test."""

    figure: str
    claim: str
    paper: str
    ours: str
    setting: str
    reading: str
    holds: bool | None


def _f(v: Any, fmt: str = ".1f") -> str:
    return "n/a" if v is None or (isinstance(v, float) and not math.isfinite(v)) else format(v, fmt)


def _step_setting(s: Settings, sigma: float | str, extra: str = "") -> str:
    p = s.config.position
    return (f"step, σ = {sigma} rad/s², {s.step_duration:g} s, {solvers(s.config)}, h_p = {p.h:g} s, N_p = {p.N}"
            + (f", {extra}" if extra else ""))


def _monotone(seq: Sequence[float | None], rising: bool) -> bool | None:
    vals = [v for v in seq if v is not None]
    if len(vals) < 2 or len(vals) != len(seq):
        return None
    return all((b >= a) if rising else (b <= a) for a, b in itertools.pairwise(vals))


# -- Fig. 3 / 4: the disturbance-free step ----------------------------------------------------------
def fig3_numbers(s: Settings, res: Results) -> dict[str, Any]:
    ms = {c: res.metrics(r) for c, r in pair_runs(s).items()}
    return {"mse_cm2": {c: m and m["mse_cm2"] for c, m in ms.items()},
            "sq_dist_cm2": {c: m and m["sq_dist_cm2"] for c, m in ms.items()},
            "verdicts": res.verdicts(pair_runs(s))}


def fig3_claims(s: Settings, n: dict[str, Any]) -> list[Claim]:
    mse, sq = n["mse_cm2"], n["sq_dist_cm2"]
    holds = None if None in sq.values() else abs(sq["cascade"] - sq["monolithic"]) <= 0.01 * sq["monolithic"]
    return [Claim("Fig. 3", "both controllers' step responses are almost identical (their MSEs agree within 1 %)",
                  "MSE 179 cm² (cascade), 180 cm² (monolithic)",
                  f"MSE {_f(mse['cascade'], '.2f')} / {_f(mse['monolithic'], '.2f')} cm²; mean squared distance "
                  f"{_f(sq['cascade'])} / {_f(sq['monolithic'])} cm² (cascade / monolithic)",
                  _step_setting(s, 0), R_MSE, holds)]


def fig4_numbers(s: Settings, res: Results) -> dict[str, Any]:
    arrays = {c: res.arrays(r) for c, r in pair_runs(s).items()}
    a, b = arrays["monolithic"], arrays["cascade"]
    if a is None or b is None:
        return {"max_diff_cm": None, "max_diff_axis_cm": None, "verdicts": res.verdicts(pair_runs(s))}
    d = (a["p"] - b["p"]) * 100  # p_mono - p_casc at every tick, cm
    return {"max_diff_cm": float(np.max(np.linalg.norm(d, axis=1))),
            "max_diff_axis_cm": {ax: float(np.max(np.abs(d[:, i]))) for i, ax in enumerate("xyz")},
            "step_m": scenarios.STEP_SIZE, "verdicts": res.verdicts(pair_runs(s))}


def fig4_claims(s: Settings, n: dict[str, Any]) -> list[Claim]:
    d = n["max_diff_cm"]
    return [Claim("Fig. 4", "the difference p_mono − p_casc stays below 1.5 cm (1.5 % of the 1 m step)",
                  "≤ 1.5 cm", f"max |p_mono − p_casc| = {_f(d, '.2g')} cm", _step_setting(s, 0), R_RESAMPLE,
                  None if d is None else d <= 1.5)]


# -- Fig. 5: disturbed steps ------------------------------------------------------------------------
def fig5_numbers(s: Settings, res: Results) -> dict[str, Any]:
    runs = fig5_runs(s)
    out: dict[str, Any] = {"sigma": s.sigma_mc, "seeds": len(_seeds(s, s.sigma_mc))}
    for c in CONTROLLERS:
        mine = [r for (cc, _), r in runs.items() if cc == c]
        traces = [a["p"] for a in map(res.arrays, mine) if a is not None]
        band = (np.max(traces, axis=0) - np.min(traces, axis=0)) * 100 if traces else None
        out[c] = {"mse_cm2": res.distribution(mine),
                  "range_cm": None if band is None else {ax: {"max": float(band[:, i].max()),
                                                             "mean": float(band[:, i].mean())}
                                                        for i, ax in enumerate("xyz")}}
    out["verdicts"] = res.verdicts(runs)
    return out


def fig5_claims(s: Settings, n: dict[str, Any]) -> list[Claim]:
    c, m = n["cascade"], n["monolithic"]
    mc, mm = c["mse_cm2"]["median"], m["mse_cm2"]["median"]
    bc = c["range_cm"] and c["range_cm"]["y"]["max"]
    bm = m["range_cm"] and m["range_cm"]["y"]["max"]
    holds = None if None in (mc, mm, bc, bm) else (mc < mm and bc < bm)
    return [Claim("Fig. 5", "under random disturbances the cascade tracks the step better: its trajectories "
                  "spread less (covered range per time step) and its MSE is lower",
                  "qualitative (50 trajectories per controller, σ = 0.001 rad/s)",
                  f"median MSE {_f(mc)} vs. {_f(mm)} cm²; widest range of y over the seeds {_f(bc)} vs. "
                  f"{_f(bm)} cm (cascade vs. monolithic)",
                  _step_setting(s, _f(s.sigma_mc, "g"), f"{n['seeds']} seeds"), R_DIST, holds)]


# -- Fig. 6: torques of both stages -----------------------------------------------------------------
def fig6_numbers(s: Settings, res: Results) -> dict[str, Any]:
    run = fig6_runs(s)["cascade"]
    a = res.arrays(run)
    if a is None:
        return {"rms_diff_mNm": None, "peak_position_mNm": None, "peak_attitude_mNm": None,
                "verdicts": res.verdicts(fig6_runs(s))}
    tau_att, tau_pos = a["U"][:, 1:] * 1e3, held(a["t_position"], a["U_position"], a["t_u"])[:, 1:] * 1e3
    axes = ("roll", "pitch", "yaw")
    return {"rms_diff_mNm": {ax: float(np.sqrt(np.mean((tau_att[:, i] - tau_pos[:, i]) ** 2)))
                             for i, ax in enumerate(axes)},
            "peak_position_mNm": {ax: float(np.max(np.abs(tau_pos[:, i]))) for i, ax in enumerate(axes)},
            "peak_attitude_mNm": {ax: float(np.max(np.abs(tau_att[:, i]))) for i, ax in enumerate(axes)},
            "position_solves": len(a["t_position"]), "verdicts": res.verdicts(fig6_runs(s))}


def held(t_knots: np.ndarray, values: np.ndarray, t: np.ndarray) -> np.ndarray:
    """``values[k]`` held from ``t_knots[k]`` until the next knot, sampled at ``t`` (t >= t_knots[0])."""
    idx = np.searchsorted(t_knots, t + 1e-12, side="right") - 1
    return values[np.clip(idx, 0, len(values) - 1)]


def fig6_claims(s: Settings, n: dict[str, Any]) -> list[Claim]:
    rms, peak = n["rms_diff_mNm"], n["peak_position_mNm"]
    ours = "n/a" if rms is None else (
        "RMS(τ_att − τ_pos) roll / pitch / yaw = " + " / ".join(_f(rms[a], ".3g") for a in ("roll", "pitch", "yaw"))
        + " mN m; peak |τ_pos| = " + " / ".join(_f(peak[a], ".3g") for a in ("roll", "pitch", "yaw")) + " mN m")
    return [Claim("Fig. 6", "the position stage's torques are the attitude stage's reference; between position "
                  "samples the attitude stage departs from them to counter the disturbance", "qualitative (one step)",
                  ours, _step_setting(s, _f(s.sigma_mc, "g"), "cascade, seed 0"), R_RTI, None)]


# -- Fig. 7: MSE vs. sigma --------------------------------------------------------------------------
def fig7_numbers(s: Settings, res: Results) -> dict[str, Any]:
    runs = fig7_runs(s)
    rows = [{"sigma": sigma, **{c: res.distribution([r for (sg, cc, _), r in runs.items() if sg == sigma and cc == c])
                                for c in CONTROLLERS}}
            for sigma in s.sigmas]
    return {"seeds": s.seeds, "rows": rows, "verdicts": res.verdicts(runs)}


def fig7_claims(s: Settings, n: dict[str, Any]) -> list[Claim]:
    rows = n["rows"]
    med = {c: [r[c]["median"] for r in rows] for c in CONTROLLERS}
    rising = [_monotone(med[c], rising=True) for c in CONTROLLERS]
    last = rows[-1]
    mc, mm = last["cascade"]["median"], last["monolithic"]["median"]
    series = "; ".join(f"σ {r['sigma']:g}: {_f(r['monolithic']['median'])} / {_f(r['cascade']['median'])}"
                       for r in rows)
    setting = _step_setting(s, ", ".join(f"{v:g}" for v in s.sigmas), f"{s.seeds} seeds (1 at σ = 0)")
    return [Claim("Fig. 7", "both controllers perform worse as the disturbance grows (median MSE rises with σ)",
                  "qualitative", f"median MSE monolithic / cascade [cm²]: {series}", setting, R_DIST,
                  None if None in rising else all(bool(x) for x in rising)),
            Claim("Fig. 7", "at the largest disturbance the cascade's median MSE is about half the monolithic's",
                  "380 cm² (monolithic) vs. 185 cm² (cascade): ratio 2.05",
                  f"{_f(mm)} vs. {_f(mc)} cm² at σ = {last['sigma']:g} rad/s²: ratio "
                  f"{_f(mm / mc if mm is not None and mc else None, '.2f')}",
                  setting, R_DIST, None if None in (mc, mm) else mc < mm)]


# -- Fig. 8: MSE vs. h_p ----------------------------------------------------------------------------
def fig8_numbers(s: Settings, res: Results) -> dict[str, Any]:
    runs = fig8_runs(s)
    rows = [{"h_p": h, "N_p": hp_config(s, h).position.N,
             **{c: res.distribution([r for (hh, cc, _), r in runs.items() if hh == h and cc == c])
                for c in CONTROLLERS}}
            for h in s.h_ps]
    return {"sigma": s.sigma_mc, "seeds": len(_seeds(s, s.sigma_mc)), "horizon_s": s.horizon_s, "rows": rows,
            "verdicts": res.verdicts(runs)}


def fig8_claims(s: Settings, n: dict[str, Any]) -> list[Claim]:
    rows = sorted(n["rows"], key=lambda r: -r["h_p"])  # decreasing h_p
    med = {c: [r[c]["median"] for r in rows] for c in CONTROLLERS}
    falling = [_monotone(med[c], rising=False) for c in CONTROLLERS]
    series = "; ".join(f"h_p {r['h_p']:g} s: {_f(r['monolithic']['median'])} / {_f(r['cascade']['median'])}"
                       for r in rows)
    better = [None if None in (r["cascade"]["median"], r["monolithic"]["median"])
              else r["cascade"]["median"] < r["monolithic"]["median"] for r in rows]
    setting = (f"step, σ = {n['sigma']:g} rad/s², {s.step_duration:g} s, {solvers(s.config)}, "
               f"N_p h_p = {n['horizon_s']:g} s, {n['seeds']} seeds")
    return [Claim("Fig. 8", "the tracking error falls as h_p decreases, for both controllers", "qualitative "
                  "(σ = 1e-4 rad/s²)", f"median MSE monolithic / cascade [cm²]: {series}", setting, R_HP,
                  None if None in falling else all(bool(x) for x in falling)),
            Claim("Fig. 8", "the cascade gains distinctly over the monolithic controller (it corrects between "
                  "position samples): lower median MSE at every h_p", "qualitative",
                  "cascade lower at h_p = " + (", ".join(f"{r['h_p']:g}" for r, b in zip(rows, better, strict=True)
                                                         if b) or "none") + " s",
                  setting, R_HP, None if None in better else all(bool(b) for b in better))]


# -- Table 2: compute times -------------------------------------------------------------------------
def table2_numbers(s: Settings, res: Results) -> dict[str, Any]:
    runs = table2_runs(s)
    out: dict[str, Any] = {"runs": s.table2_runs, "paper_ms": {k: dict(zip(("median", "q1", "q3", "min", "max"), v,
                                                                          strict=True))
                                                              for k, v in PAPER_TABLE2.items()}, "solvers": {}}
    for solver, _ in s.table2_configs:
        mine = {c: [r for (sv, cc, _), r in runs.items() if sv == solver and cc == c] for c in CONTROLLERS}
        arrays = {c: [a for a in map(res.arrays, rs) if a is not None] for c, rs in mine.items()}
        times = {"monolithic": [a["solve_ms_position"] for a in arrays["monolithic"]],
                 "cascade position": [a["solve_ms_position"] for a in arrays["cascade"]],
                 "cascade attitude": [a["solve_ms_attitude"] for a in arrays["cascade"]]}
        stats = {k: summary(np.concatenate(v) if v else []) for k, v in times.items()}
        pos, mono = stats["cascade position"]["median"], stats["monolithic"]["median"]
        first = {k: (sum(int(np.argmax(t) == 0) for t in times[k]) / len(times[k]) if times[k] else None)
                 for k in ("monolithic", "cascade position")}
        out["solvers"][solver] = {
            "mse_cm2": {c: res.distribution(rs)["median"] for c, rs in mine.items()},
            "verdicts": res.verdicts({k: r for k, r in runs.items() if k[0] == solver}),
            MEASURED: {"solve_ms": stats, "slowest_is_first": first,
                       "position_over_monolithic": pos / mono if pos is not None and mono else None}}
    return out


def table2_claims(s: Settings, n: dict[str, Any]) -> list[Claim]:
    out = []
    for solver, v in n["solvers"].items():
        m = v[MEASURED]
        st, ratio = m["solve_ms"], m["position_over_monolithic"]
        att = st["cascade attitude"]
        setting = f"{n['runs']} disturbance-free steps per controller, {s.step_duration:g} s, {solver}"
        out += [
            Claim(f"Table 2, {solver}", "the cascade's position stage costs as much as the monolithic controller "
                  "(median ratio within 0.8-1.25)", "32.555 vs. 32.959 ms: ratio 0.99",
                  f"{_f(st['cascade position']['median'], '.3f')} vs. {_f(st['monolithic']['median'], '.3f')} ms: "
                  f"ratio {_f(ratio, '.2f')}", setting, R_TIME, None if ratio is None else 0.8 <= ratio <= 1.25),
            Claim(f"Table 2, {solver}", "the attitude RTI generally takes less than a millisecond (Q3 < 1 ms)",
                  "median 0.801 ms, Q3 0.823 ms, max 8.295 ms",
                  f"median {_f(att['median'], '.3f')} ms, Q3 {_f(att['q3'], '.3f')} ms, max {_f(att['max'], '.3f')} ms",
                  setting, R_TIME, None if att["q3"] is None else att["q3"] < 1.0),
            Claim(f"Table 2, {solver}", "the maximum times are those of the first iteration (the cold start): the "
                  "slowest solve of most runs is their first", "stated",
                  "first solve slowest in " + " / ".join(
                      "n/a" if m["slowest_is_first"][k] is None else f"{m['slowest_is_first'][k] * 100:.0f} %"
                      for k in ("monolithic", "cascade position")) + " of the runs (monolithic / cascade position)",
                  setting, R_TIME, None if None in m["slowest_is_first"].values()
                  else min(m["slowest_is_first"].values()) > 0.5)]
    return out


# -- Fig. 9: the rectangle --------------------------------------------------------------------------
def fig9_numbers(s: Settings, res: Results) -> dict[str, Any]:
    ms = {c: res.metrics(r) for c, r in fig9_runs(s).items()}
    return {"duration_s": s.rectangle_duration, "mse_cm2": {c: m and m["mse_cm2"] for c, m in ms.items()},
            "sq_dist_cm2": {c: m and m["sq_dist_cm2"] for c, m in ms.items()},
            "verdict": {c: (m["verdict"] if m else None) for c, m in ms.items()},
            "verdicts": res.verdicts(fig9_runs(s))}


def fig9_claims(s: Settings, n: dict[str, Any]) -> list[Claim]:
    mse, v = n["mse_cm2"], n["verdict"]["cascade"]
    return [Claim("Fig. 9", "the cascade tracks the 4 m x 4 m rectangle stably", "MSE 251.01 cm²",
                  f"MSE {_f(mse['cascade'], '.2f')} cm² (monolithic {_f(mse['monolithic'], '.2f')}); cascade "
                  f"verdict {'ok' if v and v['ok'] else 'NOT OK' if v else 'n/a'}",
                  f"rectangle, σ = 0, {s.rectangle_duration:g} s, {solvers(s.config)}", R_SCEN,
                  None if v is None else bool(v["ok"]))]


@dataclass(frozen=True)
class FigureDef:
    name: str
    title: str
    runs: Callable[[Settings], dict[Any, PaperRun]]
    numbers: Callable[[Settings, Results], dict[str, Any]]
    claims: Callable[[Settings, dict[str, Any]], list[Claim]]


FIGURES: dict[str, FigureDef] = {f.name: f for f in (
    FigureDef("fig3", "Fig. 3: step responses of both controllers, no disturbance", pair_runs, fig3_numbers,
              fig3_claims),
    FigureDef("fig4", "Fig. 4: difference between the two step responses", pair_runs, fig4_numbers, fig4_claims),
    FigureDef("fig5", "Fig. 5: disturbed steps, every seed, and the range covered per time step", fig5_runs,
              fig5_numbers, fig5_claims),
    FigureDef("fig6", "Fig. 6: torques of the position and the attitude stage for one step", fig6_runs,
              fig6_numbers, fig6_claims),
    FigureDef("fig7", "Fig. 7: MSE distributions vs. the disturbance sigma", fig7_runs, fig7_numbers, fig7_claims),
    FigureDef("fig8", "Fig. 8: MSE distributions vs. the position sampling time h_p", fig8_runs, fig8_numbers,
              fig8_claims),
    FigureDef("table2", "Table 2: compute time per control-loop iteration", table2_runs, table2_numbers,
              table2_claims),  # a table: in the report, no figure
    FigureDef("fig9", "Fig. 9: the rectangle", fig9_runs, fig9_numbers, fig9_claims),
)}


def select(only: str | None) -> list[str]:
    """The figures named in ``--only`` (comma-separated), in the paper's order; all of them for None."""
    if only is None:
        return list(FIGURES)
    names = [n.strip() for n in only.split(",") if n.strip()]
    unknown = [n for n in names if n not in FIGURES]
    if unknown or not names:
        raise UsageError(f"--only {only!r}: unknown figure {unknown[0] if unknown else '(none)'}; "
                         f"known: {', '.join(FIGURES)}")
    return [n for n in FIGURES if n in names]
