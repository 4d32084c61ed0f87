"""Where the time of a DFN step goes: counts per Newton step and CPU cost per part.

Two measurements on the same trajectory (the scale benchmark's: N cells from SOC 0.5, per-cell
currents uniform in [-1, 1] C, new every 10 steps, 1 s steps; ``--every 1`` for a jump every
step, ``--c-range -3 0`` for the FastCharge env's charging currents):

1. *Counts*: the Newton kernel run as Python (``newton_step_ws.py_func``) with counting
   wrappers around its compiled parts, so every call of the residual assembly (with and
   without the Jacobian), the banded LU, the band solve (one or two right-hand sides), the
   flux projection and the jump predictor's level shift (``shift_levels``, called by
   ``DFN._bdf_step`` after a current change) is counted per step. The kernel's arithmetic
   is that of the compiled one (the parts are the compiled functions), so the counts are
   those of the compiled step.
2. *Costs*: CPU microseconds of one call of each part, compiled, at a state of the
   trajectory (best of a few repeats); the product gives the step's budget, next to the
   measured CPU time of one whole compiled ``newton_step``, one ``DFN.step`` (the Python
   layer around it) and one batched cell-step.

Usage::

    PYTHONPATH=. python scripts/profile_kernel.py [--params paper] [--steps 60] [--every 1]
"""

from __future__ import annotations

import argparse
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from battery_env import DFN, BatchDFN, constraints  # noqa: E402
from battery_env.model import kernel as _k  # noqa: E402

_PARTS = (
    "_assemble",
    "band_lu",
    "band_solve",
    "band_solve_2",
    "_project_fluxes_pu",
    "shift_levels",
)


def count_calls(
    model: DFN, n_steps: int, seed: int = 0, every: int = 10, c_range=(-1.0, 1.0)
) -> tuple[Counter, int]:
    """Calls of each kernel part over ``n_steps`` 1 s steps of one cell (Python-run Newton),
    the current uniform in ``c_range`` C, new every ``every`` steps."""
    counts: Counter = Counter()
    saved = {name: getattr(_k, name) for name in _PARTS}

    def wrap(name, fn):
        def counted(*a):
            if name == "_assemble":
                counts["assemble+jac" if a[10] else "assemble (residual only)"] += 1
            else:
                counts[name] += 1
            return fn(*a)

        return counted

    eng = model._engine
    orig_call = _k.newton_call

    def py_newton(y, hist, gam, I, thermal, tol, max_iter, project, sens, *kd):
        counts["newton_step"] += 1
        kdt = _k.KernelData(*kd)
        nf, ni = _k.newton_work_size(kdt)
        fw, iw = np.empty(nf), np.empty(ni, dtype=np.int64)
        r = _k.newton_step_ws.py_func(
            y, hist, gam, I, thermal, kdt, tol, max_iter, project, sens, fw, iw
        )
        counts["iterations"] += r[1]
        return r

    rng = np.random.default_rng(seed)
    s = model.initial_state(soc=0.5)
    try:
        for name, fn in saved.items():
            _k.__dict__[name] = wrap(name, fn)
        _k.newton_call = py_newton
        import battery_env.model.compiled as _c

        _c._k.newton_call = py_newton
        cur = 0.0
        for k in range(n_steps):
            if k % every == 0:
                cur = float(rng.uniform(*c_range)) * model.one_c
            s, _ = model.step(s, cur, 1.0)
    finally:
        for name, fn in saved.items():
            _k.__dict__[name] = fn
        _k.newton_call = orig_call
    del eng
    return counts, n_steps


def part_costs(params: str, reps: int = 2000) -> dict[str, float]:
    """CPU us of one call of each compiled part at a state 20 s into a 1C discharge
    (``scripts/kernel_parts.py``; the flux projection under its counted name)."""
    sys.path.insert(0, str(ROOT / "scripts"))
    from kernel_parts import make_parts, probe
    from kernel_parts import part_costs as _costs

    best, _ = _costs(make_parts(_k), probe("battery_env", params), reps=reps)
    best["_project_fluxes_pu"] = best.pop("_project_fluxes")
    return best


