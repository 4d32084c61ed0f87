"""What of a batched step runs outside the threaded kernel, and how evenly the threads share it.

In CPU time of this process (the machine is shared: wall times are not the work), for the
scale benchmark's trajectory (N cells from SOC 0.5, per-cell currents uniform in [-1, 1] C,
new every ``--every`` steps, 1 s steps, margins computed):

1. *Serial fraction* (1 thread): CPU us per cell-step of ``BatchDFN.step`` +
   ``ConstraintSet.margins_batch``, split into the compiled kernel call and the Python
   around it (argument checks, allocation, state and output objects, margins). The Python
   part does not run in the threads, so Amdahl's law bounds the speed-up on ``k`` threads
   by ``1 / (s + (1 - s) / k)`` for the serial fraction ``s``.
2. *Inside the kernel, outside the Newton*: the same kernel compiled with the Newton solve
   replaced by a stub (the BDF guess, the jump predictor's level shift, the outputs, the
   row copies and the per-cell data views stay), CPU us per cell-step.
3. *Thread balance* (``--threads`` > 1): the CPU seconds of each thread of the process over
   the run (``/proc/self/task``). With a static split the busiest thread's CPU is the
   call's critical path; ``balance = mean / max`` over the threads that worked (1.0: even).
   ``--skew`` puts the current jumps on the first half of the cells only (the second half
   at a constant current): the kind of uneven load a static split hands to one thread.

With ``--old MODULE`` (a renamed copy of main's package, see ``scripts/speed_compare.py``)
both run in this process, interleaved round by round.

    PYTHONPATH=.:/tmp/old python scripts/profile_batch_overhead.py --old battery_env_main \\
        --n 64 256 --threads 2 [--skew]
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
import time
import types
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
os.environ.setdefault("OMP_WAIT_POLICY", "passive")

from numba import njit  # noqa: E402


def _thread_cpu() -> dict[str, float]:
    """CPU seconds (user + system) of every thread of this process."""
    tick = os.sysconf("SC_CLK_TCK")
    out = {}
    for t in os.listdir("/proc/self/task"):
        try:
            with open(f"/proc/self/task/{t}/stat") as f:
                fields = f.read().rsplit(")", 1)[1].split()
        except OSError:  # pragma: no cover - a thread that just ended
            continue
        out[t] = (int(fields[11]) + int(fields[12])) / tick
    return out


class _KernelClock:
    """Sums the CPU time of a package's compiled batch kernel calls."""

    def __init__(self, kb) -> None:
        self.total = 0.0
        for name in ("batch_step", "batch_step_serial"):
            setattr(kb, name, self._wrap(getattr(kb, name)))

    def _wrap(self, f):
        def timed(*a):
            c = time.process_time()
            r = f(*a)
            self.total += time.process_time() - c
            return r

        timed.py_func = f.py_func
        timed.inner = f
        return timed


def _stub_kernel(kb, K):
    """The serial batch kernel of module ``kb`` with the Newton solve a stub (its guess
    accepted as the solution): everything else of a cell's step as compiled."""
    fake = types.ModuleType("kernel_stub")
    fake.__dict__.update({k: v for k, v in K.__dict__.items() if not k.startswith("__")})

    @njit
    def stub(y, hist, gam, I, thermal, kd, tol, max_iter, project, sens, fw, iw):
        fw[0] = y[0]
        return 0, 1, -1, 0.0

    fake.newton_step_ws = stub

    def remake(fn, g):
        return types.FunctionType(fn.__code__, g, fn.__name__, fn.__defaults__, fn.__closure__)

    g = dict(kb.__dict__)
    g["_k"] = fake
    g["_cell_step"] = njit(error_model="numpy")(remake(kb._cell_step.py_func, g))
    return njit(error_model="numpy")(remake(kb.batch_step.inner.py_func, g))


