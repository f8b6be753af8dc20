"""The paper's experiments that are measured, not asserted: Table 2, the solvers' growth with the
horizon, and the disturbance study; and ``bench-wire``: the distributed run against the host's
floor (:mod:`quadcascade.floor`) of the same run, and its codec hops against their hot loop.

These print figures; they are not tests (the machines are shared and noisy). Speeds are compared
within one run only: the cases alternate and the ratios are taken between cases of the same run.
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from attitude_ctrl.rti import AttitudeRTI
from foundation import scenarios
from foundation.config import Config
from foundation.runargs import CONTROLLERS, Controller, RunMode, RunSpec
from foundation.state import hover_state
from foundation.stats import summary
from model.quadrotor import hover_control
from position_ctrl.ocp import PositionOCP
from position_ctrl.reference import reference_trajectory
from quadcascade import cosim, metrics

#: Table 2 of the paper, ms: median, Q1, Q3, min, max
PAPER_TABLE2 = {
    "monolithic": (32.959, 29.812, 40.220, 28.251, 570.317),
    "cascade position": (32.555, 28.614, 39.924, 28.058, 452.575),
    "cascade attitude": (0.801, 0.793, 0.823, 0.775, 8.295),
}


#: the position-stage solvers, the reference (IPOPT) first
POSITION_SOLVERS: tuple[str, ...] = ("ipopt", "sqp_rti", "fatrop")
#: the attitude RTI's QP solvers
ATTITUDE_SOLVERS: tuple[str, ...] = ("daqp", "qpoases")


@dataclass(frozen=True)
class Case:
    """One configuration of :func:`table2`: a controller with a position solver and an attitude solver."""

    controller: Controller
    solver: str  #: ``[position] solver``
    attitude: str  #: ``[attitude] solver`` (unused by the monolithic controller)

    @property
    def name(self) -> str:
        return (f"{self.controller} {self.solver}" if self.controller == "monolithic"
                else f"cascade {self.solver}/{self.attitude}")


def table2_cases(cfg: Config, solvers: tuple[str, ...] = POSITION_SOLVERS) -> list[Case]:
    """Every position solver with both controllers (the configured attitude solver), and the paper's
    configuration (IPOPT with qpOASES) when it is not among them."""
    att = cfg.attitude.solver
    cases = [Case(c, s, att) for s in solvers for c in ("monolithic", "cascade")]
    paper = Case("cascade", "ipopt", "qpoases")
    if "ipopt" in solvers and paper not in cases:
        cases.append(paper)
    return cases


def table2(cfg: Config, runs: int, progress: bool = False, solvers: tuple[str, ...] = POSITION_SOLVERS,
           warmup: int = 1) -> dict[str, Any]:
    """Table 2, measured fairly: compute time per control-loop iteration over ``runs`` disturbance-free
    step simulations of every case of :func:`table2_cases`.

    * one warm-up round first, discarded whole (compilation and caches, first touches);
    * then ``runs`` rounds, each running every case once in an order rotated by one each round, so
      no case always runs first or after the same neighbour;
    * in every run the first ``warmup`` position solves (the cold start the paper's maxima come from)
      and the attitude steps until the second position sample are discarded;
    * medians, quartiles, min/max per case, and the ratios against IPOPT (same controller, same run).

    ``solve_ms`` keeps Table 2's three rows (the paper's configuration: IPOPT, and qpOASES for the
    attitude RTI when it is measured) for comparison with :data:`PAPER_TABLE2`.
    """
    step = scenarios.get("step")
    cases = table2_cases(cfg, solvers)
    configs = {c: cfg.replace(position={"solver": c.solver}, attitude={"solver": c.attitude}) for c in cases}
    pos: dict[Case, list[float]] = {c: [] for c in cases}
    att: dict[Case, list[float]] = {c: [] for c in cases}
    rtf: dict[Case, list[float]] = {c: [] for c in cases}
    mse: dict[Case, list[float]] = {c: [] for c in cases}
    failures: dict[Case, int] = dict.fromkeys(cases, 0)
    skip_att = warmup * cfg.ratio
    for i in range(runs + 1):
        k = i % len(cases)
        for case in cases[k:] + cases[:k]:
            r = cosim.run(configs[case], step, case.controller)
            if i == 0:
                continue  # the warm-up round
            pos[case] += r.solve_ms["position"][warmup:]
            att[case] += r.solve_ms.get("attitude", [])[skip_att:]
            rtf[case].append(float(r.t[-1]) / r.wall_s)
            mse[case].append(metrics.mse_cm2(r.X[:, 0:3], r.P_ref))
            failures[case] += r.position_solver_failures
        if progress:
            print(f"bench: {'warm-up round' if i == 0 else f'round {i}/{runs}'} done", file=sys.stderr, flush=True)

    def med(values: list[float]) -> float | None:
        return float(np.median(values)) if values else None

    rows = {}
    for c in cases:
        rows[c.name] = {"controller": c.controller, "solver": c.solver, "attitude_solver": c.attitude,
                        "position_ms": summary(pos[c]),
                        "attitude_ms": summary(att[c]) if c.controller == "cascade" else None,
                        "realtime_factor": summary(rtf[c]), "mse_cm2": med(mse[c]),
                        "position_solver_failures": failures[c]}
    speedup: dict[str, dict[str, float | None]] = {}
    for c in cases:
        ref = next((r for r in cases if r.controller == c.controller and r.solver == "ipopt"
                    and r.attitude == c.attitude), None)
        if ref is None:
            continue
        p, p_ref = med(pos[c]), med(pos[ref])
        m, m_ref = med(mse[c]), med(mse[ref])
        speedup[c.name] = {"position_speedup_vs_ipopt": p_ref / p if p and p_ref else None,
                           "mse_vs_ipopt": m / m_ref - 1 if m is not None and m_ref else None}
    paper_cases = {"monolithic": Case("monolithic", "ipopt", cfg.attitude.solver),
                   "cascade": next((c for c in cases if c == Case("cascade", "ipopt", "qpoases")),
                                   Case("cascade", "ipopt", cfg.attitude.solver))}
    solve_ms = {}
    if "ipopt" in solvers:
        solve_ms = {"monolithic": summary(pos[paper_cases["monolithic"]]),
                    "cascade position": summary(pos[paper_cases["cascade"]]),
                    "cascade attitude": summary(att[paper_cases["cascade"]])}
    att_ratio = None
    fast, slow = Case("cascade", "ipopt", "daqp"), Case("cascade", "ipopt", "qpoases")
    if fast in att and slow in att and att[fast] and att[slow]:
        att_ratio = float(np.median(att[slow]) / np.median(att[fast]))
    ratio = None
    if solve_ms and solve_ms["cascade position"]["median"] and solve_ms["monolithic"]["median"]:
        ratio = solve_ms["cascade position"]["median"] / solve_ms["monolithic"]["median"]
    return {"runs": runs, "warmup_solves_discarded": warmup, "order": "rotated each round, after a discarded "
            "warm-up round", "cases": rows, "vs_ipopt": speedup, "attitude_qpoases_over_daqp": att_ratio,
            "solve_ms": solve_ms,
            "paper_ms": {k: dict(zip(("median", "q1", "q3", "min", "max"), v, strict=True))
                         for k, v in PAPER_TABLE2.items()},
            "ratio_cascade_position_to_monolithic": ratio,
            # the paper's configuration's tracking: flown only when IPOPT is among the solvers
            "mse_cm2": {k: med(mse[c]) if c in mse else None for k, c in paper_cases.items()}}


def _f(v: Any, fmt: str = "8.3f") -> str:
    return format(v, fmt) if isinstance(v, (int, float)) else " " * (int(fmt.split(".")[0]) - 1) + "-"


def format_table2(res: dict[str, Any]) -> str:
    lines = [f"Compute time per control-loop iteration [ms], {res['runs']} disturbance-free step runs per case, "
             f"cases alternated ({res['order']}), first {res['warmup_solves_discarded']} solve(s) of each run "
             "discarded",
             f"{'case':26s} {'stage':9s} {'median':>8s} {'Q1':>8s} {'Q3':>8s} {'min':>8s} {'max':>8s} "
             f"{'n':>6s}  {'RT factor':>9s}  {'MSE cm²':>8s}  {'fails':>5s}"]
    for name, row in res["cases"].items():
        for stage in ("position", "attitude"):
            s = row[f"{stage}_ms"]
            if s is None:
                continue
            tail = (f"  {_f(row['realtime_factor']['median'], '9.2f')}  {_f(row['mse_cm2'], '8.2f')}  "
                    f"{row['position_solver_failures']:5d}" if stage == "position" else "")
            lines.append(f"{name if stage == 'position' else '':26s} {stage:9s} {_f(s['median'])} {_f(s['q1'])} "
                         f"{_f(s['q3'])} {_f(s['min'])} {_f(s['max'])} {s['n']:6d}{tail}")
    lines.append("against IPOPT in the same run (same controller and attitude solver):")
    for name, v in res["vs_ipopt"].items():
        if name.split()[-1].startswith("ipopt"):
            continue
        mse = v["mse_vs_ipopt"]
        lines.append(f"  {name:26s} position solve {_f(v['position_speedup_vs_ipopt'], '6.1f')}x faster, "
                     f"MSE {'-' if mse is None else f'{mse * 100:+.3f} %'}")
    if res["attitude_qpoases_over_daqp"] is not None:
        lines.append(f"  attitude RTI step: qpOASES (CasADi) / DAQP (compiled) medians = "
                     f"{res['attitude_qpoases_over_daqp']:.1f}")
    if res["solve_ms"]:
        lines.append("Table 2's rows (IPOPT; the cascade with qpOASES when measured) beside the paper's:")
        for k, s in res["solve_ms"].items():
            p = res["paper_ms"][k]
            lines.append(f"  {k:18s} median {_f(s['median'])} max {_f(s['max'])}   paper: median {p['median']:7.3f} "
                         f"max {p['max']:.3f}")
        if res["ratio_cascade_position_to_monolithic"] is not None:
            lines.append(f"  cascade position / monolithic median: {res['ratio_cascade_position_to_monolithic']:.3f}")
    return "\n".join(lines)


#: the runs :func:`accuracy` compares the solvers on: name, scenario, sigma (rad/s^2)
ACCURACY_CASES: tuple[tuple[str, str, float], ...] = (("step", "step", 0.0), ("rectangle", "rectangle", 0.0),
                                                      ("sigma 20", "step", 20.0))


def accuracy(cfg: Config, solvers: tuple[str, ...] = POSITION_SOLVERS, seeds: int = 10,
             controllers: tuple[Controller, ...] = ("cascade", "monolithic"), progress: bool = False) -> dict[str, Any]:
    """Tracking MSE of every position solver against IPOPT's: the step, the rectangle and the disturbed
    step (sigma 20 rad/s^2, seeds ``0..seeds-1``), each controller. The solvers alternate run by run
    (same scenario, seed and controller in a row); per case the median and mean over the seeds, their
    relative differences to IPOPT's and the largest per-seed difference."""
    rows: dict[str, Any] = {}
    for controller in controllers:
        for name, scen, sigma in ACCURACY_CASES:
            seed_list = list(range(seeds)) if sigma else [0]
            mse: dict[str, list[float]] = {s: [] for s in solvers}
            walls: dict[str, list[float]] = {s: [] for s in solvers}
            for seed in seed_list:
                for s in solvers:
                    r = cosim.run(cfg.replace(position={"solver": s}), scenarios.get(scen), controller, sigma=sigma,
                                  seed=seed)
                    mse[s].append(metrics.mse_cm2(r.X[:, 0:3], r.P_ref))
                    walls[s].append(float(r.t[-1]) / r.wall_s)
            row: dict[str, Any] = {"controller": controller, "case": name, "seeds": len(seed_list), "solvers": {}}
            ref = mse.get("ipopt")
            for s in solvers:
                v = np.asarray(mse[s])
                entry: dict[str, Any] = {"mse_cm2": v.tolist(), "median": float(np.median(v)), "mean": float(v.mean()),
                                         "realtime_factor_median": float(np.median(walls[s]))}
                if ref is not None:
                    r0 = np.asarray(ref)
                    entry["median_vs_ipopt"] = float(np.median(v) / np.median(r0) - 1)
                    entry["mean_vs_ipopt"] = float(v.mean() / r0.mean() - 1)
                    entry["worst_seed_vs_ipopt"] = float(np.max(np.abs(v / r0 - 1)))
                row["solvers"][s] = entry
            rows[f"{controller} {name}"] = row
            if progress:
                print(f"bench --accuracy: {controller} {name} done", file=sys.stderr, flush=True)
    return {"seeds": seeds, "rows": rows}


