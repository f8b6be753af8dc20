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
from quadcascade.paper import effect
from quadcascade.paper.spec import MC_SEEDS, PaperRun, paper_solvers, solvers
from quadcascade.paper.store import Store

NOTHING = "there is no finished run to judge"  #: what a paragraph of ours says without runs
CONFIGURED = "as configured"  #: the inner-loop figure's label of the configured attitude stage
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


#: Table 2's repetitions per controller and solver set in the full suite (the paper: 200). Enough for what its
#: claims test, the cascade position / monolithic ratio of the medians (0.8-1.25) and the attitude stage's Q3 (< 1
#: ms), to be settled by their 95 % intervals over the repetitions: from the first n of a 200-repetition suite
#: (``python -m quadcascade.paper.precision``), docs/paper.md "The suite's cost"
TABLE2_RUNS = 40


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
    ours_seeds: int  #: seeds per point of our own figures (latency, inner loop)
    delays: tuple[float, ...]  #: s, the latency figure's reference delays
    losses: tuple[float, ...]  #: the latency figure's reference losses (no delay)
    inner_h_ps: tuple[float, ...]  #: s, the inner-loop figure's short h_p
    inner: tuple[tuple[str, tuple[tuple[str, Any], ...]], ...]  #: (label, [attitude] overrides) of the inner loop

    @property
    def horizon_s(self) -> float:
        return self.config.position.N * self.config.position.h

    def to_dict(self) -> dict[str, Any]:
        return {"suite": self.suite, "solvers": solvers(self.config), "h_p": self.config.position.h,
                "N_p": self.config.position.N, "step_duration_s": self.step_duration,
                "rectangle_duration_s": self.rectangle_duration, "seeds": self.seeds, "sigmas": list(self.sigmas),
                "sigma_mc": self.sigma_mc, "h_ps": list(self.h_ps), "table2_runs": self.table2_runs,
                "table2_solvers": [label for label, _ in self.table2_configs], "ours_seeds": self.ours_seeds,
                "delays_ms": [d * 1e3 for d in self.delays], "losses": list(self.losses),
                "inner_h_ps": list(self.inner_h_ps), "inner": {label: dict(v) for label, v in self.inner}}


def make_settings(config: Config, *, quick: bool = False, seeds: int | None = None,
                  sigmas: Sequence[float] | None = None) -> Settings:
    """The full (or quick) suite for ``config``; ``seeds`` / ``sigmas`` override those of Fig. 5, 7, 8."""
    n = (3 if quick else MC_SEEDS) if seeds is None else seeds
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
                 h_ps=(0.3, 0.15) if quick else (0.3, 0.2, 0.1, 0.05), table2_runs=3 if quick else TABLE2_RUNS,
                 table2_configs=tuple({solvers(c): c for c in (paper_solvers(config), config)}.items()),
                 ours_seeds=min(n, 3 if quick else 20), delays=(0.0, 0.05) if quick else (0.0, 0.02, 0.05, 0.1, 0.2),
                 losses=(0.3,) if quick else (0.1, 0.3, 0.5), inner_h_ps=(0.15,) if quick else (0.1, 0.05),
                 inner=inner_variants(config, quick))
    for h in s.h_ps + s.inner_h_ps:
        hp_config(s, h)  # a h_p the config cannot sample fails here, before anything runs
    return s


def inner_variants(config: Config, quick: bool) -> tuple[tuple[str, tuple[tuple[str, Any], ...]], ...]:
    """The attitude stages of the inner-loop figure: stiffer (Q_a x 4, R_a / 10), softer and better damped
    (R_a x 10: costlier torques) and looking further ahead (N_a x 4); quick: Q_a x 4 only."""
    a = config.attitude
    out: list[tuple[str, tuple[tuple[str, Any], ...]]] = [("Q_a ×4", (("Q", tuple(4 * v for v in a.Q)),))]
    if not quick:
        out += [("R_a ÷10", (("R", tuple(v / 10 for v in a.R)),)), ("R_a ×10", (("R", tuple(10 * v for v in a.R)),)),
                ("N_a ×4", (("N", 4 * a.N),))]
    return tuple(out)


def hp_config(s: Settings, h_p: float) -> Config:
    """The config with position sampling time ``h_p`` and N_p scaled to keep the horizon (Fig. 8)."""
    return s.config.replace(position={"h": h_p, "N": max(1, round(s.horizon_s / h_p))})


