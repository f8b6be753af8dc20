"""``quadcascade paper``: run keys, the store, the suite's runs, and the suite on a Dask LocalCluster.

The slow tests run the quick suite as a user does: on 2 workers (every figure and the report),
on 1 worker (the same numbers), killed half-way and restarted (the same numbers, only the
missing runs flown), and with a run that raises (recorded as failed, the rest complete).
"""

from __future__ import annotations

import argparse
import io
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from helpers import ROOT

from foundation import errors, scenarios
from foundation.config import Config
from foundation.errors import UsageError
from foundation.runargs import RunSpec
from quadcascade import cosim
from quadcascade.paper import command, effect, executor, spec, suite, task
from quadcascade.paper.spec import PaperRun
from quadcascade.paper.store import Store
from quadcascade.paper.task import Outcome

FIGURE_FILES = ("fig3-step.png", "fig4-difference.png", "fig5-disturbed-steps.png", "fig6-torques.png",
                "fig7-mse-vs-sigma.png", "fig8-mse-vs-hp.png", "fig9-rectangle.png", "ours-latency.png",
                "ours-inner-loop.png")


def paper(*args: str, timeout: float = 600) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "quadcascade", "paper", *args], capture_output=True, text=True,
                          timeout=timeout, cwd=ROOT)


def deterministic(obj: Any) -> Any:
    """``obj`` without what is measured (compute and wall times): everything left must be reproducible."""
    if isinstance(obj, dict):
        return {k: deterministic(v) for k, v in obj.items() if k != "measured"}
    if isinstance(obj, list):
        return [deterministic(v) for v in obj]
    return obj


def records(out: Path) -> dict[str, dict[str, Any]]:
    return {p.stem: json.loads(p.read_text()) for p in (out / "runs").glob("*/*.json")}


# -- run specifications and keys ---------------------------------------------------------------------
def _paper_run(**kw: Any) -> PaperRun:
    run_kw = {k: kw.pop(k) for k in ("scenario", "controller", "duration", "sigma", "seed", "config") if k in kw}
    return PaperRun(RunSpec(**{"duration": 1.0, **run_kw}), **kw)


def test_the_key_covers_every_part_of_the_specification(cfg: Config) -> None:
    base = _paper_run()
    assert base.key == _paper_run().key and len(base.key) == 64
    variants = [_paper_run(seed=1), _paper_run(sigma=5.0), _paper_run(controller="monolithic"),
                _paper_run(scenario="hover"), _paper_run(duration=2.0), _paper_run(rep=1), _paper_run(trace_dt=0.002),
                _paper_run(controls=True), _paper_run(code="0" * 16),
                _paper_run(config=cfg.replace(position={"solver": "fatrop"})),
                _paper_run(config=cfg.replace(position={"h": 0.1, "N": 90})),
                _paper_run(config=cfg.replace(airframe={"mass": 1.6}))]
    keys = {v.key for v in variants}
    assert len(keys) == len(variants) and base.key not in keys
    assert _paper_run(config=cfg.replace(position={"solver": "fatrop"})).canonical()["solver"].startswith("fatrop")


def test_the_code_version_is_the_code_that_flies_a_run_not_the_figures() -> None:
    names = [name for name, _ in spec._sources()]
    for must in ("position_ctrl/ocp.py", "attitude_ctrl/rti.py", "model/quadrotor.py", "bridge/messages.py",
                 "foundation/config.py", "quadcascade/cosim.py", "quadcascade/result.py", "quadcascade/metrics.py",
                 "quadcascade/paper/task.py"):
        assert must in names
    assert not any(n.startswith(("quadcascade/paper/figures", "quadcascade/paper/report", "tests/")) for n in names)
    assert len(spec.code_version()) == 16 and spec.code_version() == _paper_run().code


def test_every_package_below_the_top_layer_is_in_the_code_version() -> None:
    from helpers import ROOT

    below_top = {p.parent.name for p in ROOT.glob("*/__init__.py")} - {"quadcascade"}
    assert set(spec.CODE_PACKAGES) == below_top


