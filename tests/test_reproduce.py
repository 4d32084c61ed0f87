"""The paper reproduction (governors.paper): one quick run, its headline claims, the cache.

The quick run (drive cycle US06x3 at 1.0I and 1.4I, every other result in full; about a minute
on 2 cores) is made once per module into a temporary directory and reused by every test.
"""

from __future__ import annotations

import math
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from governors.paper import figures as F
from governors.paper import paper_numbers as PN
from governors.paper import reproduce
from governors.paper.metrics import HARD_TOL, TABLE_I_COST, benefits, mean_std, violations
from governors.paper.report import _count_text, _span
from governors.paper.runs import RunSpec, constraint_set, drive_spec

ROOT = Path(__file__).resolve().parents[1]

#: eta_sr tolerance for "eta_sr >= 0 throughout" [V]: the MRG accepts only trials with every
#: margin >= 0 and the plant takes that trial's own first step, so the run meets it exactly;
#: 0.1 mV only allows for round-off and is far below any physical significance.
ETA_TOL = -1e-4


@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    out = tmp_path_factory.mktemp("paper")
    return reproduce(out, quick=True, jobs=2, progress=False)


def test_outputs_written(quick):
    out = quick.out_dir
    assert (out / "REPORT.md").is_file() and (out / "summary.json").is_file()
    names = {p.name for p in quick.figures}
    for expected in (
        "fig02_plating_pulses.png",
        "fig03_depletion_pulses.png",
        "fig05_cccv_vs_mrg.png",
        "fig06_mrg_vs_lmrg_plating.png",
        "fig07_mrg_vs_lmrg_depletion.png",
        "fig08_us06x3_vo.png",
        "fig09_us06x3_mrg.png",
        "fig10_temperature_voltage.png",
        "fig11_power.png",
        "fig12_power_histogram.png",
        "remark2_limits.png",
    ):
        assert expected in names
    for p in quick.figures:
        assert p.is_file() and 0 < p.stat().st_size < 400_000, p


def test_report_quotes_the_paper_as_written(quick):
    text = quick.report.read_text()
    for number in (
        "14.9",
        "35.5",
        "58 %",
        "1.48",
        "2.16",
        "0.34",
        "0.39",
        "4.92%",
        "57.15%",
        "10.04%",
        "150.61%",
        "22.99%",
        "11.03%",
    ):
        assert number in text, number
    for cell in PN.TABLE_II.values():  # every row of Tables II and III, as the paper prints it
        assert all(PN.pct(v) in text for v in cell)
    for cell in PN.TABLE_III.values():
        assert all(PN.pct(v) in text for v in cell)
    # one table row per Table II/III entry, with "not run" where the quick run has no number
    assert text.count("| DC1 |") == 2 and "not run" in text


def test_quick_report_text_is_generated_for_what_was_run(quick):
    """No sentence of the quick report speaks of runs it did not make or of files a reader lacks."""
    text = quick.report.read_text()
    assert "US06x3 = US06x3" not in text  # a cycle is not labelled by itself
    assert not re.search(r"\b(\d+(?:\.\d+)?)(%| %)?-\1\b", text)  # no "15-15 %" ranges
    assert not re.search(r"(-?\d+\.\d+%) to \1", text)  # no "-7.7% to -7.7%"
    (why,) = [r for r in text.splitlines() if r.startswith("Differences, for every row")]
    assert "1.2I" not in why  # 1.2I is not run in the quick plan
    assert "1 of the 1" not in text
    for cited in ("fastdfn_model_spec", "bisection_dfn", ".m)", "spec.md"):
        assert cited not in text, cited
    # no standard deviation of a single cycle
    std_rows = [r for r in text.splitlines() if r.startswith("| Std. Dev. |")]
    assert std_rows and all("0.00%" not in r for r in std_rows)


