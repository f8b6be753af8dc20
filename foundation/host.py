"""Did the host keep real time? The figures every service of a run records about its host.

A realtime run is an experiment on the wall clock: when the machine cannot give the plant's
1 kHz loop and the stages their CPU on time, the flight it records is the host's, not the
controllers' (docs/verdicts.md, ``host_overloaded``). Three figures say so:

* **Step lateness** (the plant, realtime only): how long after its deadline each plant step
  ran (:class:`Lateness`: the steps later than ``[verdict] late_step_s``, the worst, the p99).
  The plant's clock catches up after a stall, so a stalled host shows as a run of late steps,
  not as a shorter run.
* **Real-time factor**: simulated time / wall time of the plant's clock (the plant's record).
* **CPU starvation of each service** (:class:`Meter`, any mode): the time its main thread
  waited on the run queue for a CPU (``/proc/self/schedstat``'s second field), and, where the
  cgroup's ``cpu.stat`` is readable, the time the cgroup was throttled (v2 ``nr_throttled`` /
  ``throttled_usec``, v1 ``nr_throttled`` / ``throttled_time``), each also as a share of the
  service's wall time. A figure the host does not give is ``None``.
* **Stalls of each service's loop** (:class:`Stalls`, fed by :mod:`foundation.runtime`): a pass
  of the loop that came back more than :data:`STALL_S` later than it should have (it woke late
  from its ``select``, or one of its handlers or timers ran that long), with where, when, and
  how much CPU the loop's thread and the whole process used meanwhile. That tells the host's
  stall from ours: a loop that neither ran nor had another of its threads running was not
  run by the host (``host_overloaded`` past ``[verdict] max_stall_s``); one that computed, or
  waited on another of its own threads (Python's GIL), stalled in our code, and the flight's
  reasons stand.

Reading these files costs a few microseconds, once at the start of the loop and once at the end;
the stall meter two clock reads per pass of the loop.
"""

from __future__ import annotations

import array
import math
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

SCHEDSTAT = "/proc/self/schedstat"  #: the main thread's "on-CPU ns, run-queue wait ns, time slices"
PROC_CGROUP = "/proc/self/cgroup"
CGROUP_ROOT = "/sys/fs/cgroup"


def schedstat(path: str = SCHEDSTAT) -> tuple[int, int] | None:
    """``(ns on a CPU, ns waiting on the run queue)`` of this process's main thread; None if unreadable."""
    try:
        fields = Path(path).read_text().split()
        return int(fields[0]), int(fields[1])
    except (OSError, ValueError, IndexError):
        return None


def _stat_file(text: str) -> dict[str, int]:
    out: dict[str, int] = {}
    for line in text.splitlines():
        key, _, value = line.partition(" ")
        try:
            out[key] = int(value)
        except ValueError:
            continue
    return out


def cgroup_cpu_stat(proc_cgroup: str = PROC_CGROUP, root: str = CGROUP_ROOT) -> dict[str, int] | None:
    """This process's cgroup throttling counters: ``{"version", "nr_throttled", "throttled_ns"}``
    (cgroup v2's ``throttled_usec`` or v1's ``throttled_time``); None where no ``cpu.stat`` with
    them is readable (no cpu controller, or a host that hides it)."""
    try:
        lines = Path(proc_cgroup).read_text().splitlines()
    except OSError:
        return None
    base = Path(root)
    for line in lines:
        parts = line.split(":", 2)
        if len(parts) != 3:
            continue
        _, controllers, rel = parts
        rel = rel.lstrip("/")
        if controllers == "":  # v2: one unified hierarchy (in a container's namespace the path is "/")
            dirs, version, key, scale = [base / rel, base], 2, "throttled_usec", 1000
        elif "cpu" in controllers.split(","):
            here = [base / controllers, base / "cpu,cpuacct", base / "cpu"]
            dirs, version, key, scale = [d / rel for d in here] + here, 1, "throttled_time", 1
        else:
            continue
        for d in dirs:
            try:
                stat = _stat_file((d / "cpu.stat").read_text())
            except OSError:
                continue
            if key in stat and "nr_throttled" in stat:
                return {"version": version, "nr_throttled": stat["nr_throttled"], "throttled_ns": stat[key] * scale}
    return None


