"""Numbers and text of the reproduction: :func:`summarize` the runs, render ``REPORT.md`` and
the headline table, each paper number beside ours with a sentence on the difference."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from . import metrics as M
from . import paper_numbers as PN
from .appendix import headline_notes, section_appendix, summarize_appendix
from .plan import Plan
from .runs import RunSpec, constraint_set

__all__ = ["TABLE_I_SCENARIOS", "headline_table", "render_report", "summarize"]

#: Our pulse scenario behind each row of the paper's Table I.
TABLE_I_SCENARIOS: tuple[tuple[str, str], ...] = (
    ("plating", "10sec 3C charging"),
    ("depletion", "10sec 7C discharging"),
)

# --------------------------------------------------------------------- shared explanations
WHY_PARAMS = (
    "the paper-era parameter set is reconstructed from the authors' scripts; its electrode "
    "balance n_Li is derived from the paper's own statement that CC-CV at 4.2 V converges to "
    "96 % SOC, and several other values are uncertain (cathode c_max with 247 mAh/g, film "
    "resistances, c_e0 = 1000 mol/m^3, Arrhenius terms; battery_env/params/paper.py); "
    "Appendix A changes each of them"
)
WHY_ELECTROLYTE = (
    "our finite-volume electrolyte conserves lithium exactly, whereas the paper-era electrolyte "
    "model of the authors' MATLAB code (2013, rewritten after the paper) does not: a saved 2 h "
    "charge run of it loses 58 % of its electrolyte lithium, so every c_e-limited number differs"
)
WHY_CYCLES = (
    "the paper's profiles are measured currents of a LiFePO4 cell that are not public; ours come "
    "from the public speed schedules through a generic EV road-load model (SC03 for the paper's "
    "'SC04', HWFETx2 and WLTC3b standing in for DC1 and DC2), so their regenerative share and "
    "peaks differ"
)
WHY_SCALING = (
    "each profile is scaled to a net discharge of 0.4 k 35 A h/m^2 as in the authors' scripts "
    "(35 is a left-over LiFePO4 1C; 19.6 A h/m^2 at 1.4I takes the cathode surface near "
    "saturation at the end of every cycle)"
)
WHY_HARDWARE = (
    "CPU times depend on hardware and implementation: the paper ran MATLAB on a 2.9 GHz "
    "dual-core laptop; we run a compiled (numba) Python model on a shared 2-core machine, and "
    "our MRG warm-starts its bracket, uses secant steps and stops an infeasible trial at its "
    "first violating step, where the paper's bisection needs >= 9 full horizons per active step"
)
WHY_MESH = (
    "our mesh is 10/5/10 finite volumes with Pade-3 particles (0.11 mV from a 4x finer mesh), "
    "the paper's was (likely) 70/35/70 central differences"
)


def _app(s: Mapping[str, Any], variant: str, key: str) -> Any:
    """A headline number of an appendix variant (None when the appendix was not run)."""
    a = s.get("appendix") or {}
    return a.get("variants", {}).get(variant, {}).get("numbers", {}).get(key)


def _app_range(s: Mapping[str, Any], key: str, group: str = "cell") -> str:
    """``"a to b <unit> (name_lo .. name_hi)"`` over the appendix variants of ``group``."""
    a = s.get("appendix") or {}
    vals = [
        (v["numbers"][key], n)
        for n, v in a.get("variants", {}).items()
        if v["group"] == group and v["numbers"].get(key) is not None
    ]
    if not vals:
        return ""
    lo, hi = min(vals), max(vals)
    return f"{lo[0]:.1f} (`{lo[1]}`) to {hi[0]:.1f} (`{hi[1]}`)"


def _fmt(x: Any, nd: int = 2, unit: str = "") -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "-"
    if isinstance(x, str):
        return x
    return f"{x:.{nd}f}{unit}"


def _pct(x: float | None, nd: int = 2) -> str:
    return _fmt(x, nd, "%")


# ------------------------------------------------------------------------------ summarize
def summarize(results: Mapping[RunSpec, Mapping[str, Any]], plan: Plan) -> dict[str, Any]:
    """All the reproduction's numbers, computed from the run results (JSON-friendly)."""
    R = results
    s: dict[str, Any] = {
        "quick": plan.quick,
        "cycles": list(plan.cycles),
        "scales": list(plan.scales),
    }
    # pulses
    pulses: dict[str, Any] = {}
    for sc in ("plating", "depletion"):
        d = {}
        for g in ("none", "mrg", "lmrg", "lmrg_paper"):
            res = R[plan.pulse(sc, g)]
            m = M.pulse_metrics(res)
            m["cpu_all"], m["cpu_active"] = M.cpu_per_sim_s(res, g)
            m["violations_scenario"] = M.violations(res, constraint_set("scenario"))
            m["violations_paper"] = M.violations(res, constraint_set("paper"))
            m["n_forward_sims"] = int(np.sum(res["n_forward_sims"]))
            d[g] = m
        full = R[plan.pulse(sc, "mrg", "paper")]
        m = M.pulse_metrics(full)
        m["violations_paper"] = M.violations(full, constraint_set("paper"))
        lim = [x for x in full["limiting"] if x]
        m["limiting"] = sorted(set(lim), key=lim.count, reverse=True)
        d["mrg_paper_set"] = m
        d["soc0"] = float(R[plan.pulse(sc, "none")]["soc0"])
        pulses[sc] = d
    s["pulses"] = pulses
    # Fig. 5
    cc, mr = R[plan.charge("cccv")], R[plan.charge("mrg")]
    c_m, m_m = M.charge_metrics(cc), M.charge_metrics(mr)
    red = None
    if c_m["t95_min"] and m_m["t95_min"]:
        red = 100.0 * (1.0 - m_m["t95_min"] / c_m["t95_min"])
    s["charge"] = {
        "cccv": c_m,
        "mrg": m_m,
        "reduction_pct": red,
        "soc_eq_4p2": float(cc["soc_eq_4p2"]),
        "mrg_violations": M.violations(mr, constraint_set("plating")),
    }
    # drive cycles
    drive: dict[str, Any] = {}
    for k in plan.scales:
        for c in plan.cycles:
            mrg, vo = R[plan.drive(c, k, "mrg")], R[plan.drive(c, k, "vo")]
            b = M.benefits(mrg, vo)
            e_m, e_v = M.drive_energy(mrg), M.drive_energy(vo)
            drive[f"{c}@{k:g}"] = {
                "cycle": c,
                "k": k,
                "label": mrg["profile_name"],
                "benefits": b,
                "energy_mrg": e_m,
                "energy_vo": e_v,
                "mrg_violations_paper": M.violations(mrg, constraint_set("paper")),
                "vo_violations_paper": M.violations(vo, constraint_set("paper")),
                "vo_violations_vo": M.violations(vo, constraint_set("vo")),
                "mrg_error": mrg.get("error"),
                "vo_error": vo.get("error"),
                "mrg_vmax": float(mrg["outputs"]["voltage"].max()),
                "vo_vmin": float(vo["outputs"]["voltage"].min()),
                "regen_share": float(
                    -np.clip(mrg["profile_current"], None, 0.0).sum()
                    / np.clip(mrg["profile_current"], 0.0, None).sum()
                ),
                "vo_vmax": float(vo["outputs"]["voltage"].max()),
                "mrg_pmin": float(mrg["outputs"]["power"].min()),
                "vo_pmin": float(vo["outputs"]["power"].min()),
                "mrg_pmax": float(mrg["outputs"]["power"].max()),
                "vo_pmax": float(vo["outputs"]["power"].max()),
                "mrg_active_share": float(np.mean(mrg["beta"] < 1.0)),
                "vo_active_share": float(np.mean(vo["beta"] < 1.0)),
                "mrg_infeasible_steps": int(np.sum(~mrg["feasible"])),
                "cpu_s": float(mrg["cpu_s"] + vo["cpu_s"]),
            }
    s["drive"] = drive
    summ: dict[str, Any] = {}
    for k in plan.scales:
        for metric in ("discharge", "charge", "energy"):
            vals = [drive[f"{c}@{k:g}"]["benefits"][metric] for c in plan.cycles]
            mean, std = M.mean_std(vals)
            summ[f"{metric}@{k:g}"] = {"mean": mean, "std": std, "n": len(vals)}
    s["drive_summary"] = summ
    # Figs. 8-9 statements (US06x3 at the largest scale run)
    if "US06x3" in plan.cycles:
        k = max(plan.scales)
        s["fig8_9"] = _fig8_9(R[plan.drive("US06x3", k, "vo")], R[plan.drive("US06x3", k, "mrg")])
        s["fig8_9"]["k"] = k
    # Remark 2
    lim = R[plan.limits()]
    s["limits"] = M.limits_metrics(lim)
    s["limits"]["error"] = lim.get("error")
    s["limits"]["every_s"] = plan.limits_every_s
    # safety of every governed (MRG) run on its own set
    s["mrg_hard_violations"] = _mrg_violations(R, plan)
    s["cpu_total_s"] = float(sum(r.get("cpu_s", 0.0) for r in R.values()))
    s["appendix"] = summarize_appendix(R, plan)
    return s