def _run(s: Settings, scenario: str, controller: Controller, *, duration: float, sigma: float = 0.0, seed: int = 0,
         config: Config | None = None, rep: int = 0, trace_dt: float = TRACE_DT, controls: bool = False,
         ref_delay: float = 0.0, ref_loss: float = 0.0) -> PaperRun:
    spec = RunSpec(scenario=scenario, controller=controller, duration=duration, sigma=sigma, seed=seed,
                   config=s.config if config is None else config)
    return PaperRun(spec, rep=rep, trace_dt=trace_dt, controls=controls, ref_delay=ref_delay, ref_loss=ref_loss)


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


def latency_runs(s: Settings) -> dict[Any, PaperRun]:
    """Ours: Fig. 5's disturbed step with the position -> attitude link delayed, or lossy (no delay)."""
    impaired = [("delay", d, d, 0.0) for d in s.delays] + [("loss", p, 0.0, p) for p in (0.0, *s.losses)]
    return {(kind, v, c, seed): _run(s, "step", c, duration=s.step_duration, sigma=s.sigma_mc, seed=seed,
                                     ref_delay=d, ref_loss=p)
            for kind, v, d, p in impaired for c in CONTROLLERS for seed in range(s.ours_seeds)}


def inner_runs(s: Settings) -> dict[Any, PaperRun]:
    """Ours: Fig. 8's disturbed step at the short h_p with other attitude stages (the cascade; the monolithic
    controller has none: its runs are Fig. 8's)."""
    out = {(h, "monolithic", "", seed): _run(s, "step", "monolithic", duration=s.step_duration, sigma=s.sigma_mc,
                                             seed=seed, config=hp_config(s, h))
           for h in s.inner_h_ps for seed in range(s.ours_seeds)}
    for label, over in ((CONFIGURED, ()), *s.inner):
        out |= {(h, "cascade", label, seed): _run(s, "step", "cascade", duration=s.step_duration, sigma=s.sigma_mc,
                                                  seed=seed, config=hp_config(s, h).replace(attitude=dict(over)))
                for h in s.inner_h_ps for seed in range(s.ours_seeds)}
    return out


# -- reading the store ------------------------------------------------------------------------------
#: the stored arrays that are positions every ``trace_dt`` (:func:`quadcascade.paper.task.trace`)
TRACED = ("t", "p", "p_ref")
#: the stored arrays of the controls (``PaperRun.controls``)
CONTROLS = ("t_u", "U", "t_position", "U_position")


class Results:
    """The stored outcomes of the suite's runs.

    ``flights`` maps a run's key to the run flown for it (:func:`quadcascade.paper.spec.share`): a run that
    shares its flight with another figure's is read from that one's record, its positions thinned to its own
    spacing and the controls it does not keep left out, so every figure sees exactly what its own run would
    have stored. A run not in ``flights`` is read from its own record."""

    def __init__(self, store: Store, flights: Mapping[str, PaperRun] | None = None) -> None:
        self.store = store
        self.flights = dict(flights or {})

    def flown(self, run: PaperRun) -> PaperRun:
        """The run flown for ``run`` (``run`` itself unless it shares another's flight)."""
        return self.flights.get(run.key, run)

    def metrics(self, run: PaperRun) -> dict[str, Any] | None:
        """The run's metrics (with its verdict), or None if it failed or never ran."""
        key = self.flown(run).key
        rec = self.store.record(key)
        return rec["metrics"] if rec is not None and self.store.done(key) else None

    def arrays(self, run: PaperRun) -> dict[str, np.ndarray] | None:
        flown = self.flown(run)
        if not self.store.done(flown.key):
            return None
        a = self.store.arrays(flown.key)
        if flown.key == run.key:
            return a
        step = run.trace_ticks // flown.trace_ticks
        return {k: (v[::step] if k in TRACED else v) for k, v in a.items() if run.controls or k not in CONTROLS}

    def wall_s(self, run: PaperRun) -> float:
        rec = self.store.record(self.flown(run).key)
        return float(rec.get("wall_s", 0.0)) if rec is not None else 0.0

    def verdicts(self, runs: Mapping[Any, PaperRun]) -> dict[str, Any]:
        """How many of ``runs`` are ok, not ok (by most severe reason) and failed (no outcome)."""
        ok, missing = 0, 0
        not_ok: dict[str, int] = {}
        for run in {self.flown(r).key: r for r in runs.values()}.values():
            m = self.metrics(run)
            if m is None:
                missing += 1
            elif m["verdict"]["ok"]:
                ok += 1
            else:
                kind = m["verdict"]["reasons"][0]["kind"]
                not_ok[kind] = not_ok.get(kind, 0) + 1
        return {"ok": ok, "not_ok": not_ok, "failed": missing}

    def by_seed(self, runs: Mapping[int, PaperRun]) -> dict[int, float]:
        """The MSE of each finished run of ``runs`` (by seed)."""
        return {seed: m["mse_cm2"] for seed, r in runs.items() if (m := self.metrics(r)) is not None}

    def paired(self, a: Mapping[int, PaperRun], b: Mapping[int, PaperRun]) -> effect.Paired:
        """The MSEs of ``a`` against those of ``b``, seed by seed (:func:`quadcascade.paper.effect.paired`);
        a point of one run (sigma = 0) against every run of the other."""
        va, vb = self.by_seed(a), self.by_seed(b)
        if not va or not vb:
            return effect.paired([], [])
        if len(a) == 1 or len(b) == 1:
            return effect.paired(list(va.values()), list(vb.values()))
        common = sorted(va.keys() & vb.keys())
        return effect.paired([va[k] for k in common], [vb[k] for k in common])

    def distribution(self, runs: Sequence[PaperRun], key: str = "mse_cm2") -> dict[str, Any]:
        """The summary of ``key`` over the finished ones of ``runs`` (with the values, in run order)."""
        values = [m[key] for m in map(self.metrics, runs) if m is not None]
        return {**summary(values), "values": values, "failed": len(runs) - len(values)}


