"""Ray recipes: RLlib training on battery_env, Ray Tune sweeps, a Ray cluster.

Needs the optional ``ray`` extra (``pip install "battery_env[ray]"``: Ray Core, Tune and
RLlib's dependencies); Ray is imported only inside these functions, and a missing install is an
``ImportError`` that names the extra. The paper reproduction's worker pool on Ray is
``battery-env reproduce --backend ray`` (:mod:`governors.paper.pool`).

RLlib
    :func:`register_ray_envs` registers every battery_env id (the pack too) with
    ``ray.tune.registry.register_env`` under its Gymnasium id, so RLlib's env runners (local or
    remote, on any node of a cluster) build it from the registry. ``env_config`` holds the
    ``gym.make`` arguments plus ``"governor"`` (``"none"``, ``"mrg"``, ``"lmrg"``),
    ``"governor_kwargs"`` and ``"plating_backoff_mV"`` (:func:`env_from_config`).
    :func:`algo_config` is a PPO or SAC config (:data:`RLLIB_ALGOS`) with the project's
    hyperparameters (:data:`agents.hyperparams.HYPERPARAMS`), governed or not;
    :func:`ppo_config` its PPO case; :func:`train_rllib` runs one for a number of iterations
    or a time budget and reports env steps per second.

    Native vector env: by default (``vectorize="native"``) RLlib's
    ``gym_env_vectorize_mode`` is ``"vector_entry_point"``: each env runner calls the
    registered creator once with ``num_envs`` added to ``env_config``, and
    :func:`env_from_config` returns ONE native vector env of that many cells on one batched
    model (``gym.make_vec(id, num_envs, vectorization_mode="vector_entry_point")``; shielded
    by :class:`governors.batch.GovernedVectorEnv` with the batched MRG / LMRG; the pack's is
    :class:`battery_env.envs.PackVectorEnv`), instead of Gymnasium's ``SyncVectorEnv`` of N
    single envs (``vectorize="sync"``). Both give the same trajectories for the same seeds.

Tune
    :func:`sweep_charge_time` is a parameter study with ``ray.tune.Tuner`` and a function
    trainable (:func:`charge_time_trial`): the MRG-governed maximum-current charge of
    FastCharge against the plating back-off (``eta_sr >= margin``) and the reference C-rate,
    one trial per grid point, written as ONE table (``charge_time.csv`` and ``.md``).
    :func:`sweep_training` is seeds x algorithms x governor back-off: each trial
    (:func:`training_trial`, :func:`run_training`) trains an MRG-shielded RLlib agent for a
    budget of env steps and evaluates its greedy policy from fixed starts
    (:func:`evaluate_local`); ONE table, ``training.csv`` and ``.md``.

Cluster
    Every entry point calls :func:`init_ray`: with ``address`` (``"auto"``, ``"ray://host:
    10001"``) or the ``RAY_ADDRESS`` environment variable it joins that cluster, otherwise it
    starts a local Ray instance. Start one with ``ray start --head`` on the head node and
    ``ray start --address HEAD:6379`` on the others.

Examples
--------
>>> from agents import ray_recipes as R  # doctest: +SKIP
>>> R.init_ray(num_cpus=2)  # doctest: +SKIP
>>> cfg = R.ppo_config(governor="mrg", num_env_runners=1)  # doctest: +SKIP
>>> run = R.train_rllib(cfg, iterations=5)  # doctest: +SKIP
>>> run.env_steps_per_s  # doctest: +SKIP
>>> R.sweep_charge_time("results/ray/sweep").markdown  # doctest: +SKIP
>>> R.sweep_training("results/ray/sweep", algos=("ppo", "sac")).markdown  # doctest: +SKIP
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from governors.paper.pool import import_ray

__all__ = [
    "CHARGE_TIME_COLUMNS",
    "RLlibRun",
    "SweepResult",
    "charge_time_trial",
    "env_from_config",
    "init_ray",
    "main_sweep",
    "main_train",
    "ppo_config",
    "TRAINING_COLUMNS",
    "EVAL_SEED",
    "evaluate_local",
    "run_training",
    "sweep_training",
    "training_trial",
    "algo_config",
    "make_vector_env",
    "RLLIB_ALGOS",
    "VECTORIZE_MODES",
    "register_ray_envs",
    "run_charge",
    "sweep_charge_time",
    "train_rllib",
]

#: Keys of ``env_config`` that are not ``gym.make`` arguments.
_STACK_KEYS = ("governor", "governor_kwargs")


# ------------------------------------------------------------------------------ Ray itself
def init_ray(address: str | None = None, num_cpus: int | None = None, **kwargs: Any) -> Any:
    """Ray, initialised once: a cluster's, or a local instance's.

    Parameters
    ----------
    address : str, optional
        A cluster to join (``"auto"``: the one started on this node with ``ray start
        --head``; ``"ray://HOST:10001"``: Ray Client). Default: ``RAY_ADDRESS`` if set, else a
        new local instance.
    num_cpus : int, optional
        CPUs of a local instance (ignored when joining a cluster).
    **kwargs
        Further ``ray.init`` arguments.

    Returns
    -------
    module
        ``ray``.
    """
    ray = import_ray("agents.ray_recipes")
    if ray.is_initialized():
        return ray
    kwargs.setdefault("log_to_driver", False)
    if address is None and not os.environ.get("RAY_ADDRESS"):
        kwargs.setdefault("include_dashboard", False)
        ray.init(num_cpus=num_cpus, **kwargs)
    else:
        ray.init(address=address, **kwargs)
    return ray


# ------------------------------------------------------------------------------ RLlib
#: RLlib's ``gym_env_vectorize_mode`` for each ``vectorize`` choice of :func:`algo_config`.
VECTORIZE_MODES = {"native": "vector_entry_point", "sync": "sync"}


def _is_pack(env_id: str) -> bool:
    from battery_env.envs import PACK_ENV_IDS

    return env_id in PACK_ENV_IDS


def _backoff_constraints(env: Any, backoff_mV: float) -> Any:
    """The env's constraint set with the plating limit raised by ``backoff_mV`` (the
    governor's back-off; the env keeps its own constraints, so its costs, margins and
    violation times stay those of the true limits)."""
    from battery_env import constraints as C
    from battery_env._checks import real

    backoff_mV = real("plating_backoff_mV", backoff_mV, lo=0.0)
    base = env.unwrapped
    params = base.batch.params if hasattr(base, "batch") else base.model.params
    return C.default_for(params, plating_margin=backoff_mV / 1000.0)


def _governor_kwargs(base: Any, kwargs: dict[str, Any] | None) -> dict[str, Any]:
    """``horizon`` / ``dt`` of None resolved to the env's control period / sub-step."""
    kw = dict(kwargs or {})
    if kw.get("horizon") is None:
        kw["horizon"] = float(base.dt)
    if kw.get("dt") is None:
        kw["dt"] = float(base.dt) / int(base.substeps)
    return kw