def format_accuracy(res: dict[str, Any]) -> str:
    lines = [f"Tracking MSE [cm²] against IPOPT's (the disturbed step over {res['seeds']} seeds: median, mean, "
             "the largest per-seed difference); solvers alternated run by run",
             f"{'case':24s} {'solver':8s} {'median':>9s} {'mean':>9s} {'median vs':>10s} {'mean vs':>9s} "
             f"{'|worst seed|':>12s} {'RT factor':>9s}"]
    for name, row in res["rows"].items():
        for s, e in row["solvers"].items():
            def pct(key: str, e: dict[str, Any] = e) -> str:
                sign = "" if key == "worst_seed_vs_ipopt" else "+"  # the worst seed is an absolute difference
                return f"{e[key] * 100:{sign}.3f}%" if key in e else "-"
            lines.append(f"{name if s == next(iter(row['solvers'])) else '':24s} {s:8s} {e['median']:9.3f} "
                         f"{e['mean']:9.3f} {pct('median_vs_ipopt'):>10s} {pct('mean_vs_ipopt'):>9s} "
                         f"{pct('worst_seed_vs_ipopt'):>12s} {e['realtime_factor_median']:9.2f}")
    return "\n".join(lines)


def _nominal_position_solves(cfg: Config, samples: int) -> list[float]:
    """Wall time (ms) of ``samples`` position solves in a nominal receding-horizon loop on the step
    scenario (the next state is the prediction's ``X[1]``), from 0.6 s so the horizon sees the step."""
    ocp = PositionOCP(cfg.airframe, cfg.position)
    x = hover_state()
    step = scenarios.get("step")
    times = []
    for k in range(samples):
        t = 0.6 + k * cfg.position.h
        X_ref, U_ref = reference_trajectory(step.setpoint, t, cfg.position.N, cfg.position.h, cfg.airframe)
        t0 = time.perf_counter()
        pred = ocp.step(x, X_ref, U_ref)
        times.append((time.perf_counter() - t0) * 1e3)
        x = pred.X[1].copy()
        x[6:10] /= np.linalg.norm(x[6:10])
    return times


