"""The sensitivity appendix and the high-scale diagnosis of Tables II-III, from the runs.

:func:`summarize_appendix` computes, for the base set and every variant of
:mod:`governors.paper.variants`, every headline number (Fig. 5 times and SOCs, the ungoverned
7C pulses' stop, the Tables II-III averages at each scale) and its change from the base; and,
on the base runs, which constraint binds when for each controller, how much regeneration each
controller lets through (the charge benefit's ceiling) and the MRG without the theta_p <= 0.99
limits. :func:`section_appendix` renders both as REPORT.md sections, :func:`fig_sensitivity`
draws the appendix figure. Every statement is computed from the runs.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from . import metrics as M
from . import paper_numbers as PN
from .plan import APPENDIX_PLANS, FIG5_ONLY, FIG5_RATE_FACTORS, Plan, make_plan
from .runs import DT_S, RunSpec, constraint_set
from .variants import VARIANTS

__all__ = [
    "HEADLINE_KEYS",
    "binding_table",
    "fig5_anatomy",
    "fig_fig5_anatomy",
    "fig_sensitivity",
    "headline_notes",
    "headline_numbers",
    "section_appendix",
    "summarize_appendix",
]

Results = Mapping[RunSpec, Mapping[str, Any]]

#: The headline numbers of the appendix: key -> (label, unit, paper value or None).
HEADLINE_KEYS: dict[str, tuple[str, str, float | None]] = {
    "t95_cccv_min": ("Fig. 5 CC-CV 60->95 %", "min", PN.FIG5["t95_cccv_min"]),
    "t95_mrg_min": ("Fig. 5 MRG 60->95 %", "min", PN.FIG5["t95_mrg_min"]),
    "reduction_pct": ("Fig. 5 reduction", "%", PN.FIG5["reduction_pct"]),
    "soc_cccv_pct": ("Fig. 5 CC-CV SOC at 45 min", "%", PN.FIG5["soc_cccv_pct"]),
    "soc_eq_pct": ("equilibrium SOC at 4.2 V", "%", PN.FIG5["soc_cccv_pct"]),
    "stop_7c_s": ("7C pulses: model stops", "s", PN.FIG2_FIG3["depletion_model_stops_s"]),
}
for _k in PN.SCALES:
    _j = PN.SCALES.index(_k)
    for _m, _mode in (("discharge", "Discharge"), ("charge", "Charge")):
        HEADLINE_KEYS[f"{_m}@{_k:g}"] = (
            f"Table II avg {_m} {_k:.1f}I",
            "%",
            PN.TABLE_II_SUMMARY[("Average", _mode)][_j],
        )
    HEADLINE_KEYS[f"energy@{_k:g}"] = (
        f"Table III avg energy {_k:.1f}I",
        "%",
        PN.TABLE_III_SUMMARY["Average"][_j],
    )


# ------------------------------------------------------------------------------ numbers
def headline_numbers(R: Results, plan: Plan, variant: str = "base") -> dict[str, Any]:
    """Every headline number the runs of ``variant`` give (keys of :data:`HEADLINE_KEYS`;
    absent where the variant does not repeat the run), plus drive-cycle details."""
    v = None if variant == "base" else VARIANTS[variant]
    out: dict[str, Any] = {}
    if v is None or v.runs_cell:
        cc, mr = R[plan.charge("cccv", variant)], R[plan.charge("mrg", variant)]
        c, m = M.charge_metrics(cc), M.charge_metrics(mr)
        out["t95_cccv_min"] = c["t95_min"]
        out["t95_mrg_min"] = m["t95_min"]
        out["reduction_pct"] = (
            100.0 * (1.0 - m["t95_min"] / c["t95_min"]) if c["t95_min"] and m["t95_min"] else None
        )
        out["soc_cccv_pct"] = 100.0 * c["soc_end"]
        out["soc_eq_pct"] = 100.0 * float(cc["soc_eq_4p2"])
    if v is None or v.runs_pulse:
        pm = M.pulse_metrics(R[plan.pulse("depletion", "none", variant=variant)])
        out["stop_7c_s"] = pm["failure_s"]
        out["stop_7c_variable"] = pm["failure_variable"]
        out["depletion_7c_s"] = pm["first_depletion_s"]
    per_cycle: dict[str, Any] = {}
    for k in plan.scales if v is None else plan.variant_scales(variant):
        vals: dict[str, list[float]] = {"discharge": [], "charge": [], "energy": []}
        for cyc in plan.cycles:
            mrg, vo = R[plan.drive(cyc, k, "mrg", variant)], R[plan.drive(cyc, k, "vo", variant)]
            b = M.benefits(mrg, vo)
            for key in vals:
                vals[key].append(b[key])
            ce_vo = np.asarray(vo["outputs"]["ce_xL"][1:], float)
            per_cycle[f"{cyc}@{k:g}"] = {
                **{key: b[key] for key in vals},
                "vo_min_ce_xL": float(ce_vo.min()) if ce_vo.size else None,
                "vo_first_ce_xL_150_s": M.first_time(
                    np.asarray(vo["time"][1:], float), ce_vo < 150.0
                ),
                "vo_error": vo.get("error"),
                "mrg_error": mrg.get("error"),
            }
        for key, vs in vals.items():
            out[f"{key}@{k:g}"] = M.mean_std(vs)[0]
    out["per_cycle"] = per_cycle
    return out


def _uncut_t95_min(variant: str) -> float:
    """Minutes an uncut 1C takes from 60 to 95 % SOC in ``variant``'s cell: 35 % of the
    negative electrode's capacity (SOC is its bulk stoichiometry) at ``one_c``."""
    from battery_env.params import paper

    p = paper.make(**({} if variant == "base" else VARIANTS[variant].params))
    return 0.35 * p.eps_s_n * p.L_n * p.c_max_n * p.F / p.one_c / 60.0


def fig5_anatomy(R: Results, plan: Plan, variant: str = "base") -> dict[str, Any]:
    """What sets the two Fig. 5 times of ``variant``: CC-CV's constant-current phase (to
    4.2 V) and its CV taper, the MRG's uncut bound and its current cuts.

    Returns, in minutes and SOC fractions: ``t_cc_min`` (first time V reaches 4.2 V),
    ``soc_cc``, ``t_cv_min`` (then to 95 % SOC), ``soc_eq`` (OCV = 4.2 V), ``tau_cv_min``
    (the taper's effective time constant, ``t_cv / ln((soc_eq - soc_cc) / (soc_eq - 0.95))``:
    a single exponential approach to ``soc_eq`` through both ends; through the run's end at
    45 min when it never reaches 95 %), ``soc_eq_for_paper`` (the equilibrium with which that
    taper would reach 95 % at the paper's 35.5 min), ``t_uncut_min`` (an uncut
    1C from 60 to 95 %), ``t_first_cut_min`` and ``soc_first_cut`` (the MRG's first step with
    beta < 1), ``lost_min`` (MRG t95 minus the uncut bound) and ``mean_c_rate`` (the MRG's mean
    current from 60 to 95 % as a fraction of 1C, the uncut bound over its t95).
    """
    cc, mr = R[plan.charge("cccv", variant)], R[plan.charge("mrg", variant)]
    c, m = M.charge_metrics(cc), M.charge_metrics(mr)
    out: dict[str, Any] = {"t95_cccv_min": c["t95_min"], "t95_mrg_min": m["t95_min"]}
    t = np.asarray(cc["time"], float)
    soc = np.asarray(cc["outputs"]["soc"], float)
    eq = float(cc["soc_eq_4p2"])
    t_cc = c["v_4p2_min"]
    out["t_cc_min"] = t_cc
    out["soc_eq"] = eq
    out["soc_cc"] = None if t_cc is None else float(np.interp(60.0 * t_cc, t, soc))
    out["t_cv_min"] = None if t_cc is None or c["t95_min"] is None else c["t95_min"] - t_cc
    tau = None
    if out["t_cv_min"] is not None and eq > 0.95 and out["soc_cc"] < 0.95:
        tau = out["t_cv_min"] / math.log((eq - out["soc_cc"]) / (eq - 0.95))
    elif t_cc is not None and out["soc_cc"] < c["soc_end"] < eq:  # 95 % not reached: the
        # same formula through the run's end instead of its 95 % crossing
        tau = (c["t_end_min"] - t_cc) / math.log((eq - out["soc_cc"]) / (eq - c["soc_end"]))
    out["tau_cv_min"] = tau
    # the equilibrium with which this taper, from this CC phase, reaches 95 % at the paper's
    # 35.5 min: (eq - soc_cc) / (eq - 0.95) = exp((35.5 - t_cc) / tau)
    out["soc_eq_for_paper"] = None
    if tau and t_cc is not None and PN.FIG5["t95_cccv_min"] > t_cc:
        r = math.exp((PN.FIG5["t95_cccv_min"] - t_cc) / tau)
        out["soc_eq_for_paper"] = (0.95 * r - out["soc_cc"]) / (r - 1.0)
    g = _governed_steps(mr)
    cut = np.flatnonzero(g["gov"] & (g["i_ref"] != 0.0))
    out["t_uncut_min"] = _uncut_t95_min(variant)
    out["t_first_cut_min"] = float(g["t"][cut[0]] / 60.0) if cut.size else None
    out["soc_first_cut"] = (
        float(np.interp(g["t"][cut[0]], mr["time"], mr["outputs"]["soc"])) if cut.size else None
    )
    out["lost_min"] = None if m["t95_min"] is None else m["t95_min"] - out["t_uncut_min"]
    out["mean_c_rate"] = None if m["t95_min"] is None else out["t_uncut_min"] / m["t95_min"]
    return out