def make_vector_env(
    env_id: str,
    num_envs: int,
    env_kwargs: dict[str, Any] | None = None,
    governor: str = "none",
    governor_kwargs: dict[str, Any] | None = None,
    plating_backoff_mV: float = 0.0,
) -> Any:
    """The native vector env of ``env_id`` (one batched model for all ``num_envs`` cells),
    governed by the batched MRG / LMRG when asked: what an RLlib env runner samples with
    ``vectorize="native"``.

    Parameters
    ----------
    env_id : str
        A battery_env id (its ``vector_entry_point``).
    num_envs : int
        Sub-environments.
    env_kwargs : dict, optional
        Arguments of every sub-environment (``gym.make_vec`` keyword arguments).
    governor : {"none", "mrg", "lmrg"}
        :class:`governors.batch.BatchMRG` / :class:`~governors.batch.BatchLMRG` in a
        :class:`~governors.batch.GovernedVectorEnv` (the batched twin of
        :func:`agents.envs.make_env`'s ``GovernorWrapper``; equal to it per sub-environment);
        for a pack id :class:`governors.batch_pack.BatchPackMRG` (``"mrg"``) or
        :class:`governors.pack_lmrg.BatchPackLMRG` (``"lmrg"``) in a
        :class:`~governors.batch_pack.GovernedPackVectorEnv` (equal to ``GovernedPackEnv``
        with ``PackMRG`` / ``PackLMRG`` per pack; current or power control).
    governor_kwargs : dict, optional
        Governor arguments (``horizon`` / ``dt`` of None: the env's control period /
        sub-step).
    plating_backoff_mV : float
        The governor keeps ``eta_sr >= plating_backoff_mV`` (its constraints only).

    Returns
    -------
    gymnasium.vector.VectorEnv
    """
    import gymnasium as gym

    from agents.envs import gym_kwargs
    from battery_env._checks import choice, integer

    num_envs = integer("num_envs", num_envs, lo=1)
    choice("governor", governor, ("none", "mrg", "lmrg"))
    venv = gym.make_vec(
        env_id, num_envs=num_envs, vectorization_mode="vector_entry_point", **gym_kwargs(env_kwargs)
    )
    if governor == "none":
        return venv
    if _is_pack(env_id):
        from governors.batch_pack import BatchPackMRG, GovernedPackVectorEnv
        from governors.pack_lmrg import BatchPackLMRG

        kw = dict(governor_kwargs or {})
        kw.pop("dt", None)  # the packs' sub-step
        if kw.get("horizon") is None:
            kw["horizon"] = float(venv.unwrapped.envs[0].dt)
        if plating_backoff_mV:
            kw["constraints"] = _backoff_constraints(venv.unwrapped.envs[0], plating_backoff_mV)
        cls = BatchPackMRG if governor == "mrg" else BatchPackLMRG
        return GovernedPackVectorEnv(venv, cls(venv, **kw))
    from governors.batch import BatchLMRG, BatchMRG, GovernedVectorEnv

    base = venv.unwrapped
    kw = _governor_kwargs(base.envs[0], governor_kwargs)
    if plating_backoff_mV:
        kw["constraints"] = _backoff_constraints(base.envs[0], plating_backoff_mV)
    cls = BatchMRG if governor == "mrg" else BatchLMRG
    return GovernedVectorEnv(venv, cls(base.model, num_envs, **kw))


def env_from_config(env_id: str, env_config: Any = None):
    """The env an RLlib env runner builds for ``env_id`` from its ``env_config``.

    Parameters
    ----------
    env_id : str
        A battery_env id.
    env_config : mapping, optional
        ``gym.make`` arguments plus ``"governor"`` / ``"governor_kwargs"`` (see
        :func:`agents.envs.make_env`) and ``"plating_backoff_mV"`` (the governor's plating
        back-off, default 0). RLlib's ``EnvContext`` (worker and vector indices) is a dict
        of exactly these keys. With ``"num_envs"`` (what RLlib adds when its
        ``gym_env_vectorize_mode`` is ``"vector_entry_point"``) the result is
        :func:`make_vector_env`'s native vector env of that many cells.

    Returns
    -------
    gymnasium.Env or gymnasium.vector.VectorEnv
    """
    from agents.envs import make_env

    cfg = dict(env_config or {})
    governor = cfg.pop("governor", "none")
    governor_kwargs = cfg.pop("governor_kwargs", None)
    backoff = float(cfg.pop("plating_backoff_mV", 0.0))
    num_envs = cfg.pop("num_envs", None)
    if backoff and governor == "none":
        raise ValueError("plating_backoff_mV: the back-off is the governor's; give a governor")
    if num_envs is not None:
        return make_vector_env(env_id, num_envs, cfg, governor, governor_kwargs, backoff)
    if _is_pack(env_id):
        import gymnasium as gym

        env = gym.make(env_id, **cfg)
        if governor == "none":
            return env
        if governor not in ("mrg", "lmrg"):
            raise ValueError(
                f"governor: a pack takes 'mrg' (PackMRG) or 'lmrg' (PackLMRG), got {governor!r}"
            )
        from governors.batch import GovernedPackEnv, PackMRG
        from governors.pack_lmrg import PackLMRG

        kw = dict(governor_kwargs or {})
        kw.pop("dt", None)
        if kw.get("horizon") is None:
            kw["horizon"] = float(env.unwrapped.dt)
        if backoff:
            kw["constraints"] = _backoff_constraints(env, backoff)
        return GovernedPackEnv(env, (PackMRG if governor == "mrg" else PackLMRG)(env, **kw))
    if not backoff:
        return make_env(env_id, cfg, governor=governor, governor_kwargs=governor_kwargs)
    # the governor with the back-off, the env with its own constraints: make_env's stack
    import gymnasium as gym

    from agents.envs import EpisodeSummaryInfo, gym_kwargs
    from battery_env._checks import choice
    from governors import LMRG, MRG, GovernorWrapper

    choice("governor", governor, ("none", "mrg", "lmrg"))
    env = gym.make(env_id, **gym_kwargs(cfg))
    kw = _governor_kwargs(env.unwrapped, governor_kwargs)
    kw["constraints"] = _backoff_constraints(env, backoff)
    gov = (MRG if governor == "mrg" else LMRG)(env.unwrapped.model, **kw)
    return EpisodeSummaryInfo(GovernorWrapper(env, gov))