# -- claims -----------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Claim:
    """One claim of the paper next to our number; ``holds`` is ``yes``, ``no`` or ``partly: ...`` (where it
    holds and where not), None where the paper states nothing testable."""

    figure: str
    claim: str
    paper: str
    ours: str
    setting: str
    reading: str
    holds: str | None


def _f(v: Any, fmt: str = ".1f") -> str:
    return "n/a" if v is None or (isinstance(v, float) and not math.isfinite(v)) else format(v, fmt)


def _step_setting(s: Settings, sigma: float | str, extra: str = "") -> str:
    p = s.config.position
    return (f"step, σ = {sigma} rad/s², {s.step_duration:g} s, {solvers(s.config)}, h_p = {p.h:g} s, N_p = {p.N}"
            + (f", {extra}" if extra else ""))


def _yes(ok: bool | None) -> str | None:
    return None if ok is None else "yes" if ok else "no"


def verdict(parts: Sequence[tuple[str, bool]]) -> str | None:
    """``yes`` if every part holds, ``no`` if none does, else ``partly: yes at ...; not at ...``."""
    if not parts:
        return None
    yes, no = [label for label, ok in parts if ok], [label for label, ok in parts if not ok]
    return "yes" if not no else "no" if not yes else f"partly: yes at {', '.join(yes)}; not at {', '.join(no)}"


GAIN = ("distinct", "small")  #: the sizes of an effect that a claim of direction needs (docs/paper.md)


def _gains(steps: Sequence[tuple[str, effect.Paired]], wanted: tuple[str, ...]) -> str | None:
    """The verdict of a claim over ``steps`` (label, paired ratio): a step holds if its size is ``wanted``."""
    return verdict([(f"{label} ({p.size})", p.size in wanted) for label, p in steps if p.size != "n/a"])


def _each(steps: dict[Controller, list[tuple[str, effect.Paired]]]) -> list[tuple[str, effect.Paired]]:
    """Every controller's steps, labelled with the controller."""
    return [(f"{c} {label}", p) for c in CONTROLLERS for label, p in steps[c]]


def _steps(labels: Sequence[str], runs: Sequence[Mapping[int, PaperRun]], res: Results) -> list[tuple[str, Any]]:
    """Each consecutive pair of ``runs`` (the later against the earlier), labelled ``a → b``."""
    return [(f"{a} → {b}", res.paired(rb, ra))
            for (a, ra), (b, rb) in itertools.pairwise(zip(labels, runs, strict=True))]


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
                  _step_setting(s, 0), R_MSE, _yes(holds))]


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
                  "≤ 1.5 cm (a visible, non-zero difference)", f"max |p_mono − p_casc| = {_f(d, '.2g')} cm",
                  _step_setting(s, 0), R_RESAMPLE, None if d is None else _yes(d <= 1.5))]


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
    by = {c: {seed: r for (cc, seed), r in runs.items() if cc == c} for c in CONTROLLERS}
    out["paired"] = res.paired(by["monolithic"], by["cascade"]).to_dict()
    out["verdicts"] = res.verdicts(runs)
    return out