def _nominal_attitude_steps(cfg: Config, samples: int) -> list[float]:
    """Wall time (ms) of ``samples`` RTI steps (the call included) tracking a 0.3 rad tilt, the next
    attitude being the prediction's ``X[1]``."""
    rti = AttitudeRTI(cfg.airframe, cfg.attitude)
    N = cfg.attitude.N
    X_ref = np.zeros((N + 1, 7))
    X_ref[:, 0:4] = [np.cos(0.15), np.sin(0.15) * 0.6, np.sin(0.15) * 0.8, 0.0]
    U_ref = np.tile(hover_control(cfg.airframe), (N, 1))
    xa = np.r_[1.0, 0.0, 0.0, 0.0, 0.2, -0.1, 0.05]
    times = []
    for _ in range(samples):
        t0 = time.perf_counter()
        sol = rti.step(xa, X_ref, U_ref)
        times.append((time.perf_counter() - t0) * 1e3)
        xa = sol.X[1].copy()
    return times


def scaling(cfg: Config, position_N: tuple[int, ...] = (10, 20, 30, 60, 120),
            attitude_N: tuple[int, ...] = (5, 10, 20, 40), solvers: tuple[str, ...] = POSITION_SOLVERS,
            attitude_solvers: tuple[str, ...] = ATTITUDE_SOLVERS, samples: int = 20, warmup: int = 3,
            progress: bool = False) -> dict[str, Any]:
    """Time per solve against the horizon: the position stage for every ``N_p`` and solver, the attitude
    RTI for every ``N_a`` and QP solver; the solvers alternate at each N, the first ``warmup`` solves of
    each are discarded; the log-log slope of the medians is fitted per solver (1: linear growth)."""

    def table(stage: str, Ns: tuple[int, ...], names: tuple[str, ...]) -> dict[str, Any]:
        rows: dict[str, dict[int, Any]] = {s: {} for s in names}
        for N in Ns:
            for s in names:
                if stage == "position":
                    c = cfg.replace(position={"N": N, "solver": s})
                    ms = _nominal_position_solves(c, samples + warmup)[warmup:]
                else:
                    c = cfg.replace(attitude={"N": N, "solver": s})
                    ms = _nominal_attitude_steps(c, samples + warmup)[warmup:]
                rows[s][N] = summary(ms)
            if progress:
                print(f"bench --scaling: {stage} N = {N} done", file=sys.stderr, flush=True)
        slopes = {}
        for s in names:
            med = [rows[s][N]["median"] for N in Ns]
            slopes[s] = float(np.polyfit(np.log(Ns), np.log(med), 1)[0]) if len(Ns) > 1 else None
        return {"N": list(Ns), "ms": {s: {str(N): v for N, v in r.items()} for s, r in rows.items()},
                "loglog_slope": slopes}

    return {"samples": samples, "warmup_discarded": warmup,
            "position": table("position", position_N, solvers),
            "attitude": table("attitude", attitude_N, attitude_solvers)}


