"""The paper reproduction (governors.paper): one quick run, its headline claims, the cache.

The quick run (drive cycle US06x3 at 1.0I and 1.4I, every other result in full; about a minute
on 2 cores) is made once per module into a temporary directory and reused by every test.
"""

from __future__ import annotations

import math
import re

import numpy as np
import pytest

from governors.paper import paper_numbers as PN
from governors.paper import reproduce
from governors.paper.metrics import HARD_TOL, benefits, mean_std, violations
from governors.paper.runs import RunSpec, constraint_set, drive_spec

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
    for cell in PN.TABLE_II.values():  # every row of Tables II and III
        assert all(v in text for v in cell)
    for cell in PN.TABLE_III.values():
        assert all(v in text for v in cell)
    # one table row per Table II/III entry, with "not run" where the quick run has no number
    assert text.count("| DC1 |") == 2 and "not run" in text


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
        vals = [PN.pct(PN.TABLE_III[c][j]) for c in PN.CYCLES]
        mean, std = mean_std(vals)
        assert abs(mean - PN.pct(PN.TABLE_III_SUMMARY["Average"][j])) < 0.02
        assert abs(std - PN.pct(PN.TABLE_III_SUMMARY["Std. Dev."][j])) < 0.02
