"""The ``quadcascade`` command line.

Every subcommand turns bad input into one line on stderr and a non-zero exit code; results
go to stdout (``--json``: exactly one JSON object), progress and native-library chatter to
stderr. ``sim`` and ``compare`` judge their runs (``verdict`` in the summary and the JSON)
and exit with the verdict's exit code: 0 when ok (docs/verdicts.md).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any, NoReturn, TextIO

from foundation import config as config_mod
from foundation import realtime, runargs
from foundation.errors import EXIT_INTERRUPTED, EXIT_USAGE, QuadcascadeError, UsageError
from foundation.verdict import Verdict, combine
from quadcascade import bench_memory, prebuild
from quadcascade import secrets as secrets_mod
from quadcascade import view as view_mod
from quadcascade.paper import command as paper_command


class CliError(UsageError):
    """A user-facing error: printed as one line, exit code 2."""


class OneLineParser(argparse.ArgumentParser):
    """A bad flag is one line naming it (``quadcascade run: error: argument --seed: ...``), exit 2;
    the usage is for ``--help``. Its subcommands' parsers are of this class too."""

    def error(self, message: str) -> NoReturn:
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message} ({self.prog} --help lists the flags)\n")


@contextlib.contextmanager
def native_stdout_to_stderr() -> Iterator[TextIO]:
    """Send everything written to fd 1 (qpOASES' banner, solver prints) to stderr.

    Yields a text stream on the original stdout for the command's real output.
    """
    sys.stdout.flush()
    saved = os.dup(1)
    os.dup2(2, 1)
    out = os.fdopen(os.dup(saved), "w")
    try:
        yield out
    finally:
        out.flush()
        sys.stdout.flush()
        os.dup2(saved, 1)
        os.close(saved)
        out.close()


