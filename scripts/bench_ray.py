"""RLlib training throughput on battery_env/FastCharge-v0, beside SB3's, in one run.

Usage::

    python scripts/bench_ray.py [--rounds 3] [--runners 0] [--governors none mrg]
                                [--envs 16] [--vectorize native sync] [--no-sb3]
                                [--out results/ray]

For each (governor, number of remote env runners, envs per runner, vectorisation) it builds
:func:`agents.ray_recipes.ppo_config` (the project's PPO hyperparameters: 512 env steps per
iteration, 10 epochs of minibatches of 64, 10 s control periods) with RLlib sampling either
from ONE native vector env per runner (``--vectorize native``: one batched model for all its
cells, RLlib's ``gym_env_vectorize_mode="vector_entry_point"``) or from Gymnasium's
``SyncVectorEnv`` of single envs (``sync``, RLlib's default); and, unless ``--no-sb3``,
stable-baselines3 PPO with the same hyperparameters (``n_steps = 512 / envs``) on a
DummyVecEnv of single envs and, ungoverned, on the native vector env through
:class:`battery_env.envs.sb3.SB3VecEnv`. Then, ``--rounds`` times, it trains every one of
them for one iteration (512 env steps) in turn, so that all of them see the same machine load
(the machines here are shared, and the load drifts over minutes), and, for RLlib without
remote runners, times one ``sample()`` of 512 env steps by a second env runner of the same
config (its own env and policy network; no learning), and steps the same env alone with
random actions (``env alone`` rows: no policy, no RLlib). Reported: env steps per second of
training wall time (sampling and learning, summed over the rounds), env steps per second of
that sampling, and the time to build each algorithm. All RLlib algorithms live on one local
Ray instance whose logical CPUs are the sum of their env runners (only one trains at a
time). Writes ``OUT/bench_ray.md`` and ``OUT/bench_ray.json``.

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

    def __init__(
        self,
        governor: str,
        num_env_runners: int,
        seed: int = 0,
        num_envs: int | None = None,
        vectorize: str = "native",
    ) -> None:
        from agents import ray_recipes as R

        R.register_ray_envs()
        t0 = time.perf_counter()
        cfg = R.ppo_config(
            governor=governor,
            num_env_runners=num_env_runners,
            num_envs_per_env_runner=num_envs,
            vectorize=vectorize,
            seed=seed,
        )
        self.algo = cfg.build_algo()
        self.runner = None
        if num_env_runners == 0:  # a second env runner of the same config: sampling alone
            from ray.rllib.env.single_agent_env_runner import SingleAgentEnvRunner

            self.runner = SingleAgentEnvRunner(config=cfg)
        self.row: dict[str, Any] = {
            "framework": f"rllib-{vectorize}",
            "governor": governor,
            "num_env_runners": num_env_runners,
            "envs_per_runner": cfg.num_envs_per_env_runner,
            "build_s": time.perf_counter() - t0,
        }
        self.batch = cfg.train_batch_size_per_learner
        self.steps, self.wall = 0, 0.0
        self.sample_steps, self.sample_wall = 0, 0.0

    def iteration(self) -> None:
        t0 = time.perf_counter()
        res = self.algo.train()
        self.wall += time.perf_counter() - t0
        self.steps = int(res["num_env_steps_sampled_lifetime"])
        if self.runner is not None:
            t0 = time.perf_counter()
            eps = self.runner.sample(num_timesteps=self.batch, explore=True)
            self.sample_wall += time.perf_counter() - t0
            self.sample_steps += sum(len(e) for e in eps)

    def result(self) -> dict[str, Any]:
        self.algo.stop()
        if self.runner is not None:
            self.runner.stop()
        return {
            **self.row,
            "env_steps": self.steps,
            "wall_s": self.wall,
            "env_steps_per_s": self.steps / self.wall,
            "sample_env_steps_per_s": (
                self.sample_steps / self.sample_wall if self.sample_wall else float("nan")
            ),
        }


def build_sb3(
    governor: str = "none", seed: int = 0, num_envs: int | None = None, native: bool = False
):
    """SB3 PPO on FastCharge with the project's PPO hyperparameters and VecNormalize.

    ``num_envs`` envs (default :data:`agents.hyperparams.N_ENVS`), ``n_steps`` so that a
    rollout is 512 env steps; ``native``: the native vector env through ``SB3VecEnv``
    (ungoverned only), else a DummyVecEnv of single envs.
    """
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    from agents import hyperparams as H
    from agents.envs import env_factory

    hp = H.get_hyperparams("ppo")
    pk = dict(hp.pop("policy_kwargs"))
    pk["activation_fn"] = {"tanh": torch.nn.Tanh, "relu": torch.nn.ReLU}[pk["activation_fn"]]
    n = H.N_ENVS["ppo"] if num_envs is None else num_envs
    hp["n_steps"] = hp["n_steps"] * H.N_ENVS["ppo"] // n
    env_kwargs = H.default_env_kwargs("ppo", ENV_ID)
    if native:
        if governor != "none":
            raise ValueError("native: SB3VecEnv takes the ungoverned native vector env only")
        from battery_env.envs.sb3 import make_sb3_vec_env

        venv = make_sb3_vec_env(ENV_ID, n, **env_kwargs)
        venv.seed(seed)
    else:
        kw = {
            "env_id": ENV_ID,
            "env_kwargs": env_kwargs,
            "governor": governor,
            "governor_kwargs": H.GOVERNOR_DEFAULTS[governor],
        }
        venv = DummyVecEnv([env_factory(i, seed, **kw) for i in range(n)])
    venv = VecNormalize(venv, gamma=hp["gamma"], **H.VECNORMALIZE)
    return PPO("MlpPolicy", venv, seed=seed, policy_kwargs=pk, device="cpu", **hp)


class _SB3:
    """SB3 PPO, trained one rollout (512 env steps) at a time."""

    def __init__(
        self, governor: str, seed: int = 0, num_envs: int | None = None, native: bool = False
    ) -> None:
        t0 = time.perf_counter()
        self.model = build_sb3(governor, seed, num_envs, native)
        self.row = {
            "framework": "sb3-native" if native else "sb3-dummy",
            "governor": governor,
            "num_env_runners": 0,
            "envs_per_runner": self.model.n_envs,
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
            "sample_env_steps_per_s": float("nan"),
        }


class _EnvAlone:
    """The env RLlib samples from, stepped alone with random actions (no policy, no RLlib)."""

    def __init__(self, governor: str, num_envs: int, vectorize: str, seed: int = 0) -> None:
        import gymnasium as gym
        import numpy as np

        from agents import hyperparams as H
        from agents import ray_recipes as R

        cfg = {
            **H.default_env_kwargs("ppo", ENV_ID),
            "governor": governor,
            "governor_kwargs": H.GOVERNOR_DEFAULTS[governor],
        }
        t0 = time.perf_counter()
        if vectorize == "native":
            self.env = R.env_from_config(ENV_ID, {**cfg, "num_envs": num_envs})
        else:
            fns = [lambda: R.env_from_config(ENV_ID, cfg) for _ in range(num_envs)]
            self.env = gym.vector.SyncVectorEnv(fns)
        self.env.reset(seed=seed)
        self.row = {
            "framework": f"env alone, {vectorize}",
            "governor": governor,
            "num_env_runners": 0,
            "envs_per_runner": num_envs,
            "build_s": time.perf_counter() - t0,
        }
        self.rng = np.random.default_rng(seed)
        self.vsteps = max(1, 512 // num_envs)
        self.steps, self.wall = 0, 0.0

    def iteration(self) -> None:
        n = self.env.num_envs
        acts = self.rng.uniform(-1, 1, (self.vsteps, n, 1)).astype("float32")
        t0 = time.perf_counter()
        for a in acts:
            self.env.step(a)
        self.wall += time.perf_counter() - t0
        self.steps += self.vsteps * n

    def result(self) -> dict[str, Any]:
        self.env.close()
        rate = self.steps / self.wall
        return {
            **self.row,
            "env_steps": self.steps,
            "wall_s": self.wall,
            "env_steps_per_s": float("nan"),
            "sample_env_steps_per_s": rate,
        }


def rllib_throughput(
    governor: str = "none",
    num_env_runners: int = 0,
    iterations: int = 3,
    seed: int = 0,
    num_envs: int | None = None,
    vectorize: str = "native",
) -> dict[str, Any]:
    """RLlib PPO env steps per second on FastCharge, alone (starts Ray if needed)."""
    from agents import ray_recipes as R

    R.init_ray(num_cpus=max(2, num_env_runners))
    bench = _RLlib(governor, num_env_runners, seed, num_envs, vectorize)
    for _ in range(iterations):
        bench.iteration()
    return bench.result()


def sb3_throughput(
    governor: str = "none",
    iterations: int = 3,
    seed: int = 0,
    num_envs: int | None = None,
    native: bool = False,
) -> dict[str, Any]:
    """SB3 PPO env steps per second on FastCharge, the same hyperparameters, alone."""
    bench = _SB3(governor, seed, num_envs, native)
    for _ in range(iterations):
        bench.iteration()
    return bench.result()


def _nan(x: float, fmt: str) -> str:
    return "-" if x != x else format(x, fmt)


def main(argv: list[str] | None = None) -> list[dict[str, Any]]:
    """Run the benchmark, print and write its table."""
    from agents import ray_recipes as R

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rounds", type=int, default=3, help="iterations (512 steps) of each")
    ap.add_argument("--runners", type=int, nargs="+", default=[0], help="remote env runners")
    ap.add_argument("--governors", nargs="+", default=["none", "mrg"], help="shields")
    ap.add_argument("--envs", type=int, default=16, help="envs per runner (and SB3's envs)")
    ap.add_argument(
        "--vectorize",
        nargs="+",
        default=["native", "sync"],
        choices=["native", "sync"],
        help="RLlib's env per runner: one native vector env, or SyncVectorEnv of single envs",
    )
    ap.add_argument("--no-sb3", action="store_true", help="RLlib only")
    ap.add_argument("--out", type=Path, default=Path("results/ray"), help="output directory")
    args = ap.parse_args(argv)
    R.init_ray(num_cpus=max(2, sum(args.runners) * len(args.governors) * len(args.vectorize)))
    benches: list[Any] = []
    for gov in args.governors:
        for n in args.runners:
            benches += [_RLlib(gov, n, 0, args.envs, v) for v in args.vectorize]
        benches += [_EnvAlone(gov, args.envs, v) for v in args.vectorize]
        if not args.no_sb3:
            benches.append(_SB3(gov, 0, args.envs))
            if gov == "none":
                benches.append(_SB3(gov, 0, args.envs, native=True))
    for k in range(args.rounds):
        for b in benches:
            b.iteration()
        print(f"round {k + 1}/{args.rounds} done", flush=True)
    rows = [b.result() for b in benches]
    lines = [
        "| framework | shield | remote env runners | envs per runner | env steps | wall [s] "
        "| training env steps/s | sampling env steps/s | build [s] |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        lines.append(
            f"| {r['framework']} | {r['governor']} | {r['num_env_runners']} "
            f"| {r['envs_per_runner']} | {r['env_steps']} | {r['wall_s']:.1f} "
            f"| {_nan(r['env_steps_per_s'], '.0f')} | {_nan(r['sample_env_steps_per_s'], '.0f')} "
            f"| {r['build_s']:.1f} |"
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
