"""The verdict of a run: each reason triggers, bounds come from [verdict], exit codes by severity."""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
import pytest
from helpers import ROOT

from foundation import config as cm
from foundation import errors
from foundation import verdict as vd
from foundation.config import Config
from foundation.state import hover_state
from foundation.verdict import Counts, Reason, Verdict, judge
from quadcascade import metrics, report
from quadcascade.result import RunResult

N = 101
T = np.arange(N) * 0.01


def hovering(n: int = N) -> np.ndarray:
    return np.tile(hover_state(), (n, 1))


def tilted(deg: float) -> np.ndarray:
    """A hover state rolled by ``deg`` about body x."""
    x = hover_state()
    x[6:10] = [np.cos(np.radians(deg) / 2), np.sin(np.radians(deg) / 2), 0.0, 0.0]
    return x


def kinds(v: Verdict) -> list[str]:
    return [r.kind for r in v.reasons]


def test_a_clean_run_is_ok_with_exit_0(cfg: Config) -> None:
    X = hovering()
    v = judge(cfg.verdict, t=T, states=X, setpoints=X[:, 0:3],
              counts=Counts(position_solves=17, attitude_steps=2500))
    assert v.ok and v.reasons == () and v.exit_code == errors.EXIT_OK == 0
    assert v.to_dict() == {"ok": True, "reasons": []} and v.summary() == "ok"


def test_a_non_finite_state_is_diverged(cfg: Config) -> None:
    X = hovering()
    X[40:, 3] = np.nan
    v = judge(cfg.verdict, t=T, states=X, setpoints=np.zeros((N, 3)))
    assert kinds(v) == ["diverged"] and "not finite from t = 0.400 s" in v.reasons[0].detail
    assert v.exit_code == errors.EXIT_DIVERGED
    X[60:, 0] = np.inf  # the non-finite rows are not also judged as far away
    assert kinds(judge(cfg.verdict, states=X, setpoints=np.zeros((N, 3)))) == ["diverged"]


def test_position_error_beyond_the_bound_is_diverged_and_the_bound_comes_from_config(cfg: Config) -> None:
    p = np.zeros((N, 3))
    p[50:, 1] = np.linspace(0, 3, N - 50)  # leaves the set point, 3 m at the end
    v = judge(cfg.verdict, t=T, positions=p, setpoints=np.zeros((N, 3)))
    assert kinds(v) == ["diverged"]
    assert v.reasons[0].detail.startswith("position 3 m from the set point at t = 1.000 s, above [verdict] "
                                          "max_position_error_m = 2 m (first at t = ")
    assert judge(cfg.verdict, positions=p[:75], setpoints=np.zeros((75, 3))).ok  # 1.5 m < 2 m
    loose = cm.from_dict({"verdict": {"max_position_error_m": 5.0}})
    assert judge(loose.verdict, positions=p, setpoints=np.zeros((N, 3))).ok
    tight = cfg.replace(verdict={"max_position_error_m": 0.5})
    assert kinds(judge(tight.verdict, positions=p[:75], setpoints=np.zeros((75, 3)))) == ["diverged"]


def test_tilt_beyond_the_bound_is_diverged(cfg: Config) -> None:
    assert vd.tilt_deg([tilted(d)[6:10] for d in (0, 30, 90, 180)]) == pytest.approx([0, 30, 90, 180])
    assert vd.tilt_deg([2.0, 0, 0, 0]) == pytest.approx([0])  # scale does not matter
    with pytest.raises(ValueError, match="shape"):
        vd.tilt_deg(hover_state())
    X = hovering()
    X[70] = tilted(75)
    v = judge(cfg.verdict, t=T, states=X, setpoints=X[:, 0:3])
    assert kinds(v) == ["diverged"]
    assert v.reasons[0].detail == ("tilted 75 deg at t = 0.700 s, above [verdict] max_tilt_deg = 60 deg "
                                   "(first at t = 0.700 s)")
    assert judge(cfg.replace(verdict={"max_tilt_deg": 80}).verdict, states=X).ok
    X[70] = tilted(55)
    assert judge(cfg.verdict, states=X).ok