class Meter:
    """A service's CPU starvation from its start (construction) to :meth:`figures`."""

    def __init__(self, clock: Callable[[], float] = time.monotonic,
                 sched: Callable[[], tuple[int, int] | None] = schedstat,
                 cgroup: Callable[[], dict[str, int] | None] = cgroup_cpu_stat) -> None:
        self._clock, self._sched, self._cgroup = clock, sched, cgroup
        self.t0 = clock()
        self.sched0 = sched()
        self.cgroup0 = cgroup()

    def figures(self) -> dict[str, Any]:
        """``wall_s``, ``cpu_s`` and ``runqueue_wait_s`` / ``runqueue_wait`` (share of the wall time)
        of the main thread, and ``cgroup`` (``version``, ``nr_throttled``, ``throttled_s``,
        ``throttled``: share of the wall time) since the start; None where the host gives none."""
        wall = max(self._clock() - self.t0, 1e-9)
        s0, s1 = self.sched0, self._sched()
        out: dict[str, Any] = {"wall_s": wall, "cpu_s": None, "runqueue_wait_s": None, "runqueue_wait": None,
                               "cgroup": None}
        if s0 is not None and s1 is not None:
            wait = (s1[1] - s0[1]) / 1e9
            out.update(cpu_s=(s1[0] - s0[0]) / 1e9, runqueue_wait_s=wait, runqueue_wait=wait / wall)
        c0, c1 = self.cgroup0, self._cgroup()
        if c0 is not None and c1 is not None and c0["version"] == c1["version"]:
            throttled = (c1["throttled_ns"] - c0["throttled_ns"]) / 1e9
            out["cgroup"] = {"version": c1["version"], "nr_throttled": c1["nr_throttled"] - c0["nr_throttled"],
                             "throttled_s": throttled, "throttled": throttled / wall}
        return out


STALL_S = 0.02  #: a pass of a service loop this much later than due is a stall (10 periods of the 2 ms loop)


class Stalls:
    """The stalls of one service loop (see the module docstring): their count, total and the worst.

    :meth:`add` takes one stall: ``where`` (what the loop was doing: ``select`` for a late wake-up,
    else the handler's or timer's name), its length ``wall_s``, the CPU time the loop's thread
    (``thread_cpu_s``) and the whole process (``process_cpu_s``) used in it, and ``at_s``, seconds
    since the loop started. Bounded memory: the worst stall is kept, the others are counted.
    """

    __slots__ = ("count", "total_s", "worst")

    def __init__(self) -> None:
        self.count = 0
        self.total_s = 0.0
        self.worst: dict[str, Any] | None = None

    def add(self, where: str, wall_s: float, thread_cpu_s: float, process_cpu_s: float, at_s: float) -> None:
        self.count += 1
        self.total_s += wall_s
        if self.worst is None or wall_s > self.worst["wall_s"]:
            self.worst = {"where": where, "wall_s": wall_s, "thread_cpu_s": thread_cpu_s,
                          "process_cpu_s": process_cpu_s, "at_s": at_s}

    def figures(self) -> dict[str, Any]:
        return {"stall_s": STALL_S, "count": self.count, "total_s": self.total_s, "worst": self.worst}


def stall_cause(worst: Mapping[str, Any]) -> str:
    """Whose stall ``worst`` (:meth:`Stalls.figures`'s) was: ``"host"`` (the process's threads together
    ran for less than half of it: the host did not run the service), else ``"service"`` (most of
    that CPU was the loop's own thread: its code ran) or ``"thread"`` (another thread of the
    process ran: the loop waited on it, e.g. for Python's GIL)."""
    wall = max(float(worst["wall_s"]), 1e-9)
    process = float(worst["process_cpu_s"])
    if process < 0.5 * wall:
        return "host"
    return "service" if float(worst["thread_cpu_s"]) >= 0.5 * process else "thread"


class Lateness:
    """How late the plant's steps ran against their deadlines (realtime): a count, the worst, the p99.

    Bounded memory whatever the run's length: steps up to :data:`FINE_S` late go into 0.1 ms bins,
    later ones (a stalled host) are kept as they are (at most one per step of the stall).
    """

    BIN_S = 1e-4  #: width of a bin, s
    FINE_S = 0.1  #: beyond this the lateness is kept as it is

    __slots__ = ("_big", "_bins", "_nbins", "late", "late_s", "steps", "worst_s")

    def __init__(self, late_s: float) -> None:
        self.late_s = late_s  #: a step later than this is counted as late
        self.steps = 0
        self.late = 0
        self.worst_s = 0.0
        self._nbins = round(self.FINE_S / self.BIN_S)
        self._bins = array.array("q", bytes(8 * self._nbins))
        self._big: list[float] = []

    def add(self, late_s: float) -> None:
        """One step that ran ``late_s`` after its deadline (negative: early, counted as on time)."""
        self.steps += 1
        if late_s <= 0.0:
            self._bins[0] += 1
            return
        if late_s > self.late_s:
            self.late += 1
        if late_s > self.worst_s:
            self.worst_s = late_s
        i = int(late_s / self.BIN_S)
        if i < self._nbins:
            self._bins[i] += 1
        else:
            self._big.append(late_s)

    def quantile(self, q: float) -> float:
        """The ``q`` quantile of the lateness, s (a bin's upper edge below :data:`FINE_S`); 0 with no step."""
        if self.steps == 0:
            return 0.0
        rank = max(1, math.ceil(q * self.steps))
        seen = 0
        for i, n in enumerate(self._bins):
            seen += n
            if seen >= rank:
                return min((i + 1) * self.BIN_S, self.worst_s)
        big = sorted(self._big)
        return big[min(len(big) - 1, rank - seen - 1)]

    def figures(self) -> dict[str, Any]:
        return {"steps": self.steps, "late_steps": self.late, "late_step_s": self.late_s,
                "worst_late_ms": self.worst_s * 1e3, "p99_late_ms": self.quantile(0.99) * 1e3}