@pytest.mark.parametrize(("kw", "message"), [
    ({"scenario": "loop"}, "unknown scenario"), ({"sigma": -1.0}, "sigma"), ({"sigma": float("nan")}, "sigma"),
    ({"trace_dt": 0.0015}, "whole multiple"), ({"trace_dt": 0.0}, "whole multiple"), ({"rep": -1}, "rep"),
])
def test_a_bad_run_specification_is_refused(kw: dict[str, Any], message: str) -> None:
    with pytest.raises(UsageError, match=message):
        _paper_run(**kw)


# -- the store ---------------------------------------------------------------------------------------
def test_the_store_keeps_done_and_failed_runs_and_ignores_half_written_ones(tmp_path: Path) -> None:
    store = Store(tmp_path)
    a, b, c = _paper_run(seed=1), _paper_run(seed=2), _paper_run(seed=3)
    arrays = {"t": np.arange(3.0), "p": np.ones((3, 3))}
    store.put(Outcome(a.key, {"key": a.key, "status": task.DONE, "metrics": {"mse_cm2": 1.5}}, arrays))
    store.put(task.failed(b, "RuntimeError: boom", "Traceback ..."))
    assert store.done(a.key) and not store.done(b.key) and not store.done(c.key)
    fresh = Store(tmp_path)  # another process: reads from disk
    assert fresh.record(a.key)["metrics"] == {"mse_cm2": 1.5} and fresh.done(a.key)
    np.testing.assert_array_equal(fresh.arrays(a.key)["p"], arrays["p"])
    assert fresh.record(b.key)["status"] == "failed" and fresh.record(b.key)["error"] == "RuntimeError: boom"
    # killed while writing: a leftover temporary file or a torn record is no record
    base = tmp_path / "runs" / c.key[:2] / c.key
    base.parent.mkdir(parents=True, exist_ok=True)
    base.with_suffix(".npz.tmp").write_bytes(b"half")
    assert not Store(tmp_path).done(c.key)
    base.with_suffix(".json").write_text('{"key": "')
    assert Store(tmp_path).record(c.key) is None and not Store(tmp_path).done(c.key)
    assert sorted(fresh.keys()) == sorted([a.key, b.key, c.key])


def test_execute_records_a_run_that_raises(monkeypatch: pytest.MonkeyPatch) -> None:
    def boom(*args: Any, **kw: Any) -> None:
        raise RuntimeError("solver exploded")

    monkeypatch.setattr(task.cosim, "run", boom)
    out = task.execute(_paper_run())
    assert not out.ok and out.arrays == {}
    assert out.record["error"] == "RuntimeError: solver exploded" and "boom" in out.record["traceback"]
    assert out.record["spec"] == _paper_run().canonical()


def test_a_worker_with_other_code_fails_its_runs_instead_of_storing_them() -> None:
    out = task.execute(_paper_run(code="0123456789abcdef"))
    assert not out.ok and "code version" in out.record["error"] and "0123456789abcdef" in out.record["error"]


def test_replaying_the_position_stage_gives_the_controls_the_run_flew(cfg: Config) -> None:
    """Fig. 6's position-stage torques: the monolithic controller flies exactly the first control of each
    position solution, so a faithful replay must return those controls, bit for bit."""
    run = _paper_run(controller="monolithic", duration=1.0, sigma=20.0, seed=3, controls=True)
    r = cosim.run(cfg, scenarios.get("step"), "monolithic", duration=1.0, sigma=20.0, seed=3)
    t, U0 = task.position_controls(run, r)
    ticks = np.round(t / cfg.sim.dt).astype(int)
    assert len(ticks) == len(r.solve_ms["position"]) == 4
    np.testing.assert_array_equal(U0, r.U[ticks])