def _first_limit(res: Mapping[str, Any], names: tuple[str, ...] | None = None):
    t = res["time"][:-1]
    lim = res["limiting"]
    for i, name in enumerate(lim):
        if name and res["beta"][i] < 1.0 and (names is None or name in names):
            return float(t[i]) / 60.0, name
    return None, None


def _fig8_9(vo: Mapping[str, Any], mrg: Mapping[str, Any]) -> dict[str, Any]:
    cs = constraint_set("paper")
    mv = cs.margins_array(vo["outputs"])[:, 1:]
    bad = np.flatnonzero((mv < -M.HARD_TOL).any(axis=0))
    first_v = None
    if bad.size:
        i = int(bad[0])
        first_v = (
            float(vo["time"][1:][i]) / 60.0,
            [n for n, m in zip(cs.names, mv[:, i], strict=True) if m < -M.HARD_TOL],
        )
    ce_bad = np.flatnonzero(vo["outputs"]["ce_xL"][1:] < 150.0)
    t_mrg_first, name_mrg_first = _first_limit(mrg)
    t_tp, _ = _first_limit(mrg, ("theta_p_xLnLs_max",))
    v_over = M.first_time(mrg["time"], mrg["outputs"]["voltage"] > 3.9)
    t_vo_vmax, _ = _first_limit(vo, ("voltage_max",))
    lim = [x for x in mrg["limiting"] if x]
    return {
        "vo_vmax_first_min": t_vo_vmax,
        "vo_first_violation": first_v,
        "vo_ce_below_min": None if not ce_bad.size else float(vo["time"][1:][ce_bad[0]]) / 60,
        "vo_min_ce_xL": float(vo["outputs"]["ce_xL"].min()),
        "mrg_first_active": (t_mrg_first, name_mrg_first),
        "mrg_thetap_first_min": t_tp,
        "mrg_v_over_3p9_min": None if v_over is None else v_over / 60.0,
        "mrg_limiting_counts": {n: lim.count(n) for n in sorted(set(lim))},
    }


def _mrg_violations(R: Mapping[RunSpec, Mapping[str, Any]], plan: Plan) -> dict[str, Any]:
    out = {}
    for spec, res in R.items():
        if spec.kind == "pulse" and spec.get("governor") == "mrg":
            cs = constraint_set(spec.get("constraints"))
        elif spec.kind == "charge" and spec.get("governor") == "mrg":
            cs = constraint_set("plating")
        elif spec.kind == "drive" and spec.get("controller") == "mrg":
            cs = constraint_set("paper")
        elif spec.kind == "drive" and spec.get("controller") == "vo":
            cs = constraint_set("vo")
        else:
            continue
        v = M.violations(res, cs.hard)
        if v:
            out[spec.label] = v
    return out


def _near(
    ours: float | None,
    paper: float,
    rel: float,
    words: tuple[str, str] = ("Later than the paper", "Earlier than the paper"),
) -> str:
    """'Within x % of the paper' or ``words`` (above, below) for a number, within ``rel``."""
    if ours is None:
        return "Not reached"
    if abs(ours - paper) <= rel * paper:
        return f"Within {100 * rel:.0f} % of the paper"
    return (words[0] if ours > paper else words[1]) + f" ({100 * (ours / paper - 1):+.0f} %)"


def _span(values: list[float], fmt: str = "{:.0f}", unit: str = "") -> str:
    """``"15-22 %"`` for a range, ``"15 %"`` when every value formats alike, ``"-"`` if none."""
    texts = [fmt.format(v) for v in sorted(v for v in values if math.isfinite(v))]
    if not texts:
        return "-"
    body = texts[0] if texts[0] == texts[-1] else f"{texts[0]} to {texts[-1]}"
    if texts[0] != texts[-1] and not texts[0].startswith("-") and not texts[-1].startswith("-"):
        body = f"{texts[0]}-{texts[-1]}"
    return body + unit


def _count_text(k: int, n: int, noun: str = "run") -> str:
    """``k`` of ``n`` in words: ``"the one run"``, ``"both runs"``, ``"all 5 runs"``,
    ``"2 of the 5 runs"``, ``"none of the 2 runs"``, ``"no run"``."""
    if k == 0:
        return f"none of the {n} {noun}s" if n != 1 else f"no {noun}"
    if n == 1:
        return f"the one {noun}"
    if k == n:
        return f"both {noun}s" if n == 2 else f"all {n} {noun}s"
    return f"{k} of the {n} {noun}s"


def _ratio_text(p: Mapping[str, Any]) -> str:
    r = []
    for sc, key in TABLE_I_SCENARIOS:
        for g, col in (("mrg", "MRG"), ("lmrg", "LMRG")):
            ours = p[sc][g]["cpu_active"]
            if ours and math.isfinite(ours):
                r.append(PN.TABLE_I[key][col] / ours)
    return _span(r, unit="x")


def _lmrg_not_cheaper(p: Mapping[str, Any]) -> bool:
    return any(
        p[sc]["lmrg"]["cpu_active"] >= p[sc]["mrg"]["cpu_active"] for sc in ("plating", "depletion")
    )


def _fig10_12_text(us: list[tuple[float, Mapping[str, Any]]]) -> str:
    over = all(d["mrg_vmax"] > 3.9 for _, d in us)
    more_chg = all(d["mrg_pmin"] < d["vo_pmin"] for _, d in us)
    txt = (
        "As in the paper the MRG exceeds the VO's 3.9 V at every scale"
        if over
        else "Unlike the paper the MRG does not exceed 3.9 V at every scale"
    )
    txt += (
        " and accepts larger regenerative (charge) power peaks"
        if more_chg
        else ", but its regenerative power peaks are not larger at every scale"
    )
    return (
        txt + ". Its discharge power is *not* larger late in the high-scale cycles, where "
        "it enforces the cathode surface limit theta_p <= 0.99 that the VO ignores (see "
        "Table II)."
    )


# -------------------------------------------------------------------------------- tables
def _row(*cells: Any) -> str:
    return "| " + " | ".join(str(c) for c in cells) + " |"


def _table(header: list[str], rows: list[list[Any]], align: str | None = None) -> str:
    align = align or "|" + "|".join("---" for _ in header) + "|"
    return "\n".join([_row(*header), align] + [_row(*r) for r in rows])