def _paired(d: dict[str, Any]) -> effect.Paired:
    """A :class:`quadcascade.paper.effect.Paired` back from its ``to_dict``."""
    lo, hi = d["ci95"]
    return effect.Paired(d["n"], d["ratio_median"], lo, hi, d["above"], d["diff_median"], d["wilcoxon_p"])


def fig5_claims(s: Settings, n: dict[str, Any]) -> list[Claim]:
    c, m, p = n["cascade"], n["monolithic"], _paired(n["paired"])
    rc, rm = c["range_cm"], m["range_cm"]
    parts = [] if p.size == "n/a" else [(f"MSE (ratio {p.ratio:.3g}, {p.size})", p.size in ("distinct", "small"))]
    if rc and rm:
        parts += [(f"{ax} range ({rc[ax]['max']:.3g} vs. {rm[ax]['max']:.3g} cm)", rc[ax]["max"] < rm[ax]["max"])
                  for ax in "xyz"]
    ranges = "n/a" if not (rc and rm) else ", ".join(f"{ax} {_f(rc[ax]['max'])} vs. {_f(rm[ax]['max'])}"
                                                      for ax in "xyz")
    return [Claim("Fig. 5", "under random disturbances the cascade tracks the step better: its trajectories "
                  "spread less (covered range per time step) and its MSE is lower (the paired ratio at least "
                  "small: its 95 % interval above 1, its median at least 1.01)",
                  "qualitative (50 trajectories per controller, σ = 0.001 rad/s)",
                  f"median MSE {_f(c['mse_cm2']['median'])} vs. {_f(m['mse_cm2']['median'])} cm² (cascade vs. "
                  f"monolithic); monolithic / cascade per seed {p.text()}; widest range over the seeds, "
                  f"cascade vs. monolithic [cm]: {ranges}",
                  _step_setting(s, _f(s.sigma_mc, "g"), f"{n['seeds']} seeds"), R_DIST, verdict(parts))]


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
#: the paper's step MSEs [cm²]: Fig. 3 (no disturbance) and Fig. 7 (its largest disturbance)
PAPER_NOMINAL = {"cascade": 179.0, "monolithic": 180.0}
PAPER_FIG7 = {"cascade": 185.0, "monolithic": 380.0}
#: "about half": the monolithic / cascade ratio of the median MSEs within this band (the paper's 2.05 inside)
HALF_BAND = (1.6, 2.5)


def fig7_numbers(s: Settings, res: Results) -> dict[str, Any]:
    runs = fig7_runs(s)
    by = {(sg, c): {seed: r for (sg2, c2, seed), r in runs.items() if (sg2, c2) == (sg, c)}
          for sg in s.sigmas for c in CONTROLLERS}
    rows = [{"sigma": sigma, **{c: res.distribution(list(by[sigma, c].values())) for c in CONTROLLERS},
             "paired": res.paired(by[sigma, "monolithic"], by[sigma, "cascade"]).to_dict()}
            for sigma in s.sigmas]
    rise = {c: [(label, p.to_dict()) for label, p in _steps([f"{v:g}" for v in s.sigmas],
                                                            [by[v, c] for v in s.sigmas], res)]
            for c in CONTROLLERS}
    return {"seeds": s.seeds, "rows": rows, "rise": rise, "matched": _matched_sigma(rows),
            "verdicts": res.verdicts(runs)}


def _matched_sigma(rows: Sequence[dict[str, Any]]) -> dict[str, Any] | None:
    """The sigma at which our monolithic median MSE rises over its disturbance-free value as much as the
    paper's does from Fig. 3 to Fig. 7's largest disturbance (380 / 180), and the ratio there: both
    interpolated on the sigma grid (the ratio geometrically), None without a sigma = 0 point or a match."""
    if not rows or rows[0]["sigma"] != 0 or any(r["monolithic"]["median"] is None for r in rows):
        return None
    base = rows[0]["monolithic"]["median"]
    sig = [r["sigma"] for r in rows]
    rise = PAPER_FIG7["monolithic"] / PAPER_NOMINAL["monolithic"]
    at = effect.interpolate(sig, [r["monolithic"]["median"] / base for r in rows], rise)
    ratios = [r["paired"]["ratio_median"] for r in rows]
    if at is None or None in ratios:
        return None
    return {"rise": rise, "sigma": at, "ratio": effect.log_between(sig, ratios, at)}