def _paper_anatomy(t_uncut_min: float, tau_cv_min: float | None, soc_cc: float | None):
    """The paper's Fig. 5 split the same way: CC phase "near 7.5 min", CV phase to 35.5 min,
    its MRG's time lost beyond our cell's uncut bound (the bound depends only on eps_s,n,
    L_n, c_max,n and the paper's 1C, which the set takes from the authors), and the
    equilibrium SOC our taper (``tau_cv_min``, from ``soc_cc``) would need for the paper's
    CV phase."""
    t_cc = PN.FIG5["cccv_hits_4p2_min"]
    t_cv = PN.FIG5["t95_cccv_min"] - t_cc
    need = None
    if tau_cv_min and soc_cc is not None:
        r = math.exp(t_cv / tau_cv_min)  # (eq - soc_cc) / (eq - 0.95) = r
        need = (0.95 * r - soc_cc) / (r - 1.0)
    return {
        "t_cc_min": t_cc,
        "t_cv_min": t_cv,
        "lost_min": PN.FIG5["t95_mrg_min"] - t_uncut_min,
        "mean_c_rate": t_uncut_min / PN.FIG5["t95_mrg_min"],
        "soc_eq_needed_by_our_taper": need,
    }


def _governed_steps(res: Mapping[str, Any]) -> dict[str, np.ndarray]:
    beta = np.asarray(res["beta"], float)
    n = beta.size
    lim = np.array([x or "" for x in res["limiting"]][:n], dtype=object)
    return {
        "t": np.asarray(res["time"], float)[:n],
        "i_ref": np.asarray(res["i_ref"], float)[:n],
        "i": np.asarray(res["current"], float)[:n],
        "gov": beta < 1.0 - 1e-12,
        "lim": lim,
    }


def binding(res: Mapping[str, Any]) -> dict[str, dict[str, float]]:
    """Per limiting constraint of one run: governed steps, the charge cut while discharging
    and while charging [A h/m^2], the first time it binds and the share of its discharge cut
    that falls in the last third of the cycle."""
    g = _governed_steps(res)
    n_cycle = len(res["profile_current"])
    out: dict[str, dict[str, float]] = {}
    for name in sorted(set(g["lim"][g["gov"]])):
        mask = g["gov"] & (g["lim"] == name)
        dis, chg = mask & (g["i_ref"] > 0), mask & (g["i_ref"] < 0)
        cut = np.abs(g["i_ref"] - g["i"]) * DT_S / 3600.0
        late = g["t"] >= 2.0 * n_cycle * DT_S / 3.0
        cut_dis = float(cut[dis].sum())
        out[name or "(none named)"] = {
            "steps": int(mask.sum()),
            "cut_discharge_Ah_m2": cut_dis,
            "cut_charge_Ah_m2": float(cut[chg].sum()),
            "first_min": float(g["t"][mask][0] / 60.0),
            "late_share_discharge": float(cut[dis & late].sum() / cut_dis) if cut_dis else 0.0,
        }
    return out


def regeneration(res: Mapping[str, Any]) -> dict[str, float]:
    """Charge [A h/m^2] the reference asks to regenerate and the share the run accepted."""
    g = _governed_steps(res)
    ref = float(-np.clip(g["i_ref"], None, 0.0).sum() * DT_S / 3600.0)
    got = float(-np.clip(g["i"], None, 0.0).sum() * DT_S / 3600.0)
    return {"ref_Ah_m2": ref, "accepted_Ah_m2": got, "share": got / ref if ref else math.nan}


def binding_table(R: Results, plan: Plan, k: float, controller: str) -> dict[str, Any]:
    """:func:`binding` summed over the cycles at scale ``k`` for ``controller``."""
    agg: dict[str, dict[str, Any]] = {}
    for cyc in plan.cycles:
        for name, b in binding(R[plan.drive(cyc, k, controller)]).items():
            a = agg.setdefault(
                name,
                {
                    "steps": 0,
                    "cut_discharge_Ah_m2": 0.0,
                    "cut_charge_Ah_m2": 0.0,
                    "cycles": 0,
                    "first_min": [],
                    "late_dis": 0.0,
                },
            )
            a["steps"] += b["steps"]
            a["cut_discharge_Ah_m2"] += b["cut_discharge_Ah_m2"]
            a["cut_charge_Ah_m2"] += b["cut_charge_Ah_m2"]
            a["cycles"] += 1
            a["first_min"].append(b["first_min"])
            a["late_dis"] += b["late_share_discharge"] * b["cut_discharge_Ah_m2"]
    for a in agg.values():
        a["late_share_discharge"] = (
            a["late_dis"] / a["cut_discharge_Ah_m2"] if a["cut_discharge_Ah_m2"] else 0.0
        )
        a["first_min_range"] = [min(a["first_min"]), max(a["first_min"])]
        del a["late_dis"], a["first_min"]
    return agg


def summarize_appendix(R: Results, plan: Plan) -> dict[str, Any]:
    """The appendix's numbers (JSON-friendly); empty for a plan without variants."""
    if not plan.variants:
        return {}
    base = headline_numbers(R, plan, "base")
    variants: dict[str, Any] = {}
    for name in plan.variants:
        v = VARIANTS[name]
        h = headline_numbers(R, plan, name)
        delta = {
            key: (h[key] - base[key])
            if h.get(key) is not None and base.get(key) is not None
            else None
            for key in HEADLINE_KEYS
            if key in h
        }
        variants[name] = {
            "group": v.group,
            "label": v.label,
            "why": v.why,
            "numbers": h,
            "delta": delta,
        }
    high = [k for k in plan.scales if k > 1.0]
    diag: dict[str, Any] = {"binding": {}, "regeneration": {}, "no_thetap": {}}
    for k in high:
        diag["binding"][f"{k:g}"] = {c: binding_table(R, plan, k, c) for c in ("mrg", "vo")}
    for k in plan.scales:
        for cyc in plan.cycles:
            mrg, vo = R[plan.drive(cyc, k, "mrg")], R[plan.drive(cyc, k, "vo")]
            rv, rm = regeneration(vo), regeneration(mrg)
            diag["regeneration"][f"{cyc}@{k:g}"] = {
                "ref_Ah_m2": rv["ref_Ah_m2"],
                "vo_share": rv["share"],
                "mrg_share": rm["share"],
                "ceiling_pct": 100.0 * (1.0 / rv["share"] - 1.0) if rv["share"] else None,
                "charge_benefit_pct": M.benefits(mrg, vo)["charge"],
            }
    for k in plan.diagnostic_scales():
        vals: dict[str, list[float]] = {"discharge": [], "charge": [], "energy": []}
        viol = 0
        for cyc in plan.cycles:
            nt, vo = R[plan.drive(cyc, k, "mrg_no_thetap")], R[plan.drive(cyc, k, "vo")]
            b = M.benefits(nt, vo)
            for key in vals:
                vals[key].append(b[key])
            viol += bool(M.violations(nt, constraint_set("paper")))
        diag["no_thetap"][f"{k:g}"] = {
            **{key: M.mean_std(vs)[0] for key, vs in vals.items()},
            "per_cycle_discharge": vals["discharge"],
            "runs_violating_paper_set": viol,
        }
    fig5 = {"base": fig5_anatomy(R, plan)}
    fig5.update({n: fig5_anatomy(R, plan, n) for n in plan.variants if VARIANTS[n].runs_cell})
    b5 = fig5["base"]
    fig5_paper = _paper_anatomy(b5["t_uncut_min"], b5["tau_cv_min"], b5["soc_cc"])
    scales_run = {
        n: {
            p: list(pl.variant_scales(n)) if n in pl.variants else None
            for p, pl in ((p, make_plan(False, p)) for p in APPENDIX_PLANS)
        }
        for n in plan.variants
    }
    app = set(plan.appendix_specs())
    cpu_app = float(sum(R[x].get("cpu_s", 0.0) for x in app))
    cpu_base = float(sum(r.get("cpu_s", 0.0) for x, r in R.items() if x not in app))
    full = set(make_plan(False, "full").specs())
    cpu_full = float(sum(r.get("cpu_s", 0.0) for x, r in R.items() if x in full))
    cpu_extra = float(sum(r.get("cpu_s", 0.0) for x, r in R.items() if x not in full))
    n_extra = sum(x not in full for x in R)
    return {
        "base": base,
        "variants": variants,
        "diagnosis": diag,
        "fig5": fig5,
        "fig5_paper": fig5_paper,
        "appendix_plan": plan.appendix,
        "drive_scales": scales_run,
        "cost": {
            "n_runs": len(app),
            "cpu_appendix_s": cpu_app,
            "cpu_base_s": cpu_base,
            "n_full_runs": len(full),
            "cpu_full_s": cpu_full,
            "n_all_only_runs": n_extra,
            "cpu_all_only_s": cpu_extra,
        },
    }