def _schedule(n: int, one_c: float, steps: int, every: int, skew: bool) -> np.ndarray:
    rng = np.random.default_rng(0)
    blocks = rng.uniform(-1.0, 1.0, size=(steps // every + 1, n)) * one_c
    sched = np.repeat(blocks, every, axis=0)[:steps]
    if skew:  # jumps every step on the first half, a constant current on the second
        sched[:, : n // 2] = rng.uniform(-2.0, 2.0, size=(steps, n // 2)) * one_c
        sched[:, n // 2 :] = 0.5 * one_c
    return np.ascontiguousarray(sched)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--old", default=None, help="importable name of the old package copy")
    ap.add_argument("--params", default="paper")
    ap.add_argument("--n", nargs="+", type=int, default=[64, 256])
    ap.add_argument("--threads", type=int, default=2, help="threads of the balance rows")
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--every", type=int, default=10, help="steps between current changes")
    ap.add_argument("--skew", action="store_true", help="uneven load (see the docstring)")
    args = ap.parse_args(argv)
    names = ["battery_env"] + ([args.old] if args.old else [])
    pkgs = {p: importlib.import_module(p) for p in names}
    kbs = {p: importlib.import_module(f"{p}.model.kernel_batch") for p in names}
    clocks = {p: _KernelClock(kbs[p]) for p in names}
    stubs = {p: _stub_kernel(kbs[p], importlib.import_module(f"{p}.model.kernel")) for p in names}
    print(f"load average at the start: {os.getloadavg()}")
    print("| N | package | CPU us/cell-step | kernel | Python outside | serial fraction "
          "| Amdahl bound, 2 threads | kernel with a stub Newton |")  # fmt: skip
    print("|---:|---|---:|---:|---:|---:|---:|---:|")
    for n in args.n:
        runs = {}
        for p, pkg in pkgs.items():
            bm = pkg.BatchDFN(args.params, n, threads=1)
            cs = pkg.constraints.default_for(bm.params)
            sched = _schedule(n, float(bm.one_c[0]), args.steps, args.every, args.skew)
            bs0 = bm.initial_state(soc=0.5)
            bm.step(bs0, sched[0], 1.0)  # warm-up

            def run(bm=bm, cs=cs, sched=sched, bs0=bs0):
                bs = bs0
                for k in range(args.steps):
                    bs, out = bm.step(bs, sched[k], 1.0)
                    cs.margins_batch(out)
                return bs

            runs[p] = (run, bm, sched)
            kb = kbs[p]
            saved = kb.batch_step_serial
            kb.batch_step_serial = stubs[p]
            try:
                run()  # compiles the stub kernel (once)
            finally:
                kb.batch_step_serial = saved
        tot = {p: [] for p in names}
        ker = {p: [] for p in names}
        stub = {p: [] for p in names}
        for _ in range(args.rounds):
            for p in names:
                run, bm, sched = runs[p]
                k0 = clocks[p].total
                c0 = time.process_time()
                run()
                tot[p].append(time.process_time() - c0)
                ker[p].append(clocks[p].total - k0)
                kb = kbs[p]
                saved = kb.batch_step_serial
                kb.batch_step_serial = stubs[p]
                try:
                    c0 = time.process_time()
                    run()
                    stub[p].append(time.process_time() - c0)
                finally:
                    kb.batch_step_serial = saved
        cs_n = n * args.steps
        for p in names:
            t = np.median(tot[p]) / cs_n * 1e6
            k = np.median(ker[p]) / cs_n * 1e6
            s = (t - k) / t
            st = np.median(stub[p]) / cs_n * 1e6 - (t - k)  # the stub run's kernel part
            print(f"| {n} | {p} | {t:.1f} | {k:.1f} | {t - k:.2f} | {100 * s:.1f} % "
                  f"| {1 / (s + (1 - s) / 2):.2f}x | {st:.2f} |", flush=True)  # fmt: skip
    if args.threads > 1:
        print()
        print(f"Thread balance, {args.threads} threads{' (skewed load)' if args.skew else ''}:")
        print("| N | package | CPU us/cell-step | per-thread CPU s | balance (mean / max) |")
        print("|---:|---|---:|---|---:|")
        for n in args.n:
            for p, pkg in pkgs.items():
                bm = pkg.BatchDFN(args.params, n, threads=args.threads)
                sched = _schedule(n, float(bm.one_c[0]), args.steps, args.every, args.skew)
                bs0 = bm.initial_state(soc=0.5)
                bm.step(bs0, sched[0], 1.0)
                a = _thread_cpu()
                c0 = time.process_time()
                for _ in range(args.rounds):
                    bs = bs0
                    for k in range(args.steps):
                        bs, _ = bm.step(bs, sched[k], 1.0)
                cpu = time.process_time() - c0
                b = _thread_cpu()
                per = sorted((b[t] - a.get(t, 0.0) for t in b), reverse=True)
                busy = [x for x in per if x > 0.02 * max(per[0], 1e-9)][: args.threads]
                bal = float(np.mean(busy) / max(busy)) if busy else float("nan")
                shown = ", ".join(f"{x:.2f}" for x in busy)
                print(f"| {n} | {p} | {cpu / (n * args.steps * args.rounds) * 1e6:.1f} "
                      f"| {shown} | {bal:.3f} |", flush=True)  # fmt: skip
    print(f"load average at the end: {os.getloadavg()}")


if __name__ == "__main__":
    main()
