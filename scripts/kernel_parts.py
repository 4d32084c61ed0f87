"""One compiled timing loop over the parts of a DFN Newton step, shared by the benchmarks.

:func:`make_parts` compiles the loop against a kernel module (this package's or a renamed
copy's, for side-by-side runs), :func:`probe` gives its arguments at a state 20 s into a 1C
discharge (the BDF2 step that follows), and :func:`part_costs` times the parts: CPU
microseconds per call, best of ``repeats`` runs of ``reps`` calls. Used by
``scripts/bench_scale.py`` (section ``kernel``), ``scripts/profile_kernel.py`` and
``scripts/ab_kernel_parts.py``.
"""

from __future__ import annotations

import importlib
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from numba import njit

#: The parts, in the order of the loop's ``which`` argument.
PARTS = (
    "assemble+jac",
    "assemble (residual only)",
    "band_lu",
    "band_solve",
    "band_solve_2",
    "_project_fluxes",
    "scalar_outputs",
    "shift_levels",
    "newton_step (whole)",
)


def _loop(k: Any, part: int) -> Callable:
    """The loop of one part, compiled with ``part`` a constant (no other part's code in it:
    one loop over every part with a run-time switch timed the assembly 1.2x slower)."""

    @njit
    def loop(y0, hist, gam, I, thermal, project, kd, od, reps):  # pragma: no cover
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
        out = np.empty(32)
        sw = np.empty(k.shift_work_size(kd))
        its = 0
        for _ in range(reps):
            if part == 0:
                k.assemble(y0[:nx], y0[nx:], I, hist, gam, thermal, kd, mw, R, W)
            elif part == 1:
                k._assemble(
                    y0[:nx], y0[nx:], I, hist, gam, thermal, kd, mw, R, W, False, np.empty((2, 0))
                )
            elif part == 2:
                for q in range(size):
                    Wf[q] = W[q]
                k.band_lu(abT, kl, ku, ipiv)
            elif part == 3:
                rb[:] = 1.0
                k.band_solve(abT, kl, ku, ipiv, rb)
            elif part == 4:
                rb[:] = 1.0
                rb2[:] = 2.0
                k.band_solve_2(abT, kl, ku, ipiv, rb, rb2)
            elif part == 5:
                yt[:] = y0
                k._project_fluxes(yt, kd, tmp3)
            elif part == 6:
                k.scalar_outputs(y0[:nx], y0[nx:], I, 1.0, od, out)
            elif part == 7:
                yt[:] = y0
                k.shift_levels(yt, kd, sw)
            else:
                yt[:] = y0
                its = k.newton_step(yt, hist, gam, I, thermal, kd, 1e-9, 12, project, sens)[1]
        return its

    return loop


def make_parts(k: Any) -> Callable:
    """The timing loops compiled against kernel module ``k`` (each on first use):
    ``parts(*probe, reps, which)`` calls part ``PARTS[which]`` ``reps`` times and returns the
    Newton iterations of the last ``newton_step`` (0 for the other parts). The LU is timed
    with the copy it factorises."""
    loops: dict[int, Callable] = {}

    def parts(*args: Any) -> int:
        *probe_args, reps, which = args
        if which not in loops:
            loops[which] = _loop(k, which)
        return loops[which](*probe_args, reps)

    return parts


def probe(pkg: str, params: str) -> tuple:
    """Arguments of the timing loop (up to ``reps``) for package ``pkg`` (``"battery_env"``
    or a renamed copy) and parameter set ``params``: the BDF2 step (dt = 1 s) after 20 s of
    1C from SOC 0.5."""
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
    return (y, hist, 2.0 / 3.0, model.one_c, bool(model.thermal), bool(eng.project), eng.kd, eng.od)


def part_costs(
    parts: Callable,
    args: tuple,
    which: Sequence[int] = range(len(PARTS)),
    reps: int = 2000,
    repeats: int = 5,
) -> tuple[dict[str, float], int]:
    """CPU us per call of each part ``PARTS[w]`` for ``w`` in ``which`` (best of ``repeats``
    runs of ``reps`` calls, the parts interleaved run by run), and the Newton iterations of
    ``newton_step`` at the probe (0 if it is not timed)."""
    for w in which:
        parts(*args, 1, w)  # compile
    best = {PARTS[w]: np.inf for w in which}
    its = 0
    for _ in range(repeats):
        for w in which:
            c0 = time.process_time()
            r = parts(*args, reps, w)
            best[PARTS[w]] = min(best[PARTS[w]], (time.process_time() - c0) / reps * 1e6)
            its = max(its, int(r))
    return best, its