def register_ray_envs() -> list[str]:
    """Register every battery_env id with ``ray.tune.registry.register_env``.

    Each name is the Gymnasium id (``"battery_env/FastCharge-v0"``, ...; the pack too); its
    creator is :func:`env_from_config` (governed when ``env_config["governor"]`` says so; a
    native vector env when RLlib asks for one with ``num_envs``). The registry lives in the
    Ray cluster, so remote env runners find the creator; they import battery_env themselves
    (installed on every node, or shipped with the job's ``runtime_env``). Call it after
    :func:`init_ray` (it is idempotent).

    Returns
    -------
    list of str
        The registered names.
    """
    import functools

    import_ray("register_ray_envs")
    from ray.tune.registry import register_env

    from battery_env.envs import ENV_IDS, PACK_ENV_IDS

    names = [*ENV_IDS, *PACK_ENV_IDS]
    for env_id in names:
        register_env(env_id, functools.partial(env_from_config, env_id))
    return names


def _mean_std_filter(env: Any = None, spaces: Any = None, device: Any = None) -> Any:
    """RLlib's running observation normalisation (the role of SB3's VecNormalize here)."""
    from ray.rllib.connectors.env_to_module.mean_std_filter import MeanStdFilter

    return MeanStdFilter()


#: RLlib algorithms :func:`algo_config` maps the project's hyperparameters onto.
RLLIB_ALGOS = ("ppo", "sac")


