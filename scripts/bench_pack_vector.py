"""The pack's native vector env against Gymnasium's SyncVectorEnv of single packs, in one run.

Usage::

    python scripts/bench_pack_vector.py [--steps 20] [--reps 2] [--out FILE.md]

For each (number of packs, configuration) both vector envs step the same random actions
from the same seeds (parameter spread ``R_f_n`` 10 %, ``c_max_n`` 3 %, SOC spread 1 %, 1 s
periods), alternating, ``--reps`` times; every step's observations, rewards, flags and
per-cell currents and voltages are checked identical. Prints (and with ``--out`` writes) a
markdown table of pack-steps per second and their ratio.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import battery_env  # noqa: E402,F401  (registers the ids)

ID = "battery_env/Pack-v0"
CASES = ((16, 2, 2), (64, 2, 2), (16, 4, 3))


def _same(r1, r2) -> None:
    for x, y in zip(r1[:4], r2[:4], strict=True):
        np.testing.assert_array_equal(x, y)
    for key in ("cell_current", "cell_voltage", "voltage", "current"):
        np.testing.assert_array_equal(r1[4][key], r2[4][key])


def bench(n: int, series: int, parallel: int, steps: int, reps: int) -> dict[str, float]:
    """Pack-steps per second of the native and the sync vector env of ``n`` packs."""
    kw = {
        "n_series": series,
        "n_parallel": parallel,
        "spread": {"R_f_n": 0.1, "c_max_n": 0.03},
        "soc_spread": 0.01,
    }
    nat = gym.make_vec(ID, num_envs=n, vectorization_mode="vector_entry_point", **kw)
    syn = gym.make_vec(ID, num_envs=n, vectorization_mode="sync", **kw)
    rng = np.random.default_rng(0)
    acts = [rng.uniform(-1, 1, (n, 1)).astype(np.float32) for _ in range(steps)]
    wall = {"native": 0.0, "sync": 0.0}
    for rep in range(reps):
        ref = []
        for name, env in (("native", nat), ("sync", syn)):
            env.reset(seed=rep)
            t0 = time.perf_counter()
            out = [env.step(a) for a in acts]
            wall[name] += time.perf_counter() - t0
            if name == "native":
                ref = out
            else:
                for r1, r2 in zip(ref, out, strict=True):
                    _same(r1, r2)
    total = reps * steps * n
    return {"native": total / wall["native"], "sync": total / wall["sync"]}


def main(argv: list[str] | None = None) -> str:
    """Run every case; print and optionally write the table."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--steps", type=int, default=20, help="vector steps per repetition")
    ap.add_argument("--reps", type=int, default=2, help="repetitions (alternating envs)")
    ap.add_argument("--out", type=Path, default=None, help="write the markdown table here")
    args = ap.parse_args(argv)
    lines = [
        "| packs | pack | cells | native [pack-steps/s] | sync [pack-steps/s] | ratio "
        "| trajectories |",
        "|---:|---|---:|---:|---:|---:|---|",
    ]
    for n, s, p in CASES:
        r = bench(n, s, p, args.steps, args.reps)
        lines.append(
            f"| {n} | {s}s{p}p | {n * s * p} | {r['native']:.0f} | {r['sync']:.0f} "
            f"| {r['native'] / r['sync']:.1f}x | identical |"
        )
        print(lines[-1], flush=True)
    text = "\n".join(lines) + "\n"
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text)
    return text


if __name__ == "__main__":
    main()