def fig7_claims(s: Settings, n: dict[str, Any]) -> list[Claim]:
    rows = n["rows"]
    series = "; ".join(f"σ {r['sigma']:g}: {_f(r['monolithic']['median'])} / {_f(r['cascade']['median'])}"
                       for r in rows)
    steps = {c: [(f"σ {label}", _paired(p)) for label, p in n["rise"][c]] for c in CONTROLLERS}
    rises = "; ".join(f"{c}: " + ", ".join(f"{label}: {p.text('.1f')}" for label, p in steps[c]) for c in CONTROLLERS)
    setting = _step_setting(s, ", ".join(f"{v:g}" for v in s.sigmas), f"{s.seeds} seeds (1 at σ = 0)")
    last = rows[-1]
    p = _paired(last["paired"])
    lo, hi = HALF_BAND
    ratios = "; ".join(f"σ {r['sigma']:g}: {_paired(r['paired']).text('.1f')}" for r in rows if r["sigma"] > 0)
    parts = [] if p.ratio is None else [(f"σ = {last['sigma']:g} (the largest, ratio {p.ratio:.3g})",
                                         lo <= p.ratio <= hi)]
    m = n["matched"]
    if m is not None and m["ratio"] is not None:
        parts.append((f"σ ≈ {m['sigma']:.3g} (the paper's rise, ratio ≈ {m['ratio']:.3g})", lo <= m["ratio"] <= hi))
    matched = ("" if m is None or m["ratio"] is None else
               f". The paper's ×{m['rise']:.2f} rise of the monolithic MSE (180 → 380 cm²) is ours at σ ≈ "
               f"{m['sigma']:.3g} rad/s² (interpolated), where the ratio is ≈ {m['ratio']:.3g}")
    return [Claim("Fig. 7", "both controllers perform worse as the disturbance grows (each step up in σ raises "
                  "the MSE: the paired ratio of the seeds' MSEs at least small)", "qualitative",
                  f"median MSE monolithic / cascade [cm²]: {series}. Per seed, higher σ / lower σ: {rises}",
                  setting, R_DIST, _gains(_each(steps), GAIN)),
            Claim("Fig. 7", f"at the largest disturbance the cascade's median MSE is about half the monolithic's "
                  f"(monolithic / cascade within {lo:g}-{hi:g})",
                  "380 cm² (monolithic) vs. 185 cm² (cascade): ratio 2.05",
                  f"monolithic / cascade per seed: {ratios}{matched}", setting, R_DIST, verdict(parts))]


# -- Fig. 8: MSE vs. h_p ----------------------------------------------------------------------------
def fig8_numbers(s: Settings, res: Results) -> dict[str, Any]:
    runs = fig8_runs(s)
    by = {(h, c): {seed: r for (h2, c2, seed), r in runs.items() if (h2, c2) == (h, c)}
          for h in s.h_ps for c in CONTROLLERS}
    rows = [{"h_p": h, "N_p": hp_config(s, h).position.N,
             **{c: res.distribution(list(by[h, c].values())) for c in CONTROLLERS},
             "paired": res.paired(by[h, "monolithic"], by[h, "cascade"]).to_dict()}
            for h in s.h_ps]
    up = sorted(s.h_ps)  # the MSE at the longer h_p against the shorter: > 1 where it falls as h_p decreases
    fall = {c: [(label, p.to_dict()) for label, p in _steps([f"{h:g}" for h in up], [by[h, c] for h in up], res)]
            for c in CONTROLLERS}
    return {"sigma": s.sigma_mc, "seeds": len(_seeds(s, s.sigma_mc)), "horizon_s": s.horizon_s, "rows": rows,
            "fall": fall, "verdicts": res.verdicts(runs)}