def algo_config(
    algo: str = "ppo",
    env_id: str = "battery_env/FastCharge-v0",
    governor: str = "none",
    *,
    env_kwargs: dict[str, Any] | None = None,
    governor_kwargs: dict[str, Any] | None = None,
    plating_backoff_mV: float = 0.0,
    num_env_runners: int = 0,
    num_envs_per_env_runner: int | None = None,
    vectorize: str = "native",
    seed: int = 0,
    smoke: bool = False,
    overrides: dict[str, Any] | None = None,
) -> Any:
    """An RLlib config (PPO or SAC) on a battery_env task with the project's hyperparameters.

    Parameters
    ----------
    algo : {"ppo", "sac"}
        The algorithm (:data:`RLLIB_ALGOS`; both take the continuous action).
    env_id : str
        A registered battery_env id (:func:`register_ray_envs`).
    governor : {"none", "mrg", "lmrg"}
        Shield around the policy (:func:`agents.envs.build_governor`; batched, see
        :func:`make_vector_env`, with ``vectorize="native"``).
    env_kwargs, governor_kwargs : dict, optional
        Default :func:`agents.hyperparams.default_env_kwargs` of ``algo`` (``dt = 10`` s on
        FastCharge; SAC without the SOC shaping) and :data:`agents.hyperparams.GOVERNOR_DEFAULTS`.
    plating_backoff_mV : float
        Governor back-off: the shield keeps ``eta_sr >= plating_backoff_mV`` while the env
        scores against its own limits (:func:`env_from_config`).
    num_env_runners : int
        Remote sampling workers (0: sample in the driver).
    num_envs_per_env_runner : int, optional
        Envs per runner (default :data:`agents.hyperparams.N_ENVS` of ``algo``, split over
        the runners).
    vectorize : {"native", "sync"}
        ``"native"``: every runner samples from ONE native vector env of its
        ``num_envs_per_env_runner`` cells on one batched model (RLlib's
        ``gym_env_vectorize_mode="vector_entry_point"``: RLlib calls the registered creator
        with ``num_envs``); ``"sync"``: RLlib's default, Gymnasium's ``SyncVectorEnv`` of
        single envs. The trajectories are the same for the same seeds.
    seed : int
        Seed of RLlib's env runners and networks.
    smoke : bool
        Tiny batches and networks (tests).
    overrides : dict, optional
        ``config.training`` arguments that replace the mapped hyperparameters.

    Returns
    -------
    ray.rllib.algorithms.algorithm_config.AlgorithmConfig

    Notes
    -----
    PPO, from :data:`agents.hyperparams.HYPERPARAMS` ``["ppo"]`` (SB3 name -> RLlib):
    ``n_steps * N_ENVS`` -> ``train_batch_size_per_learner`` (512), ``batch_size`` ->
    ``minibatch_size``, ``n_epochs`` -> ``num_epochs``, ``gae_lambda`` -> ``lambda_``,
    ``clip_range`` -> ``clip_param``, ``vf_coef`` -> ``vf_loss_coeff``, ``max_grad_norm`` ->
    ``grad_clip``; net ``[64, 64]`` tanh. SAC, from ``["sac"]``: ``learning_rate`` ->
    ``actor_lr``, ``critic_lr``, ``alpha_lr``; ``buffer_size`` -> the replay buffer's
    capacity; ``learning_starts`` -> ``num_steps_sampled_before_learning_starts``;
    ``batch_size`` -> ``train_batch_size_per_learner``; ``ent_coef="auto_0.01"`` ->
    ``initial_alpha=0.01``; ``tau``, ``gamma``, ``target_entropy`` as they are; net
    ``[64, 64]`` relu. VecNormalize's observation part -> RLlib's ``MeanStdFilter``; RLlib has
    no reward normalisation.
    """
    import_ray("algo_config")
    from ray.rllib.core.rl_module.default_model_config import DefaultModelConfig

    from agents import hyperparams as H
    from battery_env._checks import choice, integer, real

    choice("algo", algo, RLLIB_ALGOS)
    choice("governor", governor, tuple(H.GOVERNOR_DEFAULTS))
    choice("vectorize", vectorize, tuple(VECTORIZE_MODES))
    real("plating_backoff_mV", plating_backoff_mV, lo=0.0)
    if plating_backoff_mV and governor == "none":
        raise ValueError("plating_backoff_mV: the back-off is the governor's; give a governor")
    num_env_runners = integer("num_env_runners", num_env_runners, lo=0)
    hp = H.get_hyperparams(algo)
    n_envs = H.N_ENVS[algo]
    if num_envs_per_env_runner is None:
        num_envs_per_env_runner = max(1, n_envs // max(1, num_env_runners))
    num_envs_per_env_runner = integer("num_envs_per_env_runner", num_envs_per_env_runner, lo=1)
    env_config: dict[str, Any] = dict(
        H.default_env_kwargs(algo, env_id) if env_kwargs is None else env_kwargs
    )
    env_config["governor"] = governor
    env_config["governor_kwargs"] = dict(
        H.GOVERNOR_DEFAULTS[governor] if governor_kwargs is None else governor_kwargs
    )
    if plating_backoff_mV:
        env_config["plating_backoff_mV"] = float(plating_backoff_mV)
    hidden = list(hp["policy_kwargs"]["net_arch"])
    if algo == "ppo":
        from ray.rllib.algorithms.ppo import PPOConfig

        cfg = PPOConfig()
        activation = hp["policy_kwargs"]["activation_fn"]
        training = {
            "train_batch_size_per_learner": hp["n_steps"] * n_envs,
            "minibatch_size": hp["batch_size"],
            "num_epochs": hp["n_epochs"],
            "lr": hp["learning_rate"],
            "gamma": hp["gamma"],
            "lambda_": hp["gae_lambda"],
            "clip_param": hp["clip_range"],
            "vf_loss_coeff": hp["vf_coef"],
            "entropy_coeff": hp["ent_coef"],
            "grad_clip": hp["max_grad_norm"],
            "grad_clip_by": "global_norm",
        }
        if smoke:
            training.update(train_batch_size_per_learner=64, minibatch_size=32, num_epochs=1)
    else:
        from ray.rllib.algorithms.sac import SACConfig

        cfg = SACConfig()
        activation = "relu"
        ent = str(hp["ent_coef"])
        training = {
            "actor_lr": hp["learning_rate"],
            "critic_lr": hp["learning_rate"],
            "alpha_lr": hp["learning_rate"],
            "gamma": hp["gamma"],
            "tau": hp["tau"],
            "initial_alpha": float(ent.split("_")[1]) if ent.startswith("auto_") else 1.0,
            "target_entropy": hp["target_entropy"],
            "train_batch_size_per_learner": hp["batch_size"],
            "num_steps_sampled_before_learning_starts": hp["learning_starts"],
            "replay_buffer_config": {
                "type": "PrioritizedEpisodeReplayBuffer",
                "capacity": hp["buffer_size"],
                "alpha": 0.6,
                "beta": 0.4,
            },
        }
        if smoke:
            training.update(
                train_batch_size_per_learner=32, num_steps_sampled_before_learning_starts=32
            )
    if smoke:
        hidden = [16, 16]
    training.update(overrides or {})
    cfg = (
        cfg.environment(env_id, env_config=env_config)
        .framework("torch")
        .env_runners(
            num_env_runners=num_env_runners,
            num_envs_per_env_runner=num_envs_per_env_runner,
            gym_env_vectorize_mode=VECTORIZE_MODES[vectorize],
            num_cpus_per_env_runner=1,
            rollout_fragment_length="auto",
            env_to_module_connector=_mean_std_filter,
        )
        .learners(num_learners=0)
        .training(**training)
        .rl_module(
            model_config=DefaultModelConfig(fcnet_hiddens=hidden, fcnet_activation=activation)
        )
        .debugging(seed=seed)
    )
    if algo == "sac" and smoke:
        cfg.reporting(min_sample_timesteps_per_iteration=64, min_time_s_per_iteration=0)
    return cfg


def ppo_config(
    env_id: str = "battery_env/FastCharge-v0", governor: str = "none", **kwargs: Any
) -> Any:
    """:func:`algo_config` of ``"ppo"`` (the PPO recipe; same arguments)."""
    return algo_config("ppo", env_id, governor, **kwargs)


@dataclass
class RLlibRun:
    """What :func:`train_rllib` did.

    Attributes
    ----------
    history : list of dict
        Per iteration: ``iteration``, ``env_steps`` (cumulative), ``episodes`` (cumulative),
        ``episode_return_mean``, ``episode_len_mean``, ``wall_s`` (cumulative), ``sample_s``
        and ``learn_s`` (RLlib's timers of sampling and of the learner update; RLlib smooths
        them over iterations).
    env_steps : int
        Env steps sampled in total.
    wall_s : float
        Wall time of the training iterations (not of building the algorithm).
    build_s : float
        Wall time of ``config.build_algo()`` (starting env runners, first kernel load).
    checkpoint : str or None
        Where the trained algorithm was saved.
    """

    history: list[dict[str, Any]] = field(default_factory=list)
    env_steps: int = 0
    wall_s: float = 0.0
    build_s: float = 0.0
    checkpoint: str | None = None

    @property
    def env_steps_per_s(self) -> float:
        """Training throughput: env steps sampled per second of training wall time."""
        return self.env_steps / self.wall_s if self.wall_s > 0 else float("nan")


def _num(x: Any) -> float:
    try:
        v = float(x)
    except (TypeError, ValueError):
        return float("nan")
    return v


def train_rllib(
    config: Any,
    iterations: int = 10,
    *,
    time_budget_s: float | None = None,
    out_dir: str | os.PathLike | None = None,
    progress: bool = False,
) -> RLlibRun:
    """Build ``config``'s algorithm and train it; optionally save it and its progress.

    Parameters
    ----------
    config : AlgorithmConfig
        E.g. :func:`ppo_config`. Ray must be initialised (:func:`init_ray`) and the envs
        registered (this function calls :func:`register_ray_envs`).
    iterations : int
        Training iterations (each samples ``train_batch_size_per_learner`` env steps).
    time_budget_s : float, optional
        Stop after the iteration that passes this wall time.
    out_dir : path, optional
        Write ``progress.csv`` (the history) and a checkpoint (``DIR/checkpoint``) there.
    progress : bool
        Print one line per iteration.

    Returns
    -------
    RLlibRun
    """
    from battery_env._checks import integer

    iterations = integer("iterations", iterations, lo=1)
    register_ray_envs()
    t0 = time.perf_counter()
    algo = config.build_algo()
    run = RLlibRun(build_s=time.perf_counter() - t0)
    try:
        t1 = time.perf_counter()
        for _ in range(iterations):
            res = algo.train()
            er = res.get("env_runners", {})
            run.env_steps = int(_num(res.get("num_env_steps_sampled_lifetime", 0)))
            row = {
                "iteration": int(res["training_iteration"]),
                "env_steps": run.env_steps,
                "episodes": int(_num(er.get("num_episodes_lifetime", 0))),
                "episode_return_mean": _num(er.get("episode_return_mean")),
                "episode_len_mean": _num(er.get("episode_len_mean")),
                "wall_s": time.perf_counter() - t1,
                "sample_s": _num(res.get("timers", {}).get("env_runner_sampling_timer")),
                "learn_s": _num(res.get("timers", {}).get("learner_update_timer")),
            }
            run.history.append(row)
            if progress:
                print(
                    f"iter {row['iteration']:3d}  steps {row['env_steps']:7d}  episodes "
                    f"{row['episodes']:5d}  return {row['episode_return_mean']:9.2f}  "
                    f"{row['env_steps'] / row['wall_s']:7.1f} steps/s",
                    flush=True,
                )
            if time_budget_s is not None and row["wall_s"] >= time_budget_s:
                break
        run.wall_s = time.perf_counter() - t1
        if out_dir is not None:
            out = Path(out_dir).resolve()
            out.mkdir(parents=True, exist_ok=True)
            with (out / "progress.csv").open("w", newline="") as fh:
                w = csv.DictWriter(fh, fieldnames=list(run.history[0]))
                w.writeheader()
                w.writerows(run.history)
            run.checkpoint = str(algo.save_to_path(str(out / "checkpoint")))
    finally:
        algo.stop()
    return run


# ------------------------------------------------------------------------------ Tune
#: Columns of the parameter study's table, in order.
CHARGE_TIME_COLUMNS = (
    "params",
    "plating_margin_mV",
    "max_c_rate",
    "start_soc",
    "target_soc",
    "charge_time_min",
    "final_soc",
    "mean_c_rate",
    "min_eta_sr_mV",
    "time_in_violation_s",
    "mean_beta",
    "forward_sims",
    "limiting",
)

_TEXT = ("params", "limiting")


def run_charge(
    params: str = "paper",
    plating_margin_mV: float = 0.0,
    max_c_rate: float = 3.0,
    start_soc: float = 0.3,
    target_soc: float = 0.8,
    dt: float = 10.0,
) -> dict[str, Any]:
    """One MRG-governed maximum-current charge on FastCharge; the row of the study's table.

    The reference is the largest charging current (``max_c_rate`` C) at every control period
    of ``dt`` seconds; the MRG (:data:`agents.hyperparams.GOVERNOR_DEFAULTS`, horizon one
    period, 1 s prediction steps) on the set's default constraints with the plating limit
    ``eta_sr >= plating_margin_mV`` cuts it (``battery_env.constraints.default_for``).

    Returns
    -------
    dict
        The :data:`CHARGE_TIME_COLUMNS`: ``charge_time_min`` (NaN when the target is not
        reached within the episode's hour), ``mean_c_rate`` of the applied current,
        ``min_eta_sr_mV`` (smallest plating overpotential seen at the control steps),
        ``mean_beta``, ``forward_sims`` (the MRG's), ``limiting`` (the constraint that limited
        the most control periods, ``"-"`` if none did).
    """
    from battery_env import constraints as C
    from battery_env._checks import real, single_threaded_blas

    real("plating_margin_mV", plating_margin_mV, lo=0.0)
    cons = C.default_for(params, plating_margin=plating_margin_mV / 1000.0)
    env_config = {
        "params": params,
        "constraints": cons,
        "max_c_rate": real("max_c_rate", max_c_rate),
        "target_soc": real("target_soc", target_soc),
        "initial_soc": real("start_soc", start_soc),
        "dt": real("dt", dt),
        "governor": "mrg",
        "governor_kwargs": {"horizon": None, "dt": None, "tol": 0.005},
    }
    with single_threaded_blas():
        env = env_from_config("battery_env/FastCharge-v0", env_config)
        try:
            env.reset(seed=0)
            base = env.unwrapped
            min_eta, betas, sims, currents = math.inf, [], 0, []
            limiting: dict[str, int] = {}
            action = env.action_space.high.copy()  # the largest charging current
            done, info = False, {}
            while not done:
                _, _, terminated, truncated, info = env.step(action)
                done = terminated or truncated
                eta = float(info["margins"]["eta_sr_min"]) + cons["eta_sr_min"].limit
                min_eta = min(min_eta, eta)
                betas.append(float(info["beta"]))
                sims += int(info["n_forward_sims"])
                currents.append(float(info["current"]))
                if info.get("limiting"):
                    limiting[info["limiting"]] = limiting.get(info["limiting"], 0) + 1
            summary = info.get("summary", {})
            ct = info.get("charge_time_s", float("nan"))
        finally:
            env.close()
    return {
        "params": params,
        "plating_margin_mV": float(plating_margin_mV),
        "max_c_rate": float(max_c_rate),
        "start_soc": float(start_soc),
        "target_soc": float(target_soc),
        "charge_time_min": float(ct) / 60.0,
        "final_soc": float(summary.get("final_soc", float("nan"))),
        "mean_c_rate": -sum(currents) / len(currents) / base.model.one_c,
        "min_eta_sr_mV": 1000.0 * min_eta,
        "time_in_violation_s": float(summary.get("total_time_in_violation_s", float("nan"))),
        "mean_beta": sum(betas) / len(betas),
        "forward_sims": sims,
        "limiting": max(limiting, key=limiting.get) if limiting else "-",
    }


def charge_time_trial(config: dict[str, Any]) -> None:
    """Ray Tune function trainable: :func:`run_charge` of ``config``, reported once."""
    from ray import tune

    tune.report(run_charge(**config))


@dataclass
class SweepResult:
    """The parameter study's table: ``rows`` (dicts of :data:`CHARGE_TIME_COLUMNS`, in grid
    order), the files written, and its markdown text."""

    rows: list[dict[str, Any]]
    csv: Path
    md: Path
    markdown: str
    wall_s: float


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return "-" if not math.isfinite(v) else f"{v:.4g}"
    return str(v)


def sweep_charge_time(
    out_dir: str | os.PathLike = "results/ray/sweep",
    *,
    plating_margins_mV: Sequence[float] = (0.0, 5.0, 10.0, 20.0),
    max_c_rates: Sequence[float] = (2.0, 3.0),
    params: Sequence[str] = ("chen2020",),
    start_soc: float = 0.1,
    target_soc: float = 0.8,
    max_concurrent_trials: int | None = None,
) -> SweepResult:
    """MRG charge time against plating back-off x reference C-rate x parameter set, on Tune.

    One Tune trial per grid point (``ray.tune.Tuner`` over ``tune.grid_search`` axes, one CPU
    each, on the cluster :func:`init_ray` joined), each :func:`run_charge`; the results go
    into ONE table, ``OUT/charge_time.csv`` and ``OUT/charge_time.md`` (Tune's own trial logs
    under ``OUT/tune``).

    Returns
    -------
    SweepResult
    """
    init_ray()
    from ray import tune

    out = Path(out_dir).resolve()
    out.mkdir(parents=True, exist_ok=True)
    grid = {
        "params": tune.grid_search(list(params)),
        "plating_margin_mV": tune.grid_search([float(m) for m in plating_margins_mV]),
        "max_c_rate": tune.grid_search([float(c) for c in max_c_rates]),
        "start_soc": float(start_soc),
        "target_soc": float(target_soc),
    }
    w0 = time.perf_counter()
    tuner = tune.Tuner(
        tune.with_resources(charge_time_trial, {"cpu": 1}),
        param_space=grid,
        tune_config=tune.TuneConfig(max_concurrent_trials=max_concurrent_trials),
        run_config=tune.RunConfig(name="charge_time", storage_path=str(out / "tune"), verbose=0),
    )
    grid_result = tuner.fit()
    errors = [str(r.error) for r in grid_result if r.error is not None]
    if errors:
        raise RuntimeError(f"sweep: {len(errors)} trial(s) failed, first: {errors[0]}")
    rows = [{k: r.metrics[k] for k in CHARGE_TIME_COLUMNS} for r in grid_result]
    order = {p: i for i, p in enumerate(params)}
    rows.sort(key=lambda r: (order[r["params"]], r["max_c_rate"], r["plating_margin_mV"]))
    wall = time.perf_counter() - w0
    csv_path, md_path = out / "charge_time.csv", out / "charge_time.md"
    with csv_path.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(CHARGE_TIME_COLUMNS))
        w.writeheader()
        w.writerows(rows)
    lines = [
        f"MRG-governed maximum-current charge, SOC {start_soc:g} -> {target_soc:g} "
        f"(FastCharge, 10 s control period), against the plating back-off eta_sr >= margin; "
        f"{len(rows)} Ray Tune trials in {wall:.0f} s.",
        "",
        "| " + " | ".join(CHARGE_TIME_COLUMNS) + " |",
        "|" + "|".join("---" if c in _TEXT else "---:" for c in CHARGE_TIME_COLUMNS) + "|",
    ]
    lines += ["| " + " | ".join(_fmt(r[c]) for c in CHARGE_TIME_COLUMNS) + " |" for r in rows]
    text = "\n".join(lines) + "\n"
    md_path.write_text(text)
    return SweepResult(rows, csv_path, md_path, text, wall)


