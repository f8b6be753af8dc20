"""The verdict of a run: did it fly well, and if not, why (docs/verdicts.md).

:func:`judge` is a pure function of plain data -- the trajectory (states or positions), the
set points, a few counters and what the run's services reported (failsafe, a lost stage, an
early end) -- against the bounds of ``[verdict]`` (:class:`foundation.config.VerdictBounds`).
It returns a :class:`Verdict`: ``ok`` and the :class:`Reason` s it is not, most severe first.

Every reason kind has an exit code (:data:`EXIT_CODES`, in ``foundation.errors``); a verdict's
exit code is that of its most severe reason, 0 when it is ok. Severity, most severe first::

    host_overloaded > failsafe > disarmed > diverged > hard_landing > stage_lost > incomplete
        > solver_failures > overruns > rejected_input

(a realtime run whose host did not keep real time (:class:`HostFigures`, :mod:`foundation.host`)
recorded its host, not its flight: whatever else went wrong, the experiment is invalid > the
plant had to cut the motors -- the vehicle is lost, and the cut says why > the motors were idled
because the flight controller was disarmed (a ground station's command): not a fault of the
controllers, but no run to call ok either > the vehicle is lost > it hit the ground too fast (a
cut, a disarm in the air or a divergence says why it fell, so they come first) > a part of the system is
missing > the record is partial > the controllers did not do their job as specified > the inputs
were dirty). Every kind keeps its own code (10 to 19, :data:`EXIT_CODES`): a run whose motors
were cut exits 11 even though it also diverged, and a starved realtime run exits 18 whatever its
flight did. Lockstep and in-process runs are never ``host_overloaded``: they do not need real
time.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from foundation import errors
from foundation.config import VerdictBounds
from foundation.host import stall_cause as host_stall_cause
from foundation.state import NX, P, Q

HOST_OVERLOADED = "host_overloaded"  #: realtime: the host did not keep real time
DIVERGED = "diverged"  #: non-finite state, position error or tilt beyond its bound
FAILSAFE = "failsafe"  #: the plant cut the motors
DISARMED = "disarmed"  #: the flight controller was disarmed: the plant idled the motors
HARD_LANDING = "hard_landing"  #: a touchdown faster than [verdict] max_touchdown_speed
STAGE_LOST = "stage_lost"  #: a stage fell silent past its timeout and did not come back
INCOMPLETE = "incomplete"  #: the run did not reach its end
SOLVER_FAILURES = "solver_failures"  #: position solves / attitude QPs failed more often than tolerated
OVERRUNS = "overruns"  #: position solves slower than h_p more often than tolerated
REJECTED_INPUT = "rejected_input"  #: more inputs refused than tolerated

#: every reason kind with its exit code, most severe first
EXIT_CODES: dict[str, int] = {
    HOST_OVERLOADED: errors.EXIT_HOST_OVERLOADED,
    FAILSAFE: errors.EXIT_FAILSAFE,
    DISARMED: errors.EXIT_DISARMED,
    DIVERGED: errors.EXIT_DIVERGED,
    HARD_LANDING: errors.EXIT_HARD_LANDING,
    STAGE_LOST: errors.EXIT_STAGE_LOST,
    INCOMPLETE: errors.EXIT_INCOMPLETE,
    SOLVER_FAILURES: errors.EXIT_SOLVER_FAILURES,
    OVERRUNS: errors.EXIT_OVERRUNS,
    REJECTED_INPUT: errors.EXIT_REJECTED_INPUT,
}
KINDS: tuple[str, ...] = tuple(EXIT_CODES)  #: the reason kinds, most severe first


@dataclass(frozen=True)
class Reason:
    """One reason a run is not ok: its ``kind`` (one of :data:`KINDS`) and a one-line ``detail``."""

    kind: str
    detail: str

    def __post_init__(self) -> None:
        if self.kind not in EXIT_CODES:
            raise ValueError(f"unknown verdict reason {self.kind!r}; known: {', '.join(KINDS)}")

    @property
    def exit_code(self) -> int:
        return EXIT_CODES[self.kind]

    @property
    def severity(self) -> int:
        """0 for the most severe kind, rising."""
        return KINDS.index(self.kind)

    def to_dict(self) -> dict[str, str]:
        return {"kind": self.kind, "detail": self.detail}


@dataclass(frozen=True)
class Verdict:
    """A run's verdict: ``ok`` exactly when there is no reason; reasons most severe first."""

    ok: bool
    reasons: tuple[Reason, ...] = field(default=())

    def __post_init__(self) -> None:
        reasons = tuple(sorted(self.reasons, key=lambda r: r.severity))  # stable: keeps the order within a kind
        object.__setattr__(self, "reasons", reasons)
        if self.ok != (not reasons):
            raise ValueError(f"a verdict is ok exactly when it has no reason (ok={self.ok}, {len(reasons)} reasons)")

    @classmethod
    def of(cls, reasons: Iterable[Reason]) -> Verdict:
        """The verdict with these reasons (ok if there are none)."""
        rs = tuple(reasons)
        return cls(not rs, rs)

    @property
    def kind(self) -> str:
        """``"ok"`` or the most severe reason's kind."""
        return self.reasons[0].kind if self.reasons else "ok"

    @property
    def kinds(self) -> tuple[str, ...]:
        """The distinct reason kinds, most severe first."""
        return tuple(dict.fromkeys(r.kind for r in self.reasons))

    @property
    def exit_code(self) -> int:
        """0 if ok, else the exit code of the most severe reason."""
        return self.reasons[0].exit_code if self.reasons else errors.EXIT_OK

    def to_dict(self) -> dict[str, Any]:
        return {"ok": self.ok, "reasons": [r.to_dict() for r in self.reasons]}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Verdict:
        """The inverse of :meth:`to_dict` (e.g. from a ``metrics.json``)."""
        return cls(bool(data["ok"]), tuple(Reason(str(r["kind"]), str(r["detail"])) for r in data["reasons"]))

    def summary(self) -> str:
        """One line: ``ok``, or the kinds followed by every detail."""
        if self.ok:
            return "ok"
        return f"NOT OK ({', '.join(self.kinds)}): " + "; ".join(r.detail for r in self.reasons)


