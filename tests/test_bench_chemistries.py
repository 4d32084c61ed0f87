"""scripts/bench_chemistries.py on short horizons: the closed loops, the bisection, the outputs."""

from __future__ import annotations

import csv
import math

import pytest
from scripts_common import load_script

from battery_env import DFN


@pytest.fixture(scope="module")
def bench():
    return load_script("bench_chemistries")


def test_mrg_charge_is_plating_free_in_the_dfn(bench):
    """The MRG on eta_sr >= 5 mV, T <= 45 C with a 3C reference: the limit holds at every
    step of the plant (the same DFN), the governor is active, the target is reached."""
    from governors import MRG

    model = DFN("chen2020")
    gov = MRG(model, bench.anchor_set(0.005), horizon=5.0)
    run = bench.charge(model, "MRG", 0.1, 0.13, -3.0 * model.one_c, gov, c_rate=3.0)
    s = run.summary()
    assert run.reached and run.error is None
    assert s["min_eta_sr_mV"] >= 5.0 - 1e-6
    assert s["time_below_zero_s"] == 0.0
    assert 0.0 < s["mean_c_rate"] < 3.0  # cut below the 3C reference
    assert run.soc[-1] >= 0.13 > run.soc[-2]
    assert s["charge_time_s"] == pytest.approx(run.time[-1])
    assert s["cpu_per_sim_s"] > 0.0


def test_bisection_brackets_the_plating_limit(bench):
    """LFP from 60 % to 65 %: 1C CC-CV is plating-free, 2C plates (min eta_sr -11.8 mV in
    120 s); the returned C-rate is plating-free and one tolerance above it plates."""
    model = DFN("prada2013")
    tol = 0.05
    best, tried = bench.fastest_plating_free(model, 0.6, 0.65, (1.0, 3.0), tol, lambda m: None)
    assert min(best.eta_sr) >= 0.0 and best.reached
    c = best.c_rate
    assert 1.0 <= c < 2.0
    plating = [ci for ci, ok in tried if not ok]
    assert min(p for p in plating if p > c) - c <= tol + 1e-12
    assert best.protocol == f"fastest plating-free CC-CV ({c:.3f}C)"


def test_tiny_run_writes_the_results_page(bench, tmp_path):
    results = bench.main(
        ["--tiny", "--sets", "chen2020", "prada2013", "--out", str(tmp_path), "--no-progress"]
    )
    assert [r["set"] for r in results] == ["chen2020", "prada2013"]
    for name in ("README.md", "results.csv", "results.json", "trajectories.csv"):
        assert (tmp_path / name).stat().st_size > 0
    assert (tmp_path / "chen2020.png").stat().st_size > 10_000
    text = (tmp_path / "README.md").read_text()
    assert "| protocol | charge time [s] | anchor (SPMe) [s]" in text
    with open(tmp_path / "results.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 2 * 4  # CC-CV 1C, fastest safe CC-CV, MRG and LMRG at 0 V, per set
    for r in rows:
        assert r["reached"] == "True"
        if r["protocol"].startswith("MRG"):
            assert float(r["min_eta_sr_mV"]) >= 0.0
        assert math.isfinite(float(r["cpu_per_sim_s"]))
        assert float(r["charge_time_s"]) > 0.0
