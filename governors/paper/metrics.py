"""The numbers the reproduction compares with the paper, each defined once, here.

Power and energy (drive cycles, Tables II-III). A run records the cell power
``P_k = V_k I_k`` [W/m^2, + = discharge] at the end of every 1 s control step ``k`` (the
current is held over the step). Over the whole cycle of ``N`` steps (``N`` = the reference
profile's length; steps after a run ended early would count as zero power):

- discharge energy ``E_dis = sum_k max(P_k, 0) dt`` and charge (regenerative) energy
  ``E_chg = sum_k max(-P_k, 0) dt`` [W h/m^2 after / 3600];
- mean discharge power ``E_dis / (N dt)`` and mean charge power ``E_chg / (N dt)`` (both
  averaged over the whole cycle, so they are the energies per unit time);
- **mean discharge power benefit** (Table II, "Discharge") = mean discharge power of the MRG
  run / that of the voltage-only run - 1; **mean charge power benefit** ("Charge") likewise;
- **net energy benefit** (Table III) = ``(E_dis + E_chg)_MRG / (E_dis + E_chg)_VO - 1``: the
  energy the cell exchanges with the vehicle over the cycle, traction energy delivered plus
  braking energy recuperated. The paper does not define its "net energy"; this reading is the
  one consistent with its tables (every Table III entry lies between the same row's discharge
  and charge benefits of Table II, as a weighted mean of the two must) and with "energy
  capacity" (both directions are energy the battery makes useful). ``sum P dt`` (energy drawn
  net of regeneration) is reported as well, as ``net_drawn_benefit``; it falls when the MRG
  recuperates more, so it cannot be what the paper's all-positive Table III shows.

Averages and standard deviations across cycles are plain means and *population* standard
deviations (ddof = 0), which reproduce the paper's Average and Std. Dev. rows from its own
entries (Table III, 1.0I: mean 5.44 %, std 4.85 %; printed 5.45 % and 4.84 %).

Charging (Fig. 5): SOC is the paper set's (bulk negative stoichiometry); ``t95`` is the first
time the SOC reaches 95 %, linearly interpolated between 1 s samples; the "60-95 % charging
time reduction" is ``1 - t95_MRG / t95_CCCV`` (both start at 60 % at t = 0).

CPU time per simulated time (Table I), named **CPU s per simulated s while the governor is
active** everywhere (report, README, ``scripts/bench_governors.py``): the process time of the
closed loop (reference, governor and plant step; the MRG's plant step is its own first trial
step, reused) summed over the control steps on which the governor is active, divided by the
simulated time of those steps, over the whole 120 s scenario. Active steps: the MRG's are those
with ``beta < 1`` (on the others it only confirms, with one horizon, that ``beta = 1`` is
feasible); the LMRG is active on every step (it predicts and solves its program each step).
A second figure, the **whole-run average**, divides the closed loop's CPU time over all steps
by the whole simulated time; it is lower for the MRG, which is idle on most steps.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

__all__ = [
    "HARD_TOL",
    "TABLE_I_COST",
    "TABLE_I_DEFINITION",
    "benefits",
    "charge_metrics",
    "cpu_per_sim_s",
    "drive_energy",
    "failure_time",
    "failure_variable",
    "first_time",
    "limits_metrics",
    "mean_std",
    "pulse_metrics",
    "violations",
]

#: The name of the Table I cost (see the module notes), used verbatim wherever it is shown.
TABLE_I_COST = "CPU s per simulated s while the governor is active"
#: Its definition in one sentence (the report quotes it).
TABLE_I_DEFINITION = (
    "the process time of the closed loop (reference, governor and plant step) summed over the "
    "control steps on which the governor is active (MRG: beta < 1; LMRG: every step), divided "
    "by the simulated time of those steps, over the whole 120 s scenario."
)

#: Tolerance on a hard constraint's margin, in the output's unit (V, mol/m^3, K, -). The MRG
#: accepts a trial only with every margin >= 0 and the plant takes that trial's first step, so
#: its runs meet the constraints exactly; the tolerance only absorbs float round-off.
HARD_TOL = 1e-6


def first_time(t: np.ndarray, mask: np.ndarray) -> float | None:
    """The first ``t`` where ``mask`` holds, or ``None``."""
    idx = np.flatnonzero(mask)
    return float(t[idx[0]]) if idx.size else None


def _crossing(t: np.ndarray, y: np.ndarray, level: float) -> float | None:
    """First time ``y`` reaches ``level`` from below, interpolated linearly; ``None`` if never."""
    idx = np.flatnonzero(y >= level)
    if not idx.size:
        return None
    i = int(idx[0])
    if i == 0:
        return float(t[0])
    y0, y1 = y[i - 1], y[i]
    return float(t[i - 1] + (level - y0) / (y1 - y0) * (t[i] - t[i - 1]))


def failure_time(res: Mapping[str, Any]) -> float | None:
    """When the plant's model failed (from the error message), or ``None`` if it did not."""
    err = res.get("error")
    if not err:
        return None
    m = re.search(r"at t = ([0-9.eE+-]+) s", err)
    return float(m.group(1)) if m else float(res["time"][-1])