def fig8_claims(s: Settings, n: dict[str, Any]) -> list[Claim]:
    rows = sorted(n["rows"], key=lambda r: -r["h_p"])  # decreasing h_p
    series = "; ".join(f"h_p {r['h_p']:g} s: {_f(r['monolithic']['median'])} / {_f(r['cascade']['median'])}"
                       for r in rows)
    steps = {c: [(f"h_p {label} s", _paired(p)) for label, p in n["fall"][c]] for c in CONTROLLERS}
    falls = "; ".join(f"{c}: " + ", ".join(f"{label}: {p.text('.1f')}" for label, p in steps[c]) for c in CONTROLLERS)
    gains = [(f"h_p {r['h_p']:g} s", _paired(r["paired"])) for r in rows]
    setting = (f"step, σ = {n['sigma']:g} rad/s², {s.step_duration:g} s, {solvers(s.config)}, "
               f"N_p h_p = {n['horizon_s']:g} s, {n['seeds']} seeds")
    return [Claim("Fig. 8", "the tracking error falls as h_p decreases, for both controllers (per seed, the MSE at "
                  "the longer h_p over the shorter: at least small)", "qualitative (σ = 1e-4 rad/s²)",
                  f"median MSE monolithic / cascade [cm²]: {series}. Per seed, longer / shorter h_p: {falls}",
                  setting, R_HP, _gains(_each(steps), GAIN)),
            Claim("Fig. 8", "the cascade gains distinctly over the monolithic controller (it corrects between "
                  f"position samples) at every h_p (distinct: the paired ratio's 95 % interval above "
                  f"{effect.DISTINCT:g})", "qualitative",
                  "monolithic / cascade per seed: " + "; ".join(f"{label}: {p.text('.2f')} ({p.size})"
                                                                for label, p in gains),
                  setting, R_HP, _gains(gains, ("distinct",)))]


# -- Table 2: compute times -------------------------------------------------------------------------
#: the quartiles of Table 2 whose bootstrap 95 % intervals (over the repetitions) the suite states
QUARTILES = (25.0, 50.0, 75.0)
QUARTILE_KEYS = ("q1", "median", "q3")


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
        boot = {k: effect.pooled_quantiles(v, QUARTILES)[1] for k, v in times.items()}
        ci95 = {k: {q: list(effect.interval(b[:, j])) for j, q in enumerate(QUARTILE_KEYS)} for k, b in boot.items()}
        ratio_ci = (list(effect.interval(boot["cascade position"][:, 1] / boot["monolithic"][:, 1]))
                    if len(boot["cascade position"]) and len(boot["monolithic"]) else [None, None])
        first = {k: (sum(int(np.argmax(t) == 0) for t in times[k]) / len(times[k]) if times[k] else None)
                 for k in ("monolithic", "cascade position")}
        out["solvers"][solver] = {
            "mse_cm2": {c: res.distribution(rs)["median"] for c, rs in mine.items()},
            "verdicts": res.verdicts({k: r for k, r in runs.items() if k[0] == solver}),
            MEASURED: {"solve_ms": stats, "ci95": ci95, "slowest_is_first": first,
                       "position_over_monolithic": pos / mono if pos is not None and mono else None,
                       "position_over_monolithic_ci95": ratio_ci}}
    return out


def _bracket(lohi: Sequence[float | None] | None, fmt: str = ".3f") -> str:
    """`` [lo, hi]``, or nothing without an interval."""
    return "" if not lohi or None in lohi else f" [{lohi[0]:{fmt}}, {lohi[1]:{fmt}}]"


def _ci(ci: Mapping[str, Mapping[str, Sequence[float | None]]], stage: str, q: str) -> str:
    return _bracket(ci.get(stage, {}).get(q))