def test_reports_of_the_services_become_reasons(cfg: Config) -> None:
    v = judge(cfg.verdict, failsafe=["tick 2020: no command for 20 ms: motors off"],
              stages_lost=["attitude: silent since t = 2.0 s"], incomplete="ended at tick 3000 of 5000")
    assert kinds(v) == ["failsafe", "stage_lost", "incomplete"]
    assert v.reasons[2] == Reason("incomplete", "ended at tick 3000 of 5000")
    assert v.exit_code == errors.EXIT_FAILSAFE


@pytest.mark.parametrize(
    ("counts", "kind", "needle"),
    [
        (Counts(position_solves=17, solver_failures=3), "solver_failures",
         "3 of 17 position solves did not converge (17.6 %), above [verdict] max_solver_failures = 0.05"),
        (Counts(attitude_steps=2500, qp_failures=200), "solver_failures",
         "200 of 2500 attitude QPs failed (8 %), above [verdict] max_qp_failures = 0.05"),
        (Counts(position_solves=100, overruns=6), "overruns",
         "6 of 100 position solves took longer than h_p (6 %), above [verdict] max_overruns = 0.05"),
        (Counts(rejected_inputs=1), "rejected_input",
         "1 inputs refused by the receivers, above [verdict] max_rejected_inputs = 0"),
        (Counts(solver_failures=1), "solver_failures", "1 of 0 position solves did not converge,"),
    ],
)
def test_counts_above_their_tolerance(cfg: Config, counts: Counts, kind: str, needle: str) -> None:
    v = judge(cfg.verdict, counts=counts)
    assert kinds(v) == [kind] and needle in v.reasons[0].detail
    assert v.exit_code == vd.EXIT_CODES[kind]


def test_counts_within_their_tolerance_are_ok(cfg: Config) -> None:
    at_limit = Counts(position_solves=100, solver_failures=5, attitude_steps=100, qp_failures=5, overruns=5)
    assert judge(cfg.verdict, counts=at_limit).ok
    strict = cfg.replace(verdict={"max_solver_failures": 0.0, "max_rejected_inputs": 3})
    assert kinds(judge(strict.verdict, counts=at_limit)) == ["solver_failures"]
    assert judge(strict.verdict, counts=Counts(rejected_inputs=3)).ok
    assert not judge(strict.verdict, counts=Counts(rejected_inputs=4)).ok


def test_exit_codes_are_distinct_documented_and_ordered_by_severity() -> None:
    assert vd.KINDS == ("host_overloaded", "failsafe", "disarmed", "diverged", "hard_landing", "stage_lost",
                        "incomplete", "solver_failures", "overruns", "rejected_input")
    codes = [vd.EXIT_CODES[k] for k in vd.KINDS]
    assert sorted(codes) == list(range(10, 20))  # each kind its own code; a failsafe run also diverges
    assert not set(codes) & {errors.EXIT_OK, errors.EXIT_USAGE, errors.EXIT_PEER, errors.EXIT_RUNTIME,
                             errors.EXIT_INTERRUPTED}
    assert (errors.EXIT_OK, errors.EXIT_USAGE, errors.EXIT_PEER, errors.EXIT_RUNTIME) == (0, 2, 3, 4)
    doc = (ROOT / "docs" / "verdicts.md").read_text()
    for kind, code in vd.EXIT_CODES.items():
        assert f"| `{kind}` | {code} |" in doc
    for r in range(1, len(vd.KINDS) + 1):  # any mix: the most severe reason's code, reasons sorted
        for subset in itertools.combinations(reversed(vd.KINDS), r):
            v = Verdict.of(Reason(k, "x") for k in subset)
            assert v.exit_code == vd.EXIT_CODES[min(subset, key=vd.KINDS.index)]
            assert [x.kind for x in v.reasons] == sorted(subset, key=vd.KINDS.index)


