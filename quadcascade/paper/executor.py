"""Runs as independent tasks on ``dask.distributed``: skip what is stored, fly the rest, store as they finish.

By default a ``LocalCluster`` with ``workers`` single-threaded worker processes (one per core
unless told); ``scheduler="tcp://HOST:8786"`` uses an existing cluster whose workers have the
same quadcascade installed (a worker with other code fails its runs, saying so). Every run is
seeded by its own spec, so the numbers do not depend on the number of workers or on which
worker flies which run, nor on the order in which they finish. Longer runs are submitted with
a higher priority, so that the last ones to finish are short.

Results are written by this process only, one at a time, as they arrive: an interrupted suite
(Ctrl-C, a killed client, a lost cluster) keeps every run that finished, and the next one flies
only the others. A run that raises is stored as failed; a run whose worker died (dask gives up
after its ``allowed-failures``) or that the cluster lost is stored as failed with dask's error.
"""

from __future__ import annotations

import contextlib
import logging
import os
import signal
import sys
import time
import traceback
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any

from foundation.errors import UsageError
from quadcascade.paper.spec import PaperRun
from quadcascade.paper.store import Store
from quadcascade.paper.task import Outcome, execute, failed

Task = Callable[[PaperRun], Outcome]


@dataclass
class Tally:
    """How a suite went: runs asked for, found in the store, flown now, failed now; wall time."""

    total: int = 0
    cached: int = 0
    ran: int = 0
    failed: int = 0
    wall_s: float = 0.0
    workers: int = 0
    failures: list[dict[str, str]] = field(default_factory=list)  #: key, label, error of each failed run

    def to_dict(self) -> dict[str, Any]:
        return {"total": self.total, "cached": self.cached, "ran": self.ran, "failed": self.failed,
                "failures": self.failures}


def default_workers() -> int:
    """One worker per core this process may use."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


#: s per position solve and horizon node, roughly (this machine, 2026): for :func:`cost` only
SOLVE_S_PER_NODE = {"ipopt": 5e-4, "fatrop": 4e-4, "sqp_rti": 2e-5}


def cost(run: PaperRun, controller: str | None = None) -> float:
    """A rough model of a run's compute time, s (as if flown by ``controller``): for the order and the ETA only."""
    s, cfg = run.run, run.run.config
    cascade = (controller or s.controller) == "cascade"
    attitude = 0.0 if not cascade else 0.3 if getattr(cfg.attitude, "solver", "") == "qpoases" else 0.03
    per_node = SOLVE_S_PER_NODE.get(cfg.position.solver, 5e-4)  # one position solve per h_p, ~linear in N_p
    return s.run_duration * (0.12 + attitude + per_node * cfg.position.N / cfg.position.h)


def priority(run: PaperRun) -> float:
    """Longer runs first; both controllers' runs of one setting alike, so that they stay interleaved as the
    suite lists them and share the machine alike (Table 2 compares their compute times)."""
    return cost(run, "cascade")


@contextlib.contextmanager
def client(workers: int | None, scheduler: str | None) -> Iterator[Any]:
    """A ``distributed.Client``: on ``scheduler``'s cluster, or on a new ``LocalCluster`` of ``workers``."""
    from distributed import Client, LocalCluster

    if scheduler is not None:
        try:
            c = Client(scheduler, timeout="10s")
        except OSError as exc:
            raise UsageError(f"cannot reach the Dask scheduler at {scheduler}: {exc}") from None
        with c:
            yield c
        return
    n = default_workers() if workers is None else workers
    with _sigint_ignored():  # the worker processes inherit it: Ctrl-C stops this process, which stops them
        cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=":0",
                               silence_logs=logging.ERROR)
    with cluster, Client(cluster) as c:
        yield c


