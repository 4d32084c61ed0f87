"""Benchmark: CPU seconds per simulated second of the governed pulse scenarios (paper Table I).

Usage::

    python scripts/bench_governors.py                      # the paper's pulse constraints
    python scripts/bench_governors.py --constraints paper  # all 15 constraints of the paper set

The paper's two motivating scenarios (Perez et al. 2015, Figs. 2-3, 6-7; Table I), 120 s each,
control step 1 s, horizon 5 s, on the paper cell (thermal):

- "3C charging": -201 A/m^2 pulses, 10 s on / 10 s off, from OCV 3.88 V (plating);
- "7C discharging": +469 A/m^2 pulses, 10 s on / 10 s off, from OCV 3.765 V (depletion).

For no governor, the MRG, the LMRG and the LMRG with the dense ``scipy.linalg.expm``
(``expm="dense"``, the reference its default Chebyshev action replaces), in one run side by
side: CPU time (``time.process_time``) per simulated second over the whole scenario (the whole
closed loop: policy, governor and the plant's step; the MRG's plant step is its own first trial
step, reused), the same over the control steps on which the governor was active (beta < 1 or,
for the LMRG, computed), the governor's trials per active step, and the minima of the plating
overpotential eta_sr(L_n) and the electrolyte concentration c_e(L). Each CPU figure is the best
of ``--passes`` runs (shared machines are noisy); ratios between rows are the robust result.
The ungoverned 7C run ends when the model leaves its domain (electrolyte depleted), so its
figure covers less time.

``--constraints active`` (default) enforces the set the paper's pulse runs used (fastDFN
``bisection_dfn_fnew.m``: c_e >= 150 mol/m^3 at both collectors, eta_sr >= 0);
``--constraints paper`` all of :func:`battery_env.constraints.paper`.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from battery_env import DFN, constraints  # noqa: E402
from governors import LMRG, MRG, simulate  # noqa: E402

SCENARIOS = {  # name: (initial OCV [V], pulse current [A/m^2], paper MRG, paper LMRG)
    "10 s 3C charging": (3.88, -201.0, 1.48, 0.34),
    "10 s 7C discharging": (3.765, 469.0, 2.16, 0.39),
}


def lmrg_dense(model, cs):
    return LMRG(model, cs, expm="dense")


def constraint_set(name: str):
    if name == "active":
        return constraints.paper().select("ce_x0_min", "ce_xL_min", "eta_sr_min")
    return constraints.paper()


def run(model, cs, ocv, amp, governor, duration, passes):
    """Best-of-``passes`` closed loop; returns the last trajectory and the best CPU figures."""
    s0 = model.initial_state(ocv=ocv)

    def ref(t, out):
        return amp if (t % 20.0) < 10.0 else 0.0

    best_all = best_active = np.inf
    traj = None
    for _ in range(passes):
        g = None if governor is None else governor(model, cs)
        traj = simulate(model, s0, ref, duration, governor=g)
        sim_s = traj.n_steps * 1.0
        best_all = min(best_all, traj.cpu_step.sum() / max(sim_s, 1.0))
        if governor is None:
            active = traj.i_ref != 0.0
        elif governor in (LMRG, lmrg_dense):
            active = np.ones(traj.n_steps, dtype=bool)
        else:
            active = traj.beta < 1.0
        if active.any():
            best_active = min(best_active, traj.cpu_step[active].sum() / active.sum())
    return traj, best_all, best_active


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--passes", type=int, default=3)
    ap.add_argument("--duration", type=int, default=120, help="simulated seconds per scenario")
    ap.add_argument("--constraints", choices=("active", "paper"), default="active")
    args = ap.parse_args(argv)
    model = DFN("paper", thermal=True)
    cs = constraint_set(args.constraints)
    model.step(model.initial_state(ocv=3.8), 1.0)  # load the compiled kernel
    governors = {"none": None, "MRG": MRG, "LMRG": LMRG, "LMRG (dense expm)": lmrg_dense}

    print(
        f"Paper cell (thermal), {args.duration} s per scenario, dt = 1 s, horizon 5 s, "
        f"constraints: {args.constraints} ({', '.join(cs.names)}); best of {args.passes}.\n"
    )
    print(
        "| scenario | governor | CPU s / sim s (all) | CPU s / sim s (active) | "
        "paper Table I | trials / active step | min eta_sr [V] | min c_e(L) [mol/m^3] | "
        "violations | note |"
    )
    print("|---|---|---:|---:|---:|---:|---:|---:|---|---|")
    ratios = {}
    for scen, (ocv, amp, p_mrg, p_lmrg) in SCENARIOS.items():
        for gname, gov in governors.items():
            traj, c_all, c_act = run(model, cs, ocv, amp, gov, args.duration, args.passes)
            ratios[scen, gname] = c_act
            paper = {"MRG": f"{p_mrg:.2f}", "LMRG": f"{p_lmrg:.2f}"}.get(gname, "")
            act = traj.beta < 1.0
            trials = (
                f"{traj.n_forward_sims[act].mean():.2f}"
                if gname == "MRG" and act.any()
                else ("0 (explicit)" if gname.startswith("LMRG") else "")
            )
            viol = ", ".join(traj.violations(cs)) or "none"
            note = "" if traj.error is None else f"model failed at t = {traj.n_steps} s"
            eta = traj.outputs["eta_sr"][1:].min() if traj.n_steps else np.nan
            ce = traj.outputs["ce_xL"][1:].min() if traj.n_steps else np.nan
            print(
                f"| {scen} | {gname} | {c_all:.4f} | {c_act:.4f} | {paper} | {trials} | "
                f"{eta:.4f} | {ce:.1f} | {viol} | {note} |"
            )
    print(
        "\nLMRG / MRG CPU per active second (paper: 23 % and 18 %): "
        + ", ".join(
            f"{scen}: {ratios[scen, 'LMRG'] / ratios[scen, 'MRG']:.0%}" for scen in SCENARIOS
        )
    )
    print(
        "LMRG dense expm / Chebyshev action, CPU per active second: "
        + ", ".join(
            f"{scen}: {ratios[scen, 'LMRG (dense expm)'] / ratios[scen, 'LMRG']:.2f}x"
            for scen in SCENARIOS
        )
    )
    print(
        "Targets (DESIGN.md, 2 cores): MRG <= 0.01, LMRG <= 0.002 CPU s per simulated second "
        "while active."
    )


if __name__ == "__main__":
    main()