def _add_run_args(p: argparse.ArgumentParser, controller: bool = True, in_process: bool = True) -> None:
    runargs.add_run_args(p, controller=controller, distributed=not in_process,
                         out_help="folder for trajectory (.npz), metrics (.json) and plot (.png); "
                         "default results/<scenario>-<controller>")
    if in_process:
        p.add_argument("--ref-delay", type=runargs.nonneg_float, default=0.0, metavar="MS",
                       help="delay of the position stage's references to the attitude stage, ms (in process)")
        p.add_argument("--ref-loss", type=runargs.probability, default=0.0, metavar="P",
                       help="probability that a reference is lost (seeded by --seed; in process)")
    p.add_argument("--json", action="store_true", help="print exactly one JSON object on stdout")
    p.add_argument("--quiet", action="store_true", help="no progress on stderr")


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(prog="quadcascade",
                           description="Cascaded NMPC for quadrotors (Schlagenhauf et al.).")
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("sim", help="closed-loop simulation in one process (deterministic)")
    _add_run_args(p)
    view_mod.add_view_arg(p)

    p = sub.add_parser("run", help="the four services as separate processes over MAVLink and Zenoh")
    _add_run_args(p, in_process=False)
    p.add_argument("--mode", choices=runargs.RUN_MODES, default="lockstep",
                   help="lockstep: the plant is the clock master (deterministic); realtime: wall-clock paced")
    p.add_argument("--gcs", nargs="?", const="udpout:127.0.0.1:14550", default=None, metavar="ENDPOINT",
                   help="forward telemetry to a ground station (default udpout:127.0.0.1:14550)")
    p.add_argument("--gcs-trust", action="append", default=[], metavar="ADDR",
                   help="let the ground station at ADDR (IP or IP:PORT; repeatable) steer the vehicle without "
                        "signing: a local tool that cannot sign (docs/gcs.md); logged, and in metrics.json")
    p.add_argument("--inject", action="append", default=[], metavar="FAULT[@T]",
                   help="inject a fault at simulation time T s (repeatable): kill:STAGE@T, stop:STAGE:SECONDS@T, "
                   "restart:STAGE@T, loss:P, delay:MS, forge:actuator-future@T, forge:state-future@T, "
                   "forge:reference-future@T, forge:control-complete@T, forge:actuator@T, forge:actuator-badkey@T, "
                   "forge:actuator-replay@T, forge:actuator-sysid@T, forge:reference@T, forge:state@T, "
                   "forge:metrics@T (docs/verdicts.md, docs/security.md)")
    p.add_argument("--pin-cpus", action="store_true",
                   help="pin the plant and the attitude stage to a CPU each (the last two; docs/realtime.md)")
    p.add_argument("--rt-priority", dest="rt_priority", type=realtime.rt_priority, metavar="P",
                   help="run the plant and the attitude stage at SCHED_FIFO priority P (needs CAP_SYS_NICE)")
    p.add_argument("--insecure", action="store_true",
                   help="no MAVLink signing, no Zenoh authentication or access control: for debugging only "
                        "(by default every run makes a fresh secrets set in <out>/secrets)")
    view_mod.add_view_arg(p)

    for name, what in (("plant", "the simulated quadrotor (MAVLink)"),
                       ("attitude", "the attitude stage (MAVLink + Zenoh)"),
                       ("position", "the position stage (Zenoh)"),
                       ("bridge", "Zenoh router + MAVLink gateway + run recorder"),
                       ("view", "the live view of a distributed run in the browser (docs/view.md)")):
        sp = sub.add_parser(name, help=f"service: {what}; --help for its flags", add_help=False)
        sp.add_argument("service_args", nargs=argparse.REMAINDER)

    p = sub.add_parser("compare", help="run cascade and monolithic on the same scenario")
    _add_run_args(p, controller=False)

    p = sub.add_parser("bench", help="Table 2: compute time per iteration over repeated step runs, every solver "
                       "alternated (--scaling: time per solve against the horizon)")
    p.add_argument("--runs", type=int, default=5, help="step simulations per case (paper: 200)")
    p.add_argument("--config", type=Path)
    p.add_argument("--json", action="store_true", help="print exactly one JSON object on stdout")
    p.add_argument("--solvers", nargs="+", choices=bench_solvers(), default=list(bench_solvers()),
                   help="position-stage solvers to measure (IPOPT is the reference of the ratios)")
    p.add_argument("--warmup", type=int, default=1, metavar="N",
                   help="position solves discarded at the start of every run (default 1: the cold start)")
    p.add_argument("--scaling", action="store_true",
                   help="time per solve for N_p = 10, 20, 30, 60, 120 and N_a = 5, 10, 20, 40, with log-log slopes")
    p.add_argument("--samples", type=int, default=20, help="--scaling: solves timed per solver and N")
    p.add_argument("--accuracy", action="store_true",
                   help="tracking MSE of every solver against IPOPT's: step, rectangle, sigma 20 over --seeds seeds")
    p.add_argument("--seeds", type=int, default=10, help="--accuracy: seeds of the disturbed step")

    p = sub.add_parser("bench-wire", help="latency of the distributed run (services as processes)")
    p.add_argument("--duration", type=runargs.pos_float, default=20.0)
    p.add_argument("--out", type=Path, default=Path("results") / "bench-wire")
    p.add_argument("--json", action="store_true")
    p.add_argument("--view", action="store_true",
                   help="only the realtime cascade without and with the live view (run --view), alternated")

    bench_memory.add_parser(sub)
    secrets_mod.add_parser(sub)
    prebuild.add_parser(sub)

    p = sub.add_parser("paper", help="the paper's figures and tables on Dask, resumable, with a report "
                       "(docs/paper.md)")
    paper_command.add_args(p)
    p = sub.add_parser("study", help="Monte-Carlo disturbance study (Fig. 7): paper --only fig7")
    paper_command.add_args(p, study=True)

    sub.add_parser("params", help="list every parameter with its default, unit and range")

    p = sub.add_parser("log", help="summarise a flight log: a .tlog (MAVLink) or an .mcap (docs/logs.md)")
    p.add_argument("file", type=Path, metavar="FILE", help="flight.tlog or flight.mcap of a run (or any such log)")

    p = sub.add_parser("fmu", help="build or check a plant FMU", add_help=False)
    p.add_argument("fmu_args", nargs=argparse.REMAINDER)
    return parser


