"""Scheduling of the 500 Hz loop's two processes (the plant and the attitude stage) in realtime runs.

* **Timer slack** (always, unprivileged): Linux lets a sleeping ``select`` wake up to 50 us late
  by default so that it can batch wake-ups; the loop asks for 1 us (``prctl(PR_SET_TIMERSLACK)``),
  so the plant's tick and the stages' timeouts end when they should.
* **CPU affinity** (``--cpu LIST``, env ``QC_CPU``; off by default, unprivileged): pin the process
  to those CPUs (``os.sched_setaffinity``), e.g. the plant on one core and the attitude stage on
  the other, so that neither waits for the other's core to be free. ``quadcascade run --pin-cpus``
  does that for both.
* **Realtime priority** (``--rt-priority P``, env ``QC_RT_PRIORITY``; off by default): SCHED_FIFO
  at priority P (1-99), which needs CAP_SYS_NICE (root, or a container with ``cap_add: [SYS_NICE]``)
  and, on a cgroup-v1 host with RT group scheduling, realtime time for the process's cgroup (Docker:
  the daemon's ``--cpu-rt-runtime`` and the container's ``cpu_rt_runtime``). Where it is refused the
  service stops at start-up with a one-line error saying which of the two is missing.
* **The CPU weight a container gets** (:func:`cgroup_note`, said once at start-up in a container):
  on a cgroup-v1 host with Docker's cgroupfs driver every container sits in ``/docker``, whose
  ``cpu.shares`` (1024) weighs the four containers together like ONE process against the host's
  other work; a container's own ``cpu_shares`` only splits that share among them. Compose's
  ``QC_CGROUP_PARENT=/`` puts each container beside the host's processes with its own weight
  (docs/realtime.md, "Containers on a shared host").
"""

from __future__ import annotations

import argparse
import ctypes
import ctypes.util
import os
import threading
from pathlib import Path

from foundation.errors import UsageError

PR_SET_TIMERSLACK = 29  #: prctl option (linux/prctl.h)
TIMER_SLACK_NS = 1000  #: the loop's timer slack, ns


def cpu_list(text: str) -> frozenset[int]:
    """``"0"``, ``"0,1"`` or ``"0-3"`` as a set of CPU numbers (argparse type)."""
    cpus: set[int] = set()
    try:
        for part in text.split(","):
            lo, _, hi = part.strip().partition("-")
            first, last = int(lo), int(hi or lo)
            if first < 0 or last < first:
                raise ValueError
            cpus.update(range(first, last + 1))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a CPU list (e.g. 1 or 0,1 or 0-3)") from None
    return frozenset(cpus)


def rt_priority(text: str) -> int:
    """A SCHED_FIFO priority 1..99 (argparse type)."""
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
    if not 1 <= v <= 99:
        raise argparse.ArgumentTypeError(f"{v} is outside the SCHED_FIFO priorities 1..99")
    return v


def add_args(p: argparse.ArgumentParser) -> None:
    """``--cpu`` and ``--rt-priority`` (defaults from ``QC_CPU`` / ``QC_RT_PRIORITY``)."""
    g = p.add_argument_group("scheduling of the realtime loop (docs/realtime.md)")
    env_cpu, env_prio = os.environ.get("QC_CPU") or None, os.environ.get("QC_RT_PRIORITY") or None
    try:
        cpus = cpu_list(env_cpu) if env_cpu else None
        prio = rt_priority(env_prio) if env_prio else None
    except argparse.ArgumentTypeError as exc:
        raise UsageError(f"environment variable {'QC_CPU' if env_cpu and cpus is None else 'QC_RT_PRIORITY'}: "
                         f"{exc}") from None
    g.add_argument("--cpu", type=cpu_list, default=cpus, metavar="LIST",
                   help="pin this service to these CPUs, e.g. 1 or 0-1 (env QC_CPU; default: not pinned)")
    g.add_argument("--rt-priority", dest="rt_priority", type=rt_priority, default=prio, metavar="P",
                   help="run at SCHED_FIFO priority P (1-99; needs CAP_SYS_NICE; env QC_RT_PRIORITY; default off)")


CAP_SYS_NICE = 23  #: capability bit (linux/capability.h)


def fifo_permitted(prio: int, status: str = "/proc/self/status") -> bool:
    """Whether a process started by this one may run at SCHED_FIFO priority ``prio``: it has
    CAP_SYS_NICE (``CapEff`` in ``status``), or its RLIMIT_RTPRIO allows ``prio``."""
    try:
        import resource

        soft, _hard = resource.getrlimit(resource.RLIMIT_RTPRIO)
        if soft == resource.RLIM_INFINITY or soft >= prio:
            return True
    except (ImportError, AttributeError, OSError, ValueError):
        pass
    try:
        with open(status) as f:
            for line in f:
                if line.startswith("CapEff:"):
                    return bool(int(line.split()[1], 16) >> CAP_SYS_NICE & 1)
    except (OSError, ValueError, IndexError):
        pass
    return False


