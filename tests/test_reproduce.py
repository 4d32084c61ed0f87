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


# ------------------------------------------------------------------ issue 14: the paper set
def test_paper_set_rest_equilibrium_at_4p2_v_is_the_papers_96_percent():
    """n_Li is derived from the paper's sentence, not fitted to its results: the rest state at
    OCV 4.2 V has SOC 96 % (to 0.1 %), also with the other cathode capacity (n_Li re-derived);
    the old dfn_rg.m value 2.5975 put it at 99.0 %."""
    from battery_env import DFN
    from battery_env.params import paper

    assert "96%" in paper.PAPER_EQUILIBRIUM_SENTENCE
    p = paper.make()
    assert abs(p.n_li - 2.5354) < 1e-3, p.n_li
    for params in (p, paper.make(c_max_p=3.6e3 * 274 * 5010 / paper.F_FASTDFN)):
        m = DFN(params)
        soc = m.outputs(m.initial_state(ocv=4.2)).soc
        assert abs(soc - 0.96) < 1e-3, soc
    old = DFN(paper.make(n_li=paper.N_LI_DFN_RG))
    assert abs(old.outputs(old.initial_state(ocv=4.2)).soc - 0.990) < 1e-3
    with pytest.raises(ValueError, match="soc"):
        paper.n_li_for_rest_equilibrium(p, soc=1.5)
    with pytest.raises(ValueError, match="voltage"):
        paper.n_li_for_rest_equilibrium(p, voltage=9.0)


def test_lossy_electrolyte_emulation_loses_lithium_at_its_rate_only_when_asked():
    from governors.paper.variants import CE_LOSS_RATE_PER_S, VARIANTS, make_model

    assert abs(CE_LOSS_RATE_PER_S - 1.2028e-4) < 1e-8  # ln(0.1669 / 0.0702) / 7200 s
    base = make_model("base")
    lossy = make_model("ce_loss")
    s0 = lossy.initial_state(ocv=3.8)
    s = s0
    for _ in range(10):
        s, _out = lossy.step(s, 0.0, 1.0)
    e0 = lossy.lithium_inventory(s0)["electrolyte"]
    e1 = lossy.lithium_inventory(s)["electrolyte"]
    assert math.isclose(e1 / e0, math.exp(-10 * CE_LOSS_RATE_PER_S), rel_tol=1e-9)
    # the solid keeps its lithium; the base model conserves the electrolyte's
    assert math.isclose(
        lossy.lithium_inventory(s)["solid"], lossy.lithium_inventory(s0)["solid"], rel_tol=1e-9
    )
    b = base.initial_state(ocv=3.8)
    b1, _ = base.step(b, 0.0, 10.0)
    assert math.isclose(
        base.lithium_inventory(b1)["electrolyte"],
        base.lithium_inventory(b)["electrolyte"],
        rel_tol=1e-9,
    )
    assert all(v.ce_loss_per_s == 0.0 for v in VARIANTS.values() if v.group != "electrolyte")


def test_profile_variants_keep_the_net_discharge_and_change_what_they_say():
    from battery_env.cycles import paper_profiles
    from governors.paper.variants import make_profiles

    base = paper_profiles(1.4, 67.0)["US06x3"].current_A_m2

    def regen(i):
        return -i[i < 0].sum() / i[i > 0].sum()

    for name in ("regen_1.0", "regen_0.3", "mass_2200", "peaks_1.5"):
        i = make_profiles(name, 1.4, 67.0)["US06x3"].current_A_m2
        assert math.isclose(i.sum() / 3600.0, 19.6, rel_tol=1e-9), name
    assert regen(make_profiles("regen_1.0", 1.4, 67.0)["US06x3"].current_A_m2) > regen(base)
    assert regen(make_profiles("regen_0.3", 1.4, 67.0)["US06x3"].current_A_m2) < regen(base)
    peaky = make_profiles("peaks_1.5", 1.4, 67.0)["US06x3"].current_A_m2
    assert peaky.max() > 1.5 * base.max()
    with pytest.raises(ValueError, match="variant"):
        drive_spec("US06x3", 1.4, "mrg", "no_such_variant")


def test_binding_and_regeneration_bookkeeping():
    from governors.paper.appendix import binding, regeneration

    res = {
        "time": np.arange(7.0),
        "i_ref": np.array([100.0, 100.0, -50.0, -50.0, 100.0, 100.0]),
        "current": np.array([100.0, 64.0, -50.0, -14.0, 100.0, 28.0]),
        "beta": np.array([1.0, 0.64, 1.0, 0.28, 1.0, 0.28]),
        "limiting": ["", "theta_p_xL_max", "", "v_max", "", "theta_p_xL_max"],
        "profile_current": np.zeros(6),
    }
    b = binding(res)
    assert set(b) == {"theta_p_xL_max", "v_max"}
    assert b["theta_p_xL_max"]["steps"] == 2
    assert math.isclose(b["theta_p_xL_max"]["cut_discharge_Ah_m2"], (36.0 + 72.0) / 3600.0)
    assert math.isclose(b["theta_p_xL_max"]["late_share_discharge"], 72.0 / 108.0)
    assert math.isclose(b["v_max"]["cut_charge_Ah_m2"], 36.0 / 3600.0)
    assert b["v_max"]["first_min"] == 3.0 / 60.0
    r = regeneration(res)
    assert math.isclose(r["share"], 64.0 / 100.0)


