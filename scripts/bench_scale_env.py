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
and on a DummyVecEnv. Ratios are what to read: the machine is shared, so the
implementations alternate over ``--repeats`` rounds and every ratio is taken within a round.

    PYTHONPATH=. python scripts/bench_scale_env.py                 # N = 1 ... 1024
    PYTHONPATH=. python scripts/bench_scale_env.py --n 1,64 --no-train --out results/x.json

``scripts/bench_scale.py --sections model env train`` runs these rows (:func:`env_rows`,
:func:`train_rows`) next to the batched-model section, into one table and plot.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path
from typing import Any

# numba's OpenMP workers spin-wait by default; on a shared machine that starves other work
# (set before numba loads, as scripts/bench_scale.py does)
os.environ.setdefault("OMP_WAIT_POLICY", "passive")

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402

import battery_env  # noqa: E402, F401  (registers the ids)

ENV_ID = "battery_env/FastCharge-v0"
#: Episodes end within the measurement (target 5 % SOC above a random start), so autoreset
#: is part of what is timed.
ENV_KW: dict[str, Any] = {"initial_soc": (0.3, 0.5), "target_soc": 0.55}


def _actions(n: int, steps: int, seed: int = 0) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    return [rng.uniform(-1.0, 1.0, (n, 1)).astype(np.float32) for _ in range(steps)]


class _Gym:
    """A Gymnasium vector env as a benchmark runner (NEXT_STEP autoreset inside)."""

    def __init__(self, env):
        self.env = env

    def reset(self):
        return self.env.reset(seed=0)[0]

    def step(self, a):
        o, r, *_ = self.env.step(a)
        return o, r


class _SB3:
    """An SB3 VecEnv as a benchmark runner (same-step autoreset inside)."""

    def __init__(self, venv):
        self.env = venv

    def reset(self):
        self.env.seed(0)
        return self.env.reset()

    def step(self, a):
        o, r, *_ = self.env.step(a)
        return o, r


def _run(runner, actions) -> tuple[float, float]:
    """(wall, CPU) seconds of stepping through ``actions``."""
    w0, c0 = time.perf_counter(), time.process_time()
    for a in actions:
        runner.step(a)
    return time.perf_counter() - w0, time.process_time() - c0


def _identical(a, b, actions) -> bool:
    """Native and sync trajectories from the same seeds and actions, bit for bit."""
    same = bool(np.array_equal(a.reset(), b.reset()))
    for act in actions:
        (o1, r1), (o2, r2) = a.step(act), b.step(act)
        same = same and np.array_equal(o1, o2) and np.array_equal(r1, r2)
    return same