def bench_solvers() -> tuple[str, ...]:
    """The position-stage solvers ``bench --solvers`` takes (those of ``[position] solver``), IPOPT first."""
    choices = dict(config_mod.PositionStage.__dataclass_fields__["solver"].metadata)["choices"]
    return tuple(sorted(choices, key=lambda c: c != "ipopt"))


def _load_config(path: Path | None) -> config_mod.Config:
    return config_mod.load(path)


def _run_one(ns: argparse.Namespace, cfg: config_mod.Config, controller: runargs.Controller,
             observe: Any = None) -> Any:
    from foundation import scenarios
    from plant.factory import make_plant
    from quadcascade import cosim

    scenario = scenarios.get(ns.scenario)
    plant, plant_name = make_plant(ns.plant or cfg.plant.fmu, cfg, ns.disturbance, ns.plant_map, ns.config)
    progress = None if ns.quiet else cosim.stderr_progress(f"{scenario.name}/{controller}")
    return cosim.run(cfg, scenario, controller,
                     duration=ns.duration, sigma=ns.disturbance, seed=ns.seed, preview=not ns.no_preview,
                     plant=plant, plant_name=plant_name, ref_delay=ns.ref_delay / 1e3, ref_loss=ns.ref_loss,
                     progress=progress, observe=observe)


def _verdict_exit(command: str, v: Verdict) -> int:
    """The verdict's exit code; a run that is not ok also says so in one line on stderr."""
    if not v.ok:
        print(f"quadcascade {command}: run not ok ({', '.join(v.kinds)}, exit code {v.exit_code}): "
              f"{v.reasons[0].detail}", file=sys.stderr)
    return v.exit_code


def cmd_sim(ns: argparse.Namespace, out: TextIO) -> int:
    from foundation.host import Meter
    from quadcascade import host, metrics, report

    cfg = _load_config(ns.config)
    folder = ns.out or Path("results") / f"{ns.scenario}-{ns.controller}"
    view, feed = None, None
    if ns.view is not None:
        from foundation import scenarios

        view = view_mod.View(cfg, web_port=ns.view, rrd=folder / view_mod.RRD)
        feed = view_mod.SimFeed(view, scenarios.get(ns.scenario).setpoint)
        print(f"sim: live view at {view.url} (flight.rrd in {folder})", file=sys.stderr, flush=True)
    meter = Meter()
    r = _run_one(ns, cfg, ns.controller, observe=feed)
    m = metrics.summarize(r)
    m["host"] = host.in_process(meter.figures(), float(r.t[-1]), r.wall_s)
    paths = report.write_run(r, m, folder)
    m["files"] = [str(p) for p in paths]
    if view is not None and feed is not None:
        feed.finish(int(r.ticks[-1]), m)
        view.close()
        m["files"].append(str(folder / view_mod.RRD))
    if ns.json:
        out.write(json.dumps(m) + "\n")
    else:
        out.write(report.table(m) + "\n")
        out.write("  wrote " + ", ".join(m["files"]) + "\n")
    out.flush()
    return _verdict_exit("sim", Verdict.from_dict(m["verdict"]))


def _service_extra(ns: argparse.Namespace) -> dict[str, list[str]]:
    """The services' own flags from ``run``'s: the ground station, CPU pinning, realtime priority."""
    extra: dict[str, list[str]] = {"bridge": ["--gcs", ns.gcs]} if ns.gcs else {}
    for addr in ns.gcs_trust:
        extra.setdefault("bridge", []).extend(["--gcs-trust", addr])
    pins = realtime.pinning() if ns.pin_cpus else {}
    for s in ("plant", "attitude"):
        flags = (["--cpu", ",".join(map(str, sorted(pins[s])))] if s in pins else []) + (
            ["--rt-priority", str(ns.rt_priority)] if ns.rt_priority is not None else [])
        if flags:
            extra[s] = flags
    return extra