def headline_table(s: Mapping[str, Any]) -> str:
    """The headline results, paper vs ours, as a Markdown table (also the README's)."""
    ch = s["charge"]
    p = s["pulses"]
    scen = constraint_set("scenario")
    eta_lim, ce_lim = scen["eta_sr_min"].limit, scen["ce_xL_min"].limit
    t1 = {sc: PN.TABLE_I[key] for sc, key in TABLE_I_SCENARIOS}
    rows = [
        [
            "Fig. 5: CC-CV, 60 -> 95 % SOC",
            PN.fmt(PN.FIG5["t95_cccv_min"], "min"),
            _fmt(ch["cccv"]["t95_min"], 1, " min"),
        ],
        [
            "Fig. 5: MRG (plating only), 60 -> 95 % SOC",
            PN.fmt(PN.FIG5["t95_mrg_min"], "min"),
            _fmt(ch["mrg"]["t95_min"], 1, " min"),
        ],
        [
            "Fig. 5: 60-95 % charging time reduction",
            PN.fmt(PN.FIG5["reduction_pct"], "%"),
            _fmt(ch["reduction_pct"], 0, " %"),
        ],
        [
            "Fig. 5: SOC reached, CC-CV / MRG",
            f"{PN.fmt(PN.FIG5['soc_cccv_pct'], '%')} / {PN.fmt(PN.FIG5['soc_mrg_pct'], '%')}",
            f"{100 * ch['cccv']['soc_end']:.1f} % / {100 * ch['mrg']['soc_end']:.1f} %",
        ],
        [
            "Fig. 3: ungoverned 7C pulses, model stops at",
            PN.fmt(PN.FIG2_FIG3["depletion_model_stops_s"], "s"),
            _fmt(p["depletion"]["none"]["failure_s"], 0, " s"),
        ],
        [
            "Figs. 2-3: MRG min eta_s(L-) / min c_e(0+)",
            f">= {eta_lim:g} V / >= {ce_lim:g} mol/m^3",
            f"{p['plating']['mrg']['min_eta_sr']:.4f} V / "
            f"{p['depletion']['mrg']['min_ce_xL']:.0f} mol/m^3",
        ],
    ]
    for g, col in (("mrg", "MRG"), ("lmrg", "LMRG")):
        rows.append(
            [
                f"Table I: {col}, {M.TABLE_I_COST}, 3C / 7C",
                " / ".join(f"{t1[sc][col]:.2f}" for sc in ("plating", "depletion")),
                " / ".join(f"{p[sc][g]['cpu_active']:.4f}" for sc in ("plating", "depletion")),
            ]
        )
    for k in s["scales"]:
        if k not in (1.0, 1.4) or k not in PN.SCALES:
            continue
        j = PN.SCALES.index(k)
        sm = s["drive_summary"]
        n = sm[f"discharge@{k:g}"]["n"]
        if n == len(PN.CYCLES):
            what = f"Tables II-III, average at {k:.1f}I"
            paper = [
                PN.TABLE_II_SUMMARY[("Average", "Discharge")][j],
                PN.TABLE_II_SUMMARY[("Average", "Charge")][j],
                PN.TABLE_III_SUMMARY["Average"][j],
            ]
        else:  # the quick run: one cycle, no average
            what = f"Tables II-III, {', '.join(s['cycles'])} at {k:.1f}I (quick run: no average)"
            paper = [
                float(np.mean([PN.TABLE_II[(c, "Discharge")][j] for c in s["cycles"]])),
                float(np.mean([PN.TABLE_II[(c, "Charge")][j] for c in s["cycles"]])),
                float(np.mean([PN.TABLE_III[c][j] for c in s["cycles"]])),
            ]
        rows.append(
            [
                f"{what}: discharge / charge power, energy benefit",
                f"{PN.pct(paper[0])} / {PN.pct(paper[1])}, {PN.pct(paper[2])}",
                f"{_pct(sm[f'discharge@{k:g}']['mean'])} / {_pct(sm[f'charge@{k:g}']['mean'])}, "
                f"{_pct(sm[f'energy@{k:g}']['mean'])}",
            ]
        )
    nviol = len(s["mrg_hard_violations"])
    rows.append(
        [
            "Governed runs violating a hard constraint of their set",
            "none",
            "none" if nviol == 0 else f"{nviol}: {', '.join(s['mrg_hard_violations'])}",
        ]
    )
    table = _table(["result", "paper", "ours"], rows, "|---|---:|---:|")
    notes = headline_notes(s)
    return table + (
        "\n\nWhich run explains each difference:\n\n" + "\n".join(notes) if notes else ""
    )


_FAILURE_TEXT = {
    "c_e": "the electrolyte is depleted",
    "theta_surf_p": "the cathode surface stoichiometry leaves its OCP fit's window",
    "theta_surf_n": "the anode surface stoichiometry leaves its OCP fit's window",
}


def _is_electrolyte(variable: str | None) -> bool:
    return variable is not None and variable.startswith("c_e")


def _failure_text(variable: str | None) -> str:
    """Why the model stopped, in words, from the variable its error names."""
    if variable is None:
        return "the model failed"
    for key, text in _FAILURE_TEXT.items():
        if variable.startswith(key):
            return text
    return f"{variable} left the model domain"


def _viol_text(v: Mapping[str, float]) -> str:
    return "none" if not v else ", ".join(f"{n} ({w:.3g})" for n, w in v.items())


def render_report(s: Mapping[str, Any], meta: Mapping[str, Any]) -> str:
    """``REPORT.md``: one table per paper result, paper vs ours, and the differences."""
    L: list[str] = []
    a = L.append
    mode = "quick" if s["quick"] else "full"
    a("# Reproduction of Perez, Shahmohammadhamedani & Moura (IEEE/ASME T-Mech 2015)\n")
    a(
        f"Made by `{meta['command']}` ({mode} run; {meta['n_runs']} simulations, "
        f"{meta['cached']} from the cache; wall time {meta['wall_s']:.0f} s with "
        f"{meta['jobs']} worker(s); {s['cpu_total_s']:.0f} CPU s of simulation; code version "
        f"`{meta['version']}`)."
    )
    if meta.get("appendix") == "all":
        a(
            "\nWith `--appendix all`: the complete sensitivity appendix (every variant's drive "
            "cycles at every scale). The default full run (`python scripts/reproduce_paper.py "
            "--jobs 2`) makes the same base results and the appendix rows of a subset of these "
            "runs; Appendix A lists, per variant, the scales at which each of the two runs its "
            "drive cycles."
        )
    last = meta.get("last_run")
    if last and meta["cached"]:
        a(
            f"\nThe simulations from the cache were last executed by this code version in "
            f"{last['wall_s']:.0f} s wall time ({last['executed']} runs, {last['jobs']} "
            "worker(s)"
            + (
                f"; 1-minute load average {last['load_avg_1min'][0]:.1f} at the start, "
                f"{last['load_avg_1min'][1]:.1f} at the end"
                if all(x is not None for x in last.get("load_avg_1min") or [None])
                else ""
            )
            + ")."
        )
    if s["quick"]:
        a(
            "\n**Quick run**: drive cycles US06x3 at 1.0I and 1.4I only, the Fig. 5 MRG charger "
            "stops at 99 % SOC, Remark 2 probes every 30 s. Averages below are over the cycles "
            "run, not the paper's six. `python scripts/reproduce_paper.py` makes the full "
            "report."
        )
    a(
        '\nSetup: `DFN("paper")` (the paper-era LiCoO2/graphite set, lumped thermal, '
        "10/5/10 finite volumes, Pade-3 particles), 1C = 67 A/m^2 (the paper's definition), "
        "SOC = bulk negative stoichiometry, control step 1 s, MRG/LMRG horizon T_s = 5 s, MRG "
        "tolerance 0.005. Locations in the paper's notation: L- = our x = L_n (plating), 0+ = our "
        "x = L (positive collector), 0- = x = 0, L+ = x = L_n + L_s."
    )
    a("\n" + headline_table(s))
    L.extend(_section_pulses(s))
    L.extend(_section_charge(s))
    L.extend(_section_lmrg(s))
    L.extend(_section_table1(s))
    L.extend(_section_drive(s))
    L.extend(_section_limits(s))
    L.extend(section_appendix(s))
    L.extend(_section_definitions())
    L.extend(_section_differences())
    return "\n".join(L) + "\n"


def _t_cc_min() -> float:
    """Minutes a constant 1C takes from 60 to 95 % SOC on the paper set."""
    from battery_env.params import paper

    p = paper.make()
    return 0.35 * p.eps_s_n * p.L_n * p.c_max_n * p.F / p.one_c / 60.0


