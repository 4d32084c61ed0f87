"""Environment rows of the scale benchmark (issue 13, item 6): native vector env vs the rest.

Steps per second of N FastCharge cells, side by side in one run:

- ``native``: ``gym.make_vec("battery_env/FastCharge-v0", N)`` (the ``vector_entry_point``,
  :class:`battery_env.envs.CellVectorEnv` on the batched model);
- ``sync``: Gymnasium's ``SyncVectorEnv`` of N ``gym.make`` envs (``vectorization_mode="sync"``);
- ``dummy``: stable-baselines3's ``DummyVecEnv`` of N ``gym.make`` envs;
- ``subproc``: SB3's ``SubprocVecEnv`` (one process per env; small N only).

Every row steps the same seeded episodes with the same actions; the native and sync
trajectories (observations, rewards) are compared bit for bit (``identical``). Then SB3 PPO
training throughput (timesteps/s) on the native env (:class:`battery_env.envs.sb3.SB3VecEnv`)
and on a DummyVecEnv. Ratios are what to read: the machine is shared.

    PYTHONPATH=. python scripts/bench_scale_env.py                 # N = 1 ... 1024
    PYTHONPATH=. python scripts/bench_scale_env.py --n 1,64 --no-train --out results/x.json

``scripts/bench_scale.py`` (the batched-model benchmark) calls :func:`env_rows` and
:func:`train_rows` for its environment section.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

import battery_env  # noqa: F401  (registers the ids)

ENV_ID = "battery_env/FastCharge-v0"
#: Episodes end within the measurement (target 5 % SOC above a random start), so autoreset
#: is part of what is timed.
ENV_KW: dict[str, Any] = {"initial_soc": (0.3, 0.5), "target_soc": 0.55}


def _actions(n: int, steps: int, seed: int = 0) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    return [rng.uniform(-1.0, 1.0, (n, 1)).astype(np.float32) for _ in range(steps)]


def _time_gym(env, actions) -> tuple[float, list[np.ndarray], list[np.ndarray]]:
    env.reset(seed=0)
    env.step(actions[0])  # warm (first-call work)
    env.reset(seed=0)
    obs, rew = [], []
    t = time.perf_counter()
    for a in actions:
        o, r, *_ = env.step(a)
        obs.append(o)
        rew.append(r)
    return time.perf_counter() - t, obs, rew


def _time_sb3(venv, actions) -> float:
    venv.seed(0)
    venv.reset()
    venv.step(actions[0])
    t = time.perf_counter()
    for a in actions:
        venv.step(a)
    return time.perf_counter() - t


def env_rows(
    ns: list[int],
    budget: int = 512,
    max_sync: int = 1024,
    max_dummy: int = 256,
    max_subproc: int = 16,
    log=print,
) -> list[dict[str, Any]]:
    """One row per N: cell-steps/s of each vector env and the ratios to the native one.

    Parameters
    ----------
    ns : list of int
        Numbers of cells.
    budget : int
        Cell-steps per measurement (``max(3, ceil(budget / N))`` steps).
    max_sync, max_dummy, max_subproc : int
        Largest N for the SyncVectorEnv, DummyVecEnv and SubprocVecEnv rows.
    """
    try:
        from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv
    except ImportError:  # pragma: no cover - SB3 is optional
        DummyVecEnv = SubprocVecEnv = None
    rows = []
    for n in ns:
        steps = max(3, math.ceil(budget / n))
        acts = _actions(n, steps)
        row: dict[str, Any] = {"n": n, "steps": steps}
        nat = gym.make_vec(ENV_ID, num_envs=n, vectorization_mode="vector_entry_point", **ENV_KW)
        t_nat, o_nat, r_nat = _time_gym(nat, acts)
        row["native"] = n * steps / t_nat
        if n <= max_sync:
            syn = gym.make_vec(ENV_ID, num_envs=n, vectorization_mode="sync", **ENV_KW)
            t_syn, o_syn, r_syn = _time_gym(syn, acts)
            row["sync"] = n * steps / t_syn
            row["native_over_sync"] = t_syn / t_nat
            row["identical"] = all(
                np.array_equal(a, b) for a, b in zip(o_nat + r_nat, o_syn + r_syn, strict=True)
            )
        if DummyVecEnv is not None and n <= max_dummy:
            dummy = DummyVecEnv([lambda: gym.make(ENV_ID, **ENV_KW)] * n)
            row["dummy"] = n * steps / _time_sb3(dummy, acts)
            row["native_over_dummy"] = row["native"] / row["dummy"]
        if SubprocVecEnv is not None and n <= max_subproc:
            sub = SubprocVecEnv([lambda: gym.make(ENV_ID, **ENV_KW)] * n)
            try:
                row["subproc"] = n * steps / _time_sb3(sub, acts)
            finally:
                sub.close()
            row["native_over_subproc"] = row["native"] / row["subproc"]
        log(_fmt_row(row))
        rows.append(row)
    return rows


def train_rows(n: int = 16, timesteps: int = 2048, log=print) -> list[dict[str, Any]]:
    """SB3 PPO timesteps/s on the native vector env and on a DummyVecEnv of N envs."""
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv, VecMonitor

    from battery_env.envs.sb3 import make_sb3_vec_env

    out = []
    makers = {
        "native (SB3VecEnv)": lambda: make_sb3_vec_env(ENV_ID, n, **ENV_KW),
        "DummyVecEnv": lambda: DummyVecEnv([lambda: gym.make(ENV_ID, **ENV_KW)] * n),
    }
    for name, make in makers.items():
        venv = VecMonitor(make())
        model = PPO("MlpPolicy", venv, n_steps=64, batch_size=64, n_epochs=2, seed=0, device="cpu")
        t = time.perf_counter()
        model.learn(total_timesteps=timesteps)
        dt = time.perf_counter() - t
        row = {
            "vec_env": name,
            "n": n,
            "timesteps": model.num_timesteps,
            "fps": model.num_timesteps / dt,
        }
        log(f"  PPO on {name:20s} N={n:4d}: {row['fps']:8.0f} timesteps/s")
        out.append(row)
    out[0]["ratio"] = out[0]["fps"] / out[1]["fps"]
    return out


def _fmt_row(row: dict[str, Any]) -> str:
    def f(k):
        return f"{row[k]:9.0f}" if k in row else "        -"

    def r(k):
        return f"{row[k]:6.2f}x" if k in row else "      -"

    ident = {True: "yes", False: "NO"}.get(row.get("identical"), "-")
    return (
        f"  N={row['n']:5d}  native {f('native')}  sync {f('sync')}  dummy {f('dummy')}  "
        f"subproc {f('subproc')}  native/sync {r('native_over_sync')}  "
        f"native/dummy {r('native_over_dummy')}  identical {ident}"
    )


def markdown(rows: list[dict[str, Any]], train: list[dict[str, Any]] | None = None) -> str:
    """The README table of the rows."""
    lines = [
        "| N | native vector env | SyncVectorEnv | SB3 DummyVecEnv | SB3 SubprocVecEnv | "
        "native / Sync | native / Dummy | identical |",
        "|---:|---:|---:|---:|---:|---:|---:|:---:|",
    ]
    for row in rows:

        def c(k, row=row):
            return f"{row[k]:,.0f}" if k in row else "-"

        def x(k, row=row):
            return f"{row[k]:.2f}x" if k in row else "-"

        ident = {True: "yes", False: "no"}.get(row.get("identical"), "-")
        lines.append(
            f"| {row['n']} | {c('native')} | {c('sync')} | {c('dummy')} | {c('subproc')} | "
            f"{x('native_over_sync')} | {x('native_over_dummy')} | {ident} |"
        )
    if train:
        lines += ["", "| PPO on | N | timesteps/s |", "|---|---:|---:|"]
        lines += [f"| {t['vec_env']} | {t['n']} | {t['fps']:,.0f} |" for t in train]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> dict[str, Any]:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", default="1,4,16,64,256,1024", help="comma-separated N")
    ap.add_argument("--budget", type=int, default=512, help="cell-steps per measurement")
    ap.add_argument("--no-train", action="store_true", help="skip the PPO rows")
    ap.add_argument("--train-n", type=int, default=16)
    ap.add_argument("--train-steps", type=int, default=2048)
    ap.add_argument("--out", type=Path, default=None, help="write the rows as JSON")
    args = ap.parse_args(argv)
    ns = [int(v) for v in args.n.split(",")]
    print(f"{ENV_ID} {ENV_KW}: cell-steps/s (higher is better)")
    rows = env_rows(ns, budget=args.budget)
    train = None if args.no_train else train_rows(args.train_n, args.train_steps)
    print()
    print(markdown(rows, train))
    res = {"env": rows, "train": train}
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(res, indent=2))
    return res


if __name__ == "__main__":
    main(sys.argv[1:])