def format_scaling(res: dict[str, Any]) -> str:
    lines = [f"Time per solve against the horizon [ms, median (min-max) of {res['samples']} solves after "
             f"{res['warmup_discarded']} discarded], log-log slope of the medians (1 = linear in N)"]
    for stage, label in (("position", "position stage N_p"), ("attitude", "attitude RTI N_a")):
        t = res[stage]
        lines.append(f"{label:20s} " + " ".join(f"{N:>22d}" for N in t["N"]) + f" {'slope':>7s}")
        for s, row in t["ms"].items():
            cells = " ".join(f"{row[str(N)]['median']:9.3f} ({row[str(N)]['min']:.3f}-{row[str(N)]['max']:.3f})"
                             .rjust(22) for N in t["N"])
            slope = t["loglog_slope"][s]
            lines.append(f"  {s:18s} {cells} {_f(slope, '7.2f')}")
    return "\n".join(lines)


def disturbance_study(cfg: Config, sigmas: list[float], seeds: int, progress: bool = False,
                      duration: float | None = None) -> dict[str, Any]:
    """Step runs for every sigma and seed with both controllers: MSE distributions (Fig. 7)."""
    step = scenarios.get("step")
    rows = []
    for sigma in sigmas:
        row: dict[str, Any] = {"sigma": sigma}
        for controller in CONTROLLERS[::-1]:
            values = []
            for seed in range(seeds):
                r = cosim.run(cfg, step, controller, sigma=sigma, seed=seed, duration=duration)
                values.append(metrics.mse_cm2(r.X[:, 0:3], r.P_ref))
            row[controller] = {**summary(values), "values": values}
        if progress:
            print(f"study: sigma {sigma:g} done", file=sys.stderr, flush=True)
        rows.append(row)
    return {"seeds": seeds, "rows": rows}


