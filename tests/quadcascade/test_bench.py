"""The benchmarks' bookkeeping (issue 11): alternation, warm-up discarded, ratios from the same run, slopes.

The figures themselves are measured by ``quadcascade bench`` and never asserted (shared, noisy machines).
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from foundation.config import Config
from quadcascade import bench

CFG = Config()


def test_table2_cases_cover_every_solver_with_both_controllers_and_the_papers_configuration() -> None:
    cases = bench.table2_cases(CFG, ("ipopt", "sqp_rti"))
    assert [c.name for c in cases] == ["monolithic ipopt", "cascade ipopt/daqp", "monolithic sqp_rti",
                                       "cascade sqp_rti/daqp", "cascade ipopt/qpoases"]
    assert bench.Case("cascade", "ipopt", "qpoases") not in bench.table2_cases(CFG, ("sqp_rti",))


@pytest.mark.slow
def test_table2_discards_warmup_and_takes_ratios_within_the_run(monkeypatch: pytest.MonkeyPatch) -> None:
    order: list[str] = []
    real = bench.cosim.run

    def recording(cfg: Config, *args: object, **kw: object) -> object:
        order.append(f"{args[1]} {cfg.position.solver}/{cfg.attitude.solver}")
        return real(cfg, *args, **kw)  # type: ignore[arg-type]

    monkeypatch.setattr(bench.cosim, "run", recording)
    res = bench.table2(CFG, 2, solvers=("ipopt", "sqp_rti"), warmup=2)
    json.dumps(res)  # --json prints it
    n_cases = 5
    assert len(order) == 3 * n_cases  # the warm-up round and two measured rounds
    rounds = [order[i * n_cases:(i + 1) * n_cases] for i in range(3)]
    assert rounds[1][0] != rounds[0][0] and rounds[2][0] != rounds[1][0]  # the order rotates
    assert all(sorted(r) == sorted(rounds[0]) for r in rounds)
    samples = 17  # position solves of a 5 s step run (h_p = 0.3 s)
    rows = res["cases"]
    for row in rows.values():
        assert row["position_ms"]["n"] == 2 * (samples - 2)  # the first two of each run discarded
    assert rows["cascade sqp_rti/daqp"]["attitude_ms"]["n"] == 2 * (2500 - 2 * 150)
    assert rows["monolithic ipopt"]["attitude_ms"] is None
    v = res["vs_ipopt"]["cascade sqp_rti/daqp"]
    want = rows["cascade ipopt/daqp"]["position_ms"]["median"] / rows["cascade sqp_rti/daqp"]["position_ms"]["median"]
    assert v["position_speedup_vs_ipopt"] == pytest.approx(want, rel=1e-12)
    assert abs(v["mse_vs_ipopt"]) < 0.01
    assert res["solve_ms"]["cascade attitude"] == rows["cascade ipopt/qpoases"]["attitude_ms"]
    assert res["attitude_qpoases_over_daqp"] == pytest.approx(
        rows["cascade ipopt/qpoases"]["attitude_ms"]["median"] / rows["cascade ipopt/daqp"]["attitude_ms"]["median"])
    text = bench.format_table2(res)
    assert "cascade sqp_rti/daqp" in text and "faster" in text and "paper: median" in text


def test_table2_without_ipopt_has_no_paper_rows_and_no_traceback() -> None:
    """``quadcascade bench --solvers sqp_rti``: the paper's configuration (IPOPT) is not flown, so its
    rows and tracking are absent (None), not a KeyError."""
    res = bench.table2(CFG, 1, solvers=("sqp_rti",))
    json.dumps(res)
    assert sorted(res["cases"]) == ["cascade sqp_rti/daqp", "monolithic sqp_rti"]
    assert res["solve_ms"] == {} and res["mse_cm2"] == {"monolithic": None, "cascade": None}
    assert res["ratio_cascade_position_to_monolithic"] is None and res["vs_ipopt"] == {}
    assert "cascade sqp_rti/daqp" in bench.format_table2(res)


@pytest.mark.slow
def test_scaling_fits_the_loglog_slope_of_its_medians() -> None:
    res = bench.scaling(CFG, position_N=(5, 10), attitude_N=(3, 6), solvers=("ipopt", "sqp_rti"),
                        attitude_solvers=("daqp", "qpoases"), samples=4, warmup=1)
    json.dumps(res)
    for stage, Ns in (("position", (5, 10)), ("attitude", (3, 6))):
        t = res[stage]
        assert t["N"] == list(Ns)
        for s, row in t["ms"].items():
            med = [row[str(N)]["median"] for N in Ns]
            assert all(row[str(N)]["n"] == 4 for N in Ns)
            assert t["loglog_slope"][s] == pytest.approx(np.log(med[1] / med[0]) / np.log(Ns[1] / Ns[0]))
    text = bench.format_scaling(res)
    assert "slope" in text and "sqp_rti" in text and "qpoases" in text


@pytest.mark.slow
def test_accuracy_compares_each_solver_with_ipopt_seed_by_seed() -> None:
    res = bench.accuracy(CFG, solvers=("ipopt", "sqp_rti"), seeds=2, controllers=("cascade",))
    json.dumps(res)
    assert list(res["rows"]) == ["cascade step", "cascade rectangle", "cascade sigma 20"]
    row = res["rows"]["cascade sigma 20"]
    assert row["seeds"] == 2 and len(row["solvers"]["sqp_rti"]["mse_cm2"]) == 2
    ip, rt = (np.asarray(row["solvers"][s]["mse_cm2"]) for s in ("ipopt", "sqp_rti"))
    assert row["solvers"]["sqp_rti"]["worst_seed_vs_ipopt"] == pytest.approx(np.max(np.abs(rt / ip - 1)))
    assert row["solvers"]["ipopt"]["median_vs_ipopt"] == 0.0
    assert "sigma 20" in bench.format_accuracy(res)


@pytest.mark.parametrize(("args", "needle"), [(["--runs", "0"], "--runs 0 must be >= 1"),
                                              (["--scaling", "--accuracy"], "separate benchmarks"),
                                              (["--solvers", "snopt"], "invalid choice")])
def test_bench_cli_refuses_bad_arguments_in_one_line(args: list[str], needle: str) -> None:
    r = subprocess.run([sys.executable, "-m", "quadcascade", "bench", *args], capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 2 and needle in r.stderr and "Traceback" not in r.stderr


def _summary(median: float, p99: float, n: int = 10) -> dict[str, float | int]:
    return {"n": n, "median": median, "q3": median, "p99": p99, "max": p99}


def test_bench_wire_takes_each_cases_ratios_to_the_floor_of_the_same_run() -> None:
    floor = {"python": _summary(0.1, 0.4), "c": _summary(0.05, 0.2)}
    ratios = bench.floor_ratios(_summary(0.5, 1.0), floor)
    assert ratios["python"] == pytest.approx((5.0, 2.5)) and ratios["c"] == pytest.approx((10.0, 5.0))
    assert bench.floor_ratios(_summary(0.5, 1.0), {"python": _summary(0.0, 0.4), "c": None}) == {
        "python": (None, 2.5)}
    hops = {h: _summary(30.0, 90.0) for h in ("plant step", *bench.HOT_HOPS, "total")}
    zero = {"median": None, "p99": None, "max": None, "n": 0}
    run = {"latency_ms": {"control": _summary(0.5, 1.0), "reference": _summary(2.0, 3.0)}, "deadline_misses": 3,
           "realtime_factor": 1.0, "mse_cm2": 7.0, "hops_us": hops, "verdict": "ok"}
    res = {"duration_s": 2.0, "floor_ms": {**floor, "c": None, "c_skipped": "no gcc on PATH"},
           "runs": {"realtime cascade": run, "lockstep cascade": {**run, "latency_ms": {"control": zero,
                                                                                      "reference": zero}},
                    "realtime cascade fifo": {**run, "verdict": "failsafe, diverged"}},
           "skipped": {}, "hot_us": {"signed": {h: _summary(20.0, 40.0) for h in bench.HOT_HOPS}}}
    text = bench.format_wire(res)
    json.dumps(res)
    assert "floor: UDP echo pair at 500 Hz, python: round trip median    0.100 ms, p99    0.400 ms" in text
    assert "floor: UDP echo pair in C not flown: no gcc on PATH" in text
    row = next(line for line in text.splitlines() if line.startswith("realtime cascade "))
    assert row.endswith("python   5.0x   2.5x  ok")
    lockstep = next(line for line in text.splitlines() if line.startswith("lockstep cascade "))
    assert lockstep.endswith("python      -      -  ok")  # no latency: no ratio
    fifo = next(line for line in text.splitlines() if line.startswith("realtime cascade fifo "))
    assert fifo.endswith("failsafe, diverged")  # a case that failed says so beside its figures, and below
    assert "not ok (figures of a failed flight; its metrics.json in --out says why): realtime cascade fifo" in text
    enc = next(line for line in text.splitlines() if line.strip().startswith("attitude decode"))
    assert enc.split()[-2:] == ["20.0", "1.5x"]  # the hot loop's median and in-service / hot
    step = next(line for line in text.splitlines() if line.strip().startswith("plant step"))
    assert "x" not in step.split("plant step")[1]  # no hot loop for the step: no ratio


def test_the_hot_loop_times_the_codec_hops_of_one_command() -> None:
    for signed in (True, False):
        hot = bench.hot_hops_us(signed, n=20)
        assert list(hot) == list(bench.HOT_HOPS) and all(s["n"] == 20 for s in hot.values())


def test_the_floor_flies_an_echo_pair_in_python_and_in_c_where_gcc_is() -> None:
    import shutil

    from quadcascade import floor

    res = floor.measure(0.02)  # ten round trips each
    assert res["python"]["n"] == 10
    if shutil.which("gcc"):
        assert res["c"] is not None and res["c"]["n"] == 10
    else:
        assert res["c"] is None and res["c_skipped"] == "no gcc on PATH"


def test_bench_wire_times_zenoh_over_tls_and_plain_tcp_in_the_same_run(tmp_path: Path) -> None:
    """The secure and the insecure link both carry every round trip (their times are printed, not asserted)."""
    res = bench.zenoh_round_trips(tmp_path, n=40, rounds=2)
    assert res["n"] == 40 and res["bytes"] == bench.ZENOH_RTT_BYTES
    for link in ("tls", "tcp"):
        assert res[link]["n"] + res[link]["lost"] == 40 and res[link]["n"] >= 30, res[link]
    assert (tmp_path / "secrets-0" / "tls" / "ca.pem").is_file()  # the TLS case flew with a set of its own
    text = bench.format_wire({"duration_s": 1.0, "runs": {}, "zenoh_rtt_ms": res})
    assert "mutual TLS (secure)" in text and "plain tcp (--insecure)" in text and "TLS / tcp median" in text


def test_bench_wire_view_compares_the_runs_with_and_without_the_view() -> None:
    floor = {"python": _summary(0.1, 0.4)}

    def run(median: float, p99: float) -> dict[str, object]:
        return {"latency_ms": {"control": _summary(median, p99), "reference": _summary(2.0, 3.0)},
                "deadline_misses": 0, "realtime_factor": 1.0, "mse_cm2": 7.0, "hops_us": None, "verdict": "ok"}

    res = {"duration_s": 2.0, "floor_ms": floor, "skipped": {}, "view": True,
           "runs": {"realtime cascade": run(0.5, 1.0), "realtime cascade view": run(0.6, 1.5),
                    "realtime cascade 2": run(0.5, 1.0), "realtime cascade view 2": run(0.4, 0.5)}}
    assert list(res["runs"]) == list(bench.VIEW_CASES)
    text = bench.format_wire(res)
    assert "control latency median, with the view / without (mean of the runs): 1.00x" in text
    assert "control latency p99, with the view / without (mean of the runs): 1.00x" in text
    row = next(line for line in text.splitlines() if line.startswith("realtime cascade view 2"))
    assert row.endswith("python   4.0x   1.2x  ok")  # each run against the floor of the same bench
