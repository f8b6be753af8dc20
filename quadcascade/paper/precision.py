"""How many repetitions each figure's statistics need, from a suite already flown (docs/paper.md, "The suite's cost").

``python -m quadcascade.paper.precision DIR [--runs 5 10 20 ...] [--seeds 10 20 30 ...]`` reads the store of a
suite flown with more repetitions than asked (``DIR/runs``, e.g. the full suite of an earlier code version: a
record is matched by what it flew, its code version aside) and recomputes every figure's numbers from its first
``n`` repetitions -- Table 2's first ``n`` runs per controller, the Monte-Carlo points' first ``n`` seeds, as a
suite of ``n`` flies them -- next to the numbers from all of them. It prints, per ``n``:

- Table 2: each stage's quartiles (Q1, median, Q3) with their bootstrap 95 % interval over the repetitions, the
  interval's half-width relative to the quartile, and whether the reference (all repetitions) lies inside;
- the paired comparisons (Fig. 5, 7, 8 and ours): the median ratio, its interval, its size (distinct, small,
  ...) and whether the reference ratio lies inside and the size is the reference's.

Reading a store only: nothing is flown. Measured numbers (Table 2) are those of the machine that flew the store.
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import sys
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any, TextIO

from foundation import config as config_mod
from quadcascade.paper import suite
from quadcascade.paper.spec import PaperRun, code_version, share
from quadcascade.paper.store import Store
from quadcascade.paper.suite import MEASURED, QUARTILE_KEYS, STAGES, Results, Settings

PAIRED_FIGURES = ("fig5", "fig7", "fig8", "latency", "inner")


class AnyCode(Results):
    """Results read from a store by what each run flew, whatever code version flew it."""

    def __init__(self, store: Store, runs: Sequence[PaperRun]) -> None:
        super().__init__(store, share(runs))
        self.by_spec: dict[str, str] = {}  #: the key a run has under this code version -> its stored key
        mine = code_version()
        for key in store.keys():
            rec = store.record(key)
            if rec is None or "spec" not in rec:
                continue
            spec = {**rec["spec"], "code": mine}
            text = json.dumps(spec, sort_keys=True, separators=(",", ":"))
            self.by_spec[hashlib.sha256(text.encode()).hexdigest()] = key

    def flown(self, run: PaperRun) -> PaperRun:
        """The stored run of what ``run`` flies: itself, else the run it shares its flight with in the suite."""
        for r in (run, self.flights.get(run.key, run)):
            if r.key in self.by_spec:
                return _Keyed(r, self.by_spec[r.key])  # type: ignore[return-value]
        return run


class _Keyed:
    """A run under another key (the stored one); every other attribute is the run's."""

    def __init__(self, run: PaperRun, key: str) -> None:
        self._run, self.key = run, key

    def __getattr__(self, name: str) -> Any:
        return getattr(self._run, name)


def table2_rows(ref: dict[str, Any], n: dict[str, Any]) -> Iterator[list[str]]:
    for solver, v in n["solvers"].items():
        m, r = v[MEASURED], ref["solvers"][solver][MEASURED]
        for stage in STAGES:
            for q in QUARTILE_KEYS:
                value, (lo, hi) = m["solve_ms"][stage][q], m["ci95"][stage][q]
                want = r["solve_ms"][stage][q]
                if value is None or lo is None or hi is None:
                    continue
                yield [solver, stage, q, f"{value:.3f}", f"[{lo:.3f}, {hi:.3f}]",
                       f"{50 * (hi - lo) / value:.1f} %", f"{want:.3f}", "yes" if lo <= want <= hi else "NO"]
        lo, hi = m["position_over_monolithic_ci95"]
        want = r["position_over_monolithic"]
        if lo is not None and hi is not None and m["position_over_monolithic"]:
            value = m["position_over_monolithic"]
            yield [solver, "position / monolithic", "ratio", f"{value:.3f}", f"[{lo:.3f}, {hi:.3f}]",
                   f"{50 * (hi - lo) / value:.1f} %", f"{want:.3f}", "yes" if lo <= want <= hi else "NO"]