# -- runs two figures share: flown once --------------------------------------------------------------
def test_runs_that_differ_only_in_what_is_kept_share_one_flight(cfg: Config) -> None:
    every_tick = _paper_run(trace_dt=cfg.sim.dt)
    coarse, with_controls = _paper_run(trace_dt=0.01), _paper_run(controls=True)
    odd = _paper_run(trace_dt=0.003)
    assert every_tick.flight == coarse.flight == with_controls.flight == odd.flight
    assert len({every_tick.key, coarse.key, with_controls.key, odd.key}) == 4  # what is kept is in the key
    for other in (_paper_run(seed=1), _paper_run(rep=1), _paper_run(sigma=5.0), _paper_run(controller="monolithic"),
                  _paper_run(config=cfg.replace(position={"solver": "ipopt"}))):
        assert other.flight != coarse.flight  # what is flown is in the flight
    assert every_tick.covers(coarse) and not coarse.covers(every_tick) and not coarse.covers(with_controls)
    # a flight asked for once is flown as asked; a union that is one of the runs is that run (key unchanged)
    assert spec.share([coarse])[coarse.key] is coarse
    flights = spec.share([coarse, every_tick])
    assert flights[coarse.key] is every_tick and flights[every_tick.key] is every_tick
    # otherwise one run keeping the union: the finest spacing they are all multiples of, and the controls
    union = spec.share([coarse, odd, with_controls])
    flown = union[coarse.key]
    assert union[odd.key] is flown and union[with_controls.key] is flown
    assert (flown.trace_ticks, flown.controls, flown.flight) == (1, True, coarse.flight)
    assert all(flown.covers(r) for r in (coarse, odd, with_controls))
    assert spec.share([coarse, _paper_run(seed=1)])[coarse.key] is coarse  # other flights stay apart


def test_a_shared_flight_reads_as_each_run_would_have_stored_it(tmp_path: Path) -> None:
    """Read through the flight it shares, a run's numbers and arrays are bit for bit those it flies alone."""
    kw: dict[str, Any] = {"duration": 0.6, "sigma": 20.0, "seed": 2}
    mine, other = _paper_run(**kw, trace_dt=0.01), _paper_run(**kw, trace_dt=0.002, controls=True)
    flights = spec.share([mine, other])
    flown = flights[mine.key]
    assert flown is other
    store = Store(tmp_path)
    store.put(task.execute(flown))
    res = suite.Results(store, flights)
    alone = task.execute(mine)
    got = res.arrays(mine)
    assert got is not None and sorted(got) == sorted(alone.arrays)  # no controls: it does not keep them
    for k, v in alone.arrays.items():
        if k.startswith("solve_ms_"):  # measured: as many solves, each timed anew
            assert got[k].shape == v.shape
        else:
            np.testing.assert_array_equal(got[k], v, err_msg=k)
    measured = ("solve_ms", "wall_s")
    m = res.metrics(mine)
    assert m is not None and {k: v for k, v in m.items() if k not in measured} == {
        k: v for k, v in alone.record["metrics"].items() if k not in measured}
    theirs = res.arrays(other)
    assert theirs is not None and len(got["p"]) < len(theirs["p"]) and "U" in theirs
    v = res.verdicts({"a": mine, "b": other})  # one flight: one run to judge
    assert v["ok"] + sum(v["not_ok"].values()) == 1 and v["failed"] == 0


def test_the_suite_flies_each_shared_run_once(cfg: Config) -> None:
    """Fig. 6's step is Fig. 5's cascade seed 0 with the controls kept; the disturbance-free pair of Fig. 3 and 4
    (every tick) is Fig. 7's sigma = 0 point and Table 2's first repetition with the configured solvers."""
    s = suite.make_settings(cfg, quick=True)
    every = [r for f in suite.FIGURES.values() for r in f.runs(s).values()]
    flights = spec.share(every)
    flown = {r.key: r for r in flights.values()}
    assert len(flown) == len({r.flight for r in every}) < len({r.key for r in every})
    f6 = suite.fig6_runs(s)["cascade"]
    assert flights[suite.fig5_runs(s)["cascade", 0].key].key == flights[f6.key].key == f6.key
    pair = suite.pair_runs(s)
    configured = dict(s.table2_configs)[spec.solvers(cfg)]
    assert configured == cfg
    t2 = suite.table2_runs(s)
    for c in ("cascade", "monolithic"):
        shared = [suite.fig7_runs(s)[0.0, c, 0], t2[spec.solvers(cfg), c, 0]]
        assert all(flights[r.key].key == pair[c].key for r in shared)
    assert all(flights[r.key].key == r.key for k, r in t2.items() if k[2] > 0)  # repetitions stay distinct