def test_verdict_is_consistent_and_round_trips() -> None:
    with pytest.raises(ValueError, match="unknown verdict reason 'crashed'"):
        Reason("crashed", "x")
    with pytest.raises(ValueError, match="ok exactly when it has no reason"):
        Verdict(True, (Reason("diverged", "x"),))
    with pytest.raises(ValueError, match="ok exactly when it has no reason"):
        Verdict(False, ())
    v = Verdict.of([Reason("overruns", "b"), Reason("diverged", "a"), Reason("diverged", "c")])
    assert v.to_dict() == {"ok": False, "reasons": [{"kind": "diverged", "detail": "a"},
                                                    {"kind": "diverged", "detail": "c"},
                                                    {"kind": "overruns", "detail": "b"}]}
    assert Verdict.from_dict(v.to_dict()) == v and v.kind == "diverged" and v.kinds == ("diverged", "overruns")
    both = vd.combine({"cascade": Verdict.of([]), "monolithic": v})
    assert both.exit_code == errors.EXIT_DIVERGED and both.reasons[0].detail == "monolithic: a"
    assert vd.combine({"cascade": Verdict.of([]), "monolithic": Verdict.of([])}).ok


def fake_run(cfg: Config, X: np.ndarray, **kw: object) -> RunResult:
    n = len(X)
    r = RunResult(scenario="step", controller="cascade", config=cfg, seed=0, sigma=0.0, preview=True,
                  ticks=np.arange(n), t=np.arange(n) * cfg.sim.dt, X=X, P_ref=np.zeros((n, 3)),
                  U=np.zeros((n - 1, 4)), omega=np.zeros((n - 1, 4)),
                  solve_ms={"position": [10.0] * 4, "attitude": [0.2] * 50})
    for k, v in kw.items():
        setattr(r, k, v)
    return r


def test_summarize_carries_the_verdict_of_the_run_result(cfg: Config) -> None:
    m = metrics.summarize(fake_run(cfg, hovering()))
    assert m["verdict"] == {"ok": True, "reasons": []} and m["position_solver_failures"] == 0
    assert report.table(m).splitlines()[-1].split() == ["verdict", "ok"]
    X = hovering()
    X[-1, 2] = -3.0  # 3 m above the set point at the end
    m = metrics.summarize(fake_run(cfg, X, position_solver_failures=2, qp_failures=1, refs_rejected=1))
    assert [r["kind"] for r in m["verdict"]["reasons"]] == ["diverged", "solver_failures", "rejected_input"]
    assert "2 of 4 position solves" in m["verdict"]["reasons"][1]["detail"]
    text = report.table(m)
    assert "NOT OK: diverged, solver_failures, rejected_input (exit code 10)" in text
    assert "    diverged: position 3 m from the set point at t = 0.100 s" in text


def test_verdict_bounds_load_from_toml(tmp_path: Path) -> None:
    p = tmp_path / "v.toml"
    p.write_text("[verdict]\nmax_position_error_m = 0.5\nmax_rejected_inputs = 10\n")
    c = cm.load(p)
    assert c.verdict.max_position_error_m == 0.5 and c.verdict.max_rejected_inputs == 10
    assert c.verdict.max_tilt_deg == 60.0 and c.to_dict()["verdict"]["max_overruns"] == 0.05
    assert (Config().verdict.max_position_error_m, Config().verdict.max_tilt_deg) == (2.0, 60.0)


def test_a_touchdown_faster_than_the_bound_is_a_hard_landing(cfg: Config) -> None:
    """[verdict] max_touchdown_speed (default 1 m/s): at the bound ok, above it hard_landing (exit 19) with
    the hardest touchdown and how many; behind a failsafe (the cut says why it fell), ahead of diverged."""
    assert cfg.verdict.max_touchdown_speed == 1.0
    assert judge(cfg.verdict, touchdowns=[(2.0, 0.4), (5.0, 1.0)]).ok
    v = judge(cfg.verdict, touchdowns=[(2.0, 0.4), (5.0, 4.43), (7.0, 1.2)])
    assert kinds(v) == ["hard_landing"] and v.exit_code == errors.EXIT_HARD_LANDING == 19
    assert "4.43 m/s at t = 5.000 s" in v.reasons[0].detail and "2 of 3 touchdowns" in v.reasons[0].detail
    both = judge(cfg.verdict, touchdowns=[(1.0, 3.0)], failsafe=["cut"],
                 positions=[[0.0, 0.0, 0.0], [0.0, 0.0, 5.0]], setpoints=np.zeros((2, 3)))
    assert kinds(both) == ["failsafe", "diverged", "hard_landing"]  # what made it fall, first
    soft = cfg.replace(verdict={"max_touchdown_speed": 5.0})
    assert judge(soft.verdict, touchdowns=[(1.0, 4.43)]).ok