# ------------------------------------------------------------------------------ Tune: training
#: Columns of the training sweep's table, in order.
TRAINING_COLUMNS = (
    "algo",
    "seed",
    "plating_backoff_mV",
    "env_steps",
    "train_wall_s",
    "env_steps_per_s",
    "train_return_mean",
    "eval_episodes",
    "eval_return_mean",
    "eval_success_rate",
    "eval_charge_time_min",
    "eval_final_soc",
    "eval_time_in_violation_s",
    "eval_min_eta_sr_mV",
    "eval_mean_beta",
)

_TRAINING_TEXT = ("algo",)

#: Seed of the evaluation starts: every trial's greedy policy charges from the same states.
EVAL_SEED = 12345


def _mean(xs: Sequence[float]) -> float:
    xs = [x for x in xs if x == x]
    return sum(xs) / len(xs) if xs else float("nan")


def evaluate_local(algo: Any, episodes: int = 2, seed: int = EVAL_SEED) -> dict[str, float]:
    """Greedy episodes of ``algo``'s policy on its driver env runner (``num_env_runners=0``).

    The runner's env (governed as in training, with its observation filter) is reseeded with
    ``seed`` first, so that every trial starts its evaluation from the same states. Margins
    and violation times are the env's, against its own (true) limits, not the governor's
    backed-off ones.

    Returns
    -------
    dict
        ``eval_*`` entries of :data:`TRAINING_COLUMNS`: ``success_rate`` (target reached
        without a hard violation), ``charge_time_min`` (mean over successful episodes, NaN
        if none), ``final_soc``, ``time_in_violation_s``, ``min_eta_sr_mV`` (smallest
        plating overpotential of any evaluation episode), ``mean_beta`` (the governor's mean
        scaling, NaN without one), ``return_mean``.
    """
    from battery_env._checks import integer

    episodes = integer("episodes", episodes, lo=1)
    runner = algo.env_runner_group.local_env_runner
    if runner is None or runner.env is None:
        raise ValueError("algo: evaluate_local needs sampling in the driver (num_env_runners=0)")
    sub = runner.env.unwrapped.envs[0].unwrapped
    limit = sub.constraints["eta_sr_min"].limit
    runner.env.reset(seed=seed)  # the sample's reset draws the starts from these generators
    eps = runner.sample(num_episodes=episodes, explore=False)
    done = [e for e in eps if e.is_done][:episodes]
    rows: dict[str, list[float]] = {k: [] for k in ("ret", "ok", "ct", "soc", "viol", "eta")}
    betas: list[float] = []
    for e in done:
        infos = e.get_infos()
        summary = infos[-1].get("summary", {})
        ok = bool(summary.get("success", False))
        rows["ret"].append(float(sum(e.get_rewards())))
        rows["ok"].append(float(ok))
        ct = summary.get("charge_time_s")
        rows["ct"].append(float(ct) / 60.0 if ok and ct is not None else float("nan"))
        rows["soc"].append(float(summary.get("final_soc", float("nan"))))
        rows["viol"].append(float(summary.get("total_time_in_violation_s", float("nan"))))
        worst = summary.get("worst_margins", {}).get("eta_sr_min", float("nan"))
        rows["eta"].append(1000.0 * (float(worst) + limit))
        betas += [float(i["beta"]) for i in infos[1:] if "beta" in i]
    return {
        "eval_episodes": len(done),
        "eval_return_mean": _mean(rows["ret"]),
        "eval_success_rate": _mean(rows["ok"]),
        "eval_charge_time_min": _mean(rows["ct"]),
        "eval_final_soc": _mean(rows["soc"]),
        "eval_time_in_violation_s": _mean(rows["viol"]),
        "eval_min_eta_sr_mV": min(rows["eta"], default=float("nan")),
        "eval_mean_beta": _mean(betas),
    }