# -- the suite's runs ----------------------------------------------------------------------------------
def test_the_full_suite_is_the_papers_and_figures_share_their_runs(cfg: Config) -> None:
    s = suite.make_settings(cfg)
    assert (s.seeds, s.table2_runs, s.step_duration, s.rectangle_duration) == (spec.MC_SEEDS, suite.TABLE2_RUNS,
                                                                                5.0, 19.0)
    assert 20 <= suite.TABLE2_RUNS < 200  # fewer than the paper's 200: what the claims' intervals need
    assert 30 <= spec.MC_SEEDS <= 50  # the paper's 50 at most; 30 keeps every comparison's size (docs/paper.md)
    assert suite.make_settings(cfg, seeds=50).seeds == 50  # the paper's count on request
    f7, f5, f8 = suite.fig7_runs(s), suite.fig5_runs(s), suite.fig8_runs(s)
    n = 2 * spec.MC_SEEDS  # both controllers
    assert len(f5) == n and len(f7) == 2 + 4 * n and len(f8) == 4 * n
    keys7 = {r.key for r in f7.values()}
    assert {r.key for r in f5.values()} <= keys7  # Fig. 5 is Fig. 7's column at sigma_mc
    assert {r.key for (h, _, _), r in f8.items() if h == cfg.position.h} <= keys7  # and Fig. 8's at h_p = 0.3
    assert {h: suite.hp_config(s, h).position.N for h in s.h_ps} == {0.3: 30, 0.2: 45, 0.1: 90, 0.05: 180}
    t2 = suite.table2_runs(s)
    n2 = 2 * suite.TABLE2_RUNS * len(s.table2_configs)
    assert len(t2) == n2 and len({r.key for r in t2.values()}) == n2  # repetitions are distinct runs
    # Table 2: the paper's solvers (IPOPT, qpOASES) and the configured ones
    paper = spec.paper_solvers(cfg)
    assert paper.position.solver == "ipopt" and spec.solvers(paper).startswith("ipopt")
    fatrop = cfg.replace(position={"solver": "fatrop"})
    labels = [label for label, _ in suite.make_settings(fatrop).table2_configs]
    assert labels == [spec.solvers(paper), spec.solvers(fatrop)] and labels[1].startswith("fatrop")


def test_the_quick_suite_keeps_every_figure(cfg: Config) -> None:
    s = suite.make_settings(cfg, quick=True)
    runs = {r.key for f in suite.FIGURES.values() if f.text is None for r in f.runs(s).values()}
    assert 20 <= len(runs) <= 35
    assert all(f.runs(s) for f in suite.FIGURES.values())
    ours = {r.key for f in suite.FIGURES.values() if f.text is not None for r in f.runs(s).values()} - runs
    assert len(ours) <= 15  # our figures add a few runs: they share their undisturbed-link ones with Fig. 5, 8


def test_only_selects_figures_in_the_papers_order() -> None:
    assert suite.select("fig7, fig3") == ["fig3", "fig7"]
    assert suite.select(None) == list(suite.FIGURES)
    for bad in ("fig99", "", "fig3,fig2"):
        with pytest.raises(UsageError, match="known: fig3"):
            suite.select(bad)


@pytest.mark.parametrize(("args", "message"), [
    (["--only", "fig2"], "unknown figure fig2"), (["--workers", "0"], "must be >= 1"),
    (["--workers", "2", "--scheduler", "tcp://127.0.0.1:8786"], "--scheduler"), (["--seeds", "x"], "whole number"),
    (["--sigmas", "-1"], "finite number >= 0"), (["--solver", "newton"], "invalid choice"),
    (["--scheduler", "tcp://127.0.0.1:9", "--only", "fig3"], "cannot reach the Dask scheduler"),
])
def test_bad_input_is_one_line_and_a_non_zero_exit(args: list[str], message: str, tmp_path: Path) -> None:
    r = paper(*args, "--out", str(tmp_path / "out"), timeout=60)
    assert r.returncode == errors.EXIT_USAGE, r.stderr
    errs = [ln for ln in r.stderr.splitlines() if ln.startswith("quadcascade paper: error:")]
    assert len(errs) == 1 and message in errs[0] and "Traceback" not in r.stderr, r.stderr
    assert not (tmp_path / "out" / "runs").exists()