def cmd_run(ns: argparse.Namespace, out: TextIO) -> int:
    import dataclasses

    from quadcascade import faults as faults_mod
    from quadcascade import launch, report

    folder = ns.out or Path("results") / f"run-{ns.scenario}-{ns.controller}-{ns.mode}"
    spec = runargs.run_spec(ns, mode=ns.mode)  # a bad config fails here, before any process starts
    if ns.gcs:  # and a bad ground-station endpoint
        from bridge.mavlink_udp import parse_endpoint

        parse_endpoint(ns.gcs)
    if ns.gcs_trust:  # and an address to trust that is none
        from bridge.security import parse_trust

        for addr in ns.gcs_trust:
            parse_trust(addr)
    injected = tuple(faults_mod.parse(f) for f in ns.inject)  # and a bad fault
    loss, delay = faults_mod.wire_settings(injected)
    spec = dataclasses.replace(spec, loss=loss, delay_ms=delay)
    launch.preflight(spec)  # and a bad FMU or plant mapping: nothing has started yet
    view: tuple[int, int] | None = None
    if ns.view is not None:  # and a view that cannot start
        if ns.gcs:
            raise CliError("--view takes the bridge's ground-station stream: give --view or --gcs, not both")
        view = (ns.view, view_mod.check_ports(ns.view))
        print(f"run: live view at {view_mod.view_url('127.0.0.1', *view)}", file=sys.stderr, flush=True)
    if not ns.quiet:
        print(f"run: starting bridge, position, attitude and plant ({ns.mode}); logs in {folder}"
              + (f"; injecting {', '.join(str(f) for f in injected)}" if injected else ""),
              file=sys.stderr, flush=True)
    if ns.gcs_trust:  # always said: these addresses may steer the vehicle without signing
        print(f"run: TRUSTED to steer the vehicle unsigned (--gcs-trust): {', '.join(ns.gcs_trust)}",
              file=sys.stderr, flush=True)
    stopped: launch.StopSignalError | None = None
    try:
        m = launch.run(spec, folder, extra=_service_extra(ns), faults=injected,
                       insecure=ns.insecure, check=False, view=view)
    except launch.LaunchError as exc:
        raise launch.LaunchError(f"{exc} (logs in {folder})") from None
    except launch.StopSignalError as exc:  # SIGINT / SIGTERM: the partial record is written; show it
        stopped, m = exc, exc.metrics
    if ns.json:
        out.write(json.dumps(m) + "\n")
    elif "mse_axis_cm2" not in m:  # stopped before the plant's first tick: a partial record, no trajectory
        out.write(f"run stopped before the first tick: verdict {', '.join(Verdict.from_dict(m['verdict']).kinds)}\n"
                  f"  results and service logs in {folder}\n")
    else:
        out.write(report.table(m) + "\n" + report.latency_table(m) + "\n")
        out.write(f"  results and service logs in {folder}\n")
    if stopped is not None:  # the exit code is the signal's
        print(f"quadcascade run: {stopped} (exit code {stopped.code}): partial record in {folder / 'metrics.json'}",
              file=sys.stderr)
        return stopped.code
    return _verdict_exit("run", Verdict.from_dict(m["verdict"]))


def cmd_compare(ns: argparse.Namespace, out: TextIO) -> int:
    from quadcascade import metrics, report

    cfg = _load_config(ns.config)
    runs = {c: _run_one(ns, cfg, c) for c in runargs.CONTROLLERS}
    ms = {c: metrics.summarize(r) for c, r in runs.items()}
    folder = ns.out or Path("results") / f"{ns.scenario}-compare"
    files: list[str] = []
    for c, r in runs.items():
        files += [str(p) for p in report.write_run(r, ms[c], folder)]
    plot = folder / f"{ns.scenario}-compare.png"
    report.plot_runs(list(runs.values()), plot, f"{ns.scenario}: cascade vs. monolithic")
    files.append(str(plot))
    diff = metrics.max_diff_cm(runs["cascade"], runs["monolithic"])
    verdict = combine({c: Verdict.from_dict(m["verdict"]) for c, m in ms.items()})
    result = {"scenario": ns.scenario, "disturbance_sigma": ns.disturbance, "seed": ns.seed,
              "mse_cm2": {c: m["mse_cm2"] for c, m in ms.items()}, "max_diff_cm": diff,
              "verdict": verdict.to_dict(), "cascade": ms["cascade"], "monolithic": ms["monolithic"],
              "files": files}
    if ns.json:
        out.write(json.dumps(result) + "\n")
    else:
        for m in ms.values():
            out.write(report.table(m) + "\n")
        out.write(f"max |p_mono - p_casc| = {diff:.3g} cm\n  wrote {', '.join(files)}\n")
    out.flush()
    return _verdict_exit("compare", verdict)