def run_training(
    algo: str = "ppo",
    seed: int = 0,
    plating_backoff_mV: float = 0.0,
    env_steps: int = 2048,
    eval_episodes: int = 2,
    env_kwargs: dict[str, Any] | None = None,
    vectorize: str = "native",
    smoke: bool = False,
) -> dict[str, Any]:
    """Train one MRG-shielded RLlib agent on FastCharge and evaluate it; one table row.

    Parameters
    ----------
    algo : {"ppo", "sac"}
        :func:`algo_config`'s algorithm (the project's hyperparameters). SAC here: starts
        learning after ``min(1000, env_steps // 4)`` steps so that short budgets still train
        it, and samples 4 envs x 8 steps per update (RLlib's per-update overhead makes SB3's
        one update per env step cost ~0.3 s per step on this machine).
    seed : int
        RLlib's seed (networks, env runners).
    plating_backoff_mV : float
        The shield keeps ``eta_sr >= plating_backoff_mV``.
    env_steps : int
        Training budget: iterations until this many env steps were sampled.
    eval_episodes : int
        Greedy episodes of :func:`evaluate_local`.
    env_kwargs : dict, optional
        FastCharge arguments (default :func:`agents.hyperparams.default_env_kwargs`).
    vectorize : {"native", "sync"}
        :func:`algo_config`'s.
    smoke : bool
        Tiny networks and batches.

    Returns
    -------
    dict
        The :data:`TRAINING_COLUMNS`.
    """
    from agents import hyperparams as H
    from battery_env._checks import integer, single_threaded_blas

    env_steps = integer("env_steps", env_steps, lo=1)
    overrides, n_envs = None, None
    if algo == "sac":
        start = H.get_hyperparams("sac")["learning_starts"]
        overrides = {"num_steps_sampled_before_learning_starts": min(start, env_steps // 4)}
        n_envs = 4
    kwargs = None if env_kwargs is None else dict(env_kwargs)
    if kwargs is not None and algo in H.ALGO_ENV_KWARGS:
        kwargs = {**H.default_env_kwargs(algo, "battery_env/FastCharge-v0"), **kwargs}
    cfg = algo_config(
        algo,
        governor="mrg",
        env_kwargs=kwargs,
        plating_backoff_mV=plating_backoff_mV,
        vectorize=vectorize,
        num_envs_per_env_runner=n_envs,
        seed=int(seed),
        smoke=smoke,
        overrides=overrides,
    )
    if algo == "sac":
        cfg.env_runners(rollout_fragment_length=8)
    register_ray_envs()
    with single_threaded_blas():
        algo_obj = cfg.build_algo()
        try:
            t0 = time.perf_counter()
            steps, ret = 0, float("nan")
            while steps < env_steps:
                res = algo_obj.train()
                steps = int(_num(res.get("num_env_steps_sampled_lifetime", 0)))
                r = _num(res.get("env_runners", {}).get("episode_return_mean"))
                ret = r if r == r else ret
            wall = time.perf_counter() - t0
            ev = evaluate_local(algo_obj, eval_episodes)
        finally:
            algo_obj.stop()
    return {
        "algo": algo,
        "seed": int(seed),
        "plating_backoff_mV": float(plating_backoff_mV),
        "env_steps": steps,
        "train_wall_s": wall,
        "env_steps_per_s": steps / wall,
        "train_return_mean": ret,
        **ev,
    }


def training_trial(config: dict[str, Any]) -> None:
    """Ray Tune function trainable: :func:`run_training` of ``config``, reported once."""
    from ray import tune

    tune.report(run_training(**config))


def sweep_training(
    out_dir: str | os.PathLike = "results/ray/sweep",
    *,
    algos: Sequence[str] = ("ppo", "sac"),
    seeds: Sequence[int] = (0, 1),
    backoffs_mV: Sequence[float] = (0.0, 20.0),
    env_steps: int = 2048,
    eval_episodes: int = 2,
    env_kwargs: dict[str, Any] | None = None,
    smoke: bool = False,
    max_concurrent_trials: int | None = None,
) -> SweepResult:
    """Seeds x algorithms x governor back-off on Tune: train, evaluate, ONE table.

    One Tune trial per grid point (``tune.grid_search`` over ``algo``, ``seed`` and
    ``plating_backoff_mV``; one CPU each, sampling in the trial's process on the native vector
    env), each :func:`run_training`; the rows go into ``OUT/training.csv`` and
    ``OUT/training.md`` (Tune's trial logs under ``OUT/tune``).

    Returns
    -------
    SweepResult
        ``rows`` of :data:`TRAINING_COLUMNS`, sorted by algorithm, back-off and seed.
    """
    from battery_env._checks import choice

    for a in algos:
        choice("algos", a, RLLIB_ALGOS)
    init_ray()
    from ray import tune

    out = Path(out_dir).resolve()
    out.mkdir(parents=True, exist_ok=True)
    grid = {
        "algo": tune.grid_search(list(algos)),
        "seed": tune.grid_search([int(s) for s in seeds]),
        "plating_backoff_mV": tune.grid_search([float(b) for b in backoffs_mV]),
        "env_steps": int(env_steps),
        "eval_episodes": int(eval_episodes),
        "env_kwargs": env_kwargs,
        "smoke": bool(smoke),
    }
    w0 = time.perf_counter()
    tuner = tune.Tuner(
        tune.with_resources(training_trial, {"cpu": 1}),
        param_space=grid,
        tune_config=tune.TuneConfig(max_concurrent_trials=max_concurrent_trials),
        run_config=tune.RunConfig(name="training", storage_path=str(out / "tune"), verbose=0),
    )
    grid_result = tuner.fit()
    errors = [str(r.error) for r in grid_result if r.error is not None]
    if errors:
        raise RuntimeError(f"sweep: {len(errors)} trial(s) failed, first: {errors[0]}")
    rows = [{k: r.metrics[k] for k in TRAINING_COLUMNS} for r in grid_result]
    order = {a: i for i, a in enumerate(algos)}
    rows.sort(key=lambda r: (order[r["algo"]], r["plating_backoff_mV"], r["seed"]))
    wall = time.perf_counter() - w0
    csv_path, md_path = out / "training.csv", out / "training.md"
    with csv_path.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(TRAINING_COLUMNS))
        w.writeheader()
        w.writerows(rows)
    lines = [
        f"RLlib agents shielded by the MRG with a plating back-off (eta_sr >= back-off), "
        f"FastCharge, {env_steps} training env steps each, {eval_episodes} greedy evaluation "
        f"episode(s) from the same starts (seed {EVAL_SEED}); violations against the true "
        f"limits; {len(rows)} Ray Tune trials in {wall:.0f} s.",
        "",
        "| " + " | ".join(TRAINING_COLUMNS) + " |",
        "|" + "|".join("---" if c in _TRAINING_TEXT else "---:" for c in TRAINING_COLUMNS) + "|",
    ]
    lines += ["| " + " | ".join(_fmt(r[c]) for c in TRAINING_COLUMNS) + " |" for r in rows]
    text = "\n".join(lines) + "\n"
    md_path.write_text(text)
    return SweepResult(rows, csv_path, md_path, text, wall)


# ------------------------------------------------------------------------------ CLI
def build_train_parser(prog: str = "battery-env ray-train", add_help: bool = True):
    """Arguments of ``battery-env ray-train`` (RLlib PPO or SAC on a battery_env task)."""
    from agents import hyperparams as H

    ap = argparse.ArgumentParser(
        prog=prog,
        add_help=add_help,
        description="Train RLlib PPO or SAC on battery_env/FastCharge-v0 (optionally MRG/LMRG "
        "shielded) on a local Ray instance or the cluster of --address / RAY_ADDRESS, "
        "sampling from one native vector env per env runner (one batched model for its "
        "cells). Writes DIR/progress.csv and DIR/checkpoint. Needs the ray extra.",
    )
    ap.add_argument("--algo", choices=RLLIB_ALGOS, default="ppo", help="RLlib algorithm")
    ap.add_argument(
        "--env-id", default="battery_env/FastCharge-v0", help="battery_env id to train on"
    )
    ap.add_argument(
        "--governor",
        choices=tuple(H.GOVERNOR_DEFAULTS),
        default="none",
        help="shield around the policy: none, the MRG or the LMRG",
    )
    ap.add_argument(
        "--backoff-mv",
        type=float,
        default=0.0,
        help="the shield's plating back-off: it keeps eta_sr >= this [mV]",
    )
    ap.add_argument("--iterations", type=int, default=10, help="training iterations")
    ap.add_argument("--time-budget-s", type=float, default=None, help="stop after this [s]")
    ap.add_argument("--num-env-runners", type=int, default=0, help="remote sampling workers")
    ap.add_argument(
        "--num-envs-per-env-runner",
        type=int,
        default=None,
        help="envs per sampling worker (default: PPO 4, SAC 1, split over the workers)",
    )
    ap.add_argument(
        "--vectorize",
        choices=tuple(VECTORIZE_MODES),
        default="native",
        help="each runner's envs: one native vector env (native) or SyncVectorEnv of "
        "single envs (sync)",
    )
    ap.add_argument("--seed", type=int, default=0, help="seed of the env runners and networks")
    ap.add_argument("--smoke", action="store_true", help="tiny batches and networks")
    ap.add_argument("--out", type=Path, default=None, help="progress.csv and checkpoint here")
    ap.add_argument("--address", default=None, help='Ray cluster ("auto", ray://HOST:10001)')
    ap.add_argument("--num-cpus", type=int, default=None, help="CPUs of a local Ray instance")
    return ap


def build_sweep_parser(prog: str = "battery-env ray-sweep", add_help: bool = True):
    """Arguments of ``battery-env ray-sweep`` (the Tune studies)."""
    ap = argparse.ArgumentParser(
        prog=prog,
        add_help=add_help,
        description="Ray Tune sweeps writing one table. --study charge-time: MRG-governed "
        "maximum-current charge time against the plating back-off and the reference C-rate "
        "(OUT/charge_time.csv, .md). --study training: seeds x RLlib algorithms x the "
        "shield's plating back-off, each trial trains and evaluates an agent "
        "(OUT/training.csv, .md). Needs the ray extra.",
    )
    ap.add_argument(
        "--study",
        choices=("charge-time", "training"),
        default="charge-time",
        help="which sweep",
    )
    ap.add_argument("--out", type=Path, default=Path("results/ray/sweep"), help="output directory")
    ap.add_argument(
        "--margins-mv",
        type=float,
        nargs="+",
        default=None,
        help="plating back-offs: eta_sr >= margin [mV] (default 0 5 10 20; training: 0 20)",
    )
    ap.add_argument(
        "--c-rates",
        type=float,
        nargs="+",
        default=[2.0, 3.0],
        help="charge-time: reference (maximum) charging C-rates",
    )
    ap.add_argument("--params", nargs="+", default=["chen2020"], help="parameter sets")
    ap.add_argument("--start-soc", type=float, default=0.1, help="charge-time: SOC at the start")
    ap.add_argument(
        "--target-soc", type=float, default=0.8, help="SOC that ends the charge (both studies)"
    )
    ap.add_argument(
        "--algos",
        nargs="+",
        choices=RLLIB_ALGOS,
        default=["ppo", "sac"],
        help="training: algorithms",
    )
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1], help="training: seeds")
    ap.add_argument("--env-steps", type=int, default=2048, help="training: env steps per trial")
    ap.add_argument(
        "--eval-episodes", type=int, default=2, help="training: greedy evaluation episodes"
    )
    ap.add_argument("--smoke", action="store_true", help="training: tiny batches and networks")
    ap.add_argument("--max-concurrent", type=int, default=None, help="trials at once")
    ap.add_argument("--address", default=None, help='Ray cluster ("auto", ray://HOST:10001)')
    ap.add_argument("--num-cpus", type=int, default=None, help="CPUs of a local Ray instance")
    return ap