def layer_costs(
    params: str, n_cells: int, steps: int, every: int = 10, c_range=(-1.0, 1.0)
) -> dict[str, float]:
    """CPU us per cell-step: DFN.step (+ margins) in a loop, and BatchDFN.step (+ margins),
    currents uniform in ``c_range`` C, new every ``every`` steps."""
    model = DFN(params)
    cs = constraints.default_for(model.params)
    rng = np.random.default_rng(0)
    blocks = rng.uniform(*c_range, (steps // every + 1, n_cells))
    sched = np.repeat(blocks, every, axis=0)[:steps]
    sched = sched * model.one_c
    res = {}
    s0 = model.initial_state(soc=0.5)
    states = [s0] * n_cells
    c0 = time.process_time()
    for k in range(steps):
        for i in range(n_cells):
            states[i], out = model.step(states[i], float(sched[k, i]), 1.0)
    res["DFN.step (loop)"] = (time.process_time() - c0) / (steps * n_cells) * 1e6
    states = [s0] * n_cells
    c0 = time.process_time()
    for k in range(steps):
        for i in range(n_cells):
            states[i], out = model.step(states[i], float(sched[k, i]), 1.0)
            cs.margins(out)
    res["DFN.step + margins (loop)"] = (time.process_time() - c0) / (steps * n_cells) * 1e6
    bm = BatchDFN(params, n_cells, threads=1)
    bs = bm.initial_state(soc=0.5)
    bm.step(bs, sched[0], 1.0)
    c0 = time.process_time()
    for k in range(steps):
        bs, out = bm.step(bs, sched[k], 1.0)
        cs.margins_batch(out)
    res[f"BatchDFN.step + margins_batch (N={n_cells}, 1 thread)"] = (
        (time.process_time() - c0) / (steps * n_cells) * 1e6
    )
    return res


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--params", default="paper")
    ap.add_argument("--steps", type=int, default=60)
    ap.add_argument("--n", type=int, default=64, help="cells of the layer measurement")
    ap.add_argument("--every", type=int, default=10, help="steps between current changes")
    ap.add_argument("--c-range", nargs=2, type=float, default=[-1.0, 1.0], help="C-rates")
    args = ap.parse_args(argv)
    if args.every < 1:
        raise SystemExit("--every must be >= 1")
    model = DFN(args.params)
    costs = part_costs(args.params)
    counts, n = count_calls(DFN(args.params), args.steps, every=args.every, c_range=args.c_range)
    print(
        f"{args.params}: n = {model.n} unknowns, kl = {model._engine.kd.kl}, "
        f"ku = {model._engine.kd.ku}, thermal = {model.thermal}"
    )
    print("| part | calls per step | CPU us per call | us per step |")
    print("|---|---:|---:|---:|")
    total = 0.0
    for name in ("assemble+jac", "assemble (residual only)", "band_lu", "band_solve",
                 "band_solve_2", "_project_fluxes_pu", "shift_levels"):  # fmt: skip
        c = counts[name] / n
        us = costs[name]
        total += c * us
        print(f"| {name} | {c:.2f} | {us:.2f} | {c * us:.1f} |")
    print(f"| scalar_outputs | 1 | {costs['scalar_outputs']:.2f} | {costs['scalar_outputs']:.1f} |")
    print(f"| sum of parts | | | {total + costs['scalar_outputs']:.1f} |")
    print(f"| newton_step at the probe state | | | {costs['newton_step (whole)']:.1f} |")
    print(
        f"Newton iterations per step: {counts['iterations'] / n:.2f}, "
        f"newton_step calls per step: {counts['newton_step'] / n:.2f}"
    )
    for k, v in layer_costs(args.params, args.n, args.steps, args.every, args.c_range).items():
        print(f"{k}: {v:.1f} CPU us per cell-step")


if __name__ == "__main__":
    main()