@pytest.mark.slow
def test_study_is_paper_only_fig7_with_its_old_output(tmp_path: Path) -> None:
    r = subprocess.run([sys.executable, "-m", "quadcascade", "study", "--sigmas", "0", "30", "--seeds", "1",
                        "--workers", "1", "--json", "--quiet", "--out", str(tmp_path)], capture_output=True, text=True,
                       timeout=300, cwd=ROOT)
    assert r.returncode == 0, r.stderr[-2000:]
    res = json.loads(r.stdout)
    assert res["seeds"] == 1 and [row["sigma"] for row in res["rows"]] == [0.0, 30.0]
    for row in res["rows"]:
        for c in ("cascade", "monolithic"):
            assert row[c]["n"] == 1 and row[c]["median"] == row[c]["values"][0] > 0
    assert res["rows"][1]["monolithic"]["median"] > res["rows"][1]["cascade"]["median"]
    assert (tmp_path / "fig7-mse-vs-sigma.png").exists() and len(records(tmp_path)) == 4
    table = subprocess.run([sys.executable, "-m", "quadcascade", "study", "--sigmas", "0", "30", "--seeds", "1",
                            "--quiet", "--out", str(tmp_path)], capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert table.returncode == 0 and "mono/casc" in table.stdout, table.stderr[-2000:]  # all from the store


# -- the suite on a LocalCluster ----------------------------------------------------------------------
@pytest.fixture(scope="module")
def two_workers(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, Any], str]:
    out = tmp_path_factory.mktemp("paper-w2")
    r = paper("--quick", "--workers", "2", "--json", "--out", str(out))
    assert r.returncode == 0, r.stderr[-3000:]
    lines = r.stdout.strip().splitlines()
    assert len(lines) == 1
    return out, json.loads(lines[0]), r.stderr


@pytest.mark.slow
def test_quick_suite_on_two_workers_writes_every_figure_and_the_report(
        two_workers: tuple[Path, dict[str, Any], str]) -> None:
    out, result, stderr = two_workers
    for name in FIGURE_FILES:
        assert (out / name).stat().st_size > 10_000, name
    assert set(result["figures"]) == set(suite.FIGURES)
    assert result["runs"]["failed"] == 0 and result["runs"]["ran"] == result["runs"]["total"] > 20
    assert result["measured"]["workers"] == 2
    md = (out / "report.md").read_text()
    for must in ("| claim | paper | ours | setting | reading | holds here |", "Where we differ and why",
                 "Fig. 3", "Fig. 9", "Table 2", "conventions: MSE (eq. 12)", "![Fig. 5",
                 "What the paper did not measure (ours)", "**Fig. 4 is not reproduced.**"):
        assert must in md
    page = (out / "report.html").read_text()
    assert page.count('src="data:image/png;base64,') == len(FIGURE_FILES)
    assert json.loads((out / "numbers.json").read_text())["figures"] == result["figures"]
    # every run is in the store, with its verdict
    recs = records(out)
    assert len(recs) == result["runs"]["total"]
    assert all(r["status"] == "done" and "ok" in r["metrics"]["verdict"] for r in recs.values())
    assert "paper: 100%" in stderr and "0 failed" in stderr  # the progress bar
    # the numbers say what the paper says, in the quick setting too
    f = result["figures"]
    assert f["fig4"]["max_diff_cm"] < 1.5
    assert f["fig7"]["rows"][-1]["cascade"]["median"] < f["fig7"]["rows"][-1]["monolithic"]["median"]


@pytest.mark.slow
def test_one_worker_gives_the_same_numbers(two_workers: tuple[Path, dict[str, Any], str],
                                           tmp_path: Path) -> None:
    r = paper("--quick", "--workers", "1", "--json", "--quiet", "--out", str(tmp_path))
    assert r.returncode == 0, r.stderr[-3000:]
    one = json.loads(r.stdout)
    assert one["measured"]["workers"] == 1
    assert deterministic(one["figures"]) == deterministic(two_workers[1]["figures"])