def format_study(res: dict[str, Any]) -> str:
    lines = [f"Step MSE [cm²] over {res['seeds']} seeds (eq. 12, all samples x 3 axes)",
             f"{'sigma rad/s²':>12s} {'mono median':>12s} {'[Q1, Q3]':>20s} {'casc median':>12s} "
             f"{'[Q1, Q3]':>20s} {'mono/casc':>10s}"]
    for row in res["rows"]:
        m, c = row["monolithic"], row["cascade"]
        m_iqr = "[{:.1f}, {:.1f}]".format(m["q1"], m["q3"])
        c_iqr = "[{:.1f}, {:.1f}]".format(c["q1"], c["q3"])
        lines.append(f"{row['sigma']:12g} {m['median']:12.2f} {m_iqr:>20s} {c['median']:12.2f} {c_iqr:>20s} "
                     f"{m['median'] / c['median']:10.2f}")
    return "\n".join(lines)


BENCH_RT_PRIORITY = 50  #: the SCHED_FIFO priority of bench-wire's realtime-priority case (plant and attitude stage)


#: ``bench-wire --view``: the realtime cascade without and with the live view, alternated (A B A B)
VIEW_CASES = ("realtime cascade", "realtime cascade view", "realtime cascade 2", "realtime cascade view 2")


def wire_latency(duration: float, out: Path, progress: bool = False, view: bool = False) -> dict[str, Any]:
    """Realtime latency of both controllers and the lockstep real-time factor, services as processes,
    against the host's floor measured first in the same run (:mod:`quadcascade.floor`).

    The scenario is ``step``: hover, then the 1 m step at t = 1 s, flown for ``duration`` s. Beside
    the default realtime cascade it flies it pinned (``--pin-cpus``), with the plant and the attitude
    stage at SCHED_FIFO priority :data:`BENCH_RT_PRIORITY` ("fifo"; only where that is permitted,
    else listed in ``skipped`` with the reason) and without security ("insecure": unsigned MAVLink,
    Zenoh over plain tcp instead of mutual TLS). ``hot_us``: the codec hops of :mod:`foundation.hops`
    timed in a hot loop (:func:`hot_hops_us`), after the runs; ``zenoh_rtt_ms``: a Zenoh round trip
    over mutual TLS and over plain tcp, alternated in the same run (:func:`zenoh_round_trips`).

    ``view``: instead, only the realtime cascade without and with the live view (``run --view``: the
    view's process fed by the bridge's ground-station stream and Zenoh, no browser attached), twice
    each, alternated (:data:`VIEW_CASES`), against the same floor.
    """
    from foundation import realtime
    from quadcascade import floor, launch

    base = floor.measure(min(duration, FLOOR_S))
    if progress:
        print("bench wire: the floor (UDP echo pair) done", file=sys.stderr, flush=True)
    runs = {}
    fifo = "realtime cascade fifo"
    cases: tuple[tuple[str, Controller, RunMode], ...] = (
        ("realtime cascade", "cascade", "realtime"), ("realtime cascade pinned", "cascade", "realtime"),
        (fifo, "cascade", "realtime"), ("realtime monolithic", "monolithic", "realtime"),
        ("lockstep cascade", "cascade", "lockstep"), ("lockstep monolithic", "monolithic", "lockstep"),
        ("realtime cascade insecure", "cascade", "realtime"), ("lockstep cascade insecure", "cascade", "lockstep"))
    if view:
        cases = tuple((name, "cascade", "realtime") for name in VIEW_CASES)
    pins = realtime.pinning()
    refusal = realtime.fifo_refusal(BENCH_RT_PRIORITY) if not view else None  # tried, not guessed
    skipped = {fifo: refusal} if refusal is not None else {}
    for name, controller, mode in cases:  # security on, except the "insecure" runs (the cost of signing + auth)
        if name in skipped:
            continue
        spec = RunSpec(scenario="step", controller=controller, mode=mode, duration=duration)
        extra: dict[str, list[str]] = {}
        if "pinned" in name:
            extra = {s: ["--cpu", ",".join(map(str, sorted(c)))] for s, c in pins.items()}
        elif name == fifo:
            extra = {s: ["--rt-priority", str(BENCH_RT_PRIORITY)] for s in ("plant", "attitude")}
        shown = None
        if " view" in name:
            from quadcascade import view as view_mod

            port = view_mod.free_port()
            shown = (port, view_mod.check_ports(port))
        m = launch.run(spec, out / name.replace(" ", "-"), insecure=name.endswith("insecure"), extra=extra,
                       view=shown)
        runs[name] = {"latency_ms": m["latency_ms"], "deadline_misses": m["deadline_misses"],
                      "commands": m.get("plant_stats", {}).get("commands"),
                      "realtime_factor": m["realtime_factor"], "mse_cm2": m["mse_cm2"],
                      "solve_ms": m["solve_ms"], "hops_us": m.get("hops_us"),
                      "verdict": "ok" if m["verdict"]["ok"] else ", ".join(r["kind"] for r in m["verdict"]["reasons"])}
        if progress:
            print(f"bench wire: {name} done", file=sys.stderr, flush=True)
    if view:
        return {"duration_s": duration, "floor_ms": base, "runs": runs, "skipped": skipped, "view": True}
    zenoh_rtt = zenoh_round_trips(out / "zenoh-rtt")
    if progress:
        print("bench wire: Zenoh round trips, TLS and plain tcp, done", file=sys.stderr, flush=True)
    return {"duration_s": duration, "floor_ms": base, "runs": runs, "skipped": skipped,
            "hot_us": {"signed": hot_hops_us(signed=True), "insecure": hot_hops_us(signed=False)},
            "zenoh_rtt_ms": zenoh_rtt}


