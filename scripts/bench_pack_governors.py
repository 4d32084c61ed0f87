"""The governed native pack vector env against a SyncVectorEnv of governed single packs;
the pack LMRG against the pack MRG.

Usage::

    python scripts/bench_pack_governors.py [--steps 5] [--reps 4] [--threads 2] [--out FILE.md]
    python scripts/bench_pack_governors.py --lmrg [--target 0.8] [--out FILE.md]

``--lmrg``: for each pack (2s2p and 4s3p, the spread below), a governed fast charge from
mean SOC 0.2 (at rest) to ``--target`` at a 10C pack reference, under
``GovernedPackEnv(env, "mrg")`` (:class:`~governors.batch.PackMRG`), under
``GovernedPackEnv(env, "lmrg")`` (:class:`~governors.pack_lmrg.PackLMRG`, re-linearising
after large current changes, its default) and under ``PackLMRG(env, relinearize=None)``
(``lmrg, no re-lin.``: always at the previous state, as the paper's LMRG and as the pack
LMRG was before), all 5 s horizon, one after the other in one process after an untimed
warm-up: the wall time per governed step (the governor's call and the pack's period), the
ratio to the MRG's, the ``beta`` of the first step (from rest), the simulated charge time
to the target, the smallest margin of any cell over the charge (a negative one is a
violation) and the share of periods the governor cut; then the same for
``GovernedPackVectorEnv`` of 16 packs with ``"mrg"`` and ``"lmrg"`` (``--steps`` steps of
random references, pack-steps/s).

For each (number of packs, configuration), side by side in one run:
``GovernedPackVectorEnv(gym.make_vec("battery_env/Pack-v0", num_envs=N))`` (the batched pack
governor :class:`~governors.batch_pack.BatchPackMRG`, every round of all packs' trial and
step model calls in one batched call) and Gymnasium's ``SyncVectorEnv`` of N
``GovernedPackEnv(gym.make("battery_env/Pack-v0"))`` (one :class:`~governors.batch.PackMRG`
per pack), both with the governor's defaults (5 s horizon, tol 0.005); the native env also
with ``batch_threads=--threads`` (threads over the cells of its batched model, which a
``SyncVectorEnv`` of single packs cannot use across packs). All step the same random
references in ``[-10C, 10C]`` from the same seeds (parameter spread ``R_f_n`` 10 %,
``c_max_n`` 3 %, SOC spread 1 %, 1 s periods), one after the other (the order reversed
every repetition, after one untimed warm-up step each), ``--reps`` times; every step's
observations, rewards, flags and governor entries (``beta``, ``i_applied``,
``n_forward_sims``, ``limiting_cell``) are checked identical. Prints (and with ``--out``
writes) a markdown table of governed pack-steps per second (wall time), the ratios to the
sync env, the ratio of the process CPU times of the sync and the one-thread native env (on
a shared machine the fairer measure of the work each does), the share of governor calls that
cut the reference (``beta < 1``) and the mean trials per call.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode, SyncVectorEnv

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import battery_env  # noqa: E402,F401  (registers the ids)
from governors.batch import GovernedPackEnv  # noqa: E402
from governors.batch_pack import GovernedPackVectorEnv  # noqa: E402
from governors.pack_lmrg import PackLMRG  # noqa: E402

ID = "battery_env/Pack-v0"
CASES = ((16, 2, 2), (16, 4, 3))
KEYS = ("beta", "i_applied", "n_forward_sims", "limiting_cell")


def _same(r1, r2) -> None:
    for x, y in zip(r1[:4], r2[:4], strict=True):
        np.testing.assert_array_equal(x, y)
    for key in KEYS:
        np.testing.assert_array_equal(r1[4][key], r2[4][key])
        np.testing.assert_array_equal(r1[4]["_" + key], r2[4]["_" + key])


def bench(
    n: int, series: int, parallel: int, steps: int, reps: int, threads: int
) -> dict[str, float]:
    """Governed pack-steps per second of the native envs (1 and ``threads`` threads) and
    the sync env of ``n`` packs."""
    kw = {
        "n_series": series,
        "n_parallel": parallel,
        "spread": {"R_f_n": 0.1, "c_max_n": 0.03},
        "soc_spread": 0.01,
        "c_rate_range": (-10.0, 10.0),
    }
    envs = {
        name: GovernedPackVectorEnv(
            gym.make_vec(
                ID, num_envs=n, vectorization_mode="vector_entry_point", batch_threads=t, **kw
            )
        )
        for name, t in (("native", 1), ("threads", threads))
    }
    syn = SyncVectorEnv(
        [lambda: GovernedPackEnv(gym.make(ID, **kw))] * n, autoreset_mode=AutoresetMode.NEXT_STEP
    )
    rng = np.random.default_rng(0)
    acts = [rng.uniform(-1, 1, (n, 1)).astype(np.float32) for _ in range(steps)]
    envs["sync"] = syn
    wall = dict.fromkeys(envs, 0.0)
    cpu = dict.fromkeys(envs, 0.0)
    for env in envs.values():  # warm-up (first calls, thread pools), not timed
        env.reset(seed=reps)
        env.step(acts[0])
    betas, sims = [], []
    for rep in range(reps):
        ref = []
        order = list(envs) if rep % 2 == 0 else list(envs)[::-1]
        for name in order:
            env = envs[name]
            env.reset(seed=rep)
            t0, c0 = time.perf_counter(), time.process_time()
            out = [env.step(a) for a in acts]
            wall[name] += time.perf_counter() - t0
            cpu[name] += time.process_time() - c0
            if not ref:
                ref = out
            else:
                for r1, r2 in zip(ref, out, strict=True):
                    _same(r1, r2)
        for r in ref:
            m = r[4]["_beta"]
            betas.extend(r[4]["beta"][m].tolist())
            sims.extend(r[4]["n_forward_sims"][m].tolist())
    total = reps * steps * n
    return {
        **{name: total / w for name, w in wall.items()},
        "cpu_ratio": cpu["sync"] / cpu["native"],
        "cut": float(np.mean(np.array(betas) < 1.0)),
        "trials": float(np.mean(sims)),
    }


LMRG_CASES = ((2, 2), (4, 3))
#: The governors of ``--lmrg``'s charges (names, or factories of GovernedPackEnv).
GOVERNORS = {
    "mrg": "mrg",
    "lmrg": "lmrg",
    "lmrg, no re-lin.": lambda env: PackLMRG(env, relinearize=None),
}


def charge(series: int, parallel: int, governor: str, target: float) -> dict[str, float]:
    """A governed 10C-reference charge of one pack from SOC 0.2 to ``target``."""
    kw = {
        "n_series": series,
        "n_parallel": parallel,
        "spread": {"R_f_n": 0.1, "c_max_n": 0.03},
        "soc_spread": 0.01,
        "c_rate_range": (-10.0, 10.0),
        "target_soc": target,
    }
    gov = GOVERNORS[governor]
    env = GovernedPackEnv(gym.make(ID, **kw), gov)
    env.reset(seed=0, options={"soc": 0.2})
    a = np.array([-1.0], np.float32)
    worst, name, cut, n, wall = np.inf, "", 0, 0, 0.0
    done = False
    beta0 = None
    while not done:
        t0 = time.perf_counter()
        _, _, term, trunc, info = env.step(a)
        wall += time.perf_counter() - t0
        n += 1
        beta0 = info["beta"] if beta0 is None else beta0
        cut += info["beta"] < 1.0
        for c, v in info["cell_margins"].items():
            if float(v.min()) < worst:
                worst, name = float(v.min()), c
        done = term or trunc
    return {
        "ms": 1e3 * wall / n,
        "t_charge": info["time"] if info["termination_reason"] == "target_reached" else np.nan,
        "worst": worst,
        "worst_name": name,
        "cut": cut / n,
        "reason": info["termination_reason"],
        "beta0": beta0,
    }


def vector_rate(n: int, governor: str, steps: int) -> float:
    """Governed pack-steps per second of ``GovernedPackVectorEnv`` of ``n`` 2s2p packs."""
    kw = {"n_series": 2, "n_parallel": 2, "spread": {"R_f_n": 0.1, "c_max_n": 0.03},
          "c_rate_range": (-10.0, 10.0)}  # fmt: skip
    venv = gym.make_vec(ID, num_envs=n, vectorization_mode="vector_entry_point", **kw)
    env = GovernedPackVectorEnv(venv, governor)
    rng = np.random.default_rng(0)
    acts = [rng.uniform(-1, 1, (n, 1)).astype(np.float32) for _ in range(steps)]
    env.reset(seed=0)
    env.step(acts[0])  # warm-up
    env.reset(seed=1)
    t0 = time.perf_counter()
    for a in acts:
        env.step(a)
    return n * steps / (time.perf_counter() - t0)


def compare_lmrg(target: float, steps: int) -> list[str]:
    """The pack LMRG against the pack MRG (see the module docstring); markdown lines."""
    lines = [
        "| pack | governor | ms per governed step | MRG / this time | beta of the first step "
        f"| charge 0.2 -> {target:g} [s] | smallest cell margin (constraint) | periods cut |",
        "|---|---|---:|---:|---:|---:|---|---:|",
    ]
    for s, p in LMRG_CASES:
        for g in GOVERNORS:  # warm-up (compilation, first calls)
            charge(s, p, g, 0.21)
        res = {g: charge(s, p, g, target) for g in GOVERNORS}
        for g, r in res.items():
            ratio = res["mrg"]["ms"] / r["ms"]
            lines.append(
                f"| {s}s{p}p | {g} | {r['ms']:.1f} | {ratio:.1f}x | {r['beta0']:.3f} "
                f"| {r['t_charge']:.0f} | {r['worst']:.2e} ({r['worst_name']}) "
                f"| {100 * r['cut']:.0f} % |"
            )
            print(lines[-1], flush=True)
    lines += ["", "| packs (2s2p) | governor | pack-steps/s | ratio |", "|---:|---|---:|---:|"]
    rates = {g: vector_rate(16, g, steps) for g in ("mrg", "lmrg")}
    for g, r in rates.items():
        lines.append(f"| 16 | {g} | {r:.1f} | {r / rates['mrg']:.1f}x |")
        print(lines[-1], flush=True)
    return lines


def main(argv: list[str] | None = None) -> str:
    """Run every case; print and optionally write the table."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--steps", type=int, default=5, help="vector steps per repetition")
    ap.add_argument("--reps", type=int, default=4, help="repetitions (alternating envs)")
    ap.add_argument("--threads", type=int, default=2, help="batch threads of the 2nd native")
    ap.add_argument("--out", type=Path, default=None, help="write the markdown table here")
    ap.add_argument("--lmrg", action="store_true", help="the pack LMRG against the pack MRG")
    ap.add_argument("--target", type=float, default=0.8, help="--lmrg: the charge's end SOC")
    args = ap.parse_args(argv)
    if args.lmrg:
        text = "\n".join(compare_lmrg(args.target, args.steps)) + "\n"
        if args.out is not None:
            args.out.parent.mkdir(parents=True, exist_ok=True)
            args.out.write_text(text)
        return text
    t = args.threads
    lines = [
        "| packs | pack | cells | SyncVectorEnv of GovernedPackEnv [pack-steps/s] "
        "| GovernedPackVectorEnv [pack-steps/s] | ratio | ratio of CPU times "
        f"| same, {t} threads [pack-steps/s] | ratio | beta < 1 | trials per call "
        "| trajectories |",
        "|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|",
    ]
    for n, s, p in CASES:
        r = bench(n, s, p, args.steps, args.reps, t)
        lines.append(
            f"| {n} | {s}s{p}p | {n * s * p} | {r['sync']:.1f} | {r['native']:.1f} "
            f"| {r['native'] / r['sync']:.2f}x | {r['cpu_ratio']:.2f}x | {r['threads']:.1f} "
            f"| {r['threads'] / r['sync']:.2f}x | {100 * r['cut']:.0f} % | {r['trials']:.1f} "
            "| identical |"
        )
        print(lines[-1], flush=True)
    text = "\n".join(lines) + "\n"
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text)
    return text


if __name__ == "__main__":
    main()
