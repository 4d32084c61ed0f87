"""scripts/bench_scale.py's long section (``--sections long``): its rows and table."""

from __future__ import annotations

import argparse

import pytest
from scripts_common import load_script


@pytest.fixture(scope="module")
def bench():
    return load_script("bench_scale")


def test_long_section_times_step_and_simulate_until(bench, tmp_path):
    """Two cells, one round: a loop row and a row per thread count for both calls, with
    positive times and ratios, and the markdown table naming both calls."""
    args = argparse.Namespace(n=[2, 128], threads=[1, 2], repeats=1)
    rows = bench.bench_long(args)
    assert {(r["call"], r["impl"], r["threads"]) for r in rows} == {
        (c, i, t)
        for c in ("step", "simulate_until")
        for i, t in (("loop", 1), ("BatchDFN", 1), ("BatchDFN", 2))
    }
    assert all(r["n"] == 2 and r["wall_ms"] > 0 and r["speedup_vs_loop"] > 0 for r in rows)
    bench.write_results(rows, tmp_path, meta={})
    table = (tmp_path / "long_steps.md").read_text()
    assert "`step`, 3000 s" in table and "`simulate_until`, to `v_min`" in table
