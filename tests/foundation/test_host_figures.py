"""The host verdict (issue 21): a realtime run whose host did not keep real time is ``host_overloaded``
first, with the figure; lockstep and in-process runs never are; the host figures are read from
/proc and the cgroup's cpu.stat (files of a test's own here: synthetic figures, no wall clock)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from foundation import errors, host
from foundation import verdict as vd
from foundation.config import Config
from foundation.state import hover_state
from foundation.verdict import Counts, HostFigures, judge

#: a realtime run on a host that kept real time (the figures of a clean 5 s hover)
KEPT = HostFigures(realtime=True, realtime_factor=0.999, steps=5000, late_steps=40, late_step_s=0.002,
                   worst_late_s=0.013, p99_late_s=0.0077, runqueue_wait={"plant": 0.28, "attitude": 0.25},
                   throttled={"plant": 0.0})


def starved(**kw: object) -> HostFigures:
    return HostFigures(**{**KEPT.__dict__, **kw})  # type: ignore[arg-type]


def test_a_host_that_kept_real_time_is_judged_as_today(cfg: Config) -> None:
    assert judge(cfg.verdict, host=KEPT).ok
    assert judge(cfg.verdict, host=None).ok
    at_limits = starved(realtime_factor=0.9, late_steps=2500, worst_late_s=0.2,
                        runqueue_wait={"position": 0.6}, throttled={"bridge": 0.6})
    assert judge(cfg.verdict, host=at_limits).ok  # every bound is inclusive
    flight = judge(cfg.verdict, host=KEPT, counts=Counts(position_solves=100, overruns=10))
    assert [r.kind for r in flight.reasons] == ["overruns"] and flight.exit_code == errors.EXIT_OVERRUNS


@pytest.mark.parametrize(("figures", "needle"), [
    (starved(realtime_factor=0.52), "real-time factor 0.52 (simulated / wall time of the plant's clock), below "
                                    "[verdict] min_realtime_factor = 0.9"),
    (starved(late_steps=3000), "3000 of 5000 plant steps (60 %) ran more than 2 ms late (worst 13 ms, p99 7.7 ms), "
                               "above [verdict] max_late_steps = 0.5"),
    (starved(worst_late_s=1.502), "a plant step ran 1502 ms late (the plant was stalled), above [verdict] "
                                  "max_step_lateness_s = 0.2 s"),
    (starved(runqueue_wait={"plant": 0.1, "position": 0.91}),
     "the position service spent 91 % of its wall time waiting on the run queue, above [verdict] max_cpu_wait = 0.6"),
    (starved(throttled={"attitude": 0.7}), "the attitude service spent 70 % of its wall time with its cgroup "
                                           "throttled, above [verdict] max_cpu_wait = 0.6"),
    (starved(stalls={"attitude": {"where": "select", "wall_s": 0.323, "thread_cpu_s": 0.0, "process_cpu_s": 0.002,
                                  "at_s": 12.84}}),
     "the attitude service's loop did not run for 323 ms, 12.8 s after its start (woke late from its wait; its "
     "threads ran 2 ms of CPU in it: not scheduled, or blocked in the kernel), above [verdict] max_stall_s = 0.2 s"),
])
def test_a_starved_realtime_run_says_so_first_with_the_figure(cfg: Config, figures: HostFigures,
                                                               needle: str) -> None:
    X = np.tile(hover_state(), (11, 1))
    X[5:, 0] = 5.0  # and it also diverged (and its motors were cut): the host reason still comes first
    v = judge(cfg.verdict, t=np.arange(11) * 0.1, states=X, setpoints=np.zeros((11, 3)), host=figures,
              failsafe=("the plant cut the motors at t = 0.5 s",), counts=Counts(rejected_inputs=2))
    assert v.kinds == ("host_overloaded", "failsafe", "diverged", "rejected_input")
    assert v.reasons[0].detail == f"the host did not keep real time: {needle}"
    assert [r.kind for r in v.reasons].count("host_overloaded") == 1
    assert v.exit_code == errors.EXIT_HOST_OVERLOADED == 18


def test_each_broken_bound_is_a_reason_and_bounds_come_from_the_config(cfg: Config) -> None:
    worst = starved(realtime_factor=0.4, late_steps=4000, worst_late_s=2.0, runqueue_wait={"plant": 0.9},
                    throttled={"plant": 0.8})
    assert [r.kind for r in judge(cfg.verdict, host=worst).reasons] == ["host_overloaded"] * 5
    strict = cfg.replace(verdict={"min_realtime_factor": 1.0, "max_late_steps": 0.0, "max_step_lateness_s": 0.01,
                                  "max_cpu_wait": 0.2})
    details = [r.detail for r in judge(strict.verdict, host=KEPT).reasons]
    assert len(details) == 5 and "below [verdict] min_realtime_factor = 1" in details[0]
    assert "the attitude service spent 25 %" in details[3] and "the plant service spent 28 %" in details[4]
    lenient = cfg.replace(verdict={"min_realtime_factor": 0.0, "max_late_steps": 1.0, "max_step_lateness_s": 1e6,
                                   "max_cpu_wait": 1.0})
    assert judge(lenient.verdict, host=worst).ok


def test_lockstep_and_in_process_runs_never_get_host_overloaded(cfg: Config) -> None:
    worst = starved(realtime=False, realtime_factor=0.01, late_steps=5000, worst_late_s=30.0,
                    runqueue_wait={"plant": 0.99})
    assert judge(cfg.verdict, host=worst).ok
    assert not vd.host_reasons(cfg.verdict, worst) and not vd.host_reasons(cfg.verdict, None)


def test_lateness_counts_late_steps_the_worst_and_the_p99() -> None:
    late = host.Lateness(0.002)
    assert late.figures() == {"steps": 0, "late_steps": 0, "late_step_s": 0.002, "worst_late_ms": 0.0,
                              "p99_late_ms": 0.0}
    for _ in range(970):
        late.add(-1e-5)  # early or on time
    for _ in range(20):
        late.add(0.0015)
    for s in (0.003, 0.004, 0.05, 0.35, 0.5, 0.8, 1.0, 1.2, 1.4, 1.5):  # a stall: kept exactly
        late.add(s)
    f = late.figures()
    assert (f["steps"], f["late_steps"]) == (1000, 10)
    assert f["worst_late_ms"] == pytest.approx(1500.0)
    assert f["p99_late_ms"] == pytest.approx(1.6)  # the 990th step: a 1.5 ms step's 0.1 ms bin's upper edge
    assert late.quantile(0.995) == pytest.approx(0.5)  # the 995th: the stall's second step, kept exactly
    assert late.quantile(1.0) == pytest.approx(1.5)


def write(path: Path, text: str) -> str:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return str(path)


def test_cgroup_throttling_is_read_on_v2_and_v1(tmp_path: Path) -> None:
    v2 = tmp_path / "v2"
    proc = write(v2 / "proc", "0::/user.slice/run.scope\n")
    write(v2 / "cg" / "user.slice" / "run.scope" / "cpu.stat",
          "usage_usec 100\nnr_periods 50\nnr_throttled 7\nthrottled_usec 2500\n")
    assert host.cgroup_cpu_stat(proc, str(v2 / "cg")) == {"version": 2, "nr_throttled": 7, "throttled_ns": 2_500_000}
    ns = write(v2 / "proc-ns", "0::/\n")  # in a container's cgroup namespace: the root is its own
    write(v2 / "ns" / "cpu.stat", "nr_throttled 1\nthrottled_usec 10\n")
    assert host.cgroup_cpu_stat(ns, str(v2 / "ns")) == {"version": 2, "nr_throttled": 1, "throttled_ns": 10_000}
    v1 = tmp_path / "v1"
    proc1 = write(v1 / "proc", "12:memory:/docker/abc\n4:cpu,cpuacct:/docker/abc\n0::/\n")
    write(v1 / "cg" / "cpu,cpuacct" / "docker" / "abc" / "cpu.stat",
          "nr_periods 10\nnr_throttled 3\nthrottled_time 123456\n")
    assert host.cgroup_cpu_stat(proc1, str(v1 / "cg")) == {"version": 1, "nr_throttled": 3, "throttled_ns": 123456}
    none = write(tmp_path / "none", "12:memory:/x\n")  # no cpu controller; and no such file
    assert host.cgroup_cpu_stat(none, str(tmp_path)) is None
    assert host.cgroup_cpu_stat(str(tmp_path / "missing"), str(tmp_path)) is None
    no_counters = write(tmp_path / "nc" / "proc", "0::/\n")
    write(tmp_path / "nc" / "cpu.stat", "usage_usec 100\n")  # v2 without the cpu controller enabled
    assert host.cgroup_cpu_stat(no_counters, str(tmp_path / "nc")) is None


def test_the_meter_gives_the_starvation_since_its_start_as_shares_of_the_wall_time() -> None:
    now = [10.0]
    sched = iter([(1_000_000_000, 500_000_000), (1_800_000_000, 2_500_000_000)])
    cgroup = iter([{"version": 1, "nr_throttled": 2, "throttled_ns": 1_000_000_000},
                   {"version": 1, "nr_throttled": 6, "throttled_ns": 2_000_000_000}])
    meter = host.Meter(clock=lambda: now[0], sched=lambda: next(sched), cgroup=lambda: next(cgroup))
    now[0] = 14.0
    f = meter.figures()
    assert f["wall_s"] == 4.0 and f["cpu_s"] == pytest.approx(0.8) and f["runqueue_wait_s"] == pytest.approx(2.0)
    assert f["runqueue_wait"] == pytest.approx(0.5)
    assert f["cgroup"] == {"version": 1, "nr_throttled": 4, "throttled_s": pytest.approx(1.0),
                           "throttled": pytest.approx(0.25)}
    blind = host.Meter(clock=lambda: now[0], sched=lambda: None, cgroup=lambda: None).figures()
    assert blind["runqueue_wait"] is None and blind["cgroup"] is None and blind["cpu_s"] is None
    assert host.schedstat("/nonexistent/schedstat") is None
    real = host.schedstat()  # this process's own (Linux)
    assert real is None or (real[0] > 0 and real[1] >= 0)


def test_a_stall_of_our_own_code_is_no_host_reason(cfg: Config) -> None:
    """A loop that computed through its stall, or waited on another of its own threads (the GIL),
    stalled in our code: the flight's reasons stand alone; one within max_stall_s is no reason."""
    def stall(wall: float, thread: float, process: float) -> HostFigures:
        return starved(stalls={"attitude": {"where": "AttitudeRelay.on_states", "wall_s": wall,
                                            "thread_cpu_s": thread, "process_cpu_s": process, "at_s": 3.0}})
    assert judge(cfg.verdict, host=stall(0.5, 0.49, 0.5)).ok  # its own code ran: not the host's
    assert judge(cfg.verdict, host=stall(0.5, 0.01, 0.45)).ok  # another thread of it ran: not the host's
    assert judge(cfg.verdict, host=stall(0.2, 0.0, 0.0)).ok  # at the bound: inclusive
    assert judge(cfg.verdict, host=stall(0.21, 0.0, 0.0)).kinds == ("host_overloaded",)
    lockstep = HostFigures(**{**stall(5.0, 0.0, 0.0).__dict__, "realtime": False})
    assert judge(cfg.verdict, host=lockstep).ok  # lockstep needs no real time