# ------------------------------------------------------------------------------ text
def _f(x: float | None, nd: int = 1, unit: str = "") -> str:
    return "-" if x is None or not math.isfinite(x) else f"{x:.{nd}f}{unit}"


def _d(x: float | None, nd: int = 1) -> str:
    return "" if x is None or not math.isfinite(x) else f" ({x:+.{nd}f})"


def _nd(key: str) -> int:
    return 0 if key == "stop_7c_s" else (2 if "@" in key else 1)


def _sign(x: float | None) -> int:
    return 0 if x is None or not math.isfinite(x) else (1 if x > 0 else -1)


def section_appendix(s: Mapping[str, Any]) -> list[str]:
    """REPORT.md sections: the sensitivity appendix, the high-scale diagnosis, the closing
    note (explanations confirmed, refuted, open)."""
    a = s.get("appendix") or {}
    if not a:
        return []
    base, var = a["base"], a["variants"]
    L: list[str] = ["\n## Appendix A: sensitivity to the uncertain choices\n"]
    L.append(
        "Each run changes one [UNCERTAIN] choice of the paper set (battery_env/params/paper.py) "
        "or of the drive-cycle construction, all else as in the base runs above, and repeats "
        "every run a headline number depends on (cell: Fig. 5, the ungoverned 7C pulses and the "
        "36 drive-cycle runs; profile and electrolyte: the drive cycles, electrolyte also the 7C "
        "pulses). Cells: the variant's value, in parentheses its change from the base; '-' = "
        "not repeated (unchanged). The appendix's Fig. 5 MRG charger stops at 99 % (its 60 -> "
        "95 % time does not depend on it). Variant runs are labelled `variant=<name>` in the "
        "cache. Figures: `appendix_sensitivity.png`, `appendix_fig5.png` (Appendix C). "
        "Besides the uncertain choices, Fig. 5 diagnostics (cell group, Fig. 5 and the 7C "
        "pulses only): `eq_95.5` and `eq_96.5` derive n_Li for the two ends of the paper's "
        "rounded 96 % equilibrium, as the base set does for 96 %; `k_n_x0.5` and `D_s_n_x0.5` "
        "halve a rate of the negative electrode (not uncertain choices: they test how such a "
        "change moves the two Fig. 5 times); names with '+' combine variants, chosen after "
        "the single runs and never adopted.\n"
    )
    L.extend(_scales_text(s))
    keys = list(HEADLINE_KEYS)
    cols_a = [k for k in keys if "@" not in k]
    cols_b = [k for k in keys if "@" in k]
    for cols, title in ((cols_a, "Fig. 5 and the 7C pulses"), (cols_b, "Tables II-III averages")):
        head = ["variant", *[f"{HEADLINE_KEYS[k][0]} [{HEADLINE_KEYS[k][1]}]" for k in cols]]
        rows = [
            ["paper", *[_f(HEADLINE_KEYS[k][2], _nd(k)) for k in cols]],
            ["**base** (this report)", *[_f(base.get(k), _nd(k)) for k in cols]],
        ]
        for name, v in var.items():
            if cols is cols_a and v["group"] == "profile":
                continue
            if cols is cols_b and name in FIG5_ONLY:
                continue  # Fig. 5 diagnostics: no drive cycles in any plan
            rows.append(
                [
                    f"`{name}`: {v['label']}",
                    *[
                        (
                            ("none in 120 s" if k == "stop_7c_s" else "not reached")
                            if v["numbers"][k] is None
                            else _f(v["numbers"][k], _nd(k)) + _d(v["delta"].get(k), _nd(k))
                        )
                        if k in v["numbers"]
                        else "-"
                        for k in cols
                    ],
                ]
            )
        L.append(f"\n**{title}**\n")
        L.append(_md_table(head, rows))
    c = a["cost"]
    L.append(
        f"\nCost: the appendix of this report is {c['n_runs']} runs, "
        f"{c['cpu_appendix_s']:.0f} CPU s of simulation beside the base plan's "
        f"{c['cpu_base_s']:.0f} (process time of each run, measured here on a 2-core machine "
        "shared with other jobs, which inflates it). The default full run's "
        f"{c['n_full_runs']} runs take {c['cpu_full_s']:.0f} CPU s, so about "
        f"{c['cpu_full_s'] / 2 / 60:.0f} min of wall time on 2 idle workers (CPU s / 2, as the "
        "pool keeps both busy; longest runs start first)"
        + (
            f"; `--appendix all` adds {c['n_all_only_runs']} runs, {c['cpu_all_only_s']:.0f} "
            f"CPU s (about {c['cpu_all_only_s'] / 2 / 60:.0f} min more)"
            if c.get("n_all_only_runs")
            else ""
        )
        + "; `--quick` runs none of it."
    )
    L.append("\nWhere each alternative comes from:\n")
    for name, v in var.items():
        L.append(f"- `{name}` ({v['group']}): {v['why']}.")
    L.extend(_section_diagnosis(s))
    L.extend(_section_fig5(s))
    L.extend(_closing_note(s))
    return L


def _scales_text(s: Mapping[str, Any]) -> list[str]:
    """Which plan made this appendix and, per variant, at which scales its drive cycles ran
    in the default full run and with ``--appendix all``."""
    a = s["appendix"]
    sc = a.get("drive_scales", {})
    if not sc:
        return []

    def fmt(ks: list[float] | None) -> str:
        if ks is None:
            return "not run"
        return ", ".join(f"{k:.1f}I" for k in ks) if ks else "none (Fig. 5 and 7C only)"

    plan = a.get("appendix_plan", "full")
    L = [
        (
            "This report was made with `--appendix all`: every row below comes from that run; "
            "the default full run (`python scripts/reproduce_paper.py --jobs 2`, within the "
            "15-minute budget) makes the rows and scales of its column only, the same numbers "
            "(the runs are the same, cached by their inputs)."
            if plan == "all"
            else "This report was made by the default full run; `--appendix all` runs the "
            "drive cycles of every variant at every scale (the second column)."
        )
        + " Drive cycles run per variant (MRG and VO on all six cycles at each scale listed; "
        "profile and electrolyte variants run no Fig. 5; electrolyte variants run the 7C "
        "pulses):\n"
    ]
    rows = []
    for n, v in a["variants"].items():
        d = sc.get(n, {})
        rows.append([f"`{n}`", v["group"], fmt(d.get("full")), fmt(d.get("all"))])
    L.append(_md_table(["variant", "group", "default full run", "`--appendix all`"], rows))
    L.append("")
    return L


def _md_table(head: list[str], rows: list[list[Any]]) -> str:
    out = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    out += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join(out)


