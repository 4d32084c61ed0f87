"""scripts/bench_model.py's whole-trajectory bench (what ``bench_scale.py --sections
trajectory`` runs): its rows without PyBaMM, and with it when PyBaMM is importable."""

from __future__ import annotations

import pytest
from scripts_common import load_script


@pytest.fixture(scope="module")
def bench():
    return load_script("bench_model")


def test_trajectory_rows_without_pybamm(bench, monkeypatch):
    """One pass per case on marquis2019: long steps within 1 mV of 1 s stepping, their
    event within 0.4 s of the interpolated 1 s crossing, the fresh-LU variant with its
    per-pass ratio; no PyBaMM row without a mesh."""
    monkeypatch.setattr(bench, "TRAJECTORY_CASES", bench.TRAJECTORY_CASES[:1])
    rows = bench.whole_trajectory("marquis2019", passes=1, pybamm_mesh=(), compare_reuse=True)
    methods = [r["method"] for r in rows]
    assert len(rows) == 3 and not any("PyBaMM" in m for m in methods)
    long = rows[0]
    assert long["method"].startswith("battery_env long steps (simulate_until")
    assert long["dv_mv"] < 1.0 and abs(long["dt_event"]) < 0.4
    assert rows[1]["ratio_old_new_cpu"] > 0.0 and bench.pass_ratio(rows[1]).endswith("x")
    assert bench.pass_ratio(long) == ""


def test_pybamm_worker_times_interleaved_solves(bench):
    """The PyBaMM worker (a process of its own) answers one timed solve per request and
    ends with the solve's result: PyBaMM's 1C discharge of marquis2019 stops at v_min."""
    pytest.importorskip("pybamm")
    from battery_env import DFN

    m = DFN("marquis2019", thermal=False)
    p = m.params
    payload = dict(name="marquis2019", x_n=float(p.soc_theta_n_100))
    payload.update(y_p=float(p.theta_p_from_theta_n(payload["x_n"])), current=m.one_c)
    payload.update(t_max=20000.0, rtol=1e-4, atol=1e-6, pts=10)
    wk = bench._PybammWorker(payload, None)
    times = [wk.solve() for _ in range(2)]
    version, t_end, v, term, n_t = wk.finish()
    assert all(w > 0.0 and c > 0.0 for w, c in times)
    assert 3000.0 < t_end < 5000.0 and abs(v - p.v_min) < 1e-3 and "voltage" in term.lower()
