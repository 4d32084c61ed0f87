"""Ray recipes: RLlib training on battery_env, a Ray Tune parameter study, a Ray cluster.

Needs the optional ``ray`` extra (``pip install "battery_env[ray]"``: Ray Core, Tune and
RLlib's dependencies); Ray is imported only inside these functions, and a missing install is an
``ImportError`` that names the extra. The paper reproduction's worker pool on Ray is
``battery-env reproduce --backend ray`` (:mod:`governors.paper.pool`).

RLlib
    :func:`register_ray_envs` registers every battery_env id with
    ``ray.tune.registry.register_env`` under its Gymnasium id, so RLlib's env runners (local or
    remote, on any node of a cluster) build it from the registry. ``env_config`` holds the
    ``gym.make`` arguments plus ``"governor"`` (``"none"``, ``"mrg"``, ``"lmrg"``) and
    ``"governor_kwargs"``: the stack is :func:`agents.envs.make_env`'s, the one SB3 trains on.
    :func:`ppo_config` is a PPO config on FastCharge with the project's PPO hyperparameters
    (:data:`agents.hyperparams.HYPERPARAMS`), governed or not; :func:`train_rllib` runs it for
    a number of iterations or a time budget and reports env steps per second. The native
    vector env (``gym.make_vec(..., vectorization_mode="vector_entry_point")``, issue 13 item 2)
    is not wired in yet: RLlib's env runners vectorise single envs with Gymnasium's
    ``SyncVectorEnv`` (``num_envs_per_env_runner``).

Tune
    :func:`sweep_charge_time` is a parameter study with ``ray.tune.Tuner`` and a function
    trainable (:func:`charge_time_trial`): the MRG-governed maximum-current charge of
    FastCharge against the plating back-off (``eta_sr >= margin``) and the reference C-rate,
    one trial per grid point, written as ONE table (``charge_time.csv`` and ``.md``).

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
def env_from_config(env_id: str, env_config: Any = None):
    """The env an RLlib env runner builds for ``env_id`` from its ``env_config``.

    Parameters
    ----------
    env_id : str
        A battery_env id.
    env_config : mapping, optional
        ``gym.make`` arguments plus ``"governor"`` / ``"governor_kwargs"`` (see
        :func:`agents.envs.make_env`). RLlib's ``EnvContext`` (worker and vector indices) is
        a dict of exactly these keys.

    Returns
    -------
    gymnasium.Env
    """
    from agents.envs import make_env

    cfg = dict(env_config or {})
    governor = cfg.pop("governor", "none")
    governor_kwargs = cfg.pop("governor_kwargs", None)
    return make_env(env_id, cfg, governor=governor, governor_kwargs=governor_kwargs)


def register_ray_envs() -> list[str]:
    """Register every battery_env id with ``ray.tune.registry.register_env``.

    Each name is the Gymnasium id (``"battery_env/FastCharge-v0"``, ...); its creator is
    :func:`env_from_config` (governed when ``env_config["governor"]`` says so). The registry
    lives in the Ray cluster, so remote env runners find the creator; they import
    battery_env themselves (installed on every node, or shipped with the job's
    ``runtime_env``). Call it after :func:`init_ray` (it is idempotent).

    Returns
    -------
    list of str
        The registered names.
    """
    import functools

    import_ray("register_ray_envs")
    from ray.tune.registry import register_env

    from battery_env.envs import ENV_IDS

    for env_id in ENV_IDS:
        register_env(env_id, functools.partial(env_from_config, env_id))
    return list(ENV_IDS)


def _mean_std_filter(env: Any = None, spaces: Any = None, device: Any = None) -> Any:
    """RLlib's running observation normalisation (the role of SB3's VecNormalize here)."""
    from ray.rllib.connectors.env_to_module.mean_std_filter import MeanStdFilter

    return MeanStdFilter()


def ppo_config(
    env_id: str = "battery_env/FastCharge-v0",
    governor: str = "none",
    *,
    env_kwargs: dict[str, Any] | None = None,
    governor_kwargs: dict[str, Any] | None = None,
    num_env_runners: int = 0,
    num_envs_per_env_runner: int | None = None,
    seed: int = 0,
    smoke: bool = False,
    overrides: dict[str, Any] | None = None,
) -> Any:
    """An RLlib ``PPOConfig`` on a battery_env task with the project's PPO hyperparameters.

    Parameters
    ----------
    env_id : str
        A registered battery_env id (:func:`register_ray_envs`).
    governor : {"none", "mrg", "lmrg"}
        Shield around the policy (:func:`agents.envs.build_governor`).
    env_kwargs, governor_kwargs : dict, optional
        Default :func:`agents.hyperparams.default_env_kwargs` (``dt = 10`` s on FastCharge)
        and :data:`agents.hyperparams.GOVERNOR_DEFAULTS`.
    num_env_runners : int
        Remote sampling workers (0: sample in the driver).
    num_envs_per_env_runner : int, optional
        Envs per runner (default :data:`agents.hyperparams.N_ENVS` for PPO, 4, split over
        the runners).
    seed : int
        Seed of RLlib's env runners and networks.
    smoke : bool
        Tiny batches and networks (tests).
    overrides : dict, optional
        ``config.training`` arguments that replace the mapped hyperparameters.

    Returns
    -------
    ray.rllib.algorithms.ppo.PPOConfig

    Notes
    -----
    Mapping from :data:`agents.hyperparams.HYPERPARAMS` ``["ppo"]`` (SB3 name -> RLlib):
    ``n_steps * N_ENVS`` -> ``train_batch_size_per_learner`` (512), ``batch_size`` ->
    ``minibatch_size``, ``n_epochs`` -> ``num_epochs``, ``gae_lambda`` -> ``lambda_``,
    ``clip_range`` -> ``clip_param``, ``vf_coef`` -> ``vf_loss_coeff``, ``max_grad_norm`` ->
    ``grad_clip``; net ``[64, 64]`` tanh; VecNormalize's observation part -> RLlib's
    ``MeanStdFilter``. RLlib has no reward normalisation and its own initial log-std (0).
    """
    import_ray("ppo_config")
    from ray.rllib.algorithms.ppo import PPOConfig
    from ray.rllib.core.rl_module.default_model_config import DefaultModelConfig

    from agents import hyperparams as H
    from battery_env._checks import choice, integer

    choice("governor", governor, tuple(H.GOVERNOR_DEFAULTS))
    num_env_runners = integer("num_env_runners", num_env_runners, lo=0)
    hp = H.get_hyperparams("ppo")
    n_envs = H.N_ENVS["ppo"]
    if num_envs_per_env_runner is None:
        num_envs_per_env_runner = max(1, n_envs // max(1, num_env_runners))
    num_envs_per_env_runner = integer("num_envs_per_env_runner", num_envs_per_env_runner, lo=1)
    env_config: dict[str, Any] = dict(
        H.default_env_kwargs("ppo", env_id) if env_kwargs is None else env_kwargs
    )
    env_config["governor"] = governor
    env_config["governor_kwargs"] = dict(
        H.GOVERNOR_DEFAULTS[governor] if governor_kwargs is None else governor_kwargs
    )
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
    hidden = list(hp["policy_kwargs"]["net_arch"])
    if smoke:
        training.update(train_batch_size_per_learner=64, minibatch_size=32, num_epochs=1)
        hidden = [16, 16]
    training.update(overrides or {})
    return (
        PPOConfig()
        .environment(env_id, env_config=env_config)
        .framework("torch")
        .env_runners(
            num_env_runners=num_env_runners,
            num_envs_per_env_runner=num_envs_per_env_runner,
            num_cpus_per_env_runner=1,
            rollout_fragment_length="auto",
            env_to_module_connector=_mean_std_filter,
        )
        .learners(num_learners=0)
        .training(**training)
        .rl_module(
            model_config=DefaultModelConfig(
                fcnet_hiddens=hidden, fcnet_activation=hp["policy_kwargs"]["activation_fn"]
            )
        )
        .debugging(seed=seed)
    )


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


# ------------------------------------------------------------------------------ CLI
def build_train_parser(prog: str = "battery-env ray-train", add_help: bool = True):
    """Arguments of ``battery-env ray-train`` (RLlib PPO on FastCharge)."""
    from agents import hyperparams as H

    ap = argparse.ArgumentParser(
        prog=prog,
        add_help=add_help,
        description="Train RLlib PPO on battery_env/FastCharge-v0 (optionally MRG/LMRG "
        "shielded) on a local Ray instance or the cluster of --address / RAY_ADDRESS. "
        "Writes DIR/progress.csv and DIR/checkpoint. Needs the ray extra.",
    )
    ap.add_argument(
        "--governor",
        choices=tuple(H.GOVERNOR_DEFAULTS),
        default="none",
        help="shield around the policy: none, the MRG or the LMRG",
    )
    ap.add_argument("--iterations", type=int, default=10, help="training iterations")
    ap.add_argument("--time-budget-s", type=float, default=None, help="stop after this [s]")
    ap.add_argument("--num-env-runners", type=int, default=0, help="remote sampling workers")
    ap.add_argument(
        "--num-envs-per-env-runner",
        type=int,
        default=None,
        help="envs per sampling worker (default: 4 split over the workers)",
    )
    ap.add_argument("--seed", type=int, default=0, help="seed of the env runners and networks")
    ap.add_argument("--smoke", action="store_true", help="tiny batches and networks")
    ap.add_argument("--out", type=Path, default=None, help="progress.csv and checkpoint here")
    ap.add_argument("--address", default=None, help='Ray cluster ("auto", ray://HOST:10001)')
    ap.add_argument("--num-cpus", type=int, default=None, help="CPUs of a local Ray instance")
    return ap


def build_sweep_parser(prog: str = "battery-env ray-sweep", add_help: bool = True):
    """Arguments of ``battery-env ray-sweep`` (the Tune charge-time study)."""
    ap = argparse.ArgumentParser(
        prog=prog,
        add_help=add_help,
        description="Ray Tune parameter study: MRG-governed maximum-current charge time "
        "against the plating back-off and the reference C-rate; writes OUT/charge_time.csv "
        "and OUT/charge_time.md. Needs the ray extra.",
    )
    ap.add_argument("--out", type=Path, default=Path("results/ray/sweep"), help="output directory")
    ap.add_argument(
        "--margins-mv",
        type=float,
        nargs="+",
        default=[0.0, 5.0, 10.0, 20.0],
        help="plating back-offs: eta_sr >= margin [mV]",
    )
    ap.add_argument(
        "--c-rates",
        type=float,
        nargs="+",
        default=[2.0, 3.0],
        help="reference (maximum) charging C-rates",
    )
    ap.add_argument("--params", nargs="+", default=["chen2020"], help="parameter sets")
    ap.add_argument("--start-soc", type=float, default=0.1, help="SOC at the start")
    ap.add_argument("--target-soc", type=float, default=0.8, help="SOC that ends the charge")
    ap.add_argument("--max-concurrent", type=int, default=None, help="trials at once")
    ap.add_argument("--address", default=None, help='Ray cluster ("auto", ray://HOST:10001)')
    ap.add_argument("--num-cpus", type=int, default=None, help="CPUs of a local Ray instance")
    return ap


def main_train(args: argparse.Namespace | Sequence[str] | None = None) -> RLlibRun:
    """``battery-env ray-train``: train, print the throughput, save."""
    if not isinstance(args, argparse.Namespace):
        args = build_train_parser().parse_args(args)
    init_ray(args.address, args.num_cpus)
    cfg = ppo_config(
        governor=args.governor,
        num_env_runners=args.num_env_runners,
        num_envs_per_env_runner=args.num_envs_per_env_runner,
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
    res = sweep_charge_time(
        args.out,
        plating_margins_mV=args.margins_mv,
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