def _section_diagnosis(s: Mapping[str, Any]) -> list[str]:
    a = s["appendix"]
    d = a["diagnosis"]
    L = ["\n## Appendix B: Tables II-III at high scale, what binds and why\n"]
    L.append(
        "Which constraint cuts the reference, when, for each controller (base runs, summed over "
        "the six cycles). 'cut' = the charge [A h/m^2] the governor removed from the reference "
        "while it asked to discharge / to charge; 'late' = the share of the discharge cut in the "
        "last third of the cycle; 'first' = when it first binds (range over cycles); "
        "`model_error` = the governor cut the reference because its trial left the model's "
        "domain (a forward simulation raised a ModelError, e.g. a surface stoichiometry "
        "leaving its OCP fit's window), a limit the VO respects as the MRG does.\n"
    )
    rows = []
    for k, per in d["binding"].items():
        for ctrl, tab in per.items():
            for name, b in sorted(tab.items(), key=lambda kv: -kv[1]["cut_discharge_Ah_m2"]):
                rows.append(
                    [
                        f"{float(k):.1f}I",
                        "MRG" if ctrl == "mrg" else "VO",
                        name,
                        f"{b['cycles']}",
                        f"{b['steps']}",
                        f"{b['cut_discharge_Ah_m2']:.3f}",
                        f"{b['cut_charge_Ah_m2']:.3f}",
                        f"{100 * b['late_share_discharge']:.0f} %",
                        f"{b['first_min_range'][0]:.1f}-{b['first_min_range'][1]:.1f} min",
                    ]
                )
    L.append(
        _md_table(
            [
                "scale",
                "controller",
                "binding constraint",
                "cycles",
                "steps",
                "cut discharging",
                "cut charging",
                "late",
                "first",
            ],
            rows,
        )
    )
    # regeneration ceiling
    L.append(
        "\nThe charge benefit's ceiling: the share of the reference's regenerative charge each "
        "controller accepts. No governor can accept more than the reference, so the charge "
        "benefit over VO is at most 1 / (VO share) - 1 in charge (the power benefit can exceed "
        "it a little: the MRG regenerates at a higher voltage).\n"
    )
    rows = []
    for key, r in d["regeneration"].items():
        cyc, k = key.split("@")
        if float(k) != max(s["scales"]) and cyc != "US06x3":
            continue
        j = PN.SCALES.index(float(k)) if float(k) in PN.SCALES else None
        paper = PN.TABLE_II[(cyc, "Charge")][j] if j is not None else None
        rows.append(
            [
                f"{cyc} {float(k):.1f}I",
                f"{r['ref_Ah_m2']:.2f}",
                f"{100 * r['vo_share']:.1f} %",
                f"{100 * r['mrg_share']:.1f} %",
                _f(r["ceiling_pct"], 1, " %"),
                _f(r["charge_benefit_pct"], 2, "%"),
                PN.pct(paper) if paper is not None else "-",
            ]
        )
    L.append(
        _md_table(
            [
                "run",
                "reference regen [A h/m^2]",
                "VO accepts",
                "MRG accepts",
                "ceiling",
                "ours",
                "paper",
            ],
            rows,
        )
    )
    if d["no_thetap"]:
        L.append(
            "\nThe MRG without the two theta_p <= 0.99 limits (`controller=mrg_no_thetap`, "
            "the other 13 constraints kept) against the same VO runs:\n"
        )
        rows = []
        for k, r in d["no_thetap"].items():
            rows.append(
                [
                    f"{float(k):.1f}I",
                    _f(s["drive_summary"][f"discharge@{k}"]["mean"], 2, "%"),
                    _f(r["discharge"], 2, "%"),
                    _f(s["drive_summary"][f"energy@{k}"]["mean"], 2, "%"),
                    _f(r["energy"], 2, "%"),
                    _f(r["charge"], 2, "%"),
                    f"{r['runs_violating_paper_set']} of {len(r['per_cycle_discharge'])}",
                ]
            )
        L.append(
            _md_table(
                [
                    "scale",
                    "discharge: MRG",
                    "discharge: MRG w/o theta_p",
                    "energy: MRG",
                    "energy: MRG w/o theta_p",
                    "charge: MRG w/o theta_p",
                    "w/o theta_p runs violating theta_p",
                ],
                rows,
            )
        )
    return L


#: Variants that change the electrode balance only (n_Li; ``c_max_p_274`` re-derives it too but
#: also changes the positive electrode's capacity).
N_LI_VARIANTS: tuple[str, ...] = ("n_li_dfn_rg", "eq_95.5", "eq_96.5")
#: A change of a Fig. 5 time smaller than this [min] counts as none.
FIG5_NO_CHANGE_MIN = 0.15


def fig5_directions(a: Mapping[str, Any]) -> dict[str, str]:
    """For every cell variant with both Fig. 5 times: how it moves them against the base,
    ``"cccv only"`` (the MRG time within :data:`FIG5_NO_CHANGE_MIN`), ``"mrg only"``,
    ``"same"`` (both longer or both shorter), ``"opposite"`` or ``"neither"``. A CC-CV
    that never reaches 95 % counts as longer."""
    f5 = a.get("fig5", {})
    b = f5.get("base")
    out: dict[str, str] = {}
    if not b:
        return out
    for n, x in f5.items():
        if n == "base" or x["t95_mrg_min"] is None:
            continue
        dc = math.inf if x["t95_cccv_min"] is None else x["t95_cccv_min"] - b["t95_cccv_min"]
        dm = x["t95_mrg_min"] - b["t95_mrg_min"]
        small_c, small_m = abs(dc) < FIG5_NO_CHANGE_MIN, abs(dm) < FIG5_NO_CHANGE_MIN
        if small_c and small_m:
            out[n] = "neither"
        elif small_m:
            out[n] = "cccv only"
        elif small_c:
            out[n] = "mrg only"
        else:
            out[n] = "same" if (dc > 0) == (dm > 0) else "opposite"
    return out


def _section_fig5(s: Mapping[str, Any]) -> list[str]:
    """Appendix C: the two Fig. 5 times taken apart, over the base and the cell variants."""
    a = s["appendix"]
    f5, pa = a.get("fig5", {}), a.get("fig5_paper", {})
    b = f5.get("base")
    if not b:
        return []
    L = ["\n## Appendix C: what sets the Fig. 5 times\n"]
    L.append(
        "CC-CV's 60 -> 95 % time is its constant-current phase (1C until V = 4.2 V) plus its "
        "CV taper to 95 %; the taper approaches the equilibrium SOC (OCV = 4.2 V), so its "
        "length is about tau ln((SOC_eq - SOC_cc) / (SOC_eq - 0.95)), with tau the column "
        "below (that formula through the run's own ends; through its end at 45 min when it "
        "never reaches 95 %), and the next column inverts it: the equilibrium with which this "
        "taper would reach 95 % at the paper's 35.5 min. The MRG's time is the uncut bound "
        "(35 % of the negative electrode at 1C: 0.35 eps_s,n L_n c_max,n F / (67 A/m^2), "
        "set by the paper's 1C definition and SOC = bulk negative stoichiometry) plus the time "
        "its current cuts cost once eta_s(L-) reaches 0 (first cut: the first step with "
        "beta < 1). Paper row: its CC phase 'near 7.5 min', CV phase = 35.5 - 7.5 min, "
        "time lost = 14.9 min minus our cell's uncut bound. Runs: each variant's two Fig. 5 "
        "runs (Appendix A).\n"
    )
    head = [
        "variant",
        "CC phase [min]",
        "SOC at 4.2 V [%]",
        "CV phase to 95 % [min]",
        "SOC_eq [%]",
        "taper tau [min]",
        "SOC_eq for the paper's 35.5 min [%]",
        "CC-CV 60->95 % [min]",
        "MRG first cut [min / SOC %]",
        "MRG lost to cuts [min]",
        "MRG mean current [C]",
        "MRG 60->95 % [min]",
        "moves the two times",
    ]
    dirs = fig5_directions(a)
    rows = [
        [
            "paper",
            f"~{pa['t_cc_min']:g}",
            "-",
            f"{pa['t_cv_min']:.1f}",
            f"{PN.FIG5['soc_cccv_pct']:g}",
            "-",
            "-",
            f"{PN.FIG5['t95_cccv_min']:g}",
            "-",
            f"{pa['lost_min']:.1f}",
            f"{pa['mean_c_rate']:.2f}",
            f"{PN.FIG5['t95_mrg_min']:g}",
            "-",
        ]
    ]
    for n, x in f5.items():
        rows.append(
            [
                "**base**" if n == "base" else f"`{n}`",
                _f(x["t_cc_min"], 1),
                _f(None if x["soc_cc"] is None else 100 * x["soc_cc"], 1),
                _f(x["t_cv_min"], 1) if x["t95_cccv_min"] is not None else "not reached",
                _f(100 * x["soc_eq"], 1),
                _f(x["tau_cv_min"], 1),
                _f(None if x["soc_eq_for_paper"] is None else 100 * x["soc_eq_for_paper"], 1),
                _f(x["t95_cccv_min"], 1) if x["t95_cccv_min"] is not None else "not reached",
                "-"
                if x["t_first_cut_min"] is None
                else f"{x['t_first_cut_min']:.1f} / {100 * x['soc_first_cut']:.1f}",
                _f(x["lost_min"], 2),
                _f(x["mean_c_rate"], 3),
                _f(x["t95_mrg_min"], 1),
                dirs.get(n, "-"),
            ]
        )
    L.append(_md_table(head, rows))
    L.append("")
    L.extend(f"- {t}" for t in fig5_findings(s))
    return L


def _pct_or_none(x: float | None) -> float | None:
    return None if x is None else 100.0 * x