def combine(verdicts: Mapping[str, Verdict]) -> Verdict:
    """One verdict over several labelled runs (e.g. ``compare``): each detail prefixed by its label."""
    return Verdict.of(Reason(r.kind, f"{label}: {r.detail}") for label, v in verdicts.items() for r in v.reasons)


@dataclass(frozen=True)
class Counts:
    """The counters a run is judged by (0 where a run has no such thing)."""

    position_solves: int = 0
    solver_failures: int = 0  #: position solves that did not converge
    attitude_steps: int = 0  #: attitude RTI steps (cascade)
    qp_failures: int = 0  #: RTI steps whose QP failed
    overruns: int = 0  #: position solves slower than h_p (realtime)
    rejected_inputs: int = 0  #: inputs refused by the receivers (malformed, non-finite, out of window)


@dataclass(frozen=True)
class HostFigures:
    """What a run measured of its host (:mod:`foundation.host`); judged only when ``realtime``.

    ``late_steps`` counts the plant's steps that ran later than ``late_step_s`` (the plant's
    ``[verdict] late_step_s``) after their deadline; ``runqueue_wait`` and ``throttled`` are
    each service's share of its wall time spent on the run queue / with its cgroup throttled.
    """

    realtime: bool = False
    realtime_factor: float | None = None  #: simulated time / wall time of the plant's clock
    steps: int = 0  #: plant steps timed
    late_steps: int = 0
    late_step_s: float = 0.0
    worst_late_s: float = 0.0
    p99_late_s: float = 0.0
    runqueue_wait: Mapping[str, float] = field(default_factory=dict)
    throttled: Mapping[str, float] = field(default_factory=dict)
    #: each service's worst loop stall (:meth:`foundation.host.Stalls.figures`' ``worst``)
    stalls: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)


