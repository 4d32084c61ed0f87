"""CPU cost per call of the compiled kernel's parts, old package copy against this one, in one
process (timings interleaved, best of several repeats): the measurement behind the kernel's
per-part optimisations.

Usage::

    PYTHONPATH=.:/tmp/old_x python scripts/ab_kernel_parts.py --old battery_env_main \
        [--params paper chen2020 marquis2019]
"""

from __future__ import annotations

import argparse
import importlib
import sys
import time
from pathlib import Path

import numpy as np
from numba import njit

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

NAMES = (
    "assemble+jac",
    "assemble (residual only)",
    "band_lu",
    "band_solve",
    "band_solve_2",
    "_project_fluxes",
    "newton_step (whole)",
)


def make_parts(k):
    """The timing loop compiled against kernel module ``k``."""

    @njit
    def parts(y0, hist, gam, I, thermal, project, kd, reps, which):  # pragma: no cover
        nx = hist.size
        N, Ne = kd.dims[0], kd.dims[1]
        kl, ku = kd.kl, kd.ku
        nb = y0.size - 1
        L = 2 * kl + ku + 1
        size = L * nb + 2 * nb + 1
        W = np.zeros(size)
        R = np.empty(y0.size)
        mw = np.zeros((14, max(N, Ne)))
        k.assemble(y0[:nx], y0[nx:], I, hist, gam, thermal, kd, mw, R, W)
        Wf = W.copy()
        ipiv = np.zeros(nb, dtype=np.int64)
        abT = Wf[: L * nb].reshape((nb, L))
        k.band_lu(abT, kl, ku, ipiv)
        rb = np.empty(nb)
        rb2 = np.empty(nb)
        tmp3 = np.empty(3)
        yt = y0.copy()
        sens = np.empty(y0.size)
        pu = np.empty((2, 0))
        for _ in range(reps):
            if which == 0:
                k._assemble(y0[:nx], y0[nx:], I, hist, gam, thermal, kd, mw, R, W, True, pu)
            elif which == 1:
                k._assemble(y0[:nx], y0[nx:], I, hist, gam, thermal, kd, mw, R, W, False, pu)
            elif which == 2:
                for q in range(size):
                    Wf[q] = W[q]
                k.band_lu(abT, kl, ku, ipiv)
            elif which == 3:
                rb[:] = 1.0
                k.band_solve(abT, kl, ku, ipiv, rb)
            elif which == 4:
                rb[:] = 1.0
                rb2[:] = 2.0
                k.band_solve_2(abT, kl, ku, ipiv, rb, rb2)
            elif which == 5:
                yt[:] = y0
                k._project_fluxes(yt, kd, tmp3)
            else:
                yt[:] = y0
                k.newton_step(yt, hist, gam, I, thermal, kd, 1e-9, 12, project, sens)
        return 0

    return parts


def probe(pkg, params: str):
    """Arguments of the timing loop at a state 20 s into a 1C discharge."""
    DFN = importlib.import_module(pkg).DFN
    k = importlib.import_module(pkg + ".model.kernel")
    model = DFN(params)
    s = model.initial_state(soc=0.5)
    for _ in range(20):
        s, _ = model.step(s, model.one_c, 1.0)
    y = np.empty(model.n)
    hist = np.empty(model.nx)
    k.bdf_guess(s.x, s.x_prev, s.z, s.z_prev, np.zeros(0), 4 / 3, 1 / 3, 1.0, True, 0.0, y, hist)
    eng = model._engine
    return (y, hist, 2.0 / 3.0, model.one_c, bool(model.thermal), bool(eng.project), eng.kd)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--old", required=True, help="importable name of the old package copy")
    ap.add_argument("--params", nargs="+", default=["paper", "chen2020", "marquis2019"])
    ap.add_argument("--reps", type=int, default=2000)
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--parts", nargs="+", type=int, default=list(range(len(NAMES))))
    args = ap.parse_args(argv)
    pkgs = {"old": args.old, "new": "battery_env"}
    loops = {
        tag: make_parts(importlib.import_module(p + ".model.kernel")) for tag, p in pkgs.items()
    }
    for params in args.params:
        pr = {tag: probe(p, params) for tag, p in pkgs.items()}
        best = {(t, w): np.inf for t in pkgs for w in args.parts}
        for t in pkgs:
            for w in args.parts:
                loops[t](*pr[t], 1, w)
        for _ in range(args.repeats):
            for w in args.parts:
                for t in pkgs:
                    c0 = time.process_time()
                    loops[t](*pr[t], args.reps, w)
                    dt = (time.process_time() - c0) / args.reps * 1e6
                    best[t, w] = min(best[t, w], dt)
        print(f"\n{params}: CPU us per call (best of {args.repeats} x {args.reps})")
        print("| part | old | new | new/old |\n|---|---:|---:|---:|")
        for w in args.parts:
            o, n = best["old", w], best["new", w]
            print(f"| {NAMES[w]} | {o:.2f} | {n:.2f} | {n / o:.3f} |")


if __name__ == "__main__":
    main()