@pytest.mark.slow
def test_killed_half_way_it_resumes_with_only_the_missing_runs(two_workers: tuple[Path, dict[str, Any], str],
                                                                tmp_path: Path) -> None:
    cmd = [sys.executable, "-m", "quadcascade", "paper", "--quick", "--workers", "2", "--quiet", "--out",
           str(tmp_path)]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)
    total = two_workers[1]["runs"]["total"]
    try:
        deadline = time.monotonic() + 300
        while len(records(tmp_path)) < total // 3:
            assert proc.poll() is None, "the suite ended before it was killed"
            assert time.monotonic() < deadline, "no third of the runs in 300 s"
            time.sleep(0.2)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)  # the client, its scheduler and its workers, at once
        proc.wait()
    before = {k: p.stat().st_mtime_ns for p in (tmp_path / "runs").glob("*/*.json") for k in [p.stem]}
    assert 0 < len(before) < total
    r = paper("--quick", "--workers", "2", "--json", "--out", str(tmp_path))
    assert r.returncode == 0, r.stderr[-3000:]
    again = json.loads(r.stdout)
    assert (again["runs"]["cached"], again["runs"]["ran"]) == (len(before), total - len(before))
    after = {p.stem: p.stat().st_mtime_ns for p in (tmp_path / "runs").glob("*/*.json")}
    assert len(after) == total and all(after[k] == t for k, t in before.items())  # no finished run flown again
    assert deterministic(again["figures"]) == deterministic(two_workers[1]["figures"])


@pytest.mark.slow
def test_ctrl_c_stops_it_with_one_line_and_keeps_the_finished_runs(tmp_path: Path) -> None:
    cmd = [sys.executable, "-m", "quadcascade", "paper", "--quick", "--only", "fig7", "--workers", "2", "--out",
           str(tmp_path)]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    try:
        deadline = time.monotonic() + 300
        while not records(tmp_path):
            assert proc.poll() is None and time.monotonic() < deadline, "no run finished"
            time.sleep(0.1)
        os.killpg(proc.pid, signal.SIGINT)  # Ctrl-C in a terminal: the whole process group
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode == errors.EXIT_INTERRUPTED, err
    assert err.strip().splitlines()[-1] == "quadcascade paper: interrupted" and "Traceback" not in err, err
    kept = records(tmp_path)
    assert kept and all(r["status"] == "done" for r in kept.values())


def explode_for_monolithic(run: PaperRun) -> Outcome:
    """A task that raises for the monolithic runs and flies the others (pickled to the workers by reference)."""
    if run.run.controller == "monolithic":
        raise RuntimeError("injected failure")
    return task.execute(run)


@pytest.mark.slow
def test_a_run_that_raises_is_recorded_as_failed_and_the_rest_complete(monkeypatch: pytest.MonkeyPatch,
                                                                       tmp_path: Path) -> None:
    ns = argparse.Namespace(quick=True, only="fig3,fig6", workers=1, scheduler=None, out=tmp_path, config=None,
                            solver=None, seeds=None, sigmas=None, json=True, quiet=True)
    monkeypatch.setattr(executor, "execute", explode_for_monolithic)
    out = io.StringIO()
    assert command.main(ns, out) == errors.EXIT_RUNTIME
    result = json.loads(out.getvalue())
    assert (result["runs"]["total"], result["runs"]["failed"]) == (3, 1)
    assert "RuntimeError: injected failure" in result["runs"]["failures"][0]["error"]
    recs = records(tmp_path)
    assert sorted(r["status"] for r in recs.values()) == ["done", "done", "failed"]
    assert result["figures"]["fig3"]["mse_cm2"]["monolithic"] is None
    assert result["figures"]["fig3"]["mse_cm2"]["cascade"] > 0 and result["figures"]["fig6"]["rms_diff_mNm"]
    assert (tmp_path / "fig3-step.png").exists() and (tmp_path / "fig6-torques.png").exists()
    assert "| fig3 | 1 | 0 | 1 |" in (tmp_path / "report.md").read_text()
    # the next suite flies only the failed run
    monkeypatch.setattr(executor, "execute", task.execute)
    out = io.StringIO()
    assert command.main(ns, out) == errors.EXIT_OK
    again = json.loads(out.getvalue())["runs"]
    assert (again["cached"], again["ran"], again["failed"]) == (2, 1, 0)