def fig5_findings(s: Mapping[str, Any]) -> list[str]:
    """The Appendix C conclusions, each computed from the runs of its table."""
    a = s["appendix"]
    f5, pa = a["fig5"], a["fig5_paper"]
    b = f5["base"]
    out: list[str] = []
    p_cc, p_cv = pa["t_cc_min"], pa["t_cv_min"]
    out.append(
        f"CC phase: ours {b['t_cc_min']:.1f} min, the paper's near {p_cc:g} min "
        f"({100 * (b['t_cc_min'] / p_cc - 1):+.0f} %); CV phase: ours {b['t_cv_min']:.1f} min, "
        f"the paper's {p_cv:.1f} min ({100 * (b['t_cv_min'] / p_cv - 1):+.0f} %). The CC-CV "
        "gap lies in the CV taper, not in the CC phase."
    )
    ends = [n for n in ("eq_95.5", "eq_96.5") if n in f5]
    if ends:
        vals = ", ".join(
            f"`{n}` (SOC_eq {100 * f5[n]['soc_eq']:.1f} %): "
            + (
                f"{f5[n]['t95_cccv_min']:.1f} min"
                if f5[n]["t95_cccv_min"] is not None
                else "95 % not reached"
            )
            + f" (CC phase {_f(f5[n]['t_cc_min'], 1)} min), MRG {_f(f5[n]['t95_mrg_min'], 1)} min"
            for n in ends
        )
        need = b.get("soc_eq_for_paper")
        out.append(
            "The taper must come within 1 point of its asymptote, so its length depends "
            "steeply on the equilibrium, which the paper states only as '96 %' (95.5 to "
            f"96.5 % once rounded): {vals} (base 96.0 %: {b['t95_cccv_min']:.1f} min)."
            + (
                f" With our taper (tau = {b['tau_cv_min']:.1f} min from SOC {100 * b['soc_cc']:.0f}"
                f" %) CC-CV reaches 95 % at the paper's {PN.FIG5['t95_cccv_min']:g} min with an "
                f"equilibrium of {100 * need:.1f} %."
                if need is not None
                else ""
            )
        )
    others = {
        n: x
        for n, x in f5.items()
        if n not in ("base", *N_LI_VARIANTS) and x["lost_min"] is not None
    }
    if others:
        lo = min(others.items(), key=lambda kv: kv[1]["lost_min"])
        hi = max(others.items(), key=lambda kv: kv[1]["lost_min"])
        out.append(
            f"MRG: the uncut bound is {b['t_uncut_min']:.1f} min in every variant that keeps "
            f"eps_s,n, L_n and c_max,n; ours loses {b['lost_min']:.2f} min to cuts (first cut "
            f"at {b['t_first_cut_min']:.1f} min, SOC {100 * b['soc_first_cut']:.1f} %, mean "
            f"{b['mean_c_rate']:.2f}C), the paper's {pa['lost_min']:.1f} min (mean "
            f"{pa['mean_c_rate']:.2f}C): its eta_s(L-) reached 0 much earlier in the charge. "
            f"Over the other cell variants the loss spans {lo[1]['lost_min']:.2f} (`{lo[0]}`) "
            f"to {hi[1]['lost_min']:.2f} (`{hi[0]}`, first cut at SOC "
            f"{100 * hi[1]['soc_first_cut']:.1f} %) min; the electrode balance does not move it "
            + "("
            + ", ".join(f"`{n}` {f5[n]['lost_min']:.2f}" for n in N_LI_VARIANTS if n in f5)
            + " min)."
        )
    all_dirs = fig5_directions(a)
    dirs = {n: d for n, d in all_dirs.items() if "+" not in n}  # single changes
    combos = {n: d for n, d in all_dirs.items() if "+" in n}
    if dirs:
        groups: dict[str, list[str]] = {}
        for n, d in dirs.items():
            groups.setdefault(d, []).append(f"`{n}`")
        dc = PN.FIG5["t95_cccv_min"] - b["t95_cccv_min"]
        dm = PN.FIG5["t95_mrg_min"] - b["t95_mrg_min"]
        thr = FIG5_NO_CHANGE_MIN

        def d_cccv(x: Mapping[str, Any]) -> float:
            return math.inf if x["t95_cccv_min"] is None else x["t95_cccv_min"] - b["t95_cccv_min"]

        longer_mrg = {n: f5[n] for n in dirs if f5[n]["t95_mrg_min"] - b["t95_mrg_min"] >= thr}
        shorter_cccv = {n: f5[n] for n in dirs if d_cccv(f5[n]) <= -thr}
        txt = (
            f"Directions of the single changes (last column; changes under {thr:g} min count "
            "as none): "
            + "; ".join(f"{d}: {', '.join(ns)}" for d, ns in sorted(groups.items()))
            + f". The paper's pair differs from ours by {dc:+.1f} min (CC-CV) and {dm:+.1f} "
            "min (MRG)."
        )
        if longer_mrg:
            txt += (
                " Every run that lengthens the MRG lengthens CC-CV too ("
                + ", ".join(
                    f"`{n}` MRG {x['t95_mrg_min'] - b['t95_mrg_min']:+.1f}, CC-CV "
                    + (
                        "95 % not reached"
                        if x["t95_cccv_min"] is None
                        else f"{x['t95_cccv_min'] - b['t95_cccv_min']:+.1f}"
                    )
                    for n, x in longer_mrg.items()
                )
                + " min)"
                if all(d_cccv(x) > 0 for x in longer_mrg.values())
                else " Runs lengthening the MRG: " + ", ".join(f"`{n}`" for n in longer_mrg)
            )
        if shorter_cccv:
            txt += (
                "; every run that shortens CC-CV leaves the MRG within "
                f"{thr:g} min or shortens it ("
                + ", ".join(
                    f"`{n}` {x['t95_mrg_min'] - b['t95_mrg_min']:+.2f}"
                    for n, x in shorter_cccv.items()
                )
                + " min)"
                if all(x["t95_mrg_min"] - b["t95_mrg_min"] < thr for x in shorter_cccv.values())
                else ""
            )
        p_m = PN.FIG5["t95_mrg_min"]
        mrg_ok = {
            n: x
            for n, x in f5.items()
            if n in dirs and x["t95_mrg_min"] is not None and abs(x["t95_mrg_min"] / p_m - 1) <= 0.1
        }
        if mrg_ok:
            txt += (
                ". The runs whose MRG is within 10 % of the paper's ("
                + ", ".join(f"`{n}` {x['t95_mrg_min']:.1f} min" for n, x in mrg_ok.items())
                + ") have slower CV tapers, with which CC-CV would reach 95 % at the paper's "
                "35.5 min only with an equilibrium of "
                + ", ".join(
                    f"{_f(_pct_or_none(x['soc_eq_for_paper']), 1)} %" for x in mrg_ok.values()
                )
                + " respectively, against 95.5-96.5 % for the paper's rounded 96 % (base "
                f"{_f(_pct_or_none(b['soc_eq_for_paper']), 1)} %)"
            )
        if (dc > 0) != (dm > 0) and "opposite" not in groups:
            txt += (
                ". No single change run moves the two times apart as the paper's pair needs, "
                "so none reproduces both; a combination must pair a change that lengthens the "
                "MRG with one that shortens CC-CV"
            )
        apart = [n for n, d in combos.items() if d == "opposite"]
        if combos:
            txt += "; of the combinations (chosen after these runs), " + (
                ", ".join(
                    f"`{n}` (CC-CV {f5[n]['t95_cccv_min'] - b['t95_cccv_min']:+.1f}, MRG "
                    f"{f5[n]['t95_mrg_min'] - b['t95_mrg_min']:+.1f} min)"
                    for n in apart
                )
                + " moves them apart (closing note)"
                if apart
                else "none moves them apart"
            )
        out.append(txt + ".")
    return out