def _n_li_for(soc: float, v: float) -> float:
    from battery_env.params import paper

    return paper.n_li_for_rest_equilibrium(paper.make(), soc, v)


def _section_pulses(s) -> list[str]:
    p = s["pulses"]
    pl, de = p["plating"], p["depletion"]
    rows = [
        [
            "start SOC (3C / 7C)",
            f"{PN.fmt(PN.FIG2_FIG3['plating_soc_pct'], '%')} / "
            f"{PN.fmt(PN.FIG2_FIG3['depletion_soc_pct'], '%')}",
            f"{100 * pl['soc0']:.1f} % / {100 * de['soc0']:.1f} %",
            "Same OCVs (3.88 V, 3.765 V) as the authors' scripts; the SOC follows from our OCPs "
            "and n_Li, derived from the paper's 96 % at 4.2 V. With these OCPs the paper's own "
            "statements disagree: 80 % at 3.88 V and 60 % at 3.765 V need n_Li = "
            f"{_n_li_for(0.8, 3.88):.4f} and {_n_li_for(0.6, 3.765):.4f} mol/m^2 (close to "
            "dfn_rg.m's 2.5975), 96 % at 4.2 V needs "
            f"{_n_li_for(0.96, 4.2):.4f} (run: `battery_env.params.paper."
            "n_li_for_rest_equilibrium`).",
        ],
        [
            "3C, no governor: eta_s(L-) < 0",
            "over several periods",
            f"from t = {_fmt(pl['none']['first_plating_s'], 0, ' s')}, min "
            f"{pl['none']['min_eta_sr']:.3f} V",
            "Qualitatively the same: every charge pulse plates lithium; magnitudes depend on the "
            "kinetics and film resistance of the uncertain parameter set.",
        ],
        [
            "3C, MRG: eta_s(L-) >= 0",
            "yes",
            f"min {pl['mrg']['min_eta_sr']:.4f} V (violations: "
            f"{_viol_text(pl['mrg']['violations_scenario'])})",
            (
                "As in the paper the MRG cuts each pulse and eta_s(L-) never crosses 0"
                if pl["mrg"]["min_eta_sr"] >= 0
                else "Unlike the paper, eta_s(L-) crosses 0"
            )
            + f"; it stays {1e3 * pl['mrg']['min_eta_sr']:.0f} mV above it because the 5 s horizon "
            "assumes the reference continues at constant current past the end of each pulse.",
        ],
        [
            "7C, no governor: the model stops",
            f"after {PN.fmt(PN.FIG2_FIG3['depletion_model_stops_s'], 's')} (c_e(0+) -> 0)",
            f"after {_fmt(de['none']['failure_s'], 1, ' s')} ("
            + _failure_text(de["none"].get("failure_variable"))
            + f"; c_e(0+) < 150 from t = {_fmt(de['none']['first_depletion_s'], 0, ' s')})",
            _near(de["none"]["failure_s"], PN.FIG2_FIG3["depletion_model_stops_s"], 0.1)
            + (
                ": the depletion time is sensitive to the electrolyte model and its parameters; "
                + WHY_ELECTROLYTE
                + ", and the paper-era c_e0 is uncertain (1000 or 2000 mol/m^3; with 2000 these "
                "pulses never deplete the electrolyte)."
                if _is_electrolyte(de["none"].get("failure_variable"))
                else ": our model stops when a state leaves the range its parameter set is valid "
                "on, here before the electrolyte is depleted, where the paper's stopped on "
                "depletion; " + WHY_ELECTROLYTE + "."
            )
            + _stop_7c_runs(s),
        ],
        [
            "7C, MRG: c_e(0+) >= 150 mol/m^3",
            "yes",
            f"min {de['mrg']['min_ce_xL']:.1f} (violations: "
            f"{_viol_text(de['mrg']['violations_scenario'])})",
            (
                "As in the paper the MRG keeps c_e(0+) above its limit and the model valid"
                if de["mrg"]["min_ce_xL"] >= 150
                else "Unlike the paper, c_e(0+) falls below 150"
            )
            + f"; the {de['mrg']['min_ce_xL'] - 150:.0f} mol/m^3 margin is mostly the 5 s "
            "constant-current horizon's conservatism at the end of each pulse.",
        ],
        [
            "MRG on the full paper set instead (3C / 7C)",
            "-",
            f"min eta_s(L-) {pl['mrg_paper_set']['min_eta_sr']:.3f} V, limited by "
            f"{', '.join(pl['mrg_paper_set']['limiting'][:2]) or '-'} / min c_e(0+) "
            f"{de['mrg_paper_set']['min_ce_xL']:.0f}, limited by "
            f"{', '.join(de['mrg_paper_set']['limiting'][:2]) or '-'}",
            "The authors' pulse scripts enforced only c_e >= 150 mol/m^3 at both collectors and "
            "eta_s(L-) >= 0, which is what Figs. 2-3 and 6-7 use here; with all 15 constraints "
            "the surface stoichiometry limits bind first.",
        ],
    ]
    return [
        "\n## Figs. 2 and 3: the motivating examples, with and without the MRG\n",
        "3C charge: -201 A/m^2, 10 s on / 10 s off, from OCV 3.88 V; 7C discharge: "
        "+469 A/m^2 from OCV 3.765 V; 120 s. Constraints: c_e >= 150 mol/m^3 at x = 0 "
        "and x = L, eta_s(L-) >= 0. Figures: `fig02_plating_pulses.png`, "
        "`fig03_depletion_pulses.png`.\n",
        _table(["quantity", "paper", "ours", "difference"], rows),
    ]


def _stop_7c_runs(s: Mapping[str, Any]) -> str:
    """The appendix runs that move the 7C stop, as a sentence (empty without the appendix)."""
    a = s.get("appendix") or {}
    parts = []
    for n, v in a.get("variants", {}).items():
        t = v["numbers"].get("stop_7c_s", "absent")
        if t == "absent":
            continue
        what = "no stop in 120 s" if t is None else f"{t:.0f} s"
        var = v["numbers"].get("stop_7c_variable")
        parts.append(f"`{n}` {what}" + (f" ({_failure_text(var)})" if t is not None else ""))
    if not parts:
        return ""
    return " Runs (Appendix A): " + "; ".join(parts) + "."


def _fig5_runs(s: Mapping[str, Any], key: str, nd: int = 1) -> str:
    """The appendix's cell variants' values of a Fig. 5 number, as a sentence."""
    a = s.get("appendix") or {}
    parts = [
        f"`{n}` {v['numbers'][key]:.{nd}f}"
        for n, v in a.get("variants", {}).items()
        if v["group"] == "cell" and v["numbers"].get(key) is not None
    ]
    return (" Runs (Appendix A): " + ", ".join(parts) + ".") if parts else ""