def test_table_i_has_one_definition_named_everywhere(quick):
    text = quick.report.read_text()
    p = quick.summary["pulses"]
    assert TABLE_I_COST in quick.headline and TABLE_I_COST in text
    for sc in ("plating", "depletion"):  # the headline shows the Table I cost, not the average
        for g in ("mrg", "lmrg"):
            assert f"{p[sc][g]['cpu_active']:.4f}" in quick.headline
    assert "whole-run average" in text  # the second measurement is named apart
    bench = (ROOT / "scripts/bench_governors.py").read_text()
    assert "TABLE_I_COST" in bench and "cpu_per_sim_s" in bench


def test_mrg_charges_60_to_95_percent_at_least_40_percent_faster(quick):
    ch = quick.summary["charge"]
    t_cccv, t_mrg = ch["cccv"]["t95_min"], ch["mrg"]["t95_min"]
    assert t_cccv is not None and t_mrg is not None
    assert t_mrg <= 0.6 * t_cccv, (t_mrg, t_cccv)
    res = quick.results[quick.plan.charge("mrg")]
    assert res["outputs"]["eta_sr"].min() >= ETA_TOL
    assert ch["mrg"]["soc_end"] > ch["cccv"]["soc_end"]


def test_mrg_more_charge_power_than_vo_on_us06x3_at_1p4(quick):
    R = quick.results
    b = benefits(R[drive_spec("US06x3", 1.4, "mrg")], R[drive_spec("US06x3", 1.4, "vo")])
    assert b["complete"]
    assert b["charge"] > 0.0, b


def test_no_governed_run_violates_a_hard_constraint(quick):
    checked = 0
    for spec, res in quick.results.items():
        if spec.kind == "pulse" and spec.get("governor") == "mrg":
            cs = constraint_set(spec.get("constraints"))
        elif spec.kind == "charge" and spec.get("governor") == "mrg":
            cs = constraint_set("plating")
        elif spec.kind == "drive" and spec.get("controller") == "mrg":
            cs = constraint_set("paper")
        elif spec.kind == "drive":
            cs = constraint_set("vo")
        else:
            continue
        assert res["error"] is None, spec
        assert violations(res, cs.hard, HARD_TOL) == {}, spec.label
        checked += 1
    assert checked >= 8
    assert quick.summary["mrg_hard_violations"] == {}


def test_ungoverned_hazards_happen(quick):
    p = quick.summary["pulses"]
    assert p["plating"]["none"]["min_eta_sr"] < 0.0
    assert p["depletion"]["none"]["failure_s"] is not None
    assert p["depletion"]["mrg"]["failure_s"] is None


def test_rerun_is_a_cache_hit(quick):
    again = reproduce(quick.out_dir, quick=True, jobs=2, progress=False)
    assert again.stats.executed == 0 and again.stats.cached == len(quick.plan.specs())
    assert again.headline == quick.headline


def test_cli_prints_the_headline_table(quick, capsys):
    from agents.cli import main

    main(["reproduce", "--quick", "--out", str(quick.out_dir), "--no-progress"])
    out = capsys.readouterr().out
    assert "| result | paper | ours |" in out
    assert re.search(r"0 runs simulated, \d+ from the cache", out)


def test_spec_hash_depends_on_inputs_and_version():
    a = drive_spec("US06x3", 1.4, "mrg")
    assert a == RunSpec.make("drive", controller="mrg", k=1.4, cycle="US06x3")
    assert a.digest("v1") == a.digest("v1")
    assert a.digest("v1") != a.digest("v2")
    assert a.digest("v1") != drive_spec("US06x3", 1.2, "mrg").digest("v1")


def test_benefit_definitions():
    n = 4
    p_vo = np.array([0.0, 100.0, -50.0, 100.0, -50.0])  # initial state, then 4 steps
    p_mrg = np.array([0.0, 110.0, -100.0, 100.0, -50.0])
    mk = {"profile_current": np.zeros(n)}
    vo = {**mk, "outputs": {"power": p_vo}}
    mrg = {**mk, "outputs": {"power": p_mrg}}
    b = benefits(mrg, vo)
    assert math.isclose(b["discharge"], 5.0)  # 210 / 200 - 1
    assert math.isclose(b["charge"], 50.0)  # 150 / 100 - 1
    assert math.isclose(b["energy"], 20.0)  # 360 / 300 - 1