ZENOH_RTT_BYTES = 256 + 136 * 20  #: a reference (Prediction, N = 20) on the wire: the round trip's payload
ZENOH_RTT_LINKS = ("tls", "tcp")  #: mutual TLS with the run's credentials, and plain tcp without any (--insecure)


def zenoh_round_trip(link: str, n: int, folder: Path) -> list[float]:
    """``n`` round trips, ms, of a :data:`ZENOH_RTT_BYTES` payload between a client and the router
    on loopback: the client puts it as the position stage does its references, the router's own
    session puts it back on the state key, the client takes it as the position stage its states.
    ``link``: ``tls`` (a fresh secrets set in ``folder``: mutual TLS, user/password, the ACL) or
    ``tcp`` (no credentials, as ``--insecure``)."""
    import socket
    import threading

    import zenoh

    from bridge.keys import keys
    from bridge.session import build_config, load_config
    from quadcascade import launch
    from quadcascade import secrets as secrets_mod

    port = launch.free_ports(socket.SOCK_STREAM, 1)[0]
    endpoint = f"{link}/127.0.0.1:{port}"
    router_base = client_base = None
    if link == "tls":
        s = secrets_mod.init(folder, force=True)
        router_base, client_base = load_config(s.zenoh("bridge")), load_config(s.zenoh("position"))
    k = keys()
    router = zenoh.open(build_config("router", [], [endpoint], scouting_delay_ms=0, base=router_base))
    try:
        echo = router.declare_publisher(k.state)
        back = router.declare_subscriber(k.reference, lambda sample: echo.put(sample.payload))
        client = zenoh.open(build_config("client", [endpoint], [], base=client_base))
        try:
            got = threading.Event()
            sub = client.declare_subscriber(k.state, lambda _sample: got.set())
            pub = client.declare_publisher(k.reference)
            payload = bytes(ZENOH_RTT_BYTES)
            deadline = time.monotonic() + 10.0
            while not got.is_set() and time.monotonic() < deadline:  # the routes are up once one comes back
                pub.put(payload)
                got.wait(0.05)
            if not got.is_set():
                raise RuntimeError(f"no round trip over {endpoint} within 10 s")
            times: list[float] = []
            for _ in range(n):
                got.clear()
                t0 = time.perf_counter_ns()
                pub.put(payload)
                if got.wait(1.0):
                    times.append((time.perf_counter_ns() - t0) / 1e6)
                time.sleep(0.002)  # the position stage's pace is slower still; a burst would only queue
            sub.undeclare()
        finally:
            client.close()
        back.undeclare()
    finally:
        router.close()
    return times