def _closing_note(s: Mapping[str, Any]) -> list[str]:
    """Each explanation the report gives, with the run that tests it and its verdict."""
    a = s["appendix"]
    base, var, d = a["base"], a["variants"], a["diagnosis"]
    kmax = f"{max(s['scales']):g}"
    items: list[tuple[str, str, str]] = []  # (verdict, explanation, evidence)

    def num(name: str, key: str):
        return var.get(name, {}).get("numbers", {}).get(key)

    # 1. electrode balance -> Fig. 5
    t_base, t_old = base.get("t95_cccv_min"), num("n_li_dfn_rg", "t95_cccv_min")
    p = PN.FIG5["t95_cccv_min"]
    if t_base is not None and t_old is not None:
        ok = abs(t_base - p) < 0.5 * abs(t_old - p)
        rest = _span_of(a, "t95_cccv_min", ("cell",))
        items.append(
            (
                "confirmed" if ok else "not confirmed",
                "The Fig. 5 CC-CV time differed mainly because of the electrode balance (n_Li).",
                f"with n_Li derived from the paper's 96 % at 4.2 V, CC-CV takes {t_base:.1f} min "
                f"(paper {p}, {100 * (t_base / p - 1):+.0f} %); run `n_li_dfn_rg` (2.5975, "
                f"equilibrium {_f(num('n_li_dfn_rg', 'soc_eq_pct'))} %) gives {t_old:.1f} min "
                f"({100 * (t_old / p - 1):+.0f} %). The remaining gap is the rounding of the "
                "paper's 96 % (Appendix C: "
                + (
                    f"`eq_96.5` {_f(num('eq_96.5', 't95_cccv_min'))} min, `eq_95.5` "
                    + (
                        "95 % not reached"
                        if num("eq_95.5", "t95_cccv_min") is None
                        else f"{num('eq_95.5', 't95_cccv_min'):.1f} min"
                    )
                    if "eq_96.5" in var and "eq_95.5" in var
                    else f"over the cell variants {rest} min"
                )
                + ")",
            )
        )
    # 1b. every Fig. 5 number: within 10 % of the paper, or which single variant gets it there
    single = [n for n in var if "+" not in n and n not in FIG5_RATE_FACTORS]
    for key in ("t95_cccv_min", "t95_mrg_min", "reduction_pct", "soc_cccv_pct"):
        label, unit, paper = HEADLINE_KEYS[key]
        ours = base.get(key)
        if ours is None:
            continue
        if abs(ours / paper - 1) <= 0.10:
            items.append(
                (
                    "reproduced",
                    f"{label}: within 10 % of the paper.",
                    f"{ours:.1f} {unit} vs {paper:g} {unit}",
                )
            )
            continue
        close = [
            n
            for n, v in var.items()
            if n in single
            and v["numbers"].get(key) is not None
            and abs(v["numbers"][key] / paper - 1) <= 0.10
        ]
        items.append(
            (
                "open" if not close else "supported",
                f"{label}: {ours:.1f} {unit} vs the paper's {paper:g} {unit} "
                f"({100 * (ours / paper - 1):+.0f} %) lies within one uncertain choice.",
                (
                    f"within 10 % with {', '.join(f'`{n}`' for n in close)}"
                    if close
                    else "no single variant brings it within 10 % of the paper (range "
                    f"{_span_of(a, key, ('cell',))} {unit}), so it cannot be reproduced by "
                    "changing one of these choices alone"
                ),
            )
        )
    # 1c. all Fig. 5 numbers at once
    f5 = ("t95_cccv_min", "t95_mrg_min", "reduction_pct", "soc_cccv_pct")

    def all_within(nums: Mapping[str, Any]) -> bool:
        return all(
            nums.get(k) is not None and abs(nums[k] / HEADLINE_KEYS[k][2] - 1) <= 0.10 for k in f5
        )

    def n_within(nums: Mapping[str, Any]) -> int:
        return sum(
            nums.get(k) is not None and abs(nums[k] / HEADLINE_KEYS[k][2] - 1) <= 0.10 for k in f5
        )

    f5a = a.get("fig5", {})
    mrg_ok = [
        n
        for n, x in f5a.items()
        if n != "base"
        and x["t95_mrg_min"] is not None
        and abs(x["t95_mrg_min"] / PN.FIG5["t95_mrg_min"] - 1) <= 0.10
    ]
    if not all_within(base):
        cand = [n for n in var if n not in FIG5_RATE_FACTORS and var[n]["group"] == "cell"]
        singles = [n for n in cand if "+" not in n]
        combos = [n for n in cand if "+" in n]
        ok1 = [n for n in singles if all_within(var[n]["numbers"])]
        best = sorted(singles, key=lambda n: -n_within(var[n]["numbers"]))[:3]
        why = (
            "Appendix C shows why: the paper's CC-CV is shorter than ours and its MRG longer, "
            "and no single choice run moves the two apart (the electrode balance moves CC-CV "
            "alone, every kinetic or transport change lengthens or shortens both)"
            + "".join(
                f"; `{n}`, the single choice with the MRG within 10 %, makes CC-CV "
                + (
                    "miss 95 % in 45 min"
                    if num(n, "t95_cccv_min") is None
                    else f"take {num(n, 't95_cccv_min'):.1f} min"
                )
                + (
                    " (its taper would need an equilibrium of "
                    f"{100 * f5a[n]['soc_eq_for_paper']:.1f} % for the paper's 35.5 min, above "
                    "the paper's rounded 96 %, 95.5-96.5 %)"
                    if f5a[n].get("soc_eq_for_paper") is not None
                    else ""
                )
                for n in mrg_ok
                if n in singles
            )
        )
        items.append(
            (
                "supported" if ok1 else "refuted",
                "One uncertain choice brings all four Fig. 5 numbers within 10 % of the paper "
                "at once.",
                (
                    f"with {', '.join(f'`{n}`' for n in ok1)}"
                    if ok1
                    else "no single choice run does it (base: "
                    f"{n_within(base)} of 4; most: "
                    + ", ".join(f"`{n}` {n_within(var[n]['numbers'])} of 4" for n in best)
                    + "). "
                    + why
                ),
            )
        )
        if combos:
            okc = [n for n in combos if all_within(var[n]["numbers"])]

            def four(n: str) -> str:
                return (
                    f"`{n}`: CC-CV {_f(num(n, 't95_cccv_min'))} min, MRG "
                    f"{_f(num(n, 't95_mrg_min'))} min, reduction {_f(num(n, 'reduction_pct'))} %, "
                    f"SOC {_f(num(n, 'soc_cccv_pct'))} % ({n_within(var[n]['numbers'])} of 4)"
                )

            items.append(
                (
                    "supported (by a combination chosen after the runs, not adopted)"
                    if okc
                    else "refuted (for the combinations run)",
                    "A combination of uncertain choices, each moving one Fig. 5 number towards "
                    "the paper, brings all four within 10 % at once.",
                    "; ".join(four(n) for n in combos)
                    + (
                        f". {', '.join(f'`{n}`' for n in okc)} does it: the equilibrium at the "
                        "top of the paper's rounded 96 % shortens the CV taper, c_e0 = 2000 "
                        "quickens it, and without Arrhenius terms the plating margin closes "
                        "earlier (the MRG's cut). Not adopted: choosing among the uncertain "
                        "values by the paper's results would fit the set to them"
                        if okc
                        else ""
                    ),
                )
            )
    # 1d. Appendix C: the anatomy of the two times
    f5a, pa = a.get("fig5", {}), a.get("fig5_paper", {})
    b5 = f5a.get("base")
    if b5 and b5.get("t_cv_min") is not None:
        r_cc = b5["t_cc_min"] / pa["t_cc_min"] - 1
        r_cv = b5["t_cv_min"] / pa["t_cv_min"] - 1
        items.append(
            (
                "confirmed" if abs(r_cc) <= 0.10 < abs(r_cv) else "not confirmed",
                "The CC-CV gap lies in its CV taper, not in its constant-current phase.",
                f"CC phase {b5['t_cc_min']:.1f} min vs the paper's ~{pa['t_cc_min']:g} "
                f"({100 * r_cc:+.0f} %), CV phase {b5['t_cv_min']:.1f} vs "
                f"{pa['t_cv_min']:.1f} min ({100 * r_cv:+.0f} %) (Appendix C)",
            )
        )
        ends = [n for n in ("eq_95.5", "eq_96.5") if n in f5a]
        if ends:
            t_end = {n: f5a[n]["t95_cccv_min"] for n in ends}
            p = PN.FIG5["t95_cccv_min"]
            fin = [t for t in t_end.values() if t is not None]
            span = (max(fin) - min(fin)) / p if len(fin) == 2 else math.inf
            near = [n for n, t in t_end.items() if t is not None and abs(t / p - 1) <= 0.10]
            items.append(
                (
                    "confirmed" if span > 0.20 else "not confirmed",
                    "The CV taper's length, and so the CC-CV time, is set by how close 95 % is "
                    "to the equilibrium SOC, which the paper gives only rounded ('96 %'): the "
                    "rounding alone moves it by more than the 10 % tolerance.",
                    ", ".join(
                        f"`{n}` {_f(t, 1)} min" if t is not None else f"`{n}` 95 % not reached"
                        for n, t in t_end.items()
                    )
                    + f" (base {b5['t95_cccv_min']:.1f}, paper {p:g})"
                    + (
                        f"; within 10 % of the paper at {', '.join(f'`{n}`' for n in near)}"
                        if near
                        else ""
                    )
                    + (
                        "; with our taper CC-CV reaches 95 % at the paper's time with an "
                        f"equilibrium of {100 * b5['soc_eq_for_paper']:.1f} %"
                        if b5.get("soc_eq_for_paper")
                        else ""
                    ),
                )
            )
        slow = {
            n: f5a[n]["lost_min"]
            for n in f5a
            if n not in ("base", *N_LI_VARIANTS) and f5a[n]["lost_min"] is not None
        }
        items.append(
            (
                "confirmed" if b5["lost_min"] < 0.5 * pa["lost_min"] else "not confirmed",
                "Our MRG is faster than the paper's because its plating margin closes late: "
                "it runs nearly uncut, while the paper's cut its current for minutes.",
                f"uncut bound {b5['t_uncut_min']:.1f} min; ours loses {b5['lost_min']:.2f} min "
                f"(first cut at SOC {100 * b5['soc_first_cut']:.1f} %), the paper's "
                f"{pa['lost_min']:.1f} min; the electrode balance does not move it; over the other "
                "cell variants "
                + (
                    f"{min(slow.values()):.2f} to {max(slow.values()):.2f} min, the most with "
                    f"`{max(slow, key=slow.get)}` (Appendix C)"
                    if slow
                    else "-"
                ),
            )
        )
    # 2. parameter choices -> sign of Tables II-III at high scale
    e_base = base.get(f"energy@{kmax}")
    cell = {n: v for n, v in var.items() if v["group"] == "cell"}
    flips = [n for n, v in cell.items() if _sign(v["numbers"].get(f"energy@{kmax}")) > 0]
    rng = [v["numbers"].get(f"energy@{kmax}") for v in cell.values()]
    rng = [x for x in rng if x is not None]
    if rng and e_base is not None:
        items.append(
            (
                "refuted" if not flips and e_base < 0 else "supported",
                f"An uncertain cell parameter (n_Li, c_max_p, c_e0, films, Arrhenius) explains the "
                f"sign of the {float(kmax):.1f}I net energy benefit (paper +"
                f"{PN.TABLE_III_SUMMARY['Average'][-1]:.2f} %).",
                f"base {e_base:+.2f} %; the {len(rng)} cell variants give {min(rng):+.2f} to "
                f"{max(rng):+.2f} %"
                + (f"; positive with {', '.join(f'`{n}`' for n in flips)}" if flips else ""),
            )
        )
    # 3. theta_p limit -> negative discharge benefit
    nt = d["no_thetap"].get(kmax)
    dis = s["drive_summary"][f"discharge@{kmax}"]["mean"]
    if nt is not None:
        ok = nt["discharge"] >= -0.5 and dis < nt["discharge"]
        items.append(
            (
                "confirmed" if ok else "not confirmed",
                "The MRG draws less discharge power than VO late in the high-scale cycles because "
                "it enforces theta_p <= 0.99 at the cathode surface, which VO ignores.",
                f"{float(kmax):.1f}I average discharge benefit {dis:+.2f} % with it, "
                f"{nt['discharge']:+.2f} % without it (`mrg_no_thetap`); Appendix B: the MRG's "
                "discharge cut is theta_p's",
            )
        )
    # 4. charge benefit ceiling
    us = d["regeneration"].get(f"US06x3@{kmax}")
    if us is not None and us["ceiling_pct"] is not None:
        paper = PN.TABLE_II[("US06x3", "Charge")][PN.SCALES.index(float(kmax))]
        items.append(
            (
                "confirmed" if us["ceiling_pct"] < paper else "refuted",
                "Our US06x3 charge benefit is small because our VO already accepts most of the "
                "reference's regeneration.",
                f"VO accepts {100 * us['vo_share']:.1f} % of it at {float(kmax):.1f}I, so no "
                f"governor can accept more than {us['ceiling_pct']:.1f} % more charge (paper's "
                f"power benefit: {PN.pct(paper)}; ours {us['charge_benefit_pct']:.2f} %, a little "
                "above the charge ceiling because the MRG regenerates at higher voltage)",
            )
        )
    # 5. profiles
    prof = {n: v for n, v in var.items() if v["group"] == "profile"}
    if prof and e_base is not None:
        pos = [n for n, v in prof.items() if _sign(v["numbers"].get(f"energy@{kmax}")) > 0]
        other = [f"{k:g}" for k in s["scales"] if f"{k:g}" != kmax]

        def at_other(v: Mapping[str, Any]) -> str:
            got = [k for k in other if v["numbers"].get(f"energy@{k}") is not None]
            if not got:
                return ""
            return "; at " + ", ".join(
                f"{float(k):.1f}I {v['numbers'][f'energy@{k}']:+.2f} %" for k in got
            )

        vals = ", ".join(
            f"`{n}` {v['numbers'].get(f'energy@{kmax}'):+.2f} % (charge "
            f"{v['numbers'].get(f'charge@{kmax}'):+.1f} %{at_other(v)})"
            for n, v in prof.items()
        )
        items.append(
            (
                "supported" if pos else "refuted (for the constructions tried)",
                "Profiles with more regeneration or other peaks (the paper's measured currents) "
                f"would change the sign of the {float(kmax):.1f}I net energy benefit.",
                vals,
            )
        )
    # 6. paper-era electrolyte
    el = {n: v for n, v in var.items() if v["group"] == "electrolyte"}
    if el and e_base is not None:
        pos = [n for n, v in el.items() if _sign(v["numbers"].get(f"energy@{kmax}")) > 0]
        parts = []
        for n, v in el.items():
            pc = v["numbers"]["per_cycle"]
            dep = [c for c, r in pc.items() if r["vo_first_ce_xL_150_s"] is not None]
            parts.append(
                f"`{n}` {v['numbers'].get(f'energy@{kmax}'):+.2f} % (VO runs depleting c_e(0+) "
                f"below 150: {len(dep)} of {len(pc)}; 7C stop "
                f"{_f(v['numbers'].get('stop_7c_s'), 0, ' s')})"
            )
        items.append(
            (
                "supported" if pos else "refuted (for the emulation)",
                "The paper-era electrolyte, which lost lithium, would change the sign (through "
                "VO depleting c_e(0+) as in the paper's Fig. 8).",
                "; ".join(parts),
            )
        )
    untested = [
        f"`{n}`"
        for n, v in var.items()
        if v["group"] == "cell"
        and n not in FIG5_ONLY
        and not any(k.startswith("energy@") for k in v["numbers"])
    ]
    L = ["\n## Closing note: the explanations, tested\n"]
    for verdict, what, ev in items:
        L.append(f"- **{verdict}**: {what} Evidence: {ev}.")
    L.append(
        "- **still open**: the paper's measured LiFePO4-cell current profiles themselves (not "
        "public; the profile variants only bracket them), the constraint subset the published "
        "drive-cycle runs enforced, the 35 vs 67 A/m^2 reading of the drive-cycle scaling, the "
        "spatial pattern of the paper-era electrolyte's loss (the emulation reproduces only its "
        "size) and the 70/35/70 mesh; for Fig. 5, which slower negative electrode the "
        "paper's cell had (no Arrhenius terms, a smaller k_n or D_s,n each lengthen the MRG as "
        "the paper's is longer; no stated fact of the paper pins one down) and where in 95.5-"
        "96.5 % its equilibrium lay"
        + (
            f"; the Tables II-III effect of {', '.join(untested)} (run for Fig. 5 and the 7C "
            "pulses only)"
            if untested
            else ""
        )
        + "."
    )
    return L


