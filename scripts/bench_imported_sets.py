"""Benchmark: step time of imported (spline) sets against their hand-written twins, in one run.

Usage::

    python scripts/bench_imported_sets.py

Each pair runs the same model (the hand-written set's default mesh and particle model,
isothermal) on the same +-3C pulse profile, interleaved; the figure is the best CPU time per
1 s ``model.step`` of 8 passes, so the ratio is what the spline material kind
(``MaterialKind.SPLINE``) costs against the analytic kinds on a shared machine.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from battery_env import DFN, params  # noqa: E402

PAIRS = (
    ("marquis2019", "pybamm_marquis2019"),
    ("chen2020", "pybamm_chen2020"),
    ("prada2013", "pybamm_prada2013"),
)


def main(passes: int = 8) -> None:
    print("| set (model) | analytic ms/step | spline ms/step | spline / analytic |")
    print("|---|---:|---:|---:|")
    for hand, imp in PAIRS:
        p = params.get(hand)
        profile = np.tile([1.0, 2.0, -1.0, 0.0, 3.0, -2.0], 50) * p.one_c
        kw = {"mesh": p.default_mesh, "particle": p.default_particle or "pade3"}
        models = {n: DFN(n, thermal=False, **kw) for n in (hand, imp)}
        best = dict.fromkeys(models, np.inf)
        for _ in range(passes):
            for name, model in models.items():
                state = model.initial_state(soc=0.6)
                t0 = time.process_time()
                for current in profile:
                    state, _ = model.step(state, current=float(current), dt=1.0)
                best[name] = min(best[name], (time.process_time() - t0) / len(profile) * 1e3)
        m = models[hand]
        label = f"{hand} ({m.mesh.n_n}/{m.mesh.n_s}/{m.mesh.n_p}, {type(m.particle).__name__})"
        print(f"| {label} | {best[hand]:.4f} | {best[imp]:.4f} | {best[imp] / best[hand]:.3f} |")


if __name__ == "__main__":
    main()
