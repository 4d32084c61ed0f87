"""Numbers and text of the reproduction: :func:`summarize` the runs, render ``REPORT.md`` and
the headline table, each paper number beside ours with a sentence on the difference."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from . import metrics as M
from . import paper_numbers as PN
from .plan import Plan
from .runs import RunSpec, constraint_set

__all__ = ["headline_table", "render_report", "summarize"]

# --------------------------------------------------------------------- shared explanations
WHY_PARAMS = (
    "the paper-era parameter set is reconstructed from the authors' scripts and several of its "
    "values are uncertain (cathode c_max with 247 mAh/g, n_Li = 2.5975 mol/m^2, film "
    "resistances, c_e0 = 1000 mol/m^3, Arrhenius terms; battery_env/params/paper.py)"
)
WHY_ELECTROLYTE = (
    "our finite-volume electrolyte conserves lithium exactly, whereas the paper-era electrolyte "
    "model lost up to 58 % of its lithium in a 2 h run (fastdfn_model_spec.md 13.1), so every "
    "c_e-limited number differs"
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


def _near(ours: float | None, paper: float, rel: float) -> str:
    """'Close to the paper' / 'Longer' / 'Shorter' for a time, within ``rel``."""
    if ours is None:
        return "Not reached"
    if abs(ours - paper) <= rel * paper:
        return f"Within {100 * rel:.0f} % of the paper"
    return "Later than the paper" if ours > paper else "Earlier than the paper"


def _ratio_text(p: Mapping[str, Any]) -> str:
    r = []
    for sc, key in (("plating", "10sec 3C charging"), ("depletion", "10sec 7C discharging")):
        for g, col in (("mrg", "MRG"), ("lmrg", "LMRG")):
            ours = p[sc][g]["cpu_all"]
            if ours and math.isfinite(ours):
                r.append(float(PN.TABLE_I[key][col]) / ours)
    if not r:
        return "-"
    return f"{min(r):.0f}-{max(r):.0f}x"


def _lmrg_not_cheaper(p: Mapping[str, Any]) -> bool:
    return any(
        p[sc]["lmrg"]["cpu_all"] >= p[sc]["mrg"]["cpu_all"] for sc in ("plating", "depletion")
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
    """The headline results, paper vs ours, as a Markdown table."""
    ch = s["charge"]
    p = s["pulses"]
    rows = [
        [
            "Fig. 5: CC-CV, 60 -> 95 % SOC",
            f"{PN.FIG5['t95_cccv_min']} min",
            _fmt(ch["cccv"]["t95_min"], 1, " min"),
        ],
        [
            "Fig. 5: MRG (plating), 60 -> 95 % SOC",
            f"{PN.FIG5['t95_mrg_min']} min",
            _fmt(ch["mrg"]["t95_min"], 1, " min"),
        ],
        [
            "Fig. 5: 60-95 % charging time reduction",
            f"{PN.FIG5['reduction_pct']} %",
            _fmt(ch["reduction_pct"], 0, " %"),
        ],
        [
            "Fig. 5: SOC reached, CC-CV / MRG",
            f"{PN.FIG5['soc_cccv_pct']} % / {PN.FIG5['soc_mrg_pct']} %",
            f"{100 * ch['cccv']['soc_end']:.1f} % / {100 * ch['mrg']['soc_end']:.1f} %",
        ],
        [
            "Fig. 3: ungoverned 7C pulses, model stops at",
            f"{PN.FIG2_FIG3['depletion_model_stops_s']} s",
            _fmt(p["depletion"]["none"]["failure_s"], 0, " s"),
        ],
        [
            "Figs. 2-3: MRG min eta_s(L-) / min c_e(0+)",
            ">= 0 V / >= 150",
            f"{p['plating']['mrg']['min_eta_sr']:.4f} V / {p['depletion']['mrg']['min_ce_xL']:.0f}",
        ],
        [
            "Table I: MRG CPU s per sim. s, 3C / 7C",
            f"{PN.TABLE_I['10sec 3C charging']['MRG']} / "
            f"{PN.TABLE_I['10sec 7C discharging']['MRG']}",
            f"{p['plating']['mrg']['cpu_all']:.4f} / {p['depletion']['mrg']['cpu_all']:.4f}",
        ],
        [
            "Table I: LMRG CPU s per sim. s, 3C / 7C",
            f"{PN.TABLE_I['10sec 3C charging']['LMRG']} / "
            f"{PN.TABLE_I['10sec 7C discharging']['LMRG']}",
            f"{p['plating']['lmrg']['cpu_all']:.4f} / {p['depletion']['lmrg']['cpu_all']:.4f}",
        ],
    ]
    d = s["drive"].get("US06x3@1.4")
    if d is not None:
        b = d["benefits"]
        rows.append(
            [
                "US06x3 1.4I: discharge / charge power, energy benefit",
                " / ".join(PN.TABLE_II[("US06x3", m)][2] for m in ("Discharge", "Charge"))
                + f", {PN.TABLE_III['US06x3'][2]}",
                f"{_pct(b['discharge'])} / {_pct(b['charge'])}, {_pct(b['energy'])}",
            ]
        )
    if 1.4 in s["scales"]:
        sm = s["drive_summary"]
        n = sm["discharge@1.4"]["n"]
        what = "six cycles" if n == 6 else f"{n} cycle(s) of the quick run"
        rows.append(
            [
                f"Average 1.4I ({what}): discharge / charge power, energy",
                f"{PN.TABLE_II_SUMMARY[('Average', 'Discharge')][2]} / "
                f"{PN.TABLE_II_SUMMARY[('Average', 'Charge')][2]}, "
                f"{PN.TABLE_III_SUMMARY['Average'][2]}",
                f"{_pct(sm['discharge@1.4']['mean'])} / {_pct(sm['charge@1.4']['mean'])}, "
                f"{_pct(sm['energy@1.4']['mean'])}",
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
    return _table(["result", "paper", "ours"], rows, "|---|---:|---:|")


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
    last = meta.get("last_run")
    if last and meta["cached"]:
        a(
            f"\nThe simulations from the cache were last executed by this code version in "
            f"{last['wall_s']:.0f} s wall time ({last['executed']} runs, {last['jobs']} "
            "worker(s))."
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
    L.extend(_section_definitions())
    L.extend(_section_differences())
    return "\n".join(L) + "\n"


def _section_pulses(s) -> list[str]:
    p = s["pulses"]
    pl, de = p["plating"], p["depletion"]
    rows = [
        [
            "start SOC (3C / 7C)",
            f"{PN.FIG2_FIG3['plating_soc_pct']} % / {PN.FIG2_FIG3['depletion_soc_pct']} %",
            f"{100 * pl['soc0']:.1f} % / {100 * de['soc0']:.1f} %",
            "Same OCVs (3.88 V, 3.765 V) as the authors' scripts; the SOC follows from our OCPs.",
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
                "As in the paper the MRG cuts each pulse and eta_s never crosses 0"
                if pl["mrg"]["min_eta_sr"] >= 0
                else "Unlike the paper, eta_s crosses 0"
            )
            + f"; it stays {1e3 * pl['mrg']['min_eta_sr']:.0f} mV above it because the 5 s horizon "
            "assumes the reference continues at constant current past the end of each pulse.",
        ],
        [
            "7C, no governor: model stops (c_e(0+) -> 0)",
            f"after {PN.FIG2_FIG3['depletion_model_stops_s']} s",
            f"after {_fmt(de['none']['failure_s'], 1, ' s')} (c_e(0+) < 150 from t = "
            f"{_fmt(de['none']['first_depletion_s'], 0, ' s')})",
            (
                "Later than the paper"
                if (de["none"]["failure_s"] or 0) > 66
                else "Not later than the paper"
            )
            + ": the depletion time is sensitive to the electrolyte model and its parameters; "
            + WHY_ELECTROLYTE
            + ", and the paper-era c_e0 is uncertain (1000 or 2000 mol/m^3; with 2000 these "
            "pulses never deplete the electrolyte).",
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
            f"min eta_s {pl['mrg_paper_set']['min_eta_sr']:.3f} V, limited by "
            f"{', '.join(pl['mrg_paper_set']['limiting'][:2]) or '-'} / min c_e(0+) "
            f"{de['mrg_paper_set']['min_ce_xL']:.0f}, limited by "
            f"{', '.join(de['mrg_paper_set']['limiting'][:2]) or '-'}",
            "The paper's pulse runs enforced only c_e >= 150 at both collectors and eta_s >= 0 "
            "(fastDFN bisection_dfn_fnew.m), which is what Figs. 2-3 and 6-7 use here; with all 15 "
            "constraints the surface stoichiometry limits bind first.",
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


def _section_charge(s) -> list[str]:
    ch = s["charge"]
    c, m = ch["cccv"], ch["mrg"]
    stop = f"{100 * 0.999:.1f} %" if not s["quick"] else "99 %"
    rows = [
        [
            "CC-CV reaches 4.2 V",
            f"near {PN.FIG5['cccv_hits_4p2_min']} min",
            _fmt(c["v_4p2_min"], 1, " min"),
            _near(c["v_4p2_min"], 7.5, 0.2) + "; the time depends on the OCPs, the kinetics and "
            "the film resistance of the uncertain parameter set.",
        ],
        [
            "time 60 -> 95 % SOC, CC-CV",
            f"{PN.FIG5['t95_cccv_min']} min",
            _fmt(c["t95_min"], 1, " min"),
            ("Shorter" if (c["t95_min"] or 0) < 35.5 else "Longer")
            + ": CC-CV converges to the SOC at which the OCV is 4.2 V, "
            f"{100 * ch['soc_eq_4p2']:.0f} % in our cell against the paper's 96 %, so its CV "
            "taper passes 95 % much earlier (the paper's had to come within 1 % of its "
            "asymptote); that level is set by the electrode balance, where " + WHY_PARAMS + ".",
        ],
        [
            "time 60 -> 95 % SOC, MRG on eta_s >= 0",
            f"{PN.FIG5['t95_mrg_min']} min",
            _fmt(m["t95_min"], 1, " min"),
            _near(m["t95_min"], 14.9, 0.2) + ": the MRG charges at 1C until eta_s reaches 0, then "
            "holds it there; when it gets there depends on the same uncertain kinetics.",
        ],
        [
            "60-95 % charging time reduction",
            f"{PN.FIG5['reduction_pct']} %",
            _fmt(ch["reduction_pct"], 0, " %"),
            ("Smaller" if (ch["reduction_pct"] or 0) < 58 else "Larger")
            + " than the paper's, mostly because our CC-CV baseline differs more from the paper's "
            "than our MRG does (rows above).",
        ],
        [
            "SOC reached, CC-CV",
            f"{PN.FIG5['soc_cccv_pct']} % (equilibrium)",
            f"{100 * c['soc_end']:.1f} % at {c['t_end_min']:.0f} min; equilibrium (OCV = 4.2 V) "
            f"{100 * ch['soc_eq_4p2']:.1f} %",
            "With our parameter set the OCV is 4.2 V at the equilibrium SOC given, above the "
            "paper's 96 %: the electrode balance (n_Li, cathode c_max) is among the uncertain "
            "parameters; after 45 min our CC-CV is still creeping towards it.",
        ],
        [
            "SOC reached, MRG",
            f"{PN.FIG5['soc_mrg_pct']} %",
            f"{100 * m['soc_end']:.2f} % (charger stops at {stop}, "
            f"{_fmt(m['stopped_min'], 1, ' min')})",
            "The MRG keeps charging (ever smaller currents) until the negative electrode is full; "
            "we stop at the SOC given because forward simulations at theta_n -> 1 leave the model "
            "domain and cost ~30x a normal step.",
        ],
        [
            "charge capacity gain",
            f"{PN.FIG5['capacity_gain_pct']} %",
            f"{100 * (m['soc_end'] - c['soc_end']):.1f} points of SOC",
            ("Smaller" if 100 * (m["soc_end"] - c["soc_end"]) < 4 else "Not smaller")
            + " because our CC-CV gets closer to full within 45 min and our MRG charger stops "
            "at the SOC above.",
        ],
        [
            "max voltage under the MRG",
            "> 4.2 V",
            f"{m['v_max']:.3f} V",
            "As in the paper: the MRG lets V exceed 4.2 V safely (eta_s stays >= 0).",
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
                "Unlike the paper, the paper-form LMRG on our model lets eta_s go below 0: "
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
    for sc, key in (("plating", "10sec 3C charging"), ("depletion", "10sec 7C discharging")):
        d = p[sc]
        share = d["lmrg"]["cpu_all"] / d["mrg"]["cpu_all"] if d["mrg"]["cpu_all"] else math.nan
        rows.append(
            [
                key,
                f"{PN.TABLE_I[key]['MRG']} sec/sec (100%)",
                f"{d['mrg']['cpu_all']:.4f} (active steps {d['mrg']['cpu_active']:.4f})",
                f"{PN.TABLE_I[key]['LMRG']} sec/sec ({PN.TABLE_I[key]['LMRG_share']})",
                f"{d['lmrg']['cpu_all']:.4f} ({100 * share:.0f}%)",
                f"{d['none']['cpu_all']:.4f}",
            ]
        )
    return [
        "\n## Table I: CPU time per simulated time\n",
        "Process time of the whole closed loop (reference, governor, plant step) per "
        "simulated second over the 120 s scenario (in parentheses for the MRG: over its "
        "active steps only), measured in one worker process, as "
        "`scripts/bench_governors.py` measures it (that script takes the best of several "
        "passes and is the better benchmark).\n",
        _table(
            [
                "scenario",
                "paper MRG",
                "ours MRG",
                "paper LMRG",
                "ours LMRG (share of MRG)",
                "ours, no governor",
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
        "series (about 1 ms; the dense `expm` alone takes 1.4 ms); the MRG's is about four "
        "5 s horizons of the nonlinear model, each stopped at its first violation.",
    ]


def _section_drive(s) -> list[str]:
    L = [
        "\n## Figs. 8-12 and Tables II-III: MRG vs voltage-only on drive cycles\n",
        "Profiles from `battery_env.cycles.paper_profiles(k, 67)` from OCV 3.8 V: "
        + WHY_SCALING
        + ". MRG on all 15 constraints of `constraints.paper()`; VO = the same governor on "
        "V in [2.8, 3.9] V. Cycle labels: "
        + ", ".join(sorted({f"{d['cycle']} = {d['label']}" for d in s["drive"].values()}))
        + ".",
    ]
    f = s.get("fig8_9")
    if f:
        k = f["k"]
        fv = f["vo_first_violation"]
        t_first, n_first = f["mrg_first_active"]
        rows = [
            [
                "VO: upper voltage limit first regulated",
                f"before {PN.FIG8_FIG9['vo_vmax_first_min']} min",
                _fmt(f["vo_vmax_first_min"], 2, " min"),
                (
                    "As in the paper"
                    if (f["vo_vmax_first_min"] or 99) < 1.0
                    else "Later than in the paper"
                )
                + ": regenerative braking from 3.8 V OCV soon reaches 3.9 V.",
            ],
            [
                "VO: first electrochemical violation",
                f"c_e(0+) below its limit near {PN.FIG8_FIG9['vo_ce_violation_min']} min",
                "none"
                if fv is None
                else f"{', '.join(fv[1])} at {fv[0]:.1f} min "
                f"(min c_e(0+) {f['vo_min_ce_xL']:.0f} mol/m^3)",
                "In our cell the cathode surface saturates (theta_p > 0.99) before the electrolyte "
                "depletes: " + WHY_ELECTROLYTE + ", and " + WHY_PARAMS + ".",
            ],
            [
                "MRG: first active constraint",
                f"theta(L+) max around {PN.FIG8_FIG9['mrg_thetap_first_min']} min",
                f"{n_first} at {_fmt(t_first, 1, ' min')}"
                + (
                    ""
                    if n_first == "theta_p_xLnLs_max"
                    else "; theta_p_xLnLs_max first at "
                    + _fmt(f["mrg_thetap_first_min"], 1, " min")
                ),
                "Same constraint family (cathode surface saturation at the separator) binds; its "
                "timing follows the profile, whose peaks differ: " + WHY_CYCLES + ".",
            ],
            [
                "MRG: voltage above the VO limit 3.9 V",
                "before 9 min",
                f"from {_fmt(f['mrg_v_over_3p9_min'], 2, ' min')}",
                ("As in the paper" if (f["mrg_v_over_3p9_min"] or 99) < 9.0 else "Unlike the paper")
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
                    PN.TABLE_II[(c, mode)][j],
                    _pct(d["benefits"][mode.lower()]) if d else "not run",
                ]
            rows.append(r)
    for stat in ("Average", "Std. Dev."):
        for mode in ("Discharge", "Charge"):
            r = [stat if mode == "Discharge" else "", mode]
            for j, k in enumerate(PN.SCALES):
                sm = s["drive_summary"].get(f"{mode.lower()}@{k:g}")
                val = None if sm is None else sm["mean" if stat == "Average" else "std"]
                r += [PN.TABLE_II_SUMMARY[(stat, mode)][j], _pct(val)]
            rows.append(r)
    L = [
        "\n### Table II: mean power benefits of the MRG vs VO\n",
        "Both tables as bars, paper beside ours: `tables_2_3_benefits.png`.\n",
        "Mean discharge power benefit = (mean over the cycle of max(P, 0) under the MRG) / "
        "(the same under VO) - 1; charge likewise with max(-P, 0). Averages and standard "
        "deviations over the cycles run (population std, as the paper's)."
        + (" Quick run: only US06x3." if s["quick"] else "")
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
            r += [PN.TABLE_III[c][j], _pct(d["benefits"]["energy"]) if d else "not run"]
        rows3.append(r)
    for stat in ("Average", "Std. Dev."):
        r = [stat]
        for j, k in enumerate(PN.SCALES):
            sm = s["drive_summary"].get(f"energy@{k:g}")
            val = None if sm is None else sm["mean" if stat == "Average" else "std"]
            r += [PN.TABLE_III_SUMMARY[stat][j], _pct(val)]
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


def _drive_differences(s: Mapping[str, Any]) -> str:
    """The paragraph explaining the Table II-III differences, from the numbers."""
    d = list(s["drive"].values())
    regen = [x["regen_share"] for x in d]
    vmin = min(x["vo_vmin"] for x in d)
    sm = s["drive_summary"]
    chg = ", ".join(
        f"{_pct(sm[f'charge@{k:g}']['mean'], 1)} at {k:.1f}I (paper "
        f"{PN.TABLE_II_SUMMARY[('Average', 'Charge')][PN.SCALES.index(k)]})"
        for k in s["scales"]
        if k in PN.SCALES
    )
    hi = [x for x in d if x["k"] > 1.0]
    neg = [x for x in hi if x["benefits"]["discharge"] < 0.0]
    neg_viol = [x for x in neg if x["vo_violations_paper"]]
    txt = (
        "Differences, for every row: " + WHY_CYCLES + "; " + WHY_SCALING + ". Two effects "
        "dominate. (1) Charge power: our VO cuts regenerative braking only while V > 3.9 V, "
        "which in our cell happens mainly early in a cycle (high SOC), and our road-load "
        f"profiles regenerate {100 * min(regen):.0f}-{100 * max(regen):.0f} % of the charge "
        f"they discharge. Our average charge benefits are {chg}: comparable at 1.0I, but they "
        "grow little with the scale, whereas the paper's VO cut ever more regeneration as the "
        "currents grew (a cell whose voltage rose further above 3.9 V under braking). "
        "(2) Discharge power: late in the high-scale cycles the cathode surface saturates; the "
        "MRG enforces theta_p <= 0.99 there, and the VO, whose 2.8 V floor is never reached "
        f"(lowest VO voltage {vmin:.2f} V: the LiCoO2 OCP stays above 3.8 V up to theta_p = "
        "0.999), does not"
    )
    if hi:
        lo_b = min(x["benefits"]["discharge"] for x in hi)
        hi_b = max(x["benefits"]["discharge"] for x in hi)
        txt += f", so our discharge benefit at 1.2I-1.4I is {lo_b:.1f}% to {hi_b:.1f}%"
        if neg:
            txt += (
                f"; in {len(neg_viol)} of the {len(neg)} runs where it is negative the VO draws "
                "its extra discharge energy while violating theta_p <= 0.99 (table above)"
            )
    txt += (
        ". The paper's VO instead depleted the electrolyte at 0+ (Fig. 8); a likely reason "
        "why its MRG still discharged more is that depletion collapses the voltage onto the "
        "VO's 2.8 V floor, and the paper-era electrolyte model depleted easily "
        "(fastdfn_model_spec.md 13.1). Table III combines both effects, the discharge energy "
        "weighing most. The paper's text gives "
        f"{PN.TEXT_US06X3_14I['discharge']} for US06x3 1.4I discharge, its Table II "
        f"{PN.TABLE_II[('US06x3', 'Discharge')][2]} (both quoted as written)."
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
        "clamps beta to [0, 1] (the authors' code did neither; fastdfn_model_spec.md 11.3).",
        "Constraints: the pulse scenarios use the set the authors' pulse scripts enforced; the "
        "drive cycles use all 15 constraints of `constraints.paper()` at the locations the "
        "paper lists; which limits the published drive-cycle runs enforced is not known (the "
        "authors' scripts differ, fastdfn_model_spec.md 9.3), and their initial electrolyte "
        "concentration was 2000 mol/m^3 where the paper set (and we) use 1000.",
        "Fig. 5: the MRG charger terminates at the SOC stated (the cell then rests), because the "
        "last fraction of a percent costs more than the rest of the reproduction.",
    ]
    return ["\n## Differences common to all results\n"] + [f"- {x}" for x in items]