def test_quick_plan_runs_no_appendix_and_the_full_plan_runs_every_variant():
    from governors.paper.plan import APPENDIX_VARIANTS, make_plan

    quick, full = make_plan(True), make_plan(False)
    assert quick.appendix_specs() == [] and len(quick.specs()) == 17
    variants = {s.variant for s in full.appendix_specs()}
    assert variants == {"base", *APPENDIX_VARIANTS}  # base: the MRG without theta_p limits
    base = [s for s in full.specs() if s.variant == "base" and s not in full.appendix_specs()]
    assert len(base) == 49  # the paper's runs, unchanged by the appendix


def test_the_complete_appendix_runs_every_variant_at_every_scale():
    from governors.paper.plan import ALL_VARIANTS, FIG5_ONLY, VARIANTS, make_plan

    full, every = make_plan(False), make_plan(False, "all")
    assert set(full.specs()) < set(every.specs())  # --appendix all adds runs, changes none
    assert set(ALL_VARIANTS) == set(VARIANTS)  # every defined variant, regen_0.3 and ce_loss_x4
    for name in ALL_VARIANTS:
        drive = {
            (s.get("k"), s.get("cycle"), s.get("controller"))
            for s in every.appendix_specs()
            if s.variant == name and s.kind == "drive"
        }
        n = 0 if name in FIG5_ONLY else 3 * 6 * 2  # scales x cycles x {MRG, VO}
        assert len(drive) == n, name
    assert full.variant_scales("regen_1.0") == (1.4,) and every.variant_scales("regen_1.0") == (
        1.0,
        1.2,
        1.4,
    )
    with pytest.raises(ValueError, match="appendix"):
        make_plan(False, "most")


def test_the_equilibrium_variants_bracket_the_papers_rounded_96_percent():
    """eq_95.5 / eq_96.5 derive n_Li as the base set does, for the ends of the paper's '96 %'
    once rounded: the rest state at OCV 4.2 V has SOC 95.5 % / 96.5 %."""
    from battery_env import DFN
    from battery_env.params import paper
    from governors.paper.plan import VARIANTS

    socs = []
    for name in ("eq_95.5", "eq_96.5"):
        m = DFN(paper.make(**VARIANTS[name].params))
        socs.append(m.outputs(m.initial_state(ocv=4.2)).soc)
    assert socs == pytest.approx([0.955, 0.965], abs=1e-6)
    assert VARIANTS["k_n_x0.5"].params == {"k_n": 0.5 * paper.make().k_n}


def test_fig5_anatomy_splits_a_cccv_run_into_its_phases():
    """On a synthetic CC-CV run (1C to SOC 0.8 in 7 min, then an exponential taper with tau =
    12 min towards 0.96) and an MRG run cut from 12 min on, the anatomy recovers the phases,
    the time constant and the MRG's time lost beyond the uncut bound."""
    from governors.paper.appendix import _uncut_t95_min, fig5_anatomy, fig5_directions
    from governors.paper.plan import make_plan

    plan = make_plan(False)
    t = np.arange(0.0, 2701.0)
    t_cc, eq, tau = 420.0, 0.96, 720.0
    soc = np.where(t < t_cc, 0.6 + 0.2 * t / t_cc, eq - (eq - 0.8) * np.exp(-(t - t_cc) / tau))
    v = np.where(t < t_cc, 4.0, 4.2)
    cc = {"time": t, "outputs": {"soc": soc, "voltage": v, "eta_sr": 0.1 + 0 * t}}
    cc["soc_eq_4p2"] = eq
    beta = np.where(t[:-1] < 720.0, 1.0, 0.5)
    soc_m = np.minimum(0.6 + np.cumsum(np.r_[0.0, beta]) / 60.0 * 0.35 / 12.592, 1.0)
    mr = {
        "time": t,
        "outputs": {"soc": soc_m, "voltage": v, "eta_sr": 0 * t},
        "beta": beta,
        "i_ref": -67.0 + 0 * beta,
        "current": -67.0 * beta,
        "limiting": ["eta_sr_min" if b < 1 else "" for b in beta],
        "soc_eq_4p2": eq,
    }
    R = {plan.charge("cccv"): cc, plan.charge("mrg"): mr}
    a = fig5_anatomy(R, plan)
    assert a["t_cc_min"] == pytest.approx(7.0)
    assert a["soc_cc"] == pytest.approx(0.8)
    assert a["tau_cv_min"] == pytest.approx(12.0, rel=2e-3)  # 1 s sampling of the 95 % crossing
    assert a["t_first_cut_min"] == pytest.approx(12.0)
    assert a["t_uncut_min"] == pytest.approx(_uncut_t95_min("base"))
    assert a["lost_min"] == pytest.approx(a["t95_mrg_min"] - a["t_uncut_min"])
    base = dict(a, t95_cccv_min=40.0, t95_mrg_min=13.0)
    s = {
        "fig5": {
            "base": base,
            "x": dict(base, t95_cccv_min=30.0, t95_mrg_min=13.0),
            "y": dict(base, t95_cccv_min=None, t95_mrg_min=14.0),
            "z": dict(base, t95_cccv_min=38.0, t95_mrg_min=14.0),
        }
    }
    assert fig5_directions(s) == {"x": "cccv only", "y": "same", "z": "opposite"}