def _refused(prio: int) -> str:
    """Why SCHED_FIFO at ``prio`` was refused: the capability, or (with it) the cgroup's realtime time."""
    if fifo_permitted(prio):
        return ("the kernel refused SCHED_FIFO although this process has CAP_SYS_NICE: its cgroup has no "
                "realtime time (cgroup v1 with RT group scheduling; Docker: start the daemon with "
                "--cpu-rt-runtime and give the container cpu_rt_runtime); leave it off otherwise")
    return ("SCHED_FIFO needs CAP_SYS_NICE (run as root, or give the container cap_add: [SYS_NICE]); "
            "leave it off otherwise")


def fifo_refusal(prio: int) -> str | None:
    """None if a thread of this process can switch to SCHED_FIFO at ``prio`` (tried in a thread of
    its own, which then ends: this process's scheduling is not touched), else why not."""
    result: list[str | None] = []

    def attempt() -> None:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(prio))  # 0: the calling thread
            result.append(None)
        except PermissionError:
            result.append(_refused(prio))
        except OSError as exc:
            result.append(f"SCHED_FIFO is not available here ({exc.strerror})")

    probe = threading.Thread(target=attempt, name="fifo-probe")
    probe.start()
    probe.join()
    return result[0] if result else "SCHED_FIFO could not be tried"


def pinning(cpus: frozenset[int] | None = None) -> dict[str, frozenset[int]]:
    """``quadcascade run --pin-cpus``: the attitude stage on the last CPU this process may use, the
    plant on the one before it (both on the same one on a single-CPU machine)."""
    have = sorted(os.sched_getaffinity(0) if cpus is None else cpus)
    return {"attitude": frozenset(have[-1:]), "plant": frozenset(have[-2:-1] or have[-1:])}


def tune(ns: argparse.Namespace, realtime: bool) -> str:
    """Apply ``ns.cpu`` / ``ns.rt_priority`` (and, in a realtime run, the timer slack); one line
    saying what was done. Raises :class:`UsageError` when a setting cannot be applied."""
    done = []
    cpus: frozenset[int] | None = getattr(ns, "cpu", None)
    prio: int | None = getattr(ns, "rt_priority", None)
    if cpus:
        have = os.sched_getaffinity(0)
        if not cpus <= have:
            raise UsageError(f"--cpu {','.join(map(str, sorted(cpus)))}: this machine lets the process use CPUs "
                             f"{','.join(map(str, sorted(have)))} only")
        os.sched_setaffinity(0, cpus)
        done.append(f"pinned to CPU {','.join(map(str, sorted(cpus)))}")
    if prio is not None:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(prio))
        except PermissionError:
            raise UsageError(f"--rt-priority {prio}: {_refused(prio)}") from None
        done.append(f"SCHED_FIFO priority {prio}")
    if realtime and _set_timer_slack(TIMER_SLACK_NS):
        done.append(f"timer slack {TIMER_SLACK_NS // 1000} us")
    note = cgroup_note() if realtime else None
    return ", ".join([*done, *([note] if note else [])]) or "default scheduling"


def cgroup_note(proc_cgroup: str = "/proc/self/cgroup", root: str = "/sys/fs/cgroup",
                marker: str = "/.dockerenv") -> str | None:
    """One line when this process runs in a container whose CPU weight is capped by a shared parent
    group (the containers together weigh like one process against the host's others); None when it
    is not in a container, its group sits at the top level, or nothing can be read."""
    if not Path(marker).exists():
        return None
    try:
        lines = Path(proc_cgroup).read_text().splitlines()
    except OSError:
        return None
    v1 = next((ln.split(":", 2)[2] for ln in lines if ln.count(":") >= 2 and "cpu" in ln.split(":")[1].split(",")),
              None)
    path, base, key, default = ((v1, Path(root) / "cpu", "cpu.shares", 1024) if v1 is not None else
                                (next((ln.split(":", 2)[2] for ln in lines if ln.startswith("0::")), ""),
                                 Path(root), "cpu.weight", 100))
    parts = [x for x in path.split("/") if x]
    if len(parts) < 2:
        return None  # a child of the root (or a private cgroup namespace): it competes with its own weight
    own = _read_int(base / path.lstrip("/") / key) or _read_int(base / key)  # inside, the group is mounted at base
    top = _read_int(base / parts[0] / key)  # the parent is not visible from inside a container
    if top is not None and top > default:
        return None
    weights = f"{key} {own if own is not None else '?'} inside /{parts[0]}"
    weights += f" ({key} {top})" if top is not None else f" (the host's; Docker's default {key} {default})"
    return (f"cpu: this container's group has {weights}: under host load the containers together weigh like one "
            f"process (compose: QC_CGROUP_PARENT=/ on a cgroupfs host, docs/realtime.md)")


def _read_int(path: Path) -> int | None:
    try:
        return int(path.read_text())
    except (OSError, ValueError):
        return None


def _set_timer_slack(ns: int) -> bool:
    """``prctl(PR_SET_TIMERSLACK, ns)``; False where there is no such call (not Linux)."""
    name = ctypes.util.find_library("c")
    try:
        libc = ctypes.CDLL(name, use_errno=True)
        return bool(libc.prctl(PR_SET_TIMERSLACK, ctypes.c_ulong(ns), 0, 0, 0) == 0)
    except (OSError, AttributeError):
        return False