def zenoh_round_trips(folder: Path, n: int = 2000, rounds: int = 4) -> dict[str, Any]:
    """Mutual TLS against plain tcp (:func:`zenoh_round_trip`) in the same run, alternated in
    ``rounds`` blocks so that a change of the machine's load falls on both: per link, the summary
    of every round trip (ms) and how many were lost (none came back within 1 s)."""
    per = max(1, n // rounds)
    times: dict[str, list[float]] = {link: [] for link in ZENOH_RTT_LINKS}
    for r in range(rounds):
        for link in ZENOH_RTT_LINKS if r % 2 == 0 else ZENOH_RTT_LINKS[::-1]:
            times[link] += zenoh_round_trip(link, per, folder / f"secrets-{r}")
    return {"bytes": ZENOH_RTT_BYTES, "n": per * rounds,
            **{link: {**summary(v), "lost": per * rounds - len(v)} for link, v in times.items()}}


FLOOR_S = 10.0  #: the longest the floor's echo pairs fly (each)
#: the hops of foundation.hops that the hot loop times (the codecs' share of a command's round trip)
HOT_HOPS = ("plant encode", "attitude decode", "attitude encode", "plant decode")


def hot_hops_us(signed: bool, n: int = 5000) -> dict[str, dict[str, float | int | None]]:
    """The codec hops of :mod:`foundation.hops` in a hot loop, us: the same calls on the same
    messages as the services (the exact wire; signed with a key, or not), none of the loop around them.

    * plant encode: the state's ODOMETRY + TUNNEL framed (``mav.state_messages`` + ``pack``);
    * attitude decode: that datagram parsed and its state decoded (``parse`` + ``states_from_messages``);
    * attitude encode: a command's HIL_ACTUATOR_CONTROLS + TUNNEL framed;
    * plant decode: that datagram parsed (the service's hop ends where its handler starts).
    """
    import os

    from bridge import mavlink_mapping as mav
    from bridge import security
    from bridge.mavlink_codec import MavCodec, Signing
    from bridge.messages import ActuatorMsg, StateMsg

    key = os.urandom(32)

    def sg(c: mav.Component) -> Signing | None:
        return Signing(key, security.LINK_IDS[c.name]) if signed else None
    plant_tx, att_rx = MavCodec(mav.PLANT, signing=sg(mav.PLANT)), MavCodec(
        mav.ATTITUDE_CTRL, signing=sg(mav.ATTITUDE_CTRL), senders=security.ids(mav.PLANT))
    att_tx, plant_rx = MavCodec(mav.ATTITUDE_CTRL, signing=sg(mav.ATTITUDE_CTRL)), MavCodec(
        mav.PLANT, signing=sg(mav.PLANT), senders=security.ids(mav.ATTITUDE_CTRL))
    dt_us, x, omega = 1000, hover_state(), np.full(4, 500.0)
    times: dict[str, list[float]] = {h: [] for h in HOT_HOPS}
    perf = time.perf_counter_ns
    for k in range(n):
        p0 = perf()
        state = plant_tx.pack(*mav.state_messages(StateMsg(k, 1, x), dt_us))
        p1 = perf()
        assert len(mav.states_from_messages(att_rx.parse(state), dt_us)) == 1
        p2 = perf()
        cmd = att_tx.pack(*mav.actuator_messages(ActuatorMsg(k, 1, 1, omega), 1000.0, dt_us))
        p3 = perf()
        assert len(plant_rx.parse(cmd)) == 2
        p4 = perf()
        for hop, a, b in zip(HOT_HOPS, (p0, p1, p2, p3), (p1, p2, p3, p4), strict=True):
            times[hop].append((b - a) / 1e3)
    return {h: summary(v) for h, v in times.items()}


def _ratio(a: Any, b: Any) -> float | None:
    return a / b if isinstance(a, (int, float)) and isinstance(b, (int, float)) and b > 0 else None


def _x(v: float | None, width: int = 6) -> str:
    return f"{v:{width}.1f}x" if v is not None else " " * width + "-"


def format_hops(name: str, hops_us: dict[str, Any], hot: dict[str, Any] | None = None) -> str:
    """The per-hop table of one realtime run (foundation.hops), us; beside each codec hop its
    hot-loop median (``hot``: :func:`hot_hops_us` of the same run) and the in-service/hot ratio."""
    hot = hot or {}
    lines = [f"where the control latency goes, {name} (us per command; n = {hops_us['total']['n']}):",
             f"  {'hop':28s} {'median':>8s} {'q3':>8s} {'p99':>8s} {'max':>9s} {'hot loop':>9s} {'ratio':>7s}"]
    for hop, s in hops_us.items():
        if s["n"]:
            h = hot.get(hop, {}).get("median")
            tail = f" {h:9.1f} {_x(_ratio(s['median'], h))}" if h is not None else ""
            lines.append(f"  {hop:28s} {s['median']:8.1f} {s['q3']:8.1f} {s['p99']:8.1f} {s['max']:9.1f}{tail}")
    return "\n".join(lines)


def floor_ratios(latency: dict[str, Any], floor_ms: dict[str, Any]) -> dict[str, tuple[float | None, float | None]]:
    """A latency summary's (median, p99) over each floor's of the same run (``python``, ``c``)."""
    return {lang: (_ratio(latency.get("median"), f.get("median")), _ratio(latency.get("p99"), f.get("p99")))
            for lang, f in floor_ms.items() if isinstance(f, dict)}


def format_wire(res: dict[str, Any]) -> str:
    def f(v: Any) -> str:
        return f"{v:8.3f}" if isinstance(v, (int, float)) else "       -"

    floor_ms = res.get("floor_ms", {})
    lines = [f"Services as processes on loopback, step scenario (hover, 1 m step at 1 s), {res['duration_s']:g} s"]
    for lang, s in floor_ms.items():
        if isinstance(s, dict):
            lines.append(f"floor: UDP echo pair at 500 Hz, {lang:6s}: round trip median {f(s['median'])} ms, "
                         f"p99 {f(s['p99'])} ms (n = {s['n']})")
    if "c_skipped" in floor_ms:
        lines.append(f"floor: UDP echo pair in C not flown: {floor_ms['c_skipped']}")
    lines.append(f"{'':22s} {'latency':>9s} {'median':>8s} {'p99':>8s} {'max':>8s} {'n':>7s}  deadline misses  "
                 f"RT factor  MSE cm²  x floor (median, p99)  verdict")
    for name, r in res["runs"].items():
        for k in ("control", "reference"):
            s = r["latency_ms"][k]
            tail = ""
            if k == "control":
                x = "  ".join(f"{lang} {_x(m, 5)} {_x(p, 5)}" for lang, (m, p) in floor_ratios(s, floor_ms).items())
                tail = (f"  {r['deadline_misses']:15d}  {r['realtime_factor']:9.2f}  {r['mse_cm2']:7.2f}  {x}  "
                        f"{r.get('verdict', '-')}")
            lines.append(f"{name if k == 'control' else '':22s} {k:>9s} {f(s['median'])} {f(s['p99'])} "
                         f"{f(s['max'])} {s['n']:7d}{tail}")
    for name, why in res.get("skipped", {}).items():
        lines.append(f"{name:22s} not flown: {why}")
    failed = [name for name, r in res["runs"].items() if r.get("verdict", "ok") != "ok"]
    if failed:
        lines.append(f"not ok (figures of a failed flight; its metrics.json in --out says why): {', '.join(failed)}")
    if res.get("view"):
        def pooled(with_view: bool, k: str) -> float | None:
            vals = [r["latency_ms"]["control"].get(k) for n, r in res["runs"].items() if (" view" in n) == with_view]
            vals = [v for v in vals if isinstance(v, (int, float))]
            return sum(vals) / len(vals) if vals else None
        for k in ("median", "p99"):
            on, off = pooled(True, k), pooled(False, k)
            ratio = _ratio(on, off)
            lines.append(f"control latency {k}, with the view / without (mean of the runs): "
                         + (f"{ratio:.2f}x" if ratio is not None else "-"))
    rtt = res.get("zenoh_rtt_ms")
    if rtt:
        lines.append(f"Zenoh round trip client <-> router on loopback, {rtt['bytes']} B each way (a reference), "
                     f"n = {rtt['n']} per link, alternated:")
        for link, label in (("tls", "mutual TLS (secure)"), ("tcp", "plain tcp (--insecure)")):
            t = rtt[link]
            lines.append(f"  {label:24s} median {f(t['median'])} ms  q3 {f(t['q3'])}  p99 {f(t['p99'])}  "
                         f"max {f(t['max'])}  lost {t['lost']}")
        ratio = _ratio(rtt["tls"]["median"], rtt["tcp"]["median"])
        lines.append(f"  TLS / tcp median: {_x(ratio)}")
    hot = res.get("hot_us", {})
    for name, r in res["runs"].items():
        if r.get("hops_us"):
            signing = "insecure" if name.endswith("insecure") else "signed"
            lines.append(format_hops(name, r["hops_us"], hot.get(signing)))
    return "\n".join(lines)