def cmd_bench(ns: argparse.Namespace, out: TextIO) -> int:
    from quadcascade import bench

    for flag, value, low in (("--runs", ns.runs, 1), ("--warmup", ns.warmup, 0), ("--samples", ns.samples, 1),
                             ("--seeds", ns.seeds, 1)):
        if value < low:
            raise CliError(f"{flag} {value} must be >= {low}")
    if ns.scaling and ns.accuracy:
        raise CliError("--scaling and --accuracy are separate benchmarks: give one")
    cfg = _load_config(ns.config)
    solvers = tuple(dict.fromkeys(ns.solvers))
    if ns.accuracy:
        result = bench.accuracy(cfg, solvers=solvers, seeds=ns.seeds, progress=True)
        text = bench.format_accuracy(result)
    elif ns.scaling:
        result = bench.scaling(cfg, solvers=solvers, samples=ns.samples, warmup=max(ns.warmup, 1), progress=True)
        text = bench.format_scaling(result)
    else:
        result = bench.table2(cfg, ns.runs, progress=True, solvers=solvers, warmup=ns.warmup)
        text = bench.format_table2(result)
    out.write((json.dumps(result) if ns.json else text) + "\n")
    return 0


def cmd_bench_wire(ns: argparse.Namespace, out: TextIO) -> int:
    from quadcascade import bench, launch

    try:
        result = bench.wire_latency(ns.duration, ns.out, progress=True, view=ns.view)
    except launch.LaunchError as exc:
        raise CliError(str(exc)) from None
    out.write((json.dumps(result) if ns.json else bench.format_wire(result)) + "\n")
    return 0


def cmd_paper(ns: argparse.Namespace, out: TextIO) -> int:
    return paper_command.main(ns, out)


def cmd_study(ns: argparse.Namespace, out: TextIO) -> int:
    return paper_command.main(ns, out, study=True)


def cmd_params(ns: argparse.Namespace, out: TextIO) -> int:
    out.write(config_mod.describe() + "\n")
    return 0


def cmd_log(ns: argparse.Namespace, out: TextIO) -> int:
    from quadcascade import flightlog

    out.write("\n".join(flightlog.summary(ns.file)) + "\n")
    return 0


def cmd_fmu(ns: argparse.Namespace, out: TextIO) -> int:
    try:
        from plant.fmu import fmu_main
    except ImportError:
        raise CliError("FMU support is not available in this build") from None
    return int(fmu_main(list(ns.fmu_args), out))


COMMANDS = {"sim": cmd_sim, "run": cmd_run, "compare": cmd_compare, "bench": cmd_bench, "paper": cmd_paper,
            "study": cmd_study, "bench-wire": cmd_bench_wire, "bench-memory": bench_memory.main,
            "secrets": secrets_mod.main, "prebuild": prebuild.cmd_prebuild,
            "params": cmd_params, "fmu": cmd_fmu, "log": cmd_log}


SERVICES = ("plant", "attitude", "position", "bridge", "view")


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if args and args[0] in SERVICES:  # the services parse their own flags
        from quadcascade.launch import service_main

        return service_main(args[0], args[1:])
    parser = build_parser()
    ns = parser.parse_args(args)
    debug = bool(os.environ.get("QUADCASCADE_DEBUG"))
    try:
        with native_stdout_to_stderr() as out:
            return COMMANDS[ns.command](ns, out)
    except QuadcascadeError as exc:
        if debug:
            raise
        print(f"quadcascade {ns.command}: error: {exc}", file=sys.stderr)
        return exc.code
    except (ValueError, OSError) as exc:
        if debug:
            raise
        print(f"quadcascade {ns.command}: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print(f"quadcascade {ns.command}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED


if __name__ == "__main__":
    sys.exit(main())