def _section_charge(s) -> list[str]:
    ch = s["charge"]
    c, m = ch["cccv"], ch["mrg"]
    stop = f"{100 * 0.999:.1f} %" if not s["quick"] else "99 %"
    rows = [
        [
            "CC-CV reaches 4.2 V",
            f"near {PN.fmt(PN.FIG5['cccv_hits_4p2_min'], 'min')}",
            _fmt(c["v_4p2_min"], 1, " min"),
            _near(c["v_4p2_min"], PN.FIG5["cccv_hits_4p2_min"], 0.2)
            + "; the time depends on the OCPs, the kinetics and "
            "the film resistance of the uncertain parameter set.",
        ],
        [
            "time 60 -> 95 % SOC, CC-CV",
            PN.fmt(PN.FIG5["t95_cccv_min"], "min"),
            _fmt(c["t95_min"], 1, " min"),
            _near(
                c["t95_min"],
                PN.FIG5["t95_cccv_min"],
                0.1,
                ("Longer than the paper's", "Shorter than the paper's"),
            )
            + ": CC-CV converges to the SOC at which the OCV is 4.2 V, "
            f"{100 * ch['soc_eq_4p2']:.1f} % in our cell as in the paper (n_Li is derived from "
            "it), so its CV taper has to come within 1 % of its asymptote, as the paper's; "
            "with dfn_rg.m's n_Li (run `n_li_dfn_rg`, equilibrium "
            f"{_fmt(_app(s, 'n_li_dfn_rg', 'soc_eq_pct'), 1, ' %')}) it takes "
            f"{_fmt(_app(s, 'n_li_dfn_rg', 't95_cccv_min'), 1, ' min')}. How fast the taper "
            "converges depends on the cell's resistances and diffusion"
            + (
                "; Appendix C takes the time apart (the CC phase matches the paper's, the CV "
                "taper is longer; at the ends of the paper's rounded 96 %, run `eq_95.5` "
                + (
                    "does not reach 95 % in 45 min"
                    if _app(s, "eq_95.5", "t95_cccv_min") is None
                    else f"takes {_fmt(_app(s, 'eq_95.5', 't95_cccv_min'), 1, ' min')}"
                )
                + f" and run `eq_96.5` takes {_fmt(_app(s, 'eq_96.5', 't95_cccv_min'), 1, ' min')})"
                if s.get("appendix")
                else ""
            )
            + "."
            + _fig5_runs(s, "t95_cccv_min"),
        ],
        [
            "time 60 -> 95 % SOC, MRG on eta_s(L-) >= 0",
            PN.fmt(PN.FIG5["t95_mrg_min"], "min"),
            _fmt(m["t95_min"], 1, " min"),
            _near(
                m["t95_min"],
                PN.FIG5["t95_mrg_min"],
                0.1,
                ("Longer than the paper's", "Shorter than the paper's"),
            )
            + ": the MRG charges at 1C until eta_s(L-) reaches 0, then "
            "holds it there; 35 % of SOC at an uncut 1C takes "
            f"{_t_cc_min():.1f} min (0.35 eps_s,n L_n c_max,n F / 67 A/m^2), so ours loses "
            f"only {m['t95_min'] - _t_cc_min():.1f} min to its current cuts, the paper's "
            f"{PN.FIG5['t95_mrg_min'] - _t_cc_min():.1f} min: its eta_s(L-) reached 0 earlier "
            "in the charge"
            + (
                " (Appendix C: when ours first cuts, and which runs move it)"
                if s.get("appendix")
                else ""
            )
            + "."
            + _fig5_runs(s, "t95_mrg_min"),
        ],
        [
            "60-95 % charging time reduction",
            PN.fmt(PN.FIG5["reduction_pct"], "%"),
            _fmt(ch["reduction_pct"], 0, " %"),
            _near(
                ch["reduction_pct"],
                PN.FIG5["reduction_pct"],
                0.1,
                ("Larger than the paper's", "Smaller than the paper's"),
            )
            + ": it follows from the two rows above"
            + (
                " (Appendix C: the paper's CC-CV is shorter than ours and its MRG longer; no "
                "single choice run moves the two apart, a combination of three does, closing "
                "note)"
                if s.get("appendix")
                else ""
            )
            + "."
            + _fig5_runs(s, "reduction_pct", 0),
        ],
        [
            "SOC reached, CC-CV",
            f"{PN.fmt(PN.FIG5['soc_cccv_pct'], '%')} (equilibrium)",
            f"{100 * c['soc_end']:.1f} % at {c['t_end_min']:.0f} min; equilibrium (OCV = 4.2 V) "
            f"{100 * ch['soc_eq_4p2']:.1f} %",
            f"The equilibrium is the paper's {PN.fmt(PN.FIG5['soc_cccv_pct'], '%')} by "
            "construction (n_Li is derived from it); after 45 min our CC-CV is "
            f"{100 * (ch['soc_eq_4p2'] - c['soc_end']):.1f} points below it, still creeping "
            "towards it." + _fig5_runs(s, "soc_cccv_pct"),
        ],
        [
            "SOC reached, MRG",
            PN.fmt(PN.FIG5["soc_mrg_pct"], "%"),
            f"{100 * m['soc_end']:.2f} % (charger stops at {stop}, "
            f"{_fmt(m['stopped_min'], 1, ' min')})",
            "The MRG keeps charging (ever smaller currents) until the negative electrode is full; "
            "we stop at the SOC given because forward simulations at theta_n -> 1 leave the model "
            "domain and cost ~30x a normal step.",
        ],
        [
            "charge capacity gain",
            PN.fmt(PN.FIG5["capacity_gain_pct"], "%"),
            f"{100 * (m['soc_end'] - c['soc_end']):.1f} points of SOC",
            _near(
                100 * (m["soc_end"] - c["soc_end"]),
                PN.FIG5["capacity_gain_pct"],
                0.2,
                ("Larger than the paper's", "Smaller than the paper's"),
            )
            + ": the MRG's SOC at its stop minus CC-CV's at 45 min.",
        ],
        [
            "max voltage under the MRG",
            "> 4.2 V",
            f"{m['v_max']:.3f} V",
            "As in the paper: the MRG lets V exceed 4.2 V safely (eta_s(L-) stays >= 0).",
        ],
        [
            "min eta_s(L-): CC-CV / MRG",
            "> 0 / >= 0",
            f"{c['min_eta_sr']:.4f} / {m['min_eta_sr']:.4f} V",
            "As in the paper: CC-CV keeps a margin it does not need; the MRG uses it.",
        ],
    ]
    return [
        "\n## Fig. 5: CC-CV vs MRG charging\n",
        "1C (67 A/m^2) charge from 60 % SOC, 45 min (the authors' 2700 s); CC-CV at 4.2 V "
        "(CV phase: the current that holds 4.2 V exactly) vs the MRG on eta_s(L-) >= 0 "
        "alone. Figure: `fig05_cccv_vs_mrg.png`.\n",
        _table(["quantity", "paper", "ours", "difference"], rows),
    ]


def _section_lmrg(s) -> list[str]:
    p = s["pulses"]
    pl, de = p["plating"], p["depletion"]
    rows = [
        [
            "3C: LMRG on eta_s(L-)",
            "conservative: does not reach 0",
            f"min {pl['lmrg']['min_eta_sr']:.4f} V (MRG {pl['mrg']['min_eta_sr']:.4f} V)",
            (
                "As in the paper the LMRG stays on the safe side"
                if pl["lmrg"]["min_eta_sr"] >= 0
                else "Unlike the paper the LMRG plates"
            )
            + (
                ", more conservative than the MRG"
                if pl["lmrg"]["min_eta_sr"] > pl["mrg"]["min_eta_sr"]
                else ", though less conservative than the MRG here"
            )
            + "; the library LMRG keeps the affine drift and checks every step of the horizon.",
        ],
        [
            "3C: LMRG in the paper's form",
            "conservative",
            f"min {pl['lmrg_paper']['min_eta_sr']:.4f} V "
            f"({'plates' if pl['lmrg_paper']['min_eta_sr'] < 0 else 'holds'})",
            (
                "Unlike the paper, the paper-form LMRG on our model lets eta_s(L-) go below 0: "
                "it differs from the library LMRG, which holds, only by checking the end of the "
                "horizon alone and by dropping the affine drift term."
                if pl["lmrg_paper"]["min_eta_sr"] < 0
                else "As in the paper: conservative, with the end-of-horizon check and no drift."
            ),
        ],
        [
            "7C: LMRG on c_e(0+)",
            "violates the constraint over several periods",
            f"min {de['lmrg']['min_ce_xL']:.1f} mol/m^3 "
            f"({'violates' if de['lmrg']['min_ce_xL'] < 150 else 'holds'})",
            (
                "Ours holds: keeping the affine drift of a non-equilibrium linearisation point and "
                "checking every step of the horizon removes the paper's overshoot"
                if de["lmrg"]["min_ce_xL"] >= 150
                else "As in the paper, the linearisation error lets c_e(0+) overshoot"
            )
            + ".",
        ],
        [
            "7C: LMRG in the paper's form",
            "violates",
            f"min {de['lmrg_paper']['min_ce_xL']:.1f} mol/m^3 "
            f"({'violates' if de['lmrg_paper']['min_ce_xL'] < 150 else 'holds'})",
            (
                "As in the paper, the paper's formulation (end of horizon only, no drift) "
                "overshoots"
                if de["lmrg_paper"]["min_ce_xL"] < 150
                else "Unlike the paper, the paper-form LMRG holds on our model"
            )
            + "; the size of the overshoot also depends on the electrolyte model: "
            + WHY_ELECTROLYTE
            + ".",
        ],
    ]
    return [
        "\n## Figs. 6 and 7: MRG vs linearised MRG on the pulses\n",
        "Same scenarios and constraints as Figs. 2-3. `LMRG` is the library default "
        "(linearised at the previous step, affine drift kept, every step of the horizon "
        "checked, exact 1-D LP with both signs of F_i); `LMRG, paper form` checks only the "
        "end of the horizon and drops the drift, as eq. 29-31. Figures: "
        "`fig06_mrg_vs_lmrg_plating.png`, `fig07_mrg_vs_lmrg_depletion.png`.\n",
        _table(["quantity", "paper", "ours", "difference"], rows),
    ]