def host_reasons(bounds: VerdictBounds, host: HostFigures | None) -> list[Reason]:
    """``host_overloaded`` reasons, one per bound the host broke (none for a run that is not realtime)."""
    if host is None or not host.realtime:
        return []
    out: list[str] = []
    rtf = host.realtime_factor
    if rtf is not None and rtf < bounds.min_realtime_factor:
        out.append(f"real-time factor {rtf:.2f} (simulated / wall time of the plant's clock), below [verdict] "
                   f"min_realtime_factor = {bounds.min_realtime_factor:g}")
    if host.steps > 0 and host.late_steps > bounds.max_late_steps * host.steps:
        out.append(f"{host.late_steps} of {host.steps} plant steps ({100.0 * host.late_steps / host.steps:.3g} %) "
                   f"ran more than {host.late_step_s * 1e3:g} ms late (worst {host.worst_late_s * 1e3:.0f} ms, "
                   f"p99 {host.p99_late_s * 1e3:.1f} ms), above [verdict] max_late_steps = {bounds.max_late_steps:g}")
    if host.worst_late_s > bounds.max_step_lateness_s:
        out.append(f"a plant step ran {host.worst_late_s * 1e3:.0f} ms late (the plant was stalled), above "
                   f"[verdict] max_step_lateness_s = {bounds.max_step_lateness_s:g} s")
    for figures, how in ((host.runqueue_wait, "waiting on the run queue"),
                         (host.throttled, "with its cgroup throttled")):
        for service, share in sorted(figures.items()):
            if share > bounds.max_cpu_wait:
                out.append(f"the {service} service spent {100.0 * share:.0f} % of its wall time {how}, above "
                           f"[verdict] max_cpu_wait = {bounds.max_cpu_wait:g}")
    for service, worst in sorted(host.stalls.items()):
        if worst["wall_s"] > bounds.max_stall_s and host_stall_cause(worst) == "host":
            where = "woke late from its wait" if worst["where"] == "select" else f"in {worst['where']}"
            out.append(f"the {service} service's loop did not run for {worst['wall_s'] * 1e3:.0f} ms, "
                       f"{worst['at_s']:.1f} s after its start ({where}; its threads ran "
                       f"{worst['process_cpu_s'] * 1e3:.0f} ms of CPU in it: not scheduled, or blocked in the kernel), "
                       f"above [verdict] max_stall_s = {bounds.max_stall_s:g} s")
    return [Reason(HOST_OVERLOADED, f"the host did not keep real time: {d}") for d in out]