def test_population_std_reproduces_the_papers_summary_rows():
    for j in range(3):
        vals = [PN.TABLE_III[c][j] for c in PN.CYCLES]
        mean, std = mean_std(vals)
        assert abs(mean - PN.TABLE_III_SUMMARY["Average"][j]) < 0.02
        assert abs(std - PN.TABLE_III_SUMMARY["Std. Dev."][j]) < 0.02


def test_paper_numbers_are_numbers_printed_as_the_paper_prints_them():
    assert PN.pct(6.5) == "6.50%" and PN.pct(-0.75) == "-0.75%"
    assert PN.fmt(PN.FIG5["t95_cccv_min"], "min") == "35.5 min"
    assert PN.fmt(PN.FIG5["reduction_pct"], "%") == "58 %"
    for table in (PN.TABLE_II, PN.TABLE_III, PN.TABLE_II_SUMMARY, PN.TABLE_III_SUMMARY):
        for row in table.values():
            assert len(row) == len(PN.SCALES) and all(isinstance(v, float) for v in row)
    for group in (PN.FIG5, PN.FIG2_FIG3, PN.FIG8_FIG9, *PN.TABLE_I.values()):
        assert all(isinstance(v, int | float) for v in group.values())


def test_ranges_and_counts_in_words():
    assert _span([15.2, 15.4], unit=" %") == "15 %"
    assert _span([12.0, 22.0], unit=" %") == "12-22 %"
    assert _span([-7.7, -7.7], "{:.1f}", "%") == "-7.7%"
    assert _span([-7.7, 2.0], "{:.1f}", "%") == "-7.7 to 2.0%"
    assert _span([], unit="x") == "-"
    assert _count_text(1, 1) == "the one run"
    assert _count_text(2, 2) == "both runs"
    assert _count_text(3, 3) == "all 3 runs"
    assert _count_text(2, 5) == "2 of the 5 runs"
    assert _count_text(0, 2) == "none of the 2 runs"


def test_benefit_bars_only_for_cycles_run(tmp_path, monkeypatch):
    seen = {}

    def keep(fig, path):
        seen["fig"] = fig
        return path

    monkeypatch.setattr(F, "_save", keep)
    ours = {("US06x3", 1.4): {"discharge": -7.0, "charge": 9.0, "energy": -5.0}}
    paper = {
        (c, k): {"discharge": 1.0, "charge": 2.0, "energy": 3.0}
        for c in PN.CYCLES
        for k in PN.SCALES
    }
    F.fig_benefits(ours, paper, [1.4], ["US06x3"], tmp_path / "b.png")
    axes = seen["fig"].axes
    assert len(axes) == 3
    for ax in axes:
        assert [t.get_text() for t in ax.get_xticklabels()] == ["US06x3"]
        heights = [p.get_height() for p in ax.patches]
        assert len(heights) == 2 and all(math.isfinite(h) for h in heights)  # no empty slot


def test_reproduction_imports_only_battery_env_and_governors():
    """governors.paper belongs in governors: it needs nothing from agents, and importing the
    governors (or the reproduction's numbers) loads neither it nor matplotlib."""
    code = (
        "import sys, governors\n"
        "assert 'governors.paper' not in sys.modules\n"
        "import governors.paper, governors.paper.report, governors.paper.runs\n"
        "bad = [m for m in sys.modules if m == 'agents' or m.startswith('agents.')]\n"
        "assert not bad, bad\n"
        "assert 'matplotlib' not in sys.modules\n"
    )
    res = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=ROOT
    )
    assert res.returncode == 0, res.stderr
