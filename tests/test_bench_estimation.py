"""scripts/bench_estimation.py --charges on a short window: the draws, one charge, the cache,
the summary and the table (about 10 s of CPU)."""

from __future__ import annotations

import numpy as np
import pytest
from scripts_common import load_script


@pytest.fixture(scope="module")
def bench():
    return load_script("bench_estimation")


def test_draws_span_the_conditions_of_the_issue(bench):
    """100 draws per cell: start SOC in the cell's range, guess error within +-20 %,
    sigma_V in 1-5 mV, offset within 0.3 % of 1C, D_s +-10 %, k +-20 %, capacity 0.95-1;
    seeded (the same draw twice) and actually spread."""
    from battery_env import params

    c = bench.CONDITIONS
    for cell, spec in bench.CELLS.items():
        one_c = params.get(cell).one_c
        d = [bench._draw(cell, i, c) for i in range(100)]
        assert bench._draw(cell, 7, c)["factors"] == d[7]["factors"]
        soc0 = np.array([x["soc0"] for x in d])
        err = np.array([x["guess"] - x["soc0"] for x in d])
        sv = np.array([x["sensor"].sigma_v for x in d])
        off = np.array([abs(x["sensor"].current_offset) for x in d])
        assert spec["soc0"][0] <= soc0.min() and soc0.max() <= spec["soc0"][1]
        assert np.abs(err).max() <= 0.2 + 1e-12 and np.abs(err).max() > 0.15
        assert err.min() < 0.0 < err.max()
        assert 1e-3 <= sv.min() and sv.max() <= 5e-3 and sv.max() - sv.min() > 3e-3
        assert off.max() <= 3e-3 * one_c + 1e-12
        for name, lo, hi in (("D_s_p", 0.9, 1.1), ("k_n", 0.8, 1.2), ("capacity", 0.95, 1.0)):
            v = np.array([x["factors"][name] for x in d])
            assert lo <= v.min() and v.max() <= hi and v.max() - v.min() > 0.6 * (hi - lo)


def test_one_short_charge_is_recorded_cached_and_summarized(bench, tmp_path):
    cond = dict(bench.CONDITIONS, window=60)
    kw = dict(cond=cond, jobs=1, cache_dir=tmp_path, progress=False, sweep=1, n_cal=0)
    res = bench.charge_benchmark(1, ("paper",), "EKF", (0.0, 2.0), **kw)
    runs = res["runs"]["paper"]
    assert set(runs) == {0.0, 2.0, "full"} and res["computed"] == 3
    for b in (0.0, 2.0):
        r = runs[b][0]
        assert r["steps"] == 60 and r["error"] is None
        assert len(r["soc_err"]) == 13  # every 5 s, from the first reading
        assert r["violation"] >= 0.0 and r["dsoc"] > 0.02  # a 3C-reference charge
        assert abs(r["soc_err"][-1]) < 0.05  # the rest reading corrected the +-20 % guess
        t, t_full = bench._cost(r, runs["full"][0])
        assert t == 60.0 and 30.0 < t_full < 66.0  # the full-state MRG: about as fast
    assert runs["full"][0]["violation"] == 0.0  # the full-state MRG on the true plant
    # the answer: the first back-off whose (one) charge is free of violation
    free = [b for b in (0.0, 2.0) if runs[b][0]["violation"] == 0.0]
    assert res["best"]["paper"] == (free[0] if free else None)
    files = sorted(p.name for p in tmp_path.glob("paper-000-*.json"))
    assert len(files) == 3
    # a second call reads the cache: the same records, nothing computed
    again = bench.charge_benchmark(1, ("paper",), "EKF", (0.0, 2.0), **kw)
    assert again["computed"] == 0 and again["runs"] == res["runs"]
    s = bench.summarize(res)["paper"]
    assert s["n"] == 1 and set(s["per_backoff"]) == {0.0, 2.0}
    assert s["soc_err60_rms"] == pytest.approx(abs(runs[0.0][0]["soc_err"][12]))
    assert s["per_backoff"][2.0]["runs"] == 1
    table = bench.results_table({"paper": s}, (0.0, 2.0))
    assert "| paper | 1 (1 at 0) |" in table and "| paper | 2 (97.725 %) | 1 |" in table