def _section_table1(s) -> list[str]:
    p = s["pulses"]
    rows = []
    for sc, key in TABLE_I_SCENARIOS:
        d = p[sc]
        mrg, lmrg = d["mrg"]["cpu_active"], d["lmrg"]["cpu_active"]
        share = lmrg / mrg if mrg else math.nan
        rows.append(
            [
                key,
                f"{PN.TABLE_I[key]['MRG']:.2f} (100%)",
                f"{mrg:.4f} (100%)",
                f"{PN.TABLE_I[key]['LMRG']:.2f} ({PN.TABLE_I[key]['LMRG_share_pct']:g}%)",
                f"{lmrg:.4f} ({100 * share:.0f}%)",
                f"{d['mrg']['cpu_all']:.4f} / {d['lmrg']['cpu_all']:.4f} / "
                f"{d['none']['cpu_all']:.4f}",
            ]
        )
    return [
        "\n## Table I: CPU time per simulated time\n",
        f"**{M.TABLE_I_COST}** (the paper's sec/sec; the same definition as the README and "
        "`scripts/bench_governors.py`): " + M.TABLE_I_DEFINITION + " Here: one pass of each "
        "120 s scenario in a worker process beside the other runs (the benchmark script takes "
        "the best of several passes on an otherwise idle machine, so its figures are the less "
        "noisy ones). The last column is a different measurement, the **whole-run average**: "
        "the same closed-loop CPU time over all 120 steps, governor active or not.\n",
        _table(
            [
                "scenario",
                "paper MRG",
                "ours MRG",
                "paper LMRG (share of MRG)",
                "ours LMRG (share of MRG)",
                "ours whole-run average: MRG / LMRG / no governor",
            ],
            rows,
        ),
        f"\nDifference: ours are {_ratio_text(p)} lower than the paper's, and "
        + (
            "the LMRG is *not* cheaper than our MRG"
            if _lmrg_not_cheaper(p)
            else "the LMRG is cheaper than our MRG, as in the paper"
        )
        + ": "
        + WHY_HARDWARE
        + ". The LMRG's cost per step is one linearisation, the elimination of z and the "
        "action of the augmented matrix exponential (88 states) on two vectors by a Chebyshev "
        "series; the MRG's is about four 5 s horizons of the nonlinear model, each stopped at "
        "its first violation.",
    ]


def _section_drive(s) -> list[str]:
    L = [
        "\n## Figs. 8-12 and Tables II-III: MRG vs voltage-only on drive cycles\n",
        "Profiles from `battery_env.cycles.paper_profiles(k, 67)` from OCV 3.8 V: "
        + WHY_SCALING
        + ". MRG on all 15 constraints of `constraints.paper()`; VO = the same governor on "
        "V in [2.8, 3.9] V." + _cycle_labels(s),
    ]
    f = s.get("fig8_9")
    if f:
        k = f["k"]
        fv = f["vo_first_violation"]
        t_first, n_first = f["mrg_first_active"]
        rows = [
            [
                "VO: upper voltage limit first regulated",
                f"before {PN.fmt(PN.FIG8_FIG9['vo_vmax_first_min'], 'min')}",
                _fmt(f["vo_vmax_first_min"], 2, " min"),
                (
                    "As in the paper"
                    if (f["vo_vmax_first_min"] or math.inf) < PN.FIG8_FIG9["vo_vmax_first_min"]
                    else "Later than in the paper"
                )
                + ": regenerative braking from 3.8 V OCV soon reaches 3.9 V.",
            ],
            [
                "VO: first electrochemical violation",
                "c_e(0+) below its limit near "
                + PN.fmt(PN.FIG8_FIG9["vo_ce_violation_min"], "min"),
                "none"
                if fv is None
                else f"{', '.join(fv[1])} at {fv[0]:.1f} min "
                f"(min c_e(0+) {f['vo_min_ce_xL']:.0f} mol/m^3)",
                "In our cell the cathode surface saturates (theta_p > 0.99) before the electrolyte "
                "depletes: "
                + WHY_ELECTROLYTE
                + ", and "
                + WHY_PARAMS
                + _electrolyte_pointer(s)
                + ".",
            ],
            [
                "MRG: first active constraint",
                f"theta(L+) max around {PN.fmt(PN.FIG8_FIG9['mrg_thetap_first_min'], 'min')}",
                f"{n_first} at {_fmt(t_first, 1, ' min')}"
                + (
                    ""
                    if n_first == "theta_p_xLnLs_max"
                    else "; theta_p_xLnLs_max first at "
                    + _fmt(f["mrg_thetap_first_min"], 1, " min")
                ),
                "Same constraint family (cathode surface saturation at the separator) binds; its "
                "timing follows the profile, whose peaks differ: " + WHY_CYCLES + " (Appendix B: "
                "when each constraint binds; Appendix A: the profile variants).",
            ],
            [
                "MRG: voltage above the VO limit 3.9 V",
                f"before {PN.fmt(PN.FIG8_FIG9['mrg_v_over_3p9_before_min'], 'min')}",
                f"from {_fmt(f['mrg_v_over_3p9_min'], 2, ' min')}",
                (
                    "As in the paper"
                    if (f["mrg_v_over_3p9_min"] or math.inf)
                    < PN.FIG8_FIG9["mrg_v_over_3p9_before_min"]
                    else "Unlike the paper"
                )
                + ": the MRG lets V exceed 3.9 V while the electrochemistry is safe.",
            ],
        ]
        L += [
            f"\n### Figs. 8-9: US06x3 at {k:.1f}I (`fig08_us06x3_vo.png`, "
            "`fig09_us06x3_mrg.png`)\n",
            _table(["statement", "paper", "ours", "difference"], rows),
        ]
    us = [(k, s["drive"][f"US06x3@{k:g}"]) for k in s["scales"] if f"US06x3@{k:g}" in s["drive"]]
    if us:
        rows = [
            [
                f"{k:.1f}I",
                f"{d['vo_vmax']:.3f} / {d['mrg_vmax']:.3f}",
                f"{d['vo_pmin']:.0f} / {d['mrg_pmin']:.0f}",
                f"{d['vo_pmax']:.0f} / {d['mrg_pmax']:.0f}",
                f"{100 * d['vo_active_share']:.0f} % / {100 * d['mrg_active_share']:.0f} %",
            ]
            for k, d in us
        ]
        L += [
            "\n### Figs. 10-12: US06x3 operating points, power and its distribution\n",
            "Paper: the MRG safely exceeds the VO voltage limit at every scale (Fig. 10) and "
            "allows more power, above all more charge (negative) power (Figs. 11-12). Ours "
            "(`fig10_temperature_voltage.png`, `fig11_power.png`, `fig12_power_histogram.png`):"
            "\n",
            _table(
                [
                    "scale",
                    "max V: VO / MRG [V]",
                    "peak charge power: VO / MRG [W/m^2]",
                    "peak discharge power: VO / MRG [W/m^2]",
                    "steps governed: VO / MRG",
                ],
                rows,
            ),
            "\n" + _fig10_12_text(us),
        ]
    L += _tables_2_3(s)
    return L