# ------------------------------------------------------------------------------ figure
def fig_sensitivity(s: Mapping[str, Any], path: Path) -> Path:
    """Every headline number of every variant beside the base's and the paper's."""
    from .figures import _save, _subplots

    a = s["appendix"]
    base, var = a["base"], a["variants"]
    keys = [k for k in HEADLINE_KEYS if k != "soc_eq_pct"]
    ncol = 4
    nrow = math.ceil(len(keys) / ncol)
    names = list(var)
    h_row = max(2.6, 0.15 * len(names) + 0.6)
    fig, axes = _subplots(nrow, ncol, figsize=(13.0, h_row * nrow + 0.8), squeeze=False)
    y = np.arange(len(names))
    for ax, key in zip(axes.ravel(), keys, strict=False):
        label, unit, paper = HEADLINE_KEYS[key]
        vals = [var[n]["numbers"].get(key, np.nan) for n in names]
        vals = [np.nan if v is None else v for v in vals]
        colors = [
            {"cell": "C0", "profile": "C2", "electrolyte": "C3"}[var[n]["group"]] for n in names
        ]
        ax.barh(y, vals, color=colors, height=0.7)
        if base.get(key) is not None:
            ax.axvline(base[key], color="k", lw=1.2, label="base")
        if paper is not None:
            ax.axvline(paper, color="0.5", lw=1.2, ls="--", label="paper")
        if "@" in key:
            ax.axvline(0.0, color="k", lw=0.4)
        ax.set_yticks(y, names if ax in axes[:, 0] else [""] * len(names), fontsize=7)
        ax.invert_yaxis()
        ax.set_title(f"{label} [{unit}]", fontsize=8)
        ax.tick_params(axis="x", labelsize=7)
    for ax in axes.ravel()[len(keys) :]:
        ax.axis("off")
    fig.suptitle(
        "Appendix A: headline numbers per variant (blue: cell, green: profile, red: electrolyte "
        "emulation; black: base, dashed: paper; no bar: not repeated)",
        fontsize=9,
    )
    return _save(fig, path)


