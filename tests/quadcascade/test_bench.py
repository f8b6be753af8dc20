"""The benchmarks' bookkeeping (issue 11): alternation, warm-up discarded, ratios from the same run, slopes.

The figures themselves are measured by ``quadcascade bench`` and never asserted (shared, noisy machines).
"""

from __future__ import annotations

import json
import subprocess
import sys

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