def table2_claims(s: Settings, n: dict[str, Any]) -> list[Claim]:
    out = []
    for solver, v in n["solvers"].items():
        m = v[MEASURED]
        st, ratio = m["solve_ms"], m["position_over_monolithic"]
        att, ci = st["cascade attitude"], m.get("ci95", {})
        setting = (f"{n['runs']} disturbance-free steps per controller, {s.step_duration:g} s, {solver}; "
                   f"[95 % intervals over the repetitions]")
        out += [
            Claim(f"Table 2, {solver}", "the cascade's position stage costs as much as the monolithic controller "
                  "(median ratio within 0.8-1.25)", "32.555 vs. 32.959 ms: ratio 0.99",
                  f"{_f(st['cascade position']['median'], '.3f')}{_ci(ci, 'cascade position', 'median')} vs. "
                  f"{_f(st['monolithic']['median'], '.3f')}{_ci(ci, 'monolithic', 'median')} ms: "
                  f"ratio {_f(ratio, '.2f')}{_bracket(m.get('position_over_monolithic_ci95'), '.2f')}", setting, R_TIME,
                  None if ratio is None else _yes(0.8 <= ratio <= 1.25)),
            Claim(f"Table 2, {solver}", "the attitude RTI generally takes less than a millisecond (Q3 < 1 ms)",
                  "median 0.801 ms, Q3 0.823 ms, max 8.295 ms",
                  f"median {_f(att['median'], '.3f')}{_ci(ci, 'cascade attitude', 'median')} ms, Q3 "
                  f"{_f(att['q3'], '.3f')}{_ci(ci, 'cascade attitude', 'q3')} ms, max {_f(att['max'], '.3f')} ms",
                  setting, R_TIME, None if att["q3"] is None else _yes(att["q3"] < 1.0)),
            Claim(f"Table 2, {solver}", "the maximum times are those of the first iteration (the cold start): the "
                  "slowest solve of most runs is their first", "stated",
                  "first solve slowest in " + " / ".join(
                      "n/a" if m["slowest_is_first"][k] is None else f"{m['slowest_is_first'][k] * 100:.0f} %"
                      for k in ("monolithic", "cascade position")) + " of the runs (monolithic / cascade position)",
                  setting, R_TIME, None if None in m["slowest_is_first"].values()
                  else _yes(min(m["slowest_is_first"].values()) > 0.5))]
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
                  None if v is None else _yes(bool(v["ok"])))]


# -- ours: what the paper did not measure -----------------------------------------------------------
def latency_numbers(s: Settings, res: Results) -> dict[str, Any]:
    runs = latency_runs(s)
    by: dict[Any, dict[int, PaperRun]] = {}
    for (kind, v, c, seed), r in runs.items():
        by.setdefault((kind, v, c), {})[seed] = r
    rows: dict[str, list[dict[str, Any]]] = {"delay": [], "loss": []}
    for kind, values in (("delay", s.delays), ("loss", (0.0, *s.losses))):
        for v in values:
            rows[kind].append({"value": v, **{c: res.distribution(list(by[kind, v, c].values())) for c in CONTROLLERS},
                               "paired": res.paired(by[kind, v, "monolithic"], by[kind, v, "cascade"]).to_dict(),
                               "cascade_vs_unimpaired": res.paired(by[kind, v, "cascade"],
                                                                   by[kind, values[0], "cascade"]).to_dict()})
    return {"sigma": s.sigma_mc, "seeds": s.ours_seeds, "rows": rows, "verdicts": res.verdicts(runs)}


def latency_text(s: Settings, n: dict[str, Any]) -> str:
    delays = [(r["value"], _paired(r["paired"]), _paired(r["cascade_vs_unimpaired"])) for r in n["rows"]["delay"]]
    # a delay is absorbed when the cascade's own MSE is not distinctly above its undelayed one and it keeps a
    # distinct edge over the monolithic controller (whose commands cross the same link)
    lost = next(((d, p, q) for d, p, q in delays if p.size != "distinct" or q.size == "distinct"), None)
    absorbed = [d for d, _, _ in delays if lost is None or d < lost[0]]
    if all(p.size == "n/a" for _, p, _ in delays):
        edge = NOTHING
    elif lost is None:
        edge = f"the cascade absorbs every delay flown, up to {max(s.delays) * 1e3:g} ms"
    else:
        d, p, q = lost
        why = (f"its own MSE rises ×{q.ratio:.3g} over the undelayed one" if q.size == "distinct" and q.ratio
               else f"its edge over the monolithic controller shrinks to {p.ratio:.3g} ({p.size})")
        edge = (f"the cascade absorbs delays up to {max(absorbed, default=0.0) * 1e3:g} ms (its own MSE not "
                f"distinctly above the undelayed one, and distinctly below the monolithic controller's); at "
                f"{d * 1e3:g} ms {why}")
    per = "; ".join(f"{d * 1e3:g} ms: monolithic / cascade {p.text('.1f')} ({p.size}), cascade / its own undelayed "
                    f"{q.text('.1f')}" for d, p, q in delays)
    loss = "; ".join(f"loss {r['value']:g}: monolithic / cascade {_paired(r['paired']).text('.1f')}"
                     for r in n["rows"]["loss"])
    return (f"**Ours, not in the paper.** The disturbed step of Fig. 5 (σ = {n['sigma']:g} rad/s², "
            f"{n['seeds']} seeds) with the position -> attitude link of the in-process runner delayed (every "
            f"reference arrives that much later; the attitude stage flies the newest it has, as in a realtime "
            f"run) or lossy (each reference lost with that probability, seeded). Both controllers pass through "
            f"the link (the monolithic controller's commands are the references' first controls). Per seed, "
            f"MSE: {per}. So {edge}. With loss: {loss}. For scale, the distributed runs measure a control "
            f"latency of about 1 ms (p50) and 2-12 ms (p99) on this machine (README, results), at the left end "
            f"of this axis.")