def failure_variable(res: Mapping[str, Any]) -> str | None:
    """The variable a model-domain error names (``"c_e"``, ``"theta_surf_p"``, ...), or ``None``."""
    err = res.get("error")
    if not err:
        return None
    m = re.search(r"Error: (\w+) = ", err)
    return m.group(1) if m else None


def violations(res: Mapping[str, Any], cs, tol: float = HARD_TOL) -> dict[str, float]:
    """Per violated constraint of ``cs``, its worst margin over the run (initial state excluded).

    A constraint counts as violated when its margin falls below ``-tol``.
    """
    m = cs.margins_array(res["outputs"])[:, 1:]
    if m.shape[1] == 0:
        return {}
    worst = m.min(axis=1)
    return {n: float(w) for n, w in zip(cs.names, worst, strict=True) if not w >= -tol}


def cpu_per_sim_s(res: Mapping[str, Any], governor: str) -> tuple[float, float]:
    """The whole-run average and the Table I cost (module notes) of one governed run.

    Parameters
    ----------
    res : mapping
        A run with per-step ``cpu_step`` [s] and ``beta``, 1 s steps.
    governor : str
        ``"mrg"``, ``"vo"``, ``"cccv"`` (active where ``beta < 1``), ``"lmrg..."`` (active on
        every step) or ``"none"`` (active where ``i_ref != 0``, for comparison).

    Returns
    -------
    (whole_run, while_active) : (float, float)
        CPU s per simulated s over all steps, and over the active steps (NaN if none).
    """
    cpu = np.asarray(res["cpu_step"], dtype=float)
    n = cpu.size
    if n == 0:
        return math.nan, math.nan
    if governor.startswith("lmrg"):
        active = np.ones(n, dtype=bool)
    elif governor == "none":
        active = np.asarray(res["i_ref"]) != 0.0
    else:
        active = np.asarray(res["beta"]) < 1.0
    act = cpu[active].sum() / active.sum() if active.any() else math.nan
    return float(cpu.sum() / n), float(act)


def pulse_metrics(res: Mapping[str, Any]) -> dict[str, Any]:
    """Minima of eta_sr(L-) and c_e(0+) (our x = L), first plating time, model failure time."""
    out = res["outputs"]
    t = res["time"]
    eta, ce = out["eta_sr"][1:], out["ce_xL"][1:]
    return {
        "min_eta_sr": float(eta.min()) if eta.size else math.nan,
        "first_plating_s": first_time(t[1:], eta < 0.0),
        "min_ce_xL": float(ce.min()) if ce.size else math.nan,
        "first_depletion_s": first_time(t[1:], ce < 150.0),
        "failure_s": failure_time(res),
        "failure_variable": failure_variable(res),
        "simulated_s": float(t[-1] - t[0]),
        "mean_beta_on": float(np.mean(res["beta"][res["i_ref"] != 0.0]))
        if np.any(res["i_ref"] != 0.0)
        else math.nan,
    }


def charge_metrics(res: Mapping[str, Any]) -> dict[str, Any]:
    """Fig. 5 numbers of one charging run (times in minutes, SOC as a fraction)."""
    out = res["outputs"]
    t = res["time"]
    t95 = _crossing(t, out["soc"], 0.95)
    t_v = first_time(t, out["voltage"] >= 4.2 - 1e-4)
    return {
        "t95_min": None if t95 is None else t95 / 60.0,
        "soc_end": float(out["soc"][-1]),
        "t_end_min": float(t[-1] / 60.0),
        "v_4p2_min": None if t_v is None else t_v / 60.0,
        "v_max": float(out["voltage"].max()),
        "min_eta_sr": float(out["eta_sr"][1:].min()),
        "stopped_min": None if res.get("stopped_at_s") is None else res["stopped_at_s"] / 60.0,
    }