def tilt_deg(quaternions: npt.ArrayLike) -> np.ndarray:
    """Angle between the body z axis and the world z axis, degrees, per (w, x, y, z) row (need not be unit)."""
    q = np.atleast_2d(np.asarray(quaternions, dtype=float))
    if q.ndim != 2 or q.shape[1] != 4:
        raise ValueError(f"quaternions must have shape (n, 4), got {q.shape}")
    norm2 = np.sum(q**2, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        cos = 1.0 - 2.0 * (q[:, 1] ** 2 + q[:, 2] ** 2) / norm2  # R[2, 2] of the rotation
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


def judge(bounds: VerdictBounds, *, t: npt.ArrayLike | None = None, states: npt.ArrayLike | None = None,
          positions: npt.ArrayLike | None = None, setpoints: npt.ArrayLike | None = None,
          counts: Counts | None = None, incomplete: str | None = None, failsafe: Sequence[str] = (),
          stages_lost: Sequence[str] = (), disarmed: Sequence[str] = (),
          touchdowns: Sequence[tuple[float, float]] = (), host: HostFigures | None = None) -> Verdict:
    """Judge a run from plain data against ``bounds``.

    * ``states`` (n, 13): a row with a non-finite entry, a tilt above ``max_tilt_deg`` or
      (with ``setpoints``) a position further than ``max_position_error_m`` from its set point
      is ``diverged``; ``positions`` (n, 3) may stand in for the states (no tilt then);
    * ``t`` (n,): times of the rows, s (for the details; row numbers without it);
    * ``counts``: solver / QP failures and overruns above their tolerated fraction are
      ``solver_failures`` / ``overruns``; refused inputs above their tolerated count are
      ``rejected_input``;
    * ``incomplete``, ``failsafe``, ``stages_lost``, ``disarmed``: what the run's services
      reported, each a one-line detail (``incomplete`` None if the run reached its end;
      ``disarmed``: the plant idled the motors because the flight controller was disarmed);
    * ``touchdowns``: ``(t s, vertical speed m/s)`` of every touchdown the plant recorded
      (:func:`model.ground.touchdown_speed`): one faster than ``max_touchdown_speed`` is ``hard_landing``;
    * ``host``: what a realtime run measured of its host (:func:`host_reasons`): a host that did
      not keep real time is ``host_overloaded``, ahead of every other reason.
    """
    reasons: list[Reason] = host_reasons(bounds, host)
    times = None if t is None else np.asarray(t, dtype=float).reshape(-1)

    def at(i: int) -> str:
        return f"t = {times[i]:.3f} s" if times is not None and i < len(times) else f"sample {i}"

    X = None if states is None else np.asarray(states, dtype=float).reshape(-1, NX)
    if positions is not None:
        p: np.ndarray | None = np.asarray(positions, dtype=float).reshape(-1, 3)
    else:
        p = None if X is None else X[:, P]
    rows = X if X is not None else p
    if rows is not None:
        finite = np.all(np.isfinite(rows), axis=1)
        if not finite.all():
            reasons.append(Reason(DIVERGED, f"state not finite from {at(int(np.argmin(finite)))} on"))
        if p is not None and setpoints is not None:
            err = np.linalg.norm(p - np.asarray(setpoints, dtype=float).reshape(-1, 3), axis=1)
            reasons += _above(np.where(finite, err, np.nan), bounds.max_position_error_m, at,
                              "position {:.3g} m from the set point", "max_position_error_m", "m")
        if X is not None:
            reasons += _above(np.where(finite, tilt_deg(X[:, Q]), np.nan), bounds.max_tilt_deg, at,
                              "tilted {:.3g} deg", "max_tilt_deg", "deg")
    reasons += [Reason(FAILSAFE, d) for d in failsafe]
    reasons += [Reason(DISARMED, d) for d in disarmed]
    reasons += hard_landings(bounds, touchdowns)
    reasons += [Reason(STAGE_LOST, d) for d in stages_lost]
    if incomplete is not None:
        reasons.append(Reason(INCOMPLETE, incomplete))
    c = counts or Counts()
    for kind, n, of, what, tol in (
            (SOLVER_FAILURES, c.solver_failures, c.position_solves, "position solves did not converge",
             "max_solver_failures"),
            (SOLVER_FAILURES, c.qp_failures, c.attitude_steps, "attitude QPs failed", "max_qp_failures"),
            (OVERRUNS, c.overruns, c.position_solves, "position solves took longer than h_p", "max_overruns")):
        limit = float(getattr(bounds, tol))
        if n > 0 and (of <= 0 or n > limit * of):
            share = f" ({100.0 * n / of:.3g} %)" if of > 0 else ""
            reasons.append(Reason(kind, f"{n} of {of} {what}{share}, above [verdict] {tol} = {limit:g}"))
    if c.rejected_inputs > bounds.max_rejected_inputs:
        reasons.append(Reason(REJECTED_INPUT, f"{c.rejected_inputs} inputs refused by the receivers, above "
                                              f"[verdict] max_rejected_inputs = {bounds.max_rejected_inputs}"))
    return Verdict.of(reasons)


def hard_landings(bounds: VerdictBounds, touchdowns: Sequence[tuple[float, float]]) -> list[Reason]:
    """A ``hard_landing`` reason if a touchdown ``(t, speed)`` was faster than ``max_touchdown_speed``: the
    hardest, and how many."""
    hard = [(t, v) for t, v in touchdowns if not v <= bounds.max_touchdown_speed]
    if not hard:
        return []
    t, v = max(hard, key=lambda tv: tv[1])
    more = f" ({len(hard)} of {len(touchdowns)} touchdowns that fast)" if len(touchdowns) > 1 else ""
    return [Reason(HARD_LANDING, f"touched the ground at {v:.3g} m/s at t = {t:.3f} s, above [verdict] "
                                 f"max_touchdown_speed = {bounds.max_touchdown_speed:g} m/s{more}")]


def _above(values: np.ndarray, bound: float, at: Callable[[int], str], what: str, name: str,
           unit: str) -> list[Reason]:
    """A ``diverged`` reason if a (non-NaN) value exceeds ``bound``: the largest, and when it first did."""
    over = np.nan_to_num(values, nan=-np.inf) > bound
    if not over.any():
        return []
    worst = int(np.nanargmax(values))
    return [Reason(DIVERGED, f"{what.format(values[worst])} at {at(worst)}, above [verdict] {name} = {bound:g} "
                             f"{unit} (first at {at(int(np.argmax(over)))})")]