def paired_dicts(obj: Any, path: str = "") -> Iterator[tuple[str, dict[str, Any]]]:
    """Every paired comparison (a dict with ``ratio_median`` and ``ci95``) in a figure's numbers, with its path."""
    if isinstance(obj, dict):
        if "ratio_median" in obj and "ci95" in obj:
            yield path, obj
            return
        for k, v in obj.items():
            yield from paired_dicts(v, f"{path}.{k}" if path else str(k))
    elif isinstance(obj, (list, tuple)):
        if len(obj) == 2 and isinstance(obj[0], str):  # a (label, paired) step of Fig. 7's rise, Fig. 8's fall
            yield from paired_dicts(obj[1], f"{path}[{obj[0]}]")
            return
        for i, v in enumerate(obj):
            label = (f"{v.get('sigma', v.get('h_p', v.get('value', i)))}" + (f"/{v['attitude']}" if "attitude" in v
                                                                              else "")) if isinstance(v, dict) else i
            yield from paired_dicts(v, f"{path}[{label}]")


def paired_rows(ref: dict[str, Any], n: dict[str, Any]) -> Iterator[list[str]]:
    want = dict(paired_dicts(ref))
    for path, p in paired_dicts(n):
        w = want.get(path)
        if w is None or p["ratio_median"] is None or w["ratio_median"] is None:
            continue
        lo, hi = p["ci95"]
        inside = lo <= w["ratio_median"] <= hi
        yield [path, str(p["n"]), f"{p['ratio_median']:.3f}", f"[{lo:.3f}, {hi:.3f}]", p["size"],
               f"{w['ratio_median']:.3f}", w["size"], "yes" if inside else "NO",
               "yes" if p["size"] == w["size"] else "NO"]


def _table(head: Sequence[str], rows: Sequence[Sequence[str]], out: TextIO) -> None:
    widths = [max(len(str(c)) for c in col) for col in zip(head, *rows, strict=True)]
    for row in (head, *rows):
        out.write("  ".join(str(c).ljust(w) for c, w in zip(row, widths, strict=True)).rstrip() + "\n")


def main(argv: Sequence[str] | None = None, out: TextIO = sys.stdout) -> int:
    p = argparse.ArgumentParser(prog="python -m quadcascade.paper.precision", description=__doc__.splitlines()[0])
    p.add_argument("out", type=Path, help="the --out of a suite flown with more repetitions (its runs/ store)")
    p.add_argument("--runs", type=int, nargs="+", default=[5, 10, 20, 30, 50, 100],
                   help="Table 2 repetitions per controller to try")
    p.add_argument("--seeds", type=int, nargs="+", default=[10, 20, 30, 40],
                   help="seeds per Monte-Carlo point to try (ours: at most the reference's)")
    p.add_argument("--quick", action="store_true", help="the store is of a --quick suite")
    p.add_argument("--ref-runs", type=int, default=200, help="the store's Table 2 repetitions (reference)")
    p.add_argument("--ref-seeds", type=int, default=50, help="the store's seeds per point (reference)")
    p.add_argument("--ref-ours-seeds", type=int, default=20, help="the store's seeds per point of ours")
    ns = p.parse_args(argv)
    base = suite.make_settings(config_mod.load(None), quick=ns.quick)

    def settings(runs: int, seeds: int, ours: int) -> Settings:
        return dataclasses.replace(base, table2_runs=runs, seeds=seeds, ours_seeds=ours)

    ref_s = settings(ns.ref_runs, ns.ref_seeds, ns.ref_ours_seeds)
    res = AnyCode(Store(ns.out), [r for f in suite.FIGURES.values() for r in f.runs(ref_s).values()])
    ref = {name: suite.FIGURES[name].numbers(ref_s, res) for name in ("table2", *PAIRED_FIGURES)}
    out.write(f"reference: {ns.ref_runs} Table 2 runs per controller, {ns.ref_seeds} seeds per point "
              f"({ns.ref_ours_seeds} of ours), from {ns.out}\n")
    for n in ns.runs:
        out.write(f"\n## Table 2 from its first {n} runs per controller\n")
        _table(["solvers", "stage", "q", "value ms", "95 % interval", "half-width", "reference", "ref inside"],
               list(table2_rows(ref["table2"], suite.table2_numbers(settings(n, ns.ref_seeds, ns.ref_ours_seeds),
                                                                     res))), out)
    for n in ns.seeds:
        ours = min(n, ns.ref_ours_seeds)
        s = settings(ns.ref_runs, n, ours)
        out.write(f"\n## Monte-Carlo points from their first {n} seeds ({ours} of ours)\n")
        rows = [[name, *row] for name in PAIRED_FIGURES
                for row in paired_rows(ref[name], suite.FIGURES[name].numbers(s, res))]
        _table(["figure", "comparison", "n", "ratio", "95 % interval", "size", "reference", "ref size", "ref inside",
                "same size"], rows, out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