def env_rows(
    ns: list[int],
    budget: int = 512,
    threads: list[int] | None = None,
    repeats: int = 3,
    max_sync: int = 1024,
    max_dummy: int = 256,
    max_subproc: int = 16,
    log=print,
) -> list[dict[str, Any]]:
    """Rows per N and implementation: cell-steps/s and the ratio to the SyncVectorEnv.

    Parameters
    ----------
    ns : list of int
        Numbers of cells.
    budget : int
        Cell-steps per measurement (``max(3, ceil(budget / N))`` env steps).
    threads : list of int, optional
        ``BatchDFN`` threads of the native env (one row each); default: its own default.
    repeats : int
        Rounds; in every round each implementation runs once, and every ratio is taken
        between runs of the same round (median over rounds), as in ``bench_scale.py``.
    max_sync, max_dummy, max_subproc : int
        Largest N for the SyncVectorEnv, DummyVecEnv and SubprocVecEnv rows.

    Returns
    -------
    list of dict
        ``section="env"``, ``impl``, ``n``, ``threads``, ``steps``, ``cell_steps_per_s``
        (median wall), ``ratio_vs_loop`` (over SyncVectorEnv, the loop of single envs),
        ``identical`` (native rows: bit-identical trajectory to SyncVectorEnv).
    """
    try:
        from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv
    except ImportError:  # pragma: no cover - SB3 is optional
        DummyVecEnv = SubprocVecEnv = None
    threads = threads or [None]
    rows = []
    for n in ns:
        steps = max(3, math.ceil(budget / n))
        acts = _actions(n, steps)
        impls: dict[str, tuple[Any, Any]] = {}
        for t in threads:
            nat = gym.make_vec(
                ENV_ID,
                num_envs=n,
                vectorization_mode="vector_entry_point",
                batch_threads=t,
                **ENV_KW,
            )
            impls[f"native t{t}" if t else "native"] = (_Gym(nat), t)
        if n <= max_sync:
            syn = gym.make_vec(ENV_ID, num_envs=n, vectorization_mode="sync", **ENV_KW)
            impls["SyncVectorEnv"] = (_Gym(syn), 1)
        if DummyVecEnv is not None and n <= max_dummy:
            impls["SB3 DummyVecEnv"] = (
                _SB3(DummyVecEnv([lambda: gym.make(ENV_ID, **ENV_KW)] * n)),
                1,
            )
        if SubprocVecEnv is not None and n <= max_subproc:
            impls["SB3 SubprocVecEnv"] = (
                _SB3(SubprocVecEnv([lambda: gym.make(ENV_ID, **ENV_KW)] * n)),
                n,
            )
        ident = {}
        for name, (runner, _) in impls.items():
            if name.startswith("native") and "SyncVectorEnv" in impls:
                ident[name] = _identical(runner, impls["SyncVectorEnv"][0], acts)
            runner.reset()
            runner.step(acts[0])  # warm (first calls, compile on a cold cache)
        wall: dict[str, list[float]] = {k: [] for k in impls}
        for r in range(repeats):
            for name, (runner, _) in impls.items():
                w, _ = _run(runner, acts)
                wall[name].append(n * steps / w)
            log(
                f"  env N={n:5d} ({steps} steps) round {r + 1}/{repeats}: "
                + ", ".join(f"{k} {v[-1]:,.0f}" for k, v in wall.items())
            )
        ref = np.array(wall["SyncVectorEnv"]) if "SyncVectorEnv" in wall else None
        for name, (runner, t) in impls.items():
            w = np.array(wall[name])
            rows.append(
                {
                    "section": "env",
                    "impl": name,
                    "n": n,
                    "threads": t or 0,
                    "steps": steps,
                    "cell_steps_per_s": float(np.median(w)),
                    "ratio_vs_loop": float(np.median(w / ref)) if ref is not None else math.nan,
                    "identical": ident.get(name),
                    "rounds_wall": [float(x) for x in w],
                }
            )
            if name == "SB3 SubprocVecEnv":
                runner.env.close()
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
        venv.reset()
        venv.step(np.zeros((n, 1), np.float32))  # warm (first calls, compile on a cold cache)
        model = PPO("MlpPolicy", venv, n_steps=64, batch_size=64, n_epochs=2, seed=0, device="cpu")
        # one rollout and update first: torch's first passes are slow, and would be charged
        # to whichever env is timed first
        model.learn(total_timesteps=n * 64)
        done = model.num_timesteps
        t = time.perf_counter()
        model.learn(total_timesteps=timesteps, reset_num_timesteps=False)
        dt = time.perf_counter() - t
        fps = (model.num_timesteps - done) / dt  # timesteps (cell-steps) per second of learn()
        row = {
            "section": "train",
            "impl": f"PPO on {name}",
            "n": n,
            "threads": 0,
            "steps": model.num_timesteps - done,
            "cell_steps_per_s": fps,
        }
        log(f"  PPO on {name:20s} N={n:4d}: {fps:8.0f} timesteps/s")
        out.append(row)
    for row in out:  # over PPO on the DummyVecEnv
        row["ratio_vs_loop"] = row["cell_steps_per_s"] / out[1]["cell_steps_per_s"]
    return out


def markdown(rows: list[dict[str, Any]]) -> str:
    """The README table: cell-steps/s per implementation and N (ratio to SyncVectorEnv)."""
    ns = sorted({r["n"] for r in rows})
    lines = ["| section | implementation | " + " | ".join(f"N={n}" for n in ns) + " |"]
    lines.append("|" + "---|" * (2 + len(ns)))
    groups: dict[tuple, dict[int, dict]] = {}
    for r in rows:
        groups.setdefault((r["section"], r["impl"]), {})[r["n"]] = r
    for (sec, impl), by_n in groups.items():
        cells = []
        for n in ns:
            r = by_n.get(n)
            if r is None:
                cells.append("")
                continue
            c = f"{r['cell_steps_per_s']:,.0f}"
            ratio = r.get("ratio_vs_loop")
            if ratio is not None and math.isfinite(ratio) and impl != "SyncVectorEnv":
                c += f" ({ratio:.2f}x)"
            if r.get("identical") is not None:
                c += " =" if r["identical"] else " DIFFERS"
            cells.append(c)
        lines.append(f"| {sec} | {impl} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> dict[str, Any]:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", default="1,4,16,64,256,1024", help="comma-separated N")
    ap.add_argument("--budget", type=int, default=512, help="cell-steps per measurement")
    ap.add_argument("--threads", default="", help="BatchDFN threads of the native env, e.g. 1,2")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--no-train", action="store_true", help="skip the PPO rows")
    ap.add_argument("--train-n", type=int, default=16)
    ap.add_argument("--train-steps", type=int, default=2048)
    ap.add_argument("--out", type=Path, default=None, help="write the rows as JSON")
    args = ap.parse_args(argv)
    ns = [int(v) for v in args.n.split(",")]
    threads = [int(v) for v in args.threads.split(",") if v] or None
    print(f"{ENV_ID} {ENV_KW}: cell-steps/s (higher is better)")
    load0 = os.getloadavg()
    rows = env_rows(ns, budget=args.budget, threads=threads, repeats=args.repeats)
    if not args.no_train:
        rows += train_rows(args.train_n, args.train_steps)
    print()
    print(markdown(rows))
    res = {"rows": rows, "loadavg_start": load0, "loadavg_end": os.getloadavg()}
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(res, indent=2))
    return res


if __name__ == "__main__":
    main(sys.argv[1:])