def test_figures_and_report_are_written_when_no_run_finished(cfg: Config, tmp_path: Path) -> None:
    """Every run failed (or none ran): the figures say so and the report has no number, but both exist."""
    from quadcascade.paper import figures, report

    s = suite.make_settings(cfg, quick=True)
    res = suite.Results(Store(tmp_path))
    numbers = {n: f.numbers(s, res) for n, f in suite.FIGURES.items()}
    files = {n: p for n in suite.FIGURES if (p := figures.draw(n, s, res, tmp_path)) is not None}
    assert sorted(p.name for p in files.values()) == sorted(FIGURE_FILES)
    claims = [c for n, f in suite.FIGURES.items() for c in f.claims(s, numbers[n])]
    assert all(c.holds is None for c in claims)
    report.write(tmp_path, report.blocks(s, list(suite.FIGURES), numbers, claims, files, "no run."))
    assert "n/a" in (tmp_path / "report.md").read_text()


@pytest.mark.docker
@pytest.mark.slow
def test_the_compose_dask_profile_runs_the_suite_on_a_scheduler_and_workers(tmp_path: Path) -> None:
    """The ``dask`` profile: a scheduler, two workers and the suite's client, all from the image."""
    import socket

    from test_compose import Project

    r = subprocess.run(["bash", str(ROOT / "docker" / "build.sh")], cwd=ROOT, capture_output=True, text=True,
                       timeout=3600)
    assert r.returncode == 0, r.stderr[-3000:]
    with socket.socket() as sock:  # a free host port for the scheduler
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    p = Project(tmp_path, DASK_PORT=str(port), PAPER_ARGS="--quick --only fig3,fig4,fig6 --quiet")
    try:
        p.run("--profile", "dask", "up", "--scale", "worker=2", "--exit-code-from", "paper", "scheduler", "worker",
              "paper", timeout=900)
        out = p.results / "paper"
        result = json.loads((out / "numbers.json").read_text())
        assert result["runs"]["failed"] == 0 and result["runs"]["ran"] == result["runs"]["total"] == 3
        hosts = {rec["worker"].split(":")[0] for rec in records(out).values()}
        assert socket.gethostname() not in hosts  # flown in the worker containers
        assert result["figures"]["fig4"]["max_diff_cm"] < 1.5
        for name in ("fig3-step.png", "fig4-difference.png", "fig6-torques.png", "report.md", "report.html"):
            assert (out / name).exists(), name
        # the same runs in this process give the same numbers: the code version matched on the workers
        local = paper("--quick", "--only", "fig3,fig4,fig6", "--workers", "1", "--json", "--quiet", "--out",
                      str(tmp_path / "local"))
        assert local.returncode == 0, local.stderr[-2000:]
        assert deterministic(json.loads(local.stdout)["figures"]) == deterministic(result["figures"])
    finally:
        p.run("--profile", "dask", "down", "-v", "--remove-orphans", "-t", "5", check=False)
    assert p.leftovers() == []


# -- effect sizes (issue 24) ---------------------------------------------------------------------------
def test_signed_rank_p_is_exact() -> None:
    assert effect.signed_rank_p(np.array([1.0, 2, 3, 4, 5])) == pytest.approx(2 / 32)  # all 5 one way
    assert effect.signed_rank_p(np.array([1.0, -2, 3])) == pytest.approx(0.75)  # W+ = 4: 3 of 8 sign sets >= 4
    assert effect.signed_rank_p(np.zeros(4)) is None  # no difference at all


def test_paired_ratios_are_deterministic_and_sized() -> None:
    rng = np.random.default_rng(0)
    b = rng.uniform(50, 60, 50)
    big, tiny = effect.paired(list(2.67 * b), list(b)), effect.paired(list(b * 1.002), list(b))
    assert big == effect.paired(list(2.67 * b), list(b))  # the bootstrap is seeded
    assert big.ratio == pytest.approx(2.67) and big.size == "distinct" and big.above == 50
    assert tiny.size == "negligible" and tiny.lo is not None and tiny.lo > 1
    assert effect.paired(list(b * 1.03), list(b)).size == "small"
    assert effect.paired(list(b), list(b)).size == "none"
    one = effect.paired([100.0], list(b))  # a point of one run against every seed of the other
    assert one.n == 50
    assert suite.verdict([("a", True), ("b", False)]) == "partly: yes at a; not at b"
    assert suite.verdict([("a", True)]) == "yes" and suite.verdict([("a", False)]) == "no"