def test_time_to_soc_interpolates(bench):
    t = np.arange(6, dtype=float)
    soc = np.array([0.4, 0.41, 0.42, 0.43, 0.44, 0.45])
    assert bench._time_to_soc(t, soc, 0.02) == pytest.approx(2.0)
    assert bench._time_to_soc(t, soc, 0.025) == pytest.approx(2.5)
    assert bench._time_to_soc(t, soc, 0.0) == 0.0
    assert bench._time_to_soc(t, soc, 0.2) == float("inf")


def test_quick_mode_writes_the_results_page(bench, tmp_path):
    """``--charges --quick`` (2 charges of 90 s at 2 back-offs, one cell): the table, the
    JSON and both plots are written, and the JSON has the summary the table shows."""
    import argparse

    args = argparse.Namespace(
        n=100, cells=["paper"], filter="EKF", backoffs=list(bench.BACKOFFS), jobs=1,
        quick=True, out=str(tmp_path), no_progress=True, sweep=4, n_cal=30, no_all_first=False,
    )  # fmt: skip
    bench.charges_main(args)
    for name in ("table.md", "results.json", "soc_error.png", "backoff.png"):
        assert (tmp_path / name).stat().st_size > 100, name
    import json

    res = json.loads((tmp_path / "results.json").read_text())
    s = res["summary"]["paper"]
    assert s["n"] == 2 and res["backoffs"] == [0.0, 1.0] and res["conditions"]["window"] == 90
    # quick mode calibrates on 2 charges of its own (seeds disjoint from the evaluation)
    assert res["n_cal"] == 2 and res["cal_offset"] == bench.CAL_OFFSET > 2
    assert res["model_error_std"]["paper"]["eta_sr"] > 0.0
    table = (tmp_path / "table.md").read_text()
    assert f"| paper | 2 (2 at 0) | {100 * s['soc_err60_rms']:.2f} %" in table


def test_calibrated_model_error_removes_the_violation_of_an_uncalibrated_backoff(bench):
    """The paper cell, evaluation charge 0 on a 90 s window: the filter's model-error term
    calibrated on 2 other charges (indices CAL_OFFSET, CAL_OFFSET + 1: other plants, other
    sensors) makes a 1-sigma back-off keep the TRUE plant free of violation, where the same
    back-off on the state covariance alone violates for ~40 s (theta_n at the separator)."""
    cond = dict(bench.CONDITIONS, window=90)
    cal = [bench.run_one(("paper", bench.CAL_OFFSET + i, "cal", "EKF", cond, None))
           for i in range(2)]  # fmt: skip
    # different plants from the evaluation's (seeds disjoint)
    ev = bench._draw("paper", 0, cond)["factors"]
    assert all(bench._draw("paper", r["index"], cond)["factors"] != ev for r in cal)
    mes = bench.calibration(cal, skip=30)
    assert set(mes) == set(cal[0]["error"]) and all(v >= 0.0 for v in mes.values())
    # the error beyond the state std is much larger than the state std itself (eta_sr)
    eta_state = np.median(np.concatenate([r["state_std"]["eta_sr"][30:] for r in cal]))
    assert mes["eta_sr"] > 3.0 * eta_state and 0.5e-3 < mes["eta_sr"] < 10e-3
    plain = bench.run_one(("paper", 0, 1.0, "EKF", cond, None))
    calib = bench.run_one(("paper", 0, 1.0, "EKF", cond, mes))
    assert plain["error"] is None and calib["error"] is None
    assert plain["violation"] >= 10.0 and "theta_n_xLn_max" in plain["worst_margin"]
    assert calib["violation"] == 0.0 and calib["worst_margin"] == {}
    # the price: a smaller SOC gain in the same 90 s, but still a fast charge
    assert 0.7 * plain["dsoc"] < calib["dsoc"] < plain["dsoc"]
