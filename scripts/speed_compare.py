"""Old against new batched model, side by side in one process: a speed-up's ratio and bits.

The old code is a copy of another checkout's package under another name (so both import in
one process); every round alternates old and new on the same work (the scale benchmark's
trajectory: N cells from SOC 0.5, per-cell currents uniform in [-1, 1] C, new every 10
steps, 1 s steps, margins computed), and the ratio is the median over rounds of the
per-round ratios of CPU time (and of wall time). The trajectories are also compared bit for
bit (outputs, states and sensitivities after every step); when they differ (a change that
moves result bits), the largest voltage and relative state differences are printed instead.
``--every 1`` gives a current jump every step (the native FastCharge env's load, with
``--c-range -3 0``), ``--every 10`` (default) the scale benchmark's schedule.

Usage::

    rm -rf /tmp/old && mkdir /tmp/old && cp -r /work/main/battery_env /tmp/old/battery_env_main
    sed -i -E 's/(from|import) battery_env([. ])/\\1 battery_env_main\\2/g' \\
        $(grep -rl battery_env /tmp/old/battery_env_main --include=*.py)
    PYTHONPATH=.:/tmp/old python scripts/speed_compare.py --old battery_env_main \\
        --n 64 256 --threads 1 2 [--every 1] [--c-range -3 0]
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
os.environ.setdefault("OMP_WAIT_POLICY", "passive")

import battery_env as new_pkg  # noqa: E402
from battery_env.model.outputs import SCALAR_OUTPUTS  # noqa: E402


def _runner(pkg, params: str, n: int, threads: int, schedule: np.ndarray):
    bm = pkg.BatchDFN(params, n, threads=threads)
    cs = pkg.constraints.default_for(bm.params)
    bs0 = bm.initial_state(soc=0.5)

    def run(steps: int, record: bool = False) -> list:
        bs = bs0
        rec = []
        for k in range(steps):
            bs, out = bm.step(bs, schedule[k], 1.0)
            m = cs.margins_batch(out)
            if record:
                rec.append((out.matrix.copy(), bs.x.copy(), bs.z.copy(), bs.sens.copy(), m))
        return rec

    run(2)  # warm-up (compiles on a cold cache)
    return run


def _same(a: list, b: list, v_pos: int) -> str:
    """``True`` when bit-identical, else the largest |dV| and the largest difference of a
    differential state relative to its largest magnitude on the trajectory."""
    if all(
        np.array_equal(x.view(np.int64), y.view(np.int64))
        for ra, rb in zip(a, b, strict=True)
        for x, y in zip(ra, rb, strict=True)
    ):
        return "True"
    dv = max(
        float(np.max(np.abs(ra[0][v_pos] - rb[0][v_pos]))) for ra, rb in zip(a, b, strict=True)
    )
    xa = np.array([r[1] for r in a])
    xb = np.array([r[1] for r in b])
    scale = np.maximum(np.abs(xa).max(axis=(0, 1)), 1e-300)  # each state's largest magnitude
    dx = float(np.max(np.abs(xa - xb) / scale))
    return f"no: max dV {dv:.1e} V, max rel dx {dx:.1e}"


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--old", required=True, help="importable name of the old package copy")
    ap.add_argument("--params", default="paper")
    ap.add_argument("--n", nargs="+", type=int, default=[64, 256])
    ap.add_argument("--threads", nargs="+", type=int, default=[1, 2])
    ap.add_argument("--steps", type=int, default=40)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--every", type=int, default=10, help="steps between current changes")
    ap.add_argument("--c-range", nargs=2, type=float, default=[-1.0, 1.0], help="C-rates")
    args = ap.parse_args(argv)
    if args.every < 1:
        raise SystemExit("--every must be >= 1")
    old_pkg = importlib.import_module(args.old)
    one_c = new_pkg.DFN(args.params).one_c
    v_pos = list(SCALAR_OUTPUTS).index("voltage")
    print(f"load average at the start: {os.getloadavg()}; currents in {args.c_range} C, new "
          f"every {args.every} steps")  # fmt: skip
    print("| N | threads | old CPU us/cell-step | new CPU us/cell-step | CPU ratio | wall ratio "
          "| old cell-steps/s (wall) | new cell-steps/s (wall) | bit-identical |")  # fmt: skip
    print("|---:|---:|---:|---:|---:|---:|---:|---:|---|", flush=True)
    for n in args.n:
        rng = np.random.default_rng(0)
        lo, hi = args.c_range
        blocks = rng.uniform(lo, hi, size=(args.steps // args.every + 1, n)) * one_c
        sched = np.repeat(blocks, args.every, axis=0)[: args.steps]
        for t in args.threads:
            old = _runner(old_pkg, args.params, n, t, sched)
            new = _runner(new_pkg, args.params, n, t, sched)
            same = _same(old(args.steps, True), new(args.steps, True), v_pos)
            oc, nc, ow, nw = [], [], [], []
            for _ in range(args.repeats):
                for run, cl, wl in ((old, oc, ow), (new, nc, nw)):
                    w0, c0 = time.perf_counter(), time.process_time()
                    run(args.steps)
                    wl.append(time.perf_counter() - w0)
                    cl.append(time.process_time() - c0)
            oc, nc, ow, nw = map(np.array, (oc, nc, ow, nw))
            cs = n * args.steps
            print(
                f"| {n} | {t} | {np.median(oc) / cs * 1e6:.1f} | {np.median(nc) / cs * 1e6:.1f} "
                f"| {np.median(oc / nc):.3f} | {np.median(ow / nw):.3f} "
                f"| {cs / np.median(ow):,.0f} | {cs / np.median(nw):,.0f} | {same} |",
                flush=True,
            )
    print(f"load average at the end: {os.getloadavg()}")


if __name__ == "__main__":
    main()