def fig_fig5_anatomy(R: Results, plan: Plan, s: Mapping[str, Any], path: Path) -> Path:
    """Appendix C's figure: CC-CV's SOC against time for the electrode-balance variants, the
    slower-kinetics ones and the combination that brings all four Fig. 5 numbers within 10 %
    (paper: 95 % at 35.5 min), and the MRG's current against SOC (paper: mean 0.85C from 60
    to 95 %)."""
    from .figures import _save, _subplots

    a = s["appendix"]
    f5 = a["fig5"]
    fig, (ax1, ax2) = _subplots(1, 2, figsize=(12.0, 4.4))
    shown = (
        "n_li_dfn_rg",
        "eq_95.5",
        "eq_96.5",
        "c_e0_2000",
        "no_arrhenius",
        "k_n_x0.5",
        "D_s_n_x0.5",
        "eq_96.5+c_e0_2000+no_arrhenius",
    )
    names = ["base", *[n for n in shown if n in f5]]  # the others: Appendix C's table
    for j, n in enumerate(names):
        cc, mr = R[plan.charge("cccv", n)], R[plan.charge("mrg", n)]
        kw = {"color": "k", "lw": 1.8} if n == "base" else {"color": f"C{j % 10}", "lw": 1.0}
        t = np.asarray(cc["time"], float) / 60.0
        ax1.plot(t, 100.0 * np.asarray(cc["outputs"]["soc"]), label=n, **kw)
        soc = 100.0 * np.asarray(mr["outputs"]["soc"], float)
        cur = -np.asarray(mr["outputs"]["current"], float) / 67.0
        keep = soc <= 99.0
        ax2.plot(soc[keep], cur[keep], label=n, **kw)
    pa = a["fig5_paper"]
    ax1.axhline(95.0, color="0.5", lw=0.8)
    ax1.plot([PN.FIG5["t95_cccv_min"]], [95.0], "k*", ms=11, label="paper: 95 % at 35.5 min")
    ax1.axvline(pa["t_cc_min"], color="0.5", lw=0.8, ls=":", label="paper: 4.2 V near 7.5 min")
    ax1.set(xlabel="time [min]", ylabel="SOC [%]", ylim=(75.0, 99.5), title="CC-CV at 4.2 V")
    ax1.legend(fontsize=6, ncol=2, loc="lower right")
    ax2.axhline(pa["mean_c_rate"], color="0.5", lw=1.0, ls="--", label="paper: mean 60-95 %")
    ax2.axvline(95.0, color="0.5", lw=0.8)
    ax2.set(
        xlabel="SOC [%]",
        ylabel="charge current [C]",
        xlim=(60.0, 99.0),
        title="MRG on eta_s(L-) >= 0: where the cuts start",
    )
    ax2.legend(fontsize=6, ncol=2, loc="lower left")
    fig.suptitle(
        "Appendix C: what sets the Fig. 5 times (base and a selection of the cell variants)",
        fontsize=9,
    )
    return _save(fig, path)


# ------------------------------------------------------------------------------ headline
def _rel(ours: float | None, paper: float) -> str:
    return "-" if ours is None else f"{100 * (ours / paper - 1):+.0f} %"


def _span_of(a: Mapping[str, Any], key: str, groups: tuple[str, ...]) -> str:
    vals = [
        (v["numbers"][key], n)
        for n, v in a["variants"].items()
        if v["group"] in groups and v["numbers"].get(key) is not None
    ]
    if not vals:
        return "-"
    (lo, nlo), (hi, nhi) = min(vals), max(vals)
    nd = 0 if key == "stop_7c_s" else (2 if "@" in key else 1)
    return f"{lo:.{nd}f} (`{nlo}`) to {hi:.{nd}f} (`{nhi}`)"


def headline_notes(s: Mapping[str, Any]) -> list[str]:
    """One line per headline row that differs from the paper, naming the runs that explain it
    (empty without the appendix, e.g. in the quick run)."""
    a = s.get("appendix") or {}
    if not a:
        return []
    base, var, diag = a["base"], a["variants"], a["diagnosis"]
    L: list[str] = []
    old = var.get("n_li_dfn_rg", {}).get("numbers", {})
    f5, pa = a.get("fig5", {}), a.get("fig5_paper", {})
    b5 = f5.get("base", {})
    ends = [n for n in ("eq_95.5", "eq_96.5") if n in var]
    for key, row in (
        ("t95_cccv_min", "Fig. 5 CC-CV"),
        ("t95_mrg_min", "Fig. 5 MRG"),
        ("reduction_pct", "Fig. 5 reduction"),
    ):
        label, unit, paper = HEADLINE_KEYS[key]
        ours = base.get(key)
        within = ours is not None and abs(ours / paper - 1) <= 0.10
        txt = (
            f"- {row}: {_f(ours)} {unit} vs {paper:g} {unit} ({_rel(ours, paper)}, "
            + ("within 10 %" if within else "not within 10 %")
            + ")."
        )
        if key == "t95_cccv_min" and b5.get("t_cv_min") is not None:
            txt += (
                f" Appendix C: the CC phase matches ({b5['t_cc_min']:.1f} vs ~"
                f"{pa['t_cc_min']:g} min), the CV taper to 95 % is longer ({b5['t_cv_min']:.1f} "
                f"vs {pa['t_cv_min']:.1f} min); its length depends steeply on the equilibrium, "
                "which the paper rounds to 96 %"
            )
            if ends:
                txt += " (runs " + ", ".join(
                    f"`{n}`: "
                    + (
                        "95 % not reached in 45 min"
                        if var[n]["numbers"].get(key) is None
                        else f"{_f(var[n]['numbers'].get(key))} {unit}"
                    )
                    for n in ends
                )
                txt += ")"
            txt += f"; with dfn_rg.m's n_Li (run `n_li_dfn_rg`, 99 %): {_f(old.get(key))} {unit}"
        elif key == "t95_mrg_min" and b5.get("lost_min") is not None:
            txt += (
                f" Appendix C: an uncut 1C takes {b5['t_uncut_min']:.1f} min; ours loses "
                f"{b5['lost_min']:.2f} min to cuts (first at SOC "
                f"{100 * b5['soc_first_cut']:.1f} %), the paper's {pa['lost_min']:.1f} min; "
                "no change of the electrode balance moves it, slower kinetics do (runs "
                + ", ".join(
                    f"`{n}`: {_f(var[n]['numbers'].get(key))} {unit}"
                    for n in ("no_arrhenius", "k_n_x0.5", "D_s_n_x0.5")
                    if n in var
                )
                + ")"
            )
        else:
            txt += (
                " It follows from the two times; Appendix C: no single choice run moves them "
                "apart as the paper's pair needs"
            )
            combo_ok = [
                n
                for n, v in var.items()
                if "+" in n
                and all(
                    v["numbers"].get(k) is not None
                    and abs(v["numbers"][k] / HEADLINE_KEYS[k][2] - 1) <= 0.10
                    for k in ("t95_cccv_min", "t95_mrg_min", "reduction_pct", "soc_cccv_pct")
                )
            ]
            if combo_ok:
                n = combo_ok[0]
                txt += (
                    f"; all four Fig. 5 numbers come within 10 % together only with a "
                    f"combination of uncertain choices, run `{n}` (CC-CV "
                    f"{_f(var[n]['numbers']['t95_cccv_min'])} min, MRG "
                    f"{_f(var[n]['numbers']['t95_mrg_min'])} min, reduction "
                    f"{_f(var[n]['numbers']['reduction_pct'])} %; chosen after the runs, not "
                    "adopted)"
                )
        txt += f"; over the cell variants of Appendix A: {_span_of(a, key, ('cell',))}"
        L.append(txt + ".")
    t7 = base.get("stop_7c_s")
    L.append(
        f"- Fig. 3 7C stop: {_f(t7, 0)} s vs 66 s; with the paper-era electrolyte emulated "
        "(runs "
        + ", ".join(f"`{n}`" for n, v in var.items() if v["group"] == "electrolyte")
        + f"): {_span_of(a, 'stop_7c_s', ('electrolyte',))} s; over the cell "
        f"variants: {_span_of(a, 'stop_7c_s', ('cell',))} s (Appendix A)."
    )
    L.append(
        "- Table I: hardware and implementation (a MATLAB laptop vs compiled code); no run "
        "explains it, `scripts/bench_governors.py` measures ours."
    )
    for k in s["scales"]:
        if k not in (1.0, 1.4):
            continue
        kk = f"{k:g}"
        r = diag["regeneration"].get(f"US06x3@{kk}", {})
        nt = diag["no_thetap"].get(kk)
        txt = (
            f"- Tables II-III {k:.1f}I: net energy {_f(base.get(f'energy@{kk}'), 2)} % vs "
            f"{HEADLINE_KEYS[f'energy@{kk}'][2]:.2f} %; over every variant "
            f"{_span_of(a, f'energy@{kk}', ('cell', 'profile', 'electrolyte'))} % (Appendix A)"
        )
        best = max(
            (
                (v["numbers"][f"energy@{kk}"], n)
                for n, v in var.items()
                if v["numbers"].get(f"energy@{kk}") is not None
            ),
            default=None,
        )
        if best is not None:
            bn = var[best[1]]["numbers"]
            txt += (
                f"; the largest, run `{best[1]}` ({var[best[1]]['label']}): discharge / "
                f"charge / energy {bn[f'discharge@{kk}']:+.2f} / {bn[f'charge@{kk}']:+.2f} / "
                f"{bn[f'energy@{kk}']:+.2f} %"
            )
        if r.get("ceiling_pct") is not None:
            txt += (
                f"; charge: our VO already accepts {100 * r['vo_share']:.0f} % of US06x3's "
                f"regeneration, a ceiling of +{r['ceiling_pct']:.0f} % (Appendix B)"
            )
        if nt is not None:
            txt += (
                f"; discharge: {nt['discharge']:+.2f} % without the MRG's theta_p <= 0.99 "
                "limits (runs `mrg_no_thetap`, Appendix B)"
            )
        L.append(txt + ".")
    return L
