"""Where a native vector env step goes: the batched kernel against the Python around it.

Steps ``FastCharge-v0`` cells with random actions (episodes end and autoreset within the
run), side by side in one process, interleaved round by round:

- ``new``: this package's native vector env (``FastChargeVectorEnv``);
- ``old``: the same class from another copy of the package (``--old MODULE``, a renamed copy
  of main; see the README, "How to compare a kernel change with main in one process");
- ``sync``: Gymnasium's ``SyncVectorEnv`` of ``gym.make`` envs.

For the native envs the compiled kernel calls are timed (``kernel_batch.batch_step`` and
``batch_step_serial`` wrapped), so each row splits the wall time per cell-step into the
kernel and everything else (the env's Python, ``BatchDFN.step``'s wrapper, resets, the
single-model steps of failing cells), and the same in CPU time of the process (``CPU``,
``CPU kernel``, ``CPU rest``: the work, whatever share of a shared machine the run got;
the rest is what runs outside the threads, its share of the CPU the serial fraction).
Observations, rewards and flags of every implementation are checked identical step by step.

    PYTHONPATH=.:/tmp/old python scripts/bench_vector_overhead.py --old battery_env_main \\
        --n 64 256 --threads 1 2
"""

from __future__ import annotations

import argparse
import importlib
import os
import statistics
import time
from typing import Any

os.environ.setdefault("OMP_WAIT_POLICY", "passive")

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402

import battery_env  # noqa: E402, F401  (registers the ids)

ENV_KW: dict[str, Any] = {"initial_soc": (0.3, 0.5), "target_soc": 0.55}


class _Timer:
    """Wraps a module's compiled batch kernels and sums their wall time."""

    def __init__(self, module: Any) -> None:
        self.total = 0.0
        self.cpu = 0.0
        for name in ("batch_step", "batch_step_serial"):
            f = getattr(module, name)
            setattr(module, name, self._wrap(f))

    def _wrap(self, f):
        def timed(*args):
            t, c = time.perf_counter(), time.process_time()
            r = f(*args)
            self.total += time.perf_counter() - t
            self.cpu += time.process_time() - c
            return r

        return timed


def _native(pkg: str, n: int, threads: int):
    vec = importlib.import_module(f"{pkg}.envs.vector")
    return vec.FastChargeVectorEnv(n, max_episode_steps=3600, batch_threads=threads, **ENV_KW)


def _ratio(res: dict, a: str, b: str, rest: bool = False) -> float:
    """Median over rounds of a's time over b's (wall, or wall minus kernel with ``rest``)."""
    rs = []
    for (wa, ka), (wb, kb) in zip(res[a], res[b], strict=True):
        rs.append((wa - ka) / (wb - kb) if rest else wa / wb)
    return statistics.median(rs)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--old", default=None, help="module name of the old package copy")
    ap.add_argument("--n", type=int, nargs="+", default=[64, 256])
    ap.add_argument("--threads", type=int, nargs="+", default=[1])
    ap.add_argument("--steps", type=int, default=40)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--no-sync", action="store_true", help="skip SyncVectorEnv")
    ap.add_argument(
        "--soc",
        type=float,
        nargs=3,
        default=None,
        metavar=("LO", "HI", "TARGET"),
        help="start SOC range and target (default 0.3 0.5 0.55; e.g. 0.53 0.545 0.55 for "
        "episodes of a few dozen steps, many ends and autoresets per step)",
    )
    args = ap.parse_args(argv)
    if args.soc is not None:
        lo, hi, target = args.soc
        ENV_KW.update(initial_soc=(lo, hi), target_soc=target)
    pkgs = ["battery_env"] + ([args.old] if args.old else [])
    timers = {p: _Timer(importlib.import_module(f"{p}.model.kernel_batch")) for p in pkgs}
    print("| N | threads | impl | us per cell-step | kernel | rest | vs sync | rest: old / new "
          "| CPU us | CPU kernel | CPU rest |")  # fmt: skip
    print("|---:|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|")
    for n in args.n:
        for th in args.threads:
            rng = np.random.default_rng(0)
            acts = [rng.uniform(-1, 1, (n, 1)).astype(np.float32) for _ in range(args.steps)]
            envs = {("new" if p == "battery_env" else "old"): (p, _native(p, n, th)) for p in pkgs}
            if not args.no_sync:
                sync = gym.make_vec(
                    "battery_env/FastCharge-v0", num_envs=n, vectorization_mode="sync", **ENV_KW
                )
                envs["sync"] = (None, sync)
            res: dict[str, list[tuple[float, float]]] = {k: [] for k in envs}
            cpu: dict[str, list[tuple[float, float]]] = {k: [] for k in envs}
            for _ in range(args.rounds):
                trajs = {}
                for name, (pkg, env) in envs.items():
                    env.reset(seed=0)
                    env.step(acts[0])  # warm-up (first call compiles / loads)
                    env.reset(seed=0)
                    k0 = timers[pkg].total if pkg else 0.0
                    kc0 = timers[pkg].cpu if pkg else 0.0
                    t0, c0 = time.perf_counter(), time.process_time()
                    traj = [env.step(a)[:4] for a in acts]
                    wall = time.perf_counter() - t0
                    used = time.process_time() - c0
                    kern = (timers[pkg].total - k0) if pkg else float("nan")
                    res[name].append((wall, kern))
                    cpu[name].append((used, (timers[pkg].cpu - kc0) if pkg else float("nan")))
                    trajs[name] = traj
                ref = trajs["new"]
                for name, traj in trajs.items():
                    for x, y in zip(ref, traj, strict=True):
                        if not all(np.array_equal(a, b) for a, b in zip(x, y, strict=True)):
                            raise SystemExit(f"N={n}: {name} differs from new")
                ends = sum(int((te | tr).sum()) for _, _, te, tr in ref)
            cs = n * args.steps
            med = {
                k: (
                    statistics.median(w for w, _ in v) / cs * 1e6,
                    statistics.median(kk for _, kk in v) / cs * 1e6,
                )
                for k, v in res.items()
            }

            # ratios within each round, then the median
            for name, (w, k) in med.items():
                vs = f"{_ratio(res, 'sync', name):.2f}x" if "sync" in res else ""
                ro = ""
                if name == "new" and "old" in res:
                    ro = f"{_ratio(res, 'old', 'new', rest=True):.1f}x"
                kern = f"{k:.1f}" if k == k else ""
                rest = f"{w - k:.1f}" if k == k else ""
                cu = statistics.median(c for c, _ in cpu[name]) / cs * 1e6
                ck = statistics.median(c for _, c in cpu[name]) / cs * 1e6
                cr = statistics.median(c - kk for c, kk in cpu[name]) / cs * 1e6
                ck_s = f"{ck:.1f}" if ck == ck else ""
                cr_s = f"{cr:.1f} ({100 * cr / cu:.1f} %)" if cr == cr else ""
                print(f"| {n} | {th} | {name} | {w:.1f} | {kern} | {rest} | {vs} | {ro} "
                      f"| {cu:.1f} | {ck_s} | {cr_s} |")  # fmt: skip
            print(f"|  |  | identical, {ends} ends |  |  |  |  |  |  |  |  |", flush=True)


if __name__ == "__main__":
    main()
