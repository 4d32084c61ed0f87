"""RLlib training throughput on battery_env/FastCharge-v0, beside SB3's, in one run.

Usage::

    python scripts/bench_ray.py [--rounds 3] [--runners 0 2] [--governors none mrg]
                                [--no-sb3] [--out results/ray]

For each (governor, number of remote env runners) it builds :func:`agents.ray_recipes.
ppo_config` (the project's PPO hyperparameters: 512 env steps per iteration, 10 epochs of
minibatches of 64, 4 envs, 10 s control periods) and, unless ``--no-sb3``, stable-baselines3
PPO with the same hyperparameters on a DummyVecEnv of 4 envs. Then, ``--rounds`` times, it
trains every one of them for one iteration (512 env steps) in turn, so that all of them see
the same machine load (the machines here are shared, and the load drifts over minutes). Reported:
env steps per second of training wall time (sampling and learning, summed over the rounds),
the time to build each algorithm (starting its env runners) and, for RLlib, the share of
sampling in RLlib's own timers. All RLlib algorithms live on one local Ray instance whose
logical CPUs are the sum of their env runners (only one trains at a time). Writes
``OUT/bench_ray.md`` and ``OUT/bench_ray.json``.

:func:`rllib_throughput` and :func:`sb3_throughput` measure one configuration alone and are
importable (``scripts/bench_scale.py`` can call them): each returns a dict with
``env_steps``, ``wall_s`` and ``env_steps_per_s``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

__all__ = ["build_sb3", "main", "rllib_throughput", "sb3_throughput"]

ENV_ID = "battery_env/FastCharge-v0"


class _RLlib:
    """One RLlib PPO algorithm, trained an iteration at a time."""

    def __init__(self, governor: str, num_env_runners: int, seed: int = 0) -> None:
        from agents import ray_recipes as R

        R.register_ray_envs()
        self.row: dict[str, Any] = {
            "framework": "rllib",
            "governor": governor,
            "num_env_runners": num_env_runners,
        }
        t0 = time.perf_counter()
        cfg = R.ppo_config(governor=governor, num_env_runners=num_env_runners, seed=seed)
        self.algo = cfg.build_algo()
        self.row["build_s"] = time.perf_counter() - t0
        self.steps, self.wall, self.sample, self.learn = 0, 0.0, 0.0, 0.0

    def iteration(self) -> None:
        t0 = time.perf_counter()
        res = self.algo.train()
        self.wall += time.perf_counter() - t0
        self.steps = int(res["num_env_steps_sampled_lifetime"])
        timers = res.get("timers", {})
        self.sample += float(timers.get("env_runner_sampling_timer", float("nan")))
        self.learn += float(timers.get("learner_update_timer", float("nan")))

    def result(self) -> dict[str, Any]:
        self.algo.stop()
        return {
            **self.row,
            "env_steps": self.steps,
            "wall_s": self.wall,
            "env_steps_per_s": self.steps / self.wall,
            "sample_share": self.sample / (self.sample + self.learn),
        }


def build_sb3(governor: str = "none", seed: int = 0):
    """SB3 PPO on FastCharge with the project's PPO hyperparameters, 4 envs, VecNormalize."""
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    from agents import hyperparams as H
    from agents.envs import env_factory

    hp = H.get_hyperparams("ppo")
    pk = dict(hp.pop("policy_kwargs"))
    pk["activation_fn"] = {"tanh": torch.nn.Tanh, "relu": torch.nn.ReLU}[pk["activation_fn"]]
    kw = {
        "env_id": ENV_ID,
        "env_kwargs": H.default_env_kwargs("ppo", ENV_ID),
        "governor": governor,
        "governor_kwargs": H.GOVERNOR_DEFAULTS[governor],
    }
    venv = DummyVecEnv([env_factory(i, seed, **kw) for i in range(H.N_ENVS["ppo"])])
    venv = VecNormalize(venv, gamma=hp["gamma"], **H.VECNORMALIZE)
    return PPO("MlpPolicy", venv, seed=seed, policy_kwargs=pk, device="cpu", **hp)


class _SB3:
    """SB3 PPO, trained one rollout (512 env steps) at a time."""

    def __init__(self, governor: str, seed: int = 0) -> None:
        t0 = time.perf_counter()
        self.model = build_sb3(governor, seed)
        self.row = {
            "framework": "sb3",
            "governor": governor,
            "num_env_runners": 0,
            "build_s": time.perf_counter() - t0,
        }
        self.rollout = self.model.n_steps * self.model.n_envs
        self.wall = 0.0

    def iteration(self) -> None:
        from battery_env._checks import single_threaded_blas

        with single_threaded_blas():
            t0 = time.perf_counter()
            self.model.learn(self.rollout, reset_num_timesteps=False)
            self.wall += time.perf_counter() - t0

    def result(self) -> dict[str, Any]:
        steps = int(self.model.num_timesteps)
        self.model.get_env().close()
        return {
            **self.row,
            "env_steps": steps,
            "wall_s": self.wall,
            "env_steps_per_s": steps / self.wall,
            "sample_share": float("nan"),
        }


def rllib_throughput(
    governor: str = "none", num_env_runners: int = 0, iterations: int = 3, seed: int = 0
) -> dict[str, Any]:
    """RLlib PPO env steps per second on FastCharge, alone (starts Ray if needed)."""
    from agents import ray_recipes as R

    R.init_ray(num_cpus=max(2, num_env_runners))
    bench = _RLlib(governor, num_env_runners, seed)
    for _ in range(iterations):
        bench.iteration()
    return bench.result()


def sb3_throughput(governor: str = "none", iterations: int = 3, seed: int = 0) -> dict[str, Any]:
    """SB3 PPO env steps per second on FastCharge, the same hyperparameters, alone."""
    bench = _SB3(governor, seed)
    for _ in range(iterations):
        bench.iteration()
    return bench.result()


def main(argv: list[str] | None = None) -> list[dict[str, Any]]:
    """Run the benchmark, print and write its table."""
    from agents import ray_recipes as R

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rounds", type=int, default=3, help="iterations (512 steps) of each")
    ap.add_argument("--runners", type=int, nargs="+", default=[0, 2], help="remote env runners")
    ap.add_argument("--governors", nargs="+", default=["none", "mrg"], help="shields")
    ap.add_argument("--no-sb3", action="store_true", help="RLlib only")
    ap.add_argument("--out", type=Path, default=Path("results/ray"), help="output directory")
    args = ap.parse_args(argv)
    R.init_ray(num_cpus=max(2, sum(args.runners) * len(args.governors)))
    benches: list[Any] = []
    for gov in args.governors:
        benches += [_RLlib(gov, n) for n in args.runners]
        if not args.no_sb3:
            benches.append(_SB3(gov))
    for k in range(args.rounds):
        for b in benches:
            b.iteration()
        print(f"round {k + 1}/{args.rounds} done", flush=True)
    rows = [b.result() for b in benches]
    lines = [
        "| framework | shield | remote env runners | env steps | wall [s] | env steps/s "
        "| build [s] | sampling share |",
        "|---|---|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        share = "-" if r["sample_share"] != r["sample_share"] else f"{r['sample_share']:.2f}"
        lines.append(
            f"| {r['framework']} | {r['governor']} | {r['num_env_runners']} | {r['env_steps']} "
            f"| {r['wall_s']:.1f} | {r['env_steps_per_s']:.0f} | {r['build_s']:.1f} | {share} |"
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