def _cycle_labels(s: Mapping[str, Any]) -> str:
    """The paper's cycle names that stand for another profile of ours, as a sentence."""
    pairs = sorted({(d["cycle"], d["label"]) for d in s["drive"].values()})
    other = [f"{c} is our {label.split(' (')[0]}" for c, label in pairs if c != label]
    return "" if not other else " Profiles standing in for the paper's: " + "; ".join(other) + "."


def _summary_value(sm: Mapping[str, Any] | None, stat: str) -> float | None:
    """The Average / Std. Dev. of a summary row (no standard deviation of a single cycle)."""
    if sm is None:
        return None
    if stat == "Average":
        return sm["mean"]
    return sm["std"] if sm["n"] > 1 else None


def _tables_2_3(s) -> list[str]:
    scales = s["scales"]
    cycles = s["cycles"]
    hdr = ["Drive cycle", "Mode"]
    for k in PN.SCALES:
        hdr += [f"paper {k:.1f}I", f"ours {k:.1f}I"]
    rows = []
    for c in PN.CYCLES:
        for mode in ("Discharge", "Charge"):
            r = [c if mode == "Discharge" else "", mode]
            for j, k in enumerate(PN.SCALES):
                d = s["drive"].get(f"{c}@{k:g}")
                r += [
                    PN.pct(PN.TABLE_II[(c, mode)][j]),
                    _pct(d["benefits"][mode.lower()]) if d else "not run",
                ]
            rows.append(r)
    for stat in ("Average", "Std. Dev."):
        for mode in ("Discharge", "Charge"):
            r = [stat if mode == "Discharge" else "", mode]
            for j, k in enumerate(PN.SCALES):
                val = _summary_value(s["drive_summary"].get(f"{mode.lower()}@{k:g}"), stat)
                r += [PN.pct(PN.TABLE_II_SUMMARY[(stat, mode)][j]), _pct(val)]
            rows.append(r)
    L = [
        "\n### Table II: mean power benefits of the MRG vs VO\n",
        "Both tables as bars, paper beside ours: `tables_2_3_benefits.png`.\n",
        "Mean discharge power benefit = (mean over the cycle of max(P, 0) under the MRG) / "
        "(the same under VO) - 1; charge likewise with max(-P, 0). Averages and standard "
        "deviations over the cycles run (population std, as the paper's)."
        + (
            f" Quick run: only {', '.join(cycles)} at "
            + ", ".join(f"{k:.1f}I" for k in scales)
            + " (the other entries are not run; no standard deviation of one cycle)."
            if s["quick"]
            else ""
        )
        + "\n",
        _table(hdr, rows),
    ]
    hdr3 = ["Drive cycle"]
    for k in PN.SCALES:
        hdr3 += [f"paper {k:.1f}I", f"ours {k:.1f}I"]
    rows3 = []
    for c in PN.CYCLES:
        r = [c]
        for j, k in enumerate(PN.SCALES):
            d = s["drive"].get(f"{c}@{k:g}")
            r += [PN.pct(PN.TABLE_III[c][j]), _pct(d["benefits"]["energy"]) if d else "not run"]
        rows3.append(r)
    for stat in ("Average", "Std. Dev."):
        r = [stat]
        for j, k in enumerate(PN.SCALES):
            val = _summary_value(s["drive_summary"].get(f"energy@{k:g}"), stat)
            r += [PN.pct(PN.TABLE_III_SUMMARY[stat][j]), _pct(val)]
        rows3.append(r)
    L += [
        "\n### Table III: net energy benefits of the MRG vs VO\n",
        "Net energy benefit = (E_dis + E_chg under the MRG) / (E_dis + E_chg under VO) - 1, "
        "E_dis = energy delivered while discharging, E_chg = regenerative energy accepted "
        "(see Definitions).\n",
        _table(hdr3, rows3),
    ]
    # our extra columns: net drawn, violations
    rows4 = []
    for k in scales:
        for c in cycles:
            d = s["drive"][f"{c}@{k:g}"]
            rows4.append(
                [
                    f"{c} {k:.1f}I",
                    f"{d['energy_vo']['E_dis_Wh_m2']:.2f} / {d['energy_mrg']['E_dis_Wh_m2']:.2f}",
                    f"{d['energy_vo']['E_chg_Wh_m2']:.2f} / {d['energy_mrg']['E_chg_Wh_m2']:.2f}",
                    _pct(d["benefits"]["net_drawn"]),
                    _viol_text(d["vo_violations_paper"]),
                    _viol_text(d["mrg_violations_paper"]),
                ]
            )
    L += [
        "\nOur energies [W h/m^2] and safety: the VO runs violate the paper's "
        "electrochemical constraints, the MRG runs never do (worst margin in parentheses).\n",
        _table(
            [
                "run",
                "E_dis VO / MRG",
                "E_chg VO / MRG",
                "net drawn (sum P dt) benefit",
                "VO violates (paper set)",
                "MRG violates (paper set)",
            ],
            rows4,
        ),
    ]
    L.append("\n" + _drive_differences(s))
    return L


def _paper_mean(cycles: list[str], mode: str, k: float) -> float:
    """The paper's average benefit over ``cycles`` at scale ``k`` (its printed Average row when
    they are all six); ``mode`` "Discharge", "Charge" or "Energy"."""
    j = PN.SCALES.index(k)
    if sorted(cycles) == sorted(PN.CYCLES):
        if mode == "Energy":
            return PN.TABLE_III_SUMMARY["Average"][j]
        return PN.TABLE_II_SUMMARY[("Average", mode)][j]
    if mode == "Energy":
        return float(np.mean([PN.TABLE_III[c][j] for c in cycles]))
    return float(np.mean([PN.TABLE_II[(c, mode)][j] for c in cycles]))


def _regen_pointer(s: Mapping[str, Any]) -> str:
    d = (s.get("appendix") or {}).get("diagnosis", {}).get("regeneration", {})
    k = max(s["scales"])
    r = d.get(f"US06x3@{k:g}")
    if not r or r["ceiling_pct"] is None:
        return ""
    prof = [
        f"`{n}` {v['numbers'][f'charge@{k:g}']:+.1f} % charge, "
        f"{v['numbers'][f'energy@{k:g}']:+.2f} % energy"
        for n, v in (s.get("appendix") or {}).get("variants", {}).items()
        if v["group"] == "profile" and v["numbers"].get(f"energy@{k:g}") is not None
    ]
    return (
        f" (Appendix B: on US06x3 {k:.1f}I our VO accepts {100 * r['vo_share']:.1f} % of the "
        f"reference's regeneration, so no governor can gain more than {r['ceiling_pct']:.1f} % "
        "of charge over it"
        + (
            f"; averages at {k:.1f}I with other profiles (Appendix A): " + ", ".join(prof)
            if prof
            else ""
        )
        + ")"
    )


def _no_thetap_pointer(s: Mapping[str, Any]) -> str:
    d = (s.get("appendix") or {}).get("diagnosis", {}).get("no_thetap", {})
    if not d:
        return ""
    parts = [f"{r['discharge']:+.2f} % at {float(k):.1f}I" for k, r in d.items()]
    return (
        "; without its two theta_p <= 0.99 limits the MRG's average discharge benefit is "
        + ", ".join(parts)
        + " (runs `controller=mrg_no_thetap`, Appendix B)"
    )


def _electrolyte_pointer(s: Mapping[str, Any]) -> str:
    a = (s.get("appendix") or {}).get("variants", {})
    k = max(s["scales"])
    parts = []
    for n, v in a.items():
        if v["group"] != "electrolyte":
            continue
        pc = v["numbers"]["per_cycle"]
        dep = sum(1 for r in pc.values() if r["vo_first_ce_xL_150_s"] is not None)
        parts.append(
            f"with the paper-era electrolyte emulated (run `{n}`) the VO depletes c_e(0+) below "
            f"150 mol/m^3 in {dep} of {len(pc)} runs and the {k:.1f}I average net energy benefit "
            f"is {v['numbers'].get(f'energy@{k:g}'):+.2f} % (base "
            f"{s['drive_summary'][f'energy@{k:g}']['mean']:+.2f} %)"
        )
    return ("; " + "; ".join(parts)) if parts else ""