def inner_numbers(s: Settings, res: Results) -> dict[str, Any]:
    runs = inner_runs(s)
    rows = []
    for h in s.inner_h_ps:
        mono = {seed: r for (hh, c, _, seed), r in runs.items() if hh == h and c == "monolithic"}
        for label in (CONFIGURED, *(lb for lb, _ in s.inner)):
            casc = {seed: r for (hh, c, lb, seed), r in runs.items() if hh == h and c == "cascade" and lb == label}
            rows.append({"h_p": h, "attitude": label, "cascade": res.distribution(list(casc.values())),
                         "monolithic": res.distribution(list(mono.values())),
                         "paired": res.paired(mono, casc).to_dict()})
    return {"sigma": s.sigma_mc, "seeds": s.ours_seeds, "rows": rows, "verdicts": res.verdicts(runs)}


def inner_text(s: Settings, n: dict[str, Any]) -> str:
    per = "; ".join(f"h_p {r['h_p']:g} s, {r['attitude']}: {_paired(r['paired']).text('.2f')} "
                    f"({_paired(r['paired']).size})" for r in n["rows"])
    restored = sorted({f"{r['h_p']:g} s with {r['attitude']}" for r in n["rows"]
                       if r["attitude"] != CONFIGURED and _paired(r["paired"]).size == "distinct"})
    a = s.config.attitude
    return (f"**Ours, not in the paper.** Fig. 8's disturbed step (σ = {n['sigma']:g} rad/s², {n['seeds']} seeds) "
            f"at the short h_p, the cascade flown with other attitude stages than the configured one (Q_a = "
            f"{list(a.Q)}, R_a = {list(a.R)}, N_a = {a.N}): {', '.join(lb for lb, _ in s.inner)} (Q_a ×4, R_a ÷10 "
            f"stiffer; R_a ×10 softer and better damped, its torques cost more: the attitude cost of eq. 9-11 "
            f"weighs no angular rate, so R_a and the horizon set the inner loop's damping; N_a ×4 looks further "
            f"ahead). The monolithic controller has no "
            f"attitude stage: its runs are the same for every row. Monolithic / cascade MSE per seed: "
            f"{per}. " + (f"So {NOTHING}." if all(r["paired"]["size"] == "n/a" for r in n["rows"]) else
                          "A distinct gain (the paired ratio's interval above "
                          f"{effect.DISTINCT:g}) is restored at h_p {', '.join(restored)}." if restored else
                          "No attitude stage restores a distinct gain (the paired ratio's interval above "
                          f"{effect.DISTINCT:g}) at these h_p: the paper's gain at short h_p is not a matter of "
                          "tuning the inner loop here."))


@dataclass(frozen=True)
class FigureDef:
    name: str
    title: str
    runs: Callable[[Settings], dict[Any, PaperRun]]
    numbers: Callable[[Settings, Results], dict[str, Any]]
    claims: Callable[[Settings, dict[str, Any]], list[Claim]]
    text: Callable[[Settings, dict[str, Any]], str] | None = None  #: a figure of ours: what it shows


def _no_claims(s: Settings, n: dict[str, Any]) -> list[Claim]:
    return []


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
    FigureDef("latency", "Ours: MSE against reference latency and loss, cascade vs. monolithic", latency_runs,
              latency_numbers, _no_claims, latency_text),
    FigureDef("inner", "Ours: MSE at short h_p against the attitude stage's weights and damping", inner_runs,
              inner_numbers, _no_claims, inner_text),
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