@contextlib.contextmanager
def _sigint_ignored() -> Iterator[None]:
    """SIGINT ignored meanwhile (processes started then keep ignoring it); a no-op off the main thread."""
    try:
        old = signal.signal(signal.SIGINT, signal.SIG_IGN)
    except ValueError:  # signals can be set in the main thread only
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, old)


def _outcome(fut: Any, run: PaperRun) -> Outcome:
    """The outcome of a finished future: its result, or a failed outcome carrying dask's error."""
    if fut.status == "finished":
        result: Outcome = fut.result()
        return result
    if fut.status != "error":  # cancelled or lost by the cluster
        return failed(run, f"dask: the run was {fut.status} by the cluster", worker="dask")
    exc, tb = fut.exception(), fut.traceback()
    return failed(run, f"{type(exc).__name__}: {exc}", "".join(traceback.format_tb(tb)) if tb else "", worker="dask")


def run_all(runs: Sequence[PaperRun], store: Store, *, workers: int | None = None, scheduler: str | None = None,
            progress: bool = True, task: Task | None = None) -> Tally:
    """Fly every run of ``runs`` that ``store`` does not hold as done, storing each outcome as it arrives.

    ``task`` flies one run (default :func:`quadcascade.paper.task.execute`)."""
    t0 = time.perf_counter()
    unique = {r.key: r for r in runs}
    todo = sorted((r for k, r in unique.items() if not store.done(k)), key=priority, reverse=True)
    tally = Tally(total=len(unique), cached=len(unique) - len(todo))
    if todo:
        with client(workers, scheduler) as c, _bar(tally, progress) as bar:
            tally.workers = len(c.scheduler_info().get("workers", {}))
            _fly(c, todo, store, tally, bar, execute if task is None else task)
    tally.wall_s = time.perf_counter() - t0
    return tally


def _fly(c: Any, todo: list[PaperRun], store: Store, tally: Tally, bar: Any, task: Task) -> None:
    from distributed import as_completed

    pending = {c.submit(task, r, key=f"quadcascade-run-{r.key}", priority=round(priority(r) * 1000)): r
               for r in todo}
    t0, left, done = time.perf_counter(), sum(map(cost, todo)), 0.0
    try:
        for fut in as_completed(list(pending)):
            run = pending.pop(fut)
            outcome = _outcome(fut, run)
            fut.release()
            store.put(outcome)
            tally.ran += 1
            if not outcome.ok:
                tally.failed += 1
                tally.failures.append({"key": run.key, "label": run.label(), "error": outcome.record["error"]})
            if bar is not None:  # ETA: the time so far scaled by the modelled cost still to come
                done, left = done + cost(run), left - cost(run)
                eta = (time.perf_counter() - t0) * max(left, 0.0) / done
                bar.set_postfix_str(f"{tally.failed} failed, ETA {bar.format_interval(eta)}", refresh=False)
                bar.update(1)
    except KeyboardInterrupt:  # Ctrl-C: one line (the command's), not the cluster's complaints while it closes
        for name in ("distributed", "tornado", "asyncio"):
            logging.getLogger(name).setLevel(logging.CRITICAL + 1)
        raise
    finally:
        if pending:  # interrupted: nothing more is wanted of the cluster
            c.cancel(list(pending), force=True)


@contextlib.contextmanager
def _bar(tally: Tally, progress: bool) -> Iterator[Any]:
    """One tqdm bar on stderr: completed / total runs (stored ones included), failures, ETA (from :func:`cost`)."""
    if not progress:
        yield None
        return
    from tqdm import tqdm

    tty = sys.stderr.isatty()
    with tqdm(total=tally.total, initial=tally.cached, unit="run", desc="paper", file=sys.stderr,
              mininterval=0.5 if tty else 15.0, dynamic_ncols=tty, ascii=not tty,
              bar_format="{desc}: {percentage:3.0f}%|{bar}| {n_fmt}/{total_fmt} runs [{elapsed}{postfix}]") as bar:
        bar.set_postfix_str("0 failed, ETA ?")
        yield bar