def _drive_differences(s: Mapping[str, Any]) -> str:
    """The paragraph explaining the Table II-III differences, from the numbers."""
    d = list(s["drive"].values())
    regen = [100 * x["regen_share"] for x in d]
    vmin = min(x["vo_vmin"] for x in d)
    sm = s["drive_summary"]
    cycles = list(s["cycles"])
    scales = [k for k in s["scales"] if k in PN.SCALES]
    which = "average " if len(cycles) > 1 else f"{', '.join(cycles)} "
    ours_chg = {k: sm[f"charge@{k:g}"]["mean"] for k in scales}
    paper_chg = {k: _paper_mean(cycles, "Charge", k) for k in scales}
    chg = ", ".join(
        f"{_pct(ours_chg[k], 1)} at {k:.1f}I (paper {PN.pct(paper_chg[k])})" for k in scales
    )
    lo, hi_k = min(scales), max(scales)
    if ours_chg[lo] >= 0.5 * paper_chg[lo]:
        trend = f"comparable at {lo:.1f}I"
    else:
        trend = f"less than half the paper's at {lo:.1f}I"
    if hi_k > lo:
        grow_ours, grow_paper = ours_chg[hi_k] - ours_chg[lo], paper_chg[hi_k] - paper_chg[lo]
        trend += (
            ", and they grow much less with the scale than the paper's"
            if grow_ours < 0.5 * grow_paper
            else ", and they grow with the scale as the paper's do"
        )
    txt = (
        "Differences, for every row: " + WHY_CYCLES + "; " + WHY_SCALING + ". Two effects "
        "dominate. (1) Charge power: our VO cuts regenerative braking only while V > 3.9 V, "
        "which in our cell happens mainly early in a cycle (high SOC), and our road-load "
        f"profiles regenerate {_span(regen, unit=' %')} of the charge they discharge. Our "
        f"{which}charge benefits are {chg}: {trend}; the paper's VO cut ever more "
        "regeneration as the currents grew (a cell whose voltage rose further above 3.9 V "
        "under braking)"
        + _regen_pointer(s)
        + ". (2) Discharge power: late in the high-scale cycles the cathode surface "
        "saturates; the MRG enforces theta_p <= 0.99 there, and the VO, whose 2.8 V floor is "
        f"never reached (lowest VO voltage {vmin:.2f} V: the LiCoO2 OCP stays above 3.8 V up "
        "to theta_p = 0.999), does not"
    )
    hi = [x for x in d if x["k"] > 1.0]
    if hi:
        ks = sorted({x["k"] for x in hi})
        at = " and ".join(f"{k:.1f}I" for k in ks)
        span = _span([x["benefits"]["discharge"] for x in hi], "{:.1f}", "%")
        txt += f", so our discharge benefit at {at} is {span}"
        neg = [x for x in hi if x["benefits"]["discharge"] < 0.0]
        if neg:
            n_viol = sum(1 for x in neg if x["vo_violations_paper"])
            txt += (
                f"; the VO violates theta_p <= 0.99 in {_count_text(n_viol, len(neg))} where it "
                "is negative, drawing its extra discharge energy from that violation (table above)"
            )
        txt += _no_thetap_pointer(s)
    txt += (
        ". The paper's VO instead depleted the electrolyte at 0+ (Fig. 8), which could have "
        "collapsed its voltage onto the VO's 2.8 V floor"
        + _electrolyte_pointer(s)
        + ". Table III combines both effects, the discharge energy weighing most. The "
        f"paper's text gives {PN.pct(PN.TEXT_US06X3_14I['discharge'])} for US06x3 1.4I "
        f"discharge, its Table II {PN.pct(PN.TABLE_II[('US06x3', 'Discharge')][2])} (both "
        "quoted as written)."
    )
    return txt


def _section_limits(s) -> list[str]:
    m = s["limits"]
    rows = [
        [
            "max safe discharge current (LMRG, eq. 38)",
            f"{m['discharge_limit_min']:.0f} - {m['discharge_limit_max']:.0f} A/m^2",
            _pct(100 * m["discharge_median_rel_err"], 1),
            _pct(100 * m["discharge_p90_abs_rel_err"], 1),
            f"{m['discharge_n_compared']:.0f}",
        ],
        [
            "max safe charge current (LMRG, eq. 38)",
            f"{m['charge_limit_min']:.0f} - {m['charge_limit_max']:.0f} A/m^2",
            _pct(100 * m["charge_median_rel_err"], 1),
            _pct(100 * m["charge_p90_abs_rel_err"], 1),
            f"{m['charge_n_compared']:.0f}",
        ],
        [
            "discharge power capacity (eq. 39)",
            f"{m['discharge_power_min']:.0f} - {m['discharge_power_max']:.0f} W/m^2",
            "",
            "",
            "",
        ],
        [
            "charge power capacity (eq. 39)",
            f"{m['charge_power_min']:.0f} - {m['charge_power_max']:.0f} W/m^2",
            "",
            "",
            "",
        ],
    ]
    return [
        "\n## Remark 2: current limits and power capacity\n",
        "The paper gives eq. 38-39 and no numbers. Along US06x3 at 1.0I (governed by the "
        "MRG), the LMRG's explicit program gives at every step the largest safe discharge "
        "and charge current over the 5 s horizon (linearised at the present state) and the "
        f"power capacity I_lim V(t); every {m['every_s']} s the MRG itself, asked for +-30C, "
        "gives the simulated limit (`remark2_limits.png`). The LMRG's cost: "
        f"{1e3 * m['cpu_lmrg_per_step']:.1f} ms per evaluation (both directions).\n",
        _table(
            [
                "quantity",
                "range (LMRG)",
                "median (LMRG - MRG) / MRG",
                "90th pct |rel. error|",
                "samples",
            ],
            rows,
        ),
        "\nDifference: no paper numbers to compare; the linear estimate is the paper's "
        "method, the simulated limit is ours, and their gap is the LMRG's linearisation "
        "error over 5 s at currents far from the operating point.",
    ]


def _section_definitions() -> list[str]:
    return ["\n## Definitions\n", M.__doc__.strip()]


def _section_differences() -> list[str]:
    items = [
        "Parameters: " + WHY_PARAMS + ".",
        "Electrolyte: " + WHY_ELECTROLYTE + ".",
        "Discretisation: " + WHY_MESH + ".",
        "Drive cycles: " + WHY_CYCLES + ".",
        "Scaling: " + WHY_SCALING + ".",
        "Table I: " + WHY_HARDWARE + ".",
        "Governors: the MRG returns only betas it simulated feasible (the paper's bisection may "
        "return an untested trial) and checks every 1 s step of its 5 s horizon (the authors' "
        "code checked 4 steps); the LMRG solves the 1-D LP exactly with both signs of F_i and "
        "clamps beta to [0, 1] (the authors' code turned rows with F_i < 0 into further upper "
        "bounds and never clamped beta at 0).",
        "Constraints: the pulse scenarios use the set the authors' pulse scripts enforced; the "
        "drive cycles use all 15 constraints of `constraints.paper()` at the locations the "
        "paper lists; which limits the published drive-cycle runs enforced is not known (the "
        "authors' scripts enforce different subsets), and their initial electrolyte "
        "concentration was 2000 mol/m^3 where the paper set (and we) use 1000 (run `c_e0_2000`, "
        "Appendix A).",
        "Fig. 5: the MRG charger terminates at the SOC stated (the cell then rests), because the "
        "last fraction of a percent costs more than the rest of the reproduction.",
    ]
    return ["\n## Differences common to all results\n"] + [f"- {x}" for x in items]
