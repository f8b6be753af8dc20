"""``quadcascade paper`` (and its alias ``quadcascade study`` = ``paper --only fig7``).

Runs the suite (:mod:`quadcascade.paper.suite`) on Dask, skipping what ``--out`` already holds,
then writes every selected figure, ``numbers.json``, ``report.md`` and ``report.html`` into
``--out``. stdout: a short summary, or with ``--json`` exactly one JSON object with every
figure's numbers; stderr: the progress bar. Exit code 0 when every run finished (whatever its
verdict: a diverging run is data for its figure), 4 when some run failed (the figures and the
report are written from the others), 2 for bad input, 130 when interrupted (the finished runs
are kept; the next call flies only the others).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any, TextIO

from foundation import config as config_mod
from foundation import runargs
from foundation.errors import EXIT_OK, EXIT_RUNTIME, UsageError
from quadcascade.paper.spec import MC_SEEDS, share, solver_choices

DEFAULT_OUT = Path("results") / "paper"
#: ``quadcascade study``'s defaults (before it became ``paper --only fig7``)
STUDY_SIGMAS = [0.0, 2.0, 5.0]
STUDY_SEEDS = 5


def add_args(p: argparse.ArgumentParser, *, study: bool = False) -> None:
    """The flags of ``paper`` (``study``: those of the alias, with its old defaults)."""
    if not study:
        p.add_argument("--quick", action="store_true",
                       help="the reduced suite (3 seeds, 3 Table 2 runs, short runs): about a minute on 2 cores")
        p.add_argument("--only", metavar="FIGS",
                       help="comma-separated subset of fig3,fig4,fig5,fig6,fig7,fig8,table2,fig9 and our latency,inner "
                       "(default: all)")
    p.add_argument("--workers", type=runargs.whole_number(1), metavar="N",
                   help="Dask workers of the local cluster (default: one per core)")
    p.add_argument("--scheduler", metavar="ADDRESS",
                   help="use an existing Dask cluster, e.g. tcp://HOST:8786 (same quadcascade on its workers)")
    p.add_argument("--out", type=Path, default=DEFAULT_OUT,
                   help=f"figures, report and the result store (runs/); default {DEFAULT_OUT}")
    p.add_argument("--config", type=Path, help="TOML file overriding Table 1's defaults")
    p.add_argument("--solver", choices=solver_choices("position"), help="position solver of the suite (default: "
                   "the config's); Table 2 adds the paper's solvers")
    p.add_argument("--seeds", type=runargs.whole_number(1), default=STUDY_SEEDS if study else None,
                   help="seeds per Monte-Carlo point of Fig. 5, 7, 8"
                   + ("" if study else f" (default {MC_SEEDS}, the paper 50; quick 3)"))
    p.add_argument("--sigmas", type=runargs.nonneg_float, nargs="+", default=STUDY_SIGMAS if study else None,
                   metavar="SIGMA", help="Fig. 7's disturbances, rad/s^2" + ("" if study else
                                                                            " (default 0 5 10 20 40, quick 0 20 40)"))
    p.add_argument("--json", action="store_true", help="print exactly one JSON object on stdout")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def main(ns: argparse.Namespace, out: TextIO, *, study: bool = False) -> int:
    from quadcascade.paper import executor, figures, report, suite
    from quadcascade.paper.store import Store

    if ns.scheduler is not None and ns.workers is not None:
        raise UsageError("--workers sizes the local cluster; with --scheduler the cluster has its own workers")
    cfg = config_mod.load(ns.config)
    if ns.solver is not None:
        cfg = cfg.replace(position={"solver": ns.solver})
    names = ["fig7"] if study else suite.select(ns.only)
    s = suite.make_settings(cfg, quick=getattr(ns, "quick", False), seeds=ns.seeds, sigmas=ns.sigmas)
    runs = {n: suite.FIGURES[n].runs(s) for n in names}
    flights = share(r for rs in runs.values() for r in rs.values())  # a run two figures share is flown once
    store = Store(ns.out)
    tally = executor.run_all(list(flights.values()), store, workers=ns.workers, scheduler=ns.scheduler,
                             progress=not ns.quiet)

    res = suite.Results(store, flights)
    numbers = {n: suite.FIGURES[n].numbers(s, res) for n in names}
    ns.out.mkdir(parents=True, exist_ok=True)
    files = {n: p for n in names if (p := figures.draw(n, s, res, ns.out)) is not None}
    claims = [c for n in names for c in suite.FIGURES[n].claims(s, numbers[n])]
    measured = {"wall_s": tally.wall_s, "workers": tally.workers,
                "figures": {n: {"runs": len({flights[r.key].key for r in rs.values()}),
                                "core_s": sum(res.wall_s(r) for r in {flights[r.key].key: r for r in rs.values()}
                                              .values())}
                            for n, rs in runs.items()}}
    result: dict[str, Any] = {"suite": s.suite, "settings": s.to_dict(), "out": str(ns.out), "runs": tally.to_dict(),
                              "figures": numbers, suite.MEASURED: measured}
    numbers_path = ns.out / "numbers.json"
    numbers_path.write_text(json.dumps(result, indent=1) + "\n")
    flown = f"on {tally.workers} Dask workers" if tally.ran else "(all from the store)"
    run_line = (f"{tally.total} runs: {tally.cached} from the store, {tally.ran} flown now {flown}, "
                f"{tally.failed} failed; {tally.wall_s:.0f} s.")
    paths = report.write(ns.out, report.blocks(s, names, numbers, claims, files, run_line))
    result["files"] = [str(p) for p in [*files.values(), numbers_path, *paths]]

    if study:  # the output of the old `study`: Fig. 7's rows
        from quadcascade import bench

        rows = {"seeds": s.seeds, "rows": numbers["fig7"]["rows"]}
        if ns.json or not tally.failed:  # (a median of no runs has no table row)
            out.write((json.dumps(rows) if ns.json else bench.format_study(rows)) + "\n")
    elif ns.json:
        out.write(json.dumps(result) + "\n")
    else:
        out.write(f"{run_line}\n" + "".join(f"  {c.figure}: {c.claim}: {c.ours} (holds: {c.holds or '-'})\n"
                                             for c in claims))
        out.write(f"  wrote {', '.join(result['files'])}\n")
    out.flush()
    if tally.failed:
        first = tally.failures[0]
        print(f"quadcascade {'study' if study else 'paper'}: {tally.failed} of {tally.total} runs failed "
              f"(first: {first['label']}: {first['error'].splitlines()[0]}); the others are in {ns.out / 'report.md'}",
              file=sys.stderr)
        return EXIT_RUNTIME
    return EXIT_OK
