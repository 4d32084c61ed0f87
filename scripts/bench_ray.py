"""RLlib training throughput on battery_env/FastCharge-v0, beside SB3's, in one run.

Usage::

    python scripts/bench_ray.py [--iterations 3] [--runners 0 2] [--governors none mrg]
                                [--sb3] [--out results/ray]

For each (governor, number of remote env runners) it builds :func:`agents.ray_recipes.
ppo_config` (the project's PPO hyperparameters: 512 env steps per iteration, 10 epochs of
minibatches of 64, 4 envs, 10 s control periods), trains ``--iterations`` iterations on a local
Ray instance with 2 CPUs and reports env steps per second of training wall time (sampling and
learning; building the algorithm, i.e. starting the workers, is reported apart). With
``--sb3`` it also times stable-baselines3 PPO with the same hyperparameters on a DummyVecEnv
of 4 envs for the same number of env steps, in the same run, so the ratio is meaningful on a
shared machine. Writes ``OUT/bench_ray.md`` and ``OUT/bench_ray.json``.

:func:`rllib_throughput` and :func:`sb3_throughput` are importable (``scripts/bench_scale.py``
can call them): each returns a dict with ``env_steps``, ``wall_s`` and ``env_steps_per_s``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

__all__ = ["rllib_throughput", "sb3_throughput", "main"]


def rllib_throughput(
    governor: str = "none", num_env_runners: int = 0, iterations: int = 3, seed: int = 0
) -> dict[str, Any]:
    """RLlib PPO env steps per second on FastCharge (Ray must be initialised or is started)."""
    from agents import ray_recipes as R

    R.init_ray(num_cpus=2)
    cfg = R.ppo_config(governor=governor, num_env_runners=num_env_runners, seed=seed)
    run = R.train_rllib(cfg, iterations)
    return {
        "framework": "rllib",
        "governor": governor,
        "num_env_runners": num_env_runners,
        "env_steps": run.env_steps,
        "wall_s": run.wall_s,
        "build_s": run.build_s,
        "env_steps_per_s": run.env_steps_per_s,
    }


def sb3_throughput(governor: str = "none", env_steps: int = 1536, seed: int = 0) -> dict[str, Any]:
    """SB3 PPO env steps per second on FastCharge, the same hyperparameters, 4 envs."""
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    from agents import hyperparams as H
    from agents.envs import env_factory
    from battery_env._checks import single_threaded_blas

    hp = H.get_hyperparams("ppo")
    pk = dict(hp.pop("policy_kwargs"))
    import torch

    pk["activation_fn"] = {"tanh": torch.nn.Tanh, "relu": torch.nn.ReLU}[pk["activation_fn"]]
    kw = {
        "env_id": "battery_env/FastCharge-v0",
        "env_kwargs": H.default_env_kwargs("ppo", "battery_env/FastCharge-v0"),
        "governor": governor,
        "governor_kwargs": H.GOVERNOR_DEFAULTS[governor],
    }
    venv = DummyVecEnv([env_factory(i, seed, **kw) for i in range(H.N_ENVS["ppo"])])
    venv = VecNormalize(venv, gamma=hp["gamma"], **H.VECNORMALIZE)
    with single_threaded_blas():
        model = PPO("MlpPolicy", venv, seed=seed, policy_kwargs=pk, device="cpu", **hp)
        t0 = time.perf_counter()
        model.learn(env_steps)
        wall = time.perf_counter() - t0
    steps = int(model.num_timesteps)
    venv.close()
    return {
        "framework": "sb3",
        "governor": governor,
        "num_env_runners": 0,
        "env_steps": steps,
        "wall_s": wall,
        "build_s": float("nan"),
        "env_steps_per_s": steps / wall,
    }


def main(argv: list[str] | None = None) -> list[dict[str, Any]]:
    """Run the benchmark, print and write its table."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--iterations", type=int, default=3, help="RLlib iterations (512 steps)")
    ap.add_argument("--runners", type=int, nargs="+", default=[0, 2], help="remote env runners")
    ap.add_argument("--governors", nargs="+", default=["none", "mrg"], help="shields")
    ap.add_argument("--sb3", action="store_true", help="also time SB3 PPO, same steps")
    ap.add_argument("--out", type=Path, default=Path("results/ray"), help="output directory")
    args = ap.parse_args(argv)
    rows = []
    for gov in args.governors:
        for n in args.runners:
            rows.append(rllib_throughput(gov, n, args.iterations))
            print(json.dumps(rows[-1]), flush=True)
        if args.sb3:
            rows.append(sb3_throughput(gov, rows[-1]["env_steps"]))
            print(json.dumps(rows[-1]), flush=True)
    lines = [
        "| framework | shield | remote env runners | env steps | wall [s] | env steps/s "
        "| build [s] |",
        "|---|---|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        lines.append(
            f"| {r['framework']} | {r['governor']} | {r['num_env_runners']} | {r['env_steps']} "
            f"| {r['wall_s']:.1f} | {r['env_steps_per_s']:.0f} | {r['build_s']:.1f} |"
        )
    text = "\n".join(lines)
    print(text)
    args.out.mkdir(parents=True, exist_ok=True)
    cmd = "python scripts/bench_ray.py " + " ".join(argv if argv is not None else sys.argv[1:])
    (args.out / "bench_ray.md").write_text(f"`{cmd.strip()}`\n\n{text}\n")
    (args.out / "bench_ray.json").write_text(json.dumps({"command": cmd, "rows": rows}, indent=1))
    return rows


if __name__ == "__main__":
    main()