def main_train(args: argparse.Namespace | Sequence[str] | None = None) -> RLlibRun:
    """``battery-env ray-train``: train, print the throughput, save."""
    if not isinstance(args, argparse.Namespace):
        args = build_train_parser().parse_args(args)
    init_ray(args.address, args.num_cpus)
    cfg = algo_config(
        args.algo,
        args.env_id,
        governor=args.governor,
        plating_backoff_mV=args.backoff_mv,
        num_env_runners=args.num_env_runners,
        num_envs_per_env_runner=args.num_envs_per_env_runner,
        vectorize=args.vectorize,
        seed=args.seed,
        smoke=args.smoke,
    )
    run = train_rllib(
        cfg, args.iterations, time_budget_s=args.time_budget_s, out_dir=args.out, progress=True
    )
    print(
        f"{run.env_steps} env steps in {run.wall_s:.1f} s ({run.env_steps_per_s:.1f} steps/s; "
        f"build {run.build_s:.1f} s)" + (f"; checkpoint {run.checkpoint}" if run.checkpoint else "")
    )
    return run


def main_sweep(args: argparse.Namespace | Sequence[str] | None = None) -> SweepResult:
    """``battery-env ray-sweep``: run the study, print its table."""
    if not isinstance(args, argparse.Namespace):
        args = build_sweep_parser().parse_args(args)
    init_ray(args.address, args.num_cpus)
    if args.study == "training":
        if len(args.params) != 1:
            raise ValueError(f"--params: the training study takes one set, got {args.params}")
        params = args.params[0]
        res = sweep_training(
            args.out,
            algos=args.algos,
            seeds=args.seeds,
            backoffs_mV=args.margins_mv if args.margins_mv is not None else [0.0, 20.0],
            env_steps=args.env_steps,
            eval_episodes=args.eval_episodes,
            env_kwargs={"params": params, "target_soc": args.target_soc},
            smoke=args.smoke,
            max_concurrent_trials=args.max_concurrent,
        )
    else:
        res = sweep_charge_time(
            args.out,
            plating_margins_mV=(
                args.margins_mv if args.margins_mv is not None else [0.0, 5.0, 10.0, 20.0]
            ),
            max_c_rates=args.c_rates,
            params=args.params,
            start_soc=args.start_soc,
            target_soc=args.target_soc,
            max_concurrent_trials=args.max_concurrent,
        )
    print(res.markdown)
    print(f"table: {res.csv}, {res.md}")
    print(json.dumps({"trials": len(res.rows), "wall_s": round(res.wall_s, 1)}))
    return res