def _row(ratio: float, lo: float, hi: float, **more: Any) -> dict[str, Any]:
    return {**more, "paired": effect.Paired(50, ratio, lo, hi, 50, 1.0, 1e-9).to_dict()}


def test_fig7_half_is_a_band_and_fig8_distinct_a_minimum(cfg: Config) -> None:
    """Issue 24's numbers: Fig. 7's 7.45 at sigma 40 is not "about half"; Fig. 8 is distinct at h_p >= 0.2 only."""
    s = suite.make_settings(cfg)
    dist = {"median": None, "q1": None, "q3": None}
    meds = {0: 56.6, 10: 81.9, 20: 158.9, 40: 583.9}
    rows = [{"sigma": sg, "monolithic": {**dist, "median": m}, "cascade": dist,
             **_row(r, r * 0.95, r * 1.05)} for (sg, m), r in zip(meds.items(), (1.0, 1.49, 2.81, 7.45), strict=True)]
    n7 = {"rows": rows, "rise": {c: [] for c in ("cascade", "monolithic")}, "matched": suite._matched_sigma(rows)}
    assert n7["matched"] is not None and 10 < n7["matched"]["sigma"] < 20
    half = suite.fig7_claims(s, n7)[1]
    assert half.holds is not None and half.holds.startswith("partly") and "not at σ = 40" in half.holds
    gains = [(0.3, 2.67, 2.45, 3.20), (0.2, 1.34, 1.29, 1.44), (0.1, 1.028, 1.023, 1.034), (0.05, 1.002, 1.001, 1.002)]
    n8 = {"sigma": 20.0, "seeds": 50, "horizon_s": 9.0, "fall": {c: [] for c in ("cascade", "monolithic")},
          "rows": [{"h_p": h, "cascade": dist, "monolithic": dist, **_row(r, lo, hi)} for h, r, lo, hi in gains]}
    distinct = suite.fig8_claims(s, n8)[1]
    assert distinct.holds == ("partly: yes at h_p 0.3 s (distinct), h_p 0.2 s (distinct); "
                              "not at h_p 0.1 s (small), h_p 0.05 s (negligible)")


def test_table2s_quartile_intervals_resample_whole_runs() -> None:
    """The quartiles of the pooled solve times, with intervals over the runs: seeded, around the pooled value,
    narrower with more runs, and as wide as the runs disagree (runs that agree give a narrow one)."""
    rng = np.random.default_rng(5)
    runs = [rng.lognormal(0.0, 0.2, 300) * rng.uniform(0.7, 1.3) for _ in range(40)]  # each run its own load
    values, boot = effect.pooled_quantiles(runs, suite.QUARTILES)
    np.testing.assert_array_equal(values, np.percentile(np.concatenate(runs), suite.QUARTILES))
    again = effect.pooled_quantiles(runs, suite.QUARTILES)[1]
    np.testing.assert_array_equal(boot, again)  # seeded
    wide = [effect.interval(boot[:, j]) for j in range(3)]
    assert all(lo is not None and hi is not None and lo < v < hi for (lo, hi), v in zip(wide, values, strict=True))

    def width(b: np.ndarray) -> float:
        lo, hi = effect.interval(b)
        assert lo is not None and hi is not None
        return hi - lo

    assert width(effect.pooled_quantiles(runs[:5], suite.QUARTILES)[1][:, 1]) > width(boot[:, 1])  # fewer runs
    alike = [rng.lognormal(0.0, 0.2, 300) for _ in range(40)]  # no run-to-run difference
    assert width(effect.pooled_quantiles(alike, suite.QUARTILES)[1][:, 1]) < 0.5 * width(boot[:, 1])
    assert effect.pooled_quantiles([], suite.QUARTILES)[0].size == 0 and effect.interval(np.array([])) == (None, None)