def drive_energy(
    res: Mapping[str, Any], n_cycle: int | None = None, dt: float = 1.0
) -> dict[str, float]:
    """Discharge / charge energy [W h/m^2] and mean powers [W/m^2] over the cycle."""
    p = np.asarray(res["outputs"]["power"][1:], dtype=float)
    n = p.size if n_cycle is None else int(n_cycle)
    e_dis = float(np.clip(p, 0.0, None).sum() * dt / 3600.0)
    e_chg = float(np.clip(-p, 0.0, None).sum() * dt / 3600.0)
    return {
        "E_dis_Wh_m2": e_dis,
        "E_chg_Wh_m2": e_chg,
        "P_dis_mean_W_m2": e_dis * 3600.0 / (n * dt),
        "P_chg_mean_W_m2": e_chg * 3600.0 / (n * dt),
        "E_net_drawn_Wh_m2": float(p.sum() * dt / 3600.0),
        "complete": bool(p.size >= n),
    }


def benefits(mrg: Mapping[str, Any], vo: Mapping[str, Any]) -> dict[str, float]:
    """Table II and III benefits [%] of the MRG run over the voltage-only run (module notes)."""
    n = int(len(mrg["profile_current"]))
    a, b = drive_energy(mrg, n), drive_energy(vo, n)

    def rel(x: float, y: float) -> float:
        return 100.0 * (x / y - 1.0) if y != 0.0 else math.nan

    return {
        "discharge": rel(a["P_dis_mean_W_m2"], b["P_dis_mean_W_m2"]),
        "charge": rel(a["P_chg_mean_W_m2"], b["P_chg_mean_W_m2"]),
        "energy": rel(a["E_dis_Wh_m2"] + a["E_chg_Wh_m2"], b["E_dis_Wh_m2"] + b["E_chg_Wh_m2"]),
        "net_drawn": rel(a["E_net_drawn_Wh_m2"], b["E_net_drawn_Wh_m2"]),
        "complete": a["complete"] and b["complete"],
    }


def mean_std(values: Sequence[float]) -> tuple[float, float]:
    """Mean and population standard deviation (ddof = 0, as the paper's rows)."""
    v = np.asarray([x for x in values if math.isfinite(x)], dtype=float)
    if not v.size:
        return math.nan, math.nan
    return float(v.mean()), float(v.std(ddof=0))


def limits_metrics(res: Mapping[str, Any]) -> dict[str, float]:
    """Remark 2: ranges of the LMRG limits and their agreement with the MRG-simulated ones.

    The LMRG's limits are compared with the MRG's where the MRG found a limit below its probe
    current (elsewhere the true limit is only known to exceed the probe).
    """
    # the LMRG limits at the same states as the MRG probes (the state before each step)
    idx = np.searchsorted(res["lmrg_time"], res["mrg_time"])
    idx = np.clip(idx, 0, len(res["lmrg_time"]) - 1)
    out: dict[str, float] = {}
    for side in ("discharge", "charge"):
        lin = np.abs(res[f"lmrg_{side}_limit"][idx])
        nl = np.abs(res[f"mrg_{side}_limit"])
        ok = (nl < 0.999 * abs(res["probe"])) & np.isfinite(lin) & (nl > 0)
        rel = (lin[ok] - nl[ok]) / nl[ok]
        out[f"{side}_median_rel_err"] = float(np.median(rel)) if rel.size else math.nan
        out[f"{side}_p90_abs_rel_err"] = (
            float(np.percentile(np.abs(rel), 90)) if rel.size else math.nan
        )
        lim = np.abs(res[f"lmrg_{side}_limit"])
        lim = lim[np.isfinite(lim)]
        out[f"{side}_limit_min"] = float(lim.min()) if lim.size else math.nan
        out[f"{side}_limit_max"] = float(lim.max()) if lim.size else math.nan
        cap = np.abs(res[f"lmrg_{side}_power"])
        cap = cap[np.isfinite(cap)]
        out[f"{side}_power_min"] = float(cap.min()) if cap.size else math.nan
        out[f"{side}_power_max"] = float(cap.max()) if cap.size else math.nan
        out[f"{side}_n_compared"] = float(ok.sum())
    out["cpu_lmrg_per_step"] = float(res["cpu_lmrg_per_step"])
    return out
