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
side: the Table I cost, **CPU s per simulated s while the governor is active** (the definition of
:mod:`governors.paper.metrics`, shared with the paper reproduction and the README: closed-loop
process time over the control steps on which the governor is active, MRG beta < 1, LMRG every
step, divided by their simulated time; for no governor, the pulse steps), the **whole-run
average** (the same CPU time over every step), the governor's trials per active step, and the
minima of the plating overpotential eta_s(L-) and the electrolyte concentration c_e(0+). Each
CPU figure is the best of ``--passes`` runs (shared machines are noisy); ratios between rows
are the robust result. The ungoverned 7C run ends when the model leaves its domain
(electrolyte depleted), so its figure covers less time.

``--constraints active`` (default) enforces the set the authors' pulse scripts enforced
(c_e >= 150 mol/m^3 at both collectors, eta_s(L-) >= 0); ``--constraints paper`` all of
:func:`battery_env.constraints.paper`.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from battery_env import DFN  # noqa: E402
from governors import LMRG, MRG, simulate  # noqa: E402
from governors.paper import paper_numbers as PN  # noqa: E402
from governors.paper.metrics import TABLE_I_COST, cpu_per_sim_s  # noqa: E402
from governors.paper.report import TABLE_I_SCENARIOS  # noqa: E402
from governors.paper.runs import PULSE_SCENARIOS  # noqa: E402
from governors.paper.runs import constraint_set as paper_constraint_set  # noqa: E402


def _scenarios(one_c: float) -> dict[str, tuple[float, float, dict[str, float]]]:
    """Table I row -> (initial OCV [V], pulse current [A/m^2], the paper's Table I entries)."""
    out = {}
    for sc, key in TABLE_I_SCENARIOS:
        ocv, c_rate = PULSE_SCENARIOS[sc]
        out[key] = (ocv, c_rate * one_c, PN.TABLE_I[key])
    return out


def lmrg_dense(model, cs):
    return LMRG(model, cs, expm="dense")


def constraint_set(name: str):
    return paper_constraint_set("scenario" if name == "active" else "paper")


def run(model, cs, ocv, amp, governor, duration, passes):
    """Best-of-``passes`` closed loop; returns the last trajectory and the best CPU figures."""
    s0 = model.initial_state(ocv=ocv)

    def ref(t, out):
        return amp if (t % 20.0) < 10.0 else 0.0

    kind = "none" if governor is None else ("lmrg" if governor in (LMRG, lmrg_dense) else "mrg")
    best_all = best_active = np.inf
    traj = None
    for _ in range(passes):
        g = None if governor is None else governor(model, cs)
        traj = simulate(model, s0, ref, duration, governor=g)
        c_all, c_act = cpu_per_sim_s(
            {"cpu_step": traj.cpu_step, "beta": traj.beta, "i_ref": traj.i_ref}, kind
        )
        best_all = min(best_all, c_all)
        if np.isfinite(c_act):
            best_active = min(best_active, c_act)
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
        f"| scenario | governor | {TABLE_I_COST} | whole-run average | "
        "paper Table I | trials / active step | min eta_s(L-) [V] | min c_e(0+) [mol/m^3] | "
        "violations | note |"
    )
    print("|---|---|---:|---:|---:|---:|---:|---:|---|---|")
    ratios = {}
    scenarios = _scenarios(model.one_c)
    for scen, (ocv, amp, paper_t1) in scenarios.items():
        for gname, gov in governors.items():
            traj, c_all, c_act = run(model, cs, ocv, amp, gov, args.duration, args.passes)
            ratios[scen, gname] = c_act
            paper = f"{paper_t1[gname]:.2f}" if gname in ("MRG", "LMRG") else ""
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
                f"| {scen} | {gname} | {c_act:.4f} | {c_all:.4f} | {paper} | {trials} | "
                f"{eta:.4f} | {ce:.1f} | {viol} | {note} |"
            )
    print(
        "\nLMRG / MRG, "
        + TABLE_I_COST
        + " (paper: "
        + " and ".join(f"{p[2]['LMRG_share_pct']:g} %" for p in scenarios.values())
        + "): "
        + ", ".join(
            f"{scen}: {ratios[scen, 'LMRG'] / ratios[scen, 'MRG']:.0%}" for scen in scenarios
        )
    )
    print(
        "LMRG dense expm / Chebyshev action, "
        + TABLE_I_COST
        + ": "
        + ", ".join(
            f"{scen}: {ratios[scen, 'LMRG (dense expm)'] / ratios[scen, 'LMRG']:.2f}x"
            for scen in scenarios
        )
    )
    print(
        "Targets (DESIGN.md, 2 cores): MRG <= 0.01, LMRG <= 0.002 CPU s per simulated second "
        "while active."
    )


if __name__ == "__main__":
    main()
