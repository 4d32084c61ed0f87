"""Train a stable-baselines3 charging agent, with or without a reference-governor shield.

::

    python -m agents.train --algo {ppo,sac,td3} --env battery_env/FastCharge-v0 \\
        --governor {none,mrg,lmrg} --timesteps N --seed S --out DIR
    python -m agents.train --config DIR/config.json --out DIR2    # repeat a run exactly
    python -m agents.train --algo td3 --governor mrg --observation sensors \
        --estimator ekf --backoff 1.645 --out DIR      # output feedback (see below)

What a run does:

- ``N_ENVS[algo]`` environments (:func:`agents.envs.make_env`: the task, the shield if any,
  summary info, SB3 ``Monitor`` logging :data:`agents.envs.MONITOR_KEYS` to
  ``DIR/monitor/<rank>.monitor.csv``) in a ``DummyVecEnv`` (``--vec subproc`` for a
  ``SubprocVecEnv``), under ``VecNormalize`` (observations and rewards);
- an ``EvalCallback`` on a separately seeded, identically wrapped environment (its
  ``VecNormalize`` statistics synced from training, rewards unnormalised), logging the
  success rate from ``info["is_success"]`` to ``DIR/eval/evaluations.npz`` and the best
  model to ``DIR/eval/best_model.zip``;
- checkpoints (model + VecNormalize) every ``--checkpoint-freq`` steps under
  ``DIR/checkpoints/``; TensorBoard logs under ``DIR/tb/``; SB3's progress bar;
- at the end ``DIR/model.zip``, ``DIR/vecnormalize.pkl`` and ``DIR/config.json`` (every
  argument, the resolved hyperparameters, library versions, steps done, wall time).

Output feedback: ``--observation sensors`` gives the policy only a BMS's noisy readings of
V, I, T and the target SOC (the env's ``sensor``: ``Sensor()`` unless ``--sensor`` gives
its arguments as JSON), and ``--estimator ekf`` puts an extended Kalman filter on the DFN in
the shield: the MRG acts on its estimate with every constraint tightened by ``--backoff``
estimated standard deviations (:class:`governors.GovernorWrapper`). Rewards, costs and the
episode summaries stay on the true plant.

Fast shielded training (issue 13)::

    python -m agents.train --preset fast --seed 0 --out DIR     # PPO + MRG, 10 min budget

``--vec native`` trains on ONE native vector env of ``--n-envs`` cells
(``gym.make_vec(..., vectorization_mode="vector_entry_point")``) under the SB3 adapter
:class:`GovernedSB3VecEnv`: the shield is a :class:`governors.batch.BatchMRG` (or
``BatchLMRG``) over the cells, whose trial horizons are simulated in batched model calls;
same trajectories as the ``DummyVecEnv`` of shielded envs (tested), SB3's ``VecMonitor``
logging :data:`agents.envs.MONITOR_KEYS` to ``DIR/monitor/vec.monitor.csv``. With
``--estimator ekf`` the batched shield acts on a :class:`battery_env.estimation.BatchEKF`
over the cells (output feedback, ``--backoff``; equal to the ``DummyVecEnv`` of
``GovernorWrapper(..., estimator=EKF)`` envs, tested), with ``--estimator ukf`` on a
:class:`battery_env.estimation.BatchUKF` (all the cells' sigma points in one batched model
call; equal to the ``DummyVecEnv`` of ``GovernorWrapper(..., estimator=UKF)`` envs, tested).
``--train-governor-kwargs`` gives the shield other settings during training only (e.g. a
coarser ``tol``): evaluation (``EvalCallback``, :mod:`agents.evaluate`, the zoo) always uses
``--governor-kwargs``. ``--wall-minutes M`` is ``--time-budget-s 60*M``. ``--preset NAME``
takes a recipe of :data:`agents.hyperparams.PRESETS` (option defaults and hyperparameters;
options given explicitly win). The config records the training's wall and CPU time
(``cpu_time_s``: this process, all threads) and the machine's load averages before and after.

Hyperparameters live in :mod:`agents.hyperparams`. ``--time-budget-s`` stops training
cleanly after that much wall time; the config then records ``timesteps_done``, and
``--config`` (or the config's ``command``: ``--stop-at-steps <timesteps_done>``) repeats the
run with the same stopping point, hence the same updates. Torch runs single-threaded.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

try:
    from stable_baselines3.common.callbacks import BaseCallback

    from battery_env.envs.sb3 import SB3VecEnv
except ModuleNotFoundError as _err:  # the base install: say what to install, not a traceback
    from .cli import RL_EXTRA_HINT

    _missing = (_err.name or "stable_baselines3").split(".")[0]
    raise ModuleNotFoundError(RL_EXTRA_HINT.format(cmd="agents.train", missing=_missing)) from None

from . import hyperparams as H
from .envs import env_factory

__all__ = [
    "GovernedSB3VecEnv",
    "StopAtStepsCallback",
    "TimeBudgetCallback",
    "build_model",
    "main",
    "native_vec_env",
    "train",
]

#: VecEnv kinds of ``--vec``.
VECS = ("dummy", "subproc", "native")

#: ``--estimator`` values that ``--vec native`` batches (``BatchEKF``, ``BatchUKF``).
NATIVE_ESTIMATORS = ("none", "ekf", "ukf")

_ACTIVATIONS = {"tanh": "Tanh", "relu": "ReLU", "elu": "ELU", "leaky_relu": "LeakyReLU"}


def _algo_class(algo: str):
    from stable_baselines3 import PPO, SAC, TD3

    try:
        return {"ppo": PPO, "sac": SAC, "td3": TD3}[algo]
    except KeyError:
        raise ValueError(f"algo: expected one of {H.ALGOS}, got {algo!r}") from None


def _sb3_kwargs(hp: dict[str, Any], action_dim: int) -> dict[str, Any]:
    """JSON hyperparameters -> SB3 constructor arguments (activation, action noise)."""
    import torch.nn as nn

    kw = dict(hp)
    pk = dict(kw.pop("policy_kwargs", {}) or {})
    if isinstance(pk.get("activation_fn"), str):
        name = pk["activation_fn"]
        if name not in _ACTIVATIONS:
            raise ValueError(f"activation_fn: expected one of {sorted(_ACTIVATIONS)}, got {name!r}")
        pk["activation_fn"] = getattr(nn, _ACTIVATIONS[name])
    kw["policy_kwargs"] = pk
    std = kw.pop("action_noise_std", None)
    if std is not None:
        from stable_baselines3.common.noise import NormalActionNoise

        sigma = float(std) * np.ones(action_dim)
        kw["action_noise"] = NormalActionNoise(np.zeros(action_dim), sigma)
    return kw


class StopAtStepsCallback(BaseCallback):
    """Stop training at the first step where ``num_timesteps >= n`` (as a time budget did).

    Repeats a run that :class:`TimeBudgetCallback` ended: same stopping point inside the
    rollout, so the same number of updates.
    """

    def __init__(self, n: int) -> None:
        super().__init__()
        self.n = int(n)

    def _on_step(self) -> bool:
        return self.num_timesteps < self.n


class TimeBudgetCallback(BaseCallback):
    """Stop training once ``budget_s`` seconds of wall time have passed since ``learn`` began.

    Parameters
    ----------
    budget_s : float
        Wall-time budget [s].

    Attributes
    ----------
    stopped : bool
        True when the budget ended the run.
    """

    def __init__(self, budget_s: float) -> None:
        super().__init__()
        self.budget_s = float(budget_s)
        self.stopped = False
        self._t0 = 0.0

    def _on_training_start(self) -> None:
        self._t0 = time.perf_counter()

    def _on_step(self) -> bool:
        if time.perf_counter() - self._t0 > self.budget_s:
            self.stopped = True
            return False
        return True


def _summary_to_info(env: Any, info: dict[str, Any]) -> None:
    """What :class:`agents.envs.EpisodeSummaryInfo` adds to the final ``info`` of an episode.

    The native vector env steps its sub-environments with ``step_current``, below any
    wrapper, so the adapter does the wrapper's work itself (same keys, same values).
    """
    from .envs import SUMMARY_KEYS

    summary = info.get("summary")
    if summary is None:
        return
    for key in SUMMARY_KEYS:
        if key in summary:
            info[key] = summary[key]
    ct = summary.get("charge_time_s")
    info["charge_time_s"] = float("nan") if ct is None else float(ct)
    worst = summary.get("worst_margins", {})
    info["worst_margin_norm"] = min(
        (
            worst[c.name] / env.cost_scales[c.name]
            for c in env.constraints
            if c.hard and c.name in worst
        ),
        default=float("nan"),
    )


class GovernedSB3VecEnv(SB3VecEnv):
    """SB3 ``VecEnv`` on a native vector env whose actions a batched governor shields.

    The SB3 twin of :class:`governors.batch.GovernedVectorEnv` (which is a Gymnasium
    vector wrapper with next-step autoreset, and which
    :class:`~battery_env.envs.sb3.SB3VecEnv` cannot wrap: it steps the cells itself).
    Per step, as :class:`governors.GovernorWrapper` does for one env: the action of cell
    ``i`` is its reference ``envs[i].action_to_current(a_i)``; the batched governor
    scales all references in one call; the governed current goes down as the action
    ``current_to_action(current)`` with the governor's simulated period offered to the
    cell (not simulated again). SB3 conventions as in ``SB3VecEnv`` (same-step
    autoreset, ``terminal_observation``, ``TimeLimit.truncated``); ``info`` gains the
    governor's entries (``beta``, ``i_ref``, ``i_applied``, ``n_forward_sims``,
    ``limiting``, ``governor_feasible``) and, on an episode's last step, the summary
    keys of :class:`agents.envs.EpisodeSummaryInfo`. A cell's governor memory is reset
    with its episode. The same seeds give the same trajectories as a ``DummyVecEnv`` of
    :func:`agents.envs.make_env` shielded envs (tested).

    With an ``estimator`` (output feedback, as ``GovernorWrapper(env, gov,
    estimator=EKF, backoff=k)`` per cell): a :class:`battery_env.estimation.BatchEKF`
    over the cells (:class:`governors.feedback.BatchFeedback`) starts each cell's filter
    from its reset reading, is fed every step's readings in one batched filter step, and
    the governor acts on the estimates with each cell's constraints backed off by
    ``backoff`` estimated standard deviations; ``info`` (and ``reset_infos``) gain
    ``soc_estimate`` and ``soc_std``; no simulated periods are offered.

    Parameters
    ----------
    venv : CellVectorEnv
        ``gym.make_vec(id, num_envs=N, vectorization_mode="vector_entry_point")``.
    governor : BatchMRG or BatchLMRG
        Over ``N`` cells of ``venv``'s model.
    estimator : optional
        ``EKF``, ``functools.partial(EKF, ...)``, ``BatchEKF`` or a partial of it (see
        :func:`governors.feedback.make_batch_estimator`), or a ``BatchEKF`` / ``BatchUKF``
        instance (copied); the env needs a sensor.
    backoff : float
        With an estimator, see :class:`governors.GovernorWrapper`.
    """

    def __init__(self, venv: Any, governor: Any, estimator: Any = None, backoff: float = 0.0):
        super().__init__(venv)
        if governor.n_cells != self.num_envs:
            raise ValueError(
                f"governor: governs {governor.n_cells} cells, the env has {self.num_envs}"
            )
        self.governor = governor
        self._results: list = []  # the governor's results of the current step
        e0 = self.venv.envs[0]
        self._substeps = int(e0.substeps)
        self._dt = float(e0.dt)
        h = e0.dt / e0.substeps
        self.feedback = None
        if estimator is not None:
            from governors.feedback import BatchFeedback

            if getattr(e0, "sensor", None) is None:
                raise ValueError(
                    "estimator: the environment has no sensor; make it with a sensor "
                    "(env_kwargs 'sensor', or observation='sensors')"
                )
            self.feedback = BatchFeedback(
                estimator, governor.model, self.num_envs, e0.sensor, backoff
            )
        elif backoff:
            raise ValueError("backoff: only used with an estimator")
        self._reuse = (
            governor.model is self.venv.model
            and abs(governor.dt - h) <= 1e-9 * h
            and governor.horizon >= e0.dt * (1.0 - 1e-9)
            and self.feedback is None
        )

    def reset(self) -> np.ndarray:
        """Reset every cell and forget every governor memory (and start the filters)."""
        obs = super().reset()
        self.governor.reset()
        if self.feedback is not None:
            self._start_filters(list(range(self.num_envs)))
        return obs

    def _start_filters(self, cells: list[int]) -> None:
        """Fresh filters for ``cells``, started from their reset readings."""
        fb = self.feedback
        infos = self.reset_infos
        fb.start(cells, [_measurement(infos[i]) for i in cells], "GovernedSB3VecEnv.reset")
        for i, extra in fb.info(cells):
            infos[i].update(extra)

    def step_wait(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[dict]]:
        """Step every cell (see :class:`~battery_env.envs.sb3.SB3VecEnv`); with an
        estimator, feed the filters the step's readings and restart those of ended episodes."""
        obs, rewards, dones, infos = super().step_wait()
        fb = self.feedback
        if fb is not None:
            fed = [i for i, info in enumerate(infos) if "model_error" not in info]
            fb.feed(fed, [_measurement(infos[i]) for i in fed], self._dt, self._substeps,
                    "GovernedSB3VecEnv.step_wait")  # fmt: skip
            for i, extra in fb.info(list(range(self.num_envs))):
                infos[i].update(extra)
            ended = np.flatnonzero(dones).tolist()
            if ended:
                self._start_filters(ended)
        return obs, rewards, dones, infos

    def _check_started(self) -> None:
        if not self.venv._started.all():
            raise RuntimeError("step_wait: call reset() before step()")

    def _currents(self, a: np.ndarray) -> list[float]:
        """Govern every cell's reference in one call; the currents the cells then apply."""
        envs = self.venv.envs
        cells = list(range(self.num_envs))
        refs = [envs[i].action_to_current(a[i]) for i in cells]
        if self.feedback is None:
            states = [envs[i].state for i in cells]
            results = self.governor(states, refs)
        else:  # on the estimates, backed off (no offers: _reuse is False)
            states = [None] * len(cells)
            results = self.feedback.govern(self.governor, cells, refs)
        currents = []
        for i, s, res in zip(cells, states, results, strict=True):
            if self._reuse and res.steps:
                envs[i].offer_transition(s, res.current, res.steps[: self._substeps])
            # the action GovernorWrapper would send, and the current it asks for
            currents.append(envs[i].action_to_current(envs[i].current_to_action(res.current)))
        self._results = results
        return currents

    def _add_info(self, i: int, info: dict) -> None:
        info.update(self._results[i].info())

    def _episode_end(self, i: int, info: dict) -> None:
        _summary_to_info(self.venv.envs[i], info)
        self.governor.reset([i])


def _measurement(info: dict) -> Any:
    """The sensor reading a cell's ``info`` carries (as ``GovernorWrapper`` reads it)."""
    from battery_env.estimation import Measurement

    return Measurement(
        voltage=float(info["measured_voltage"]),
        current=float(info["measured_current"]),
        temperature=float(info["measured_temperature"]),
    )


def native_vec_env(
    env_id: str,
    n_envs: int,
    env_kwargs: dict[str, Any] | None = None,
    governor: str = "none",
    governor_kwargs: dict[str, Any] | None = None,
    estimator: str = "none",
    estimator_kwargs: dict[str, Any] | None = None,
    backoff: float = 0.0,
):
    """An SB3 ``VecEnv`` of ``n_envs`` cells on the native vector env, shielded or not.

    Parameters
    ----------
    env_id : str
        A battery_env id with a native vector entry point (``gym.make_vec``).
    n_envs : int
        Number of cells.
    env_kwargs : dict, optional
        Task arguments (as in a config; a ``"sensor"`` dict becomes a ``Sensor``).
    governor : {"none", "mrg", "lmrg"}
        ``"mrg"``: a :class:`governors.batch.BatchMRG` over the cells; ``"lmrg"``: a
        :class:`governors.batch.BatchLMRG`; ``"none"``: the plain
        :class:`battery_env.envs.sb3.SB3VecEnv`.
    governor_kwargs : dict, optional
        Governor arguments (``horizon`` / ``dt`` of ``None``: the env's control period /
        sub-step, as in :func:`agents.envs.build_governor`).
    estimator : {"none", "ekf", "ukf"}
        Output feedback: ``"ekf"`` puts a :class:`battery_env.estimation.BatchEKF` over
        the cells in the shield, ``"ukf"`` a :class:`battery_env.estimation.BatchUKF` (the
        env needs a sensor: ``"sensor"`` in ``env_kwargs`` or ``observation="sensors"``).
    estimator_kwargs : dict, optional
        Filter options (as for :class:`battery_env.estimation.EKF` / ``UKF``).
    backoff : float
        Constraint tightening in estimated standard deviations (with an estimator).

    Returns
    -------
    VecEnv
        ``SB3VecEnv`` or :class:`GovernedSB3VecEnv`.
    """
    import gymnasium as gym

    from .envs import gym_kwargs

    if governor not in H.GOVERNOR_DEFAULTS:
        raise ValueError(
            f"governor: expected one of {tuple(H.GOVERNOR_DEFAULTS)}, got {governor!r}"
        )
    venv = gym.make_vec(
        env_id,
        num_envs=int(n_envs),
        vectorization_mode="vector_entry_point",
        **gym_kwargs(env_kwargs),
    )
    if estimator not in NATIVE_ESTIMATORS:
        raise ValueError(
            f"estimator: {estimator!r} has no batched form for the native vector env "
            f"(batched: {NATIVE_ESTIMATORS}); use a DummyVecEnv of agents.envs.make_env"
        )
    if estimator != "none" and governor == "none":
        raise ValueError(f"estimator: {estimator!r} needs a shield (governor 'mrg' or 'lmrg')")
    if estimator == "none" and backoff:
        raise ValueError("backoff: only used with an estimator")
    if governor == "none":
        return SB3VecEnv(venv)
    from governors.batch import BatchLMRG, BatchMRG

    base = venv.unwrapped
    e0 = base.envs[0]
    kw = dict(governor_kwargs or {})
    if kw.get("horizon") is None:
        kw["horizon"] = float(e0.dt)
    if kw.get("dt") is None:
        kw["dt"] = float(e0.dt) / int(e0.substeps)
    cls = BatchMRG if governor == "mrg" else BatchLMRG
    est = None
    if estimator != "none":
        from .envs import build_estimator

        # a factory; GovernedSB3VecEnv's BatchFeedback makes the BatchEKF / BatchUKF of it
        est = build_estimator(estimator, **dict(estimator_kwargs or {}))
    return GovernedSB3VecEnv(
        venv, cls(base.model, base.num_envs, **kw), estimator=est, backoff=float(backoff)
    )


def _vec_env(cfg: dict[str, Any], n_envs: int, seed: int, monitor: str | bool, vec: str):
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv
    from stable_baselines3.common.vec_env.vec_monitor import VecMonitor

    if vec == "native":
        from .envs import MONITOR_KEYS

        venv = native_vec_env(
            cfg["env_id"],
            n_envs,
            cfg["env_kwargs"],
            cfg["governor"],
            cfg.get("train_governor_kwargs") or cfg["governor_kwargs"],
            estimator=cfg.get("estimator", "none"),
            estimator_kwargs=cfg.get("estimator_kwargs") or {},
            backoff=cfg.get("backoff", 0.0),
        )
        if monitor is False or monitor is None:
            return venv
        filename = None if monitor is True else f"{monitor}vec"
        return VecMonitor(venv, filename=filename, info_keywords=MONITOR_KEYS)

    fns = [
        env_factory(
            rank=i,
            seed=seed,
            env_id=cfg["env_id"],
            env_kwargs=cfg["env_kwargs"],
            governor=cfg["governor"],
            governor_kwargs=cfg["governor_kwargs"],
            estimator=cfg.get("estimator", "none"),
            estimator_kwargs=cfg.get("estimator_kwargs") or {},
            backoff=cfg.get("backoff", 0.0),
            monitor=monitor,
        )
        for i in range(n_envs)
    ]
    if vec == "subproc" and n_envs > 1:
        return SubprocVecEnv(fns, start_method="fork" if os.name == "posix" else None)
    return DummyVecEnv(fns)


def build_model(cfg: dict[str, Any], venv, tensorboard_log: str | None = None, verbose: int = 0):
    """The SB3 model of a config (``algo``, ``hyperparams``, ``seed``) on ``venv``."""
    cls = _algo_class(cfg["algo"])
    kw = _sb3_kwargs(cfg["hyperparams"], int(np.prod(venv.action_space.shape)))
    return cls(
        "MlpPolicy",
        venv,
        seed=cfg["seed"],
        tensorboard_log=tensorboard_log,
        verbose=verbose,
        device="cpu",
        **kw,
    )


def _versions() -> dict[str, str]:
    import gymnasium
    import stable_baselines3
    import torch

    return {
        "python": platform.python_version(),
        "numpy": np.__version__,
        "gymnasium": gymnasium.__version__,
        "stable_baselines3": stable_baselines3.__version__,
        "torch": torch.__version__,
    }


def train(
    algo: str,
    env_id: str = "battery_env/FastCharge-v0",
    governor: str = "none",
    timesteps: int = 50_000,
    seed: int = 0,
    out: str | Path = "runs/agent",
    *,
    env_kwargs: dict[str, Any] | None = None,
    governor_kwargs: dict[str, Any] | None = None,
    hyperparams: dict[str, Any] | None = None,
    estimator: str = "none",
    estimator_kwargs: dict[str, Any] | None = None,
    backoff: float | None = None,
    n_envs: int | None = None,
    eval_freq: int = 5000,
    eval_episodes: int = 3,
    checkpoint_freq: int = 10_000,
    time_budget_s: float | None = None,
    stop_at_steps: int | None = None,
    train_governor_kwargs: dict[str, Any] | None = None,
    preset: str | None = None,
    progress_bar: bool = True,
    vec: str = "dummy",
    tensorboard: bool = True,
    verbose: int = 0,
) -> dict[str, Any]:
    """Train one agent and write ``model.zip``, ``vecnormalize.pkl``, ``config.json`` in ``out``.

    Parameters
    ----------
    algo : {"ppo", "sac", "td3"}
        The algorithm.
    env_id : str
        A battery_env task id.
    governor : {"none", "mrg", "lmrg"}
        Shield (see :mod:`agents.envs`).
    timesteps : int
        Environment steps to train for.
    seed : int
        Seeds the algorithm (torch, numpy, action sampling) and the training environments
        (``seed + rank``); the evaluation environment uses ``seed + 1000``.
    out : path
        Output directory (created).
    env_kwargs : dict, optional
        ``gym.make`` arguments; default :func:`agents.hyperparams.default_env_kwargs`.
    governor_kwargs : dict, optional
        Default :data:`agents.hyperparams.GOVERNOR_DEFAULTS` for the governor.
    hyperparams : dict, optional
        Overrides of :data:`agents.hyperparams.HYPERPARAMS` for ``algo``.
    estimator : {"none", "ekf", "ukf"}
        Output feedback: the shield acts on this estimator's state estimate (needs a
        governor, and a sensor on the env: ``observation="sensors"`` or ``sensor`` in
        ``env_kwargs``); see :func:`agents.envs.make_env`.
    estimator_kwargs : dict, optional
        Estimator options; default :data:`agents.hyperparams.ESTIMATOR_DEFAULTS`.
    backoff : float, optional
        Constraint tightening in estimated standard deviations; default
        :data:`agents.hyperparams.BACKOFF_DEFAULT` of the estimator.
    n_envs : int, optional
        Parallel environments; default :data:`agents.hyperparams.N_ENVS`.
    eval_freq, eval_episodes : int
        Evaluate every ``eval_freq`` total steps on ``eval_episodes`` episodes (0: never).
    checkpoint_freq : int
        Checkpoint every this many total steps (0: never).
    time_budget_s : float, optional
        Stop after this much wall time.
    stop_at_steps : int, optional
        Stop at this step count the way a time budget does (repeats a budget-ended run).
    progress_bar : bool
        SB3's (tqdm + rich) progress bar.
    train_governor_kwargs : dict, optional
        The shield's arguments during training only (e.g. a coarser ``tol``); the model
        is evaluated (``EvalCallback``, :mod:`agents.evaluate`, :func:`agents.zoo.make_env`)
        in the shield of ``governor_kwargs``. Default: ``governor_kwargs``.
    preset : str, optional
        The :data:`agents.hyperparams.PRESETS` recipe the arguments came from (recorded).
    vec : {"dummy", "subproc", "native"}
        VecEnv: SB3's ``DummyVecEnv`` / ``SubprocVecEnv`` of :func:`agents.envs.make_env`
        environments, or ``"native"``: the ``n_envs`` cells of one native vector env
        (``gym.make_vec``) with a batched shield, :func:`native_vec_env` (with
        ``estimator="ekf"`` / ``"ukf"`` a batched EKF / UKF in the shield), under SB3's
        ``VecMonitor``.
    tensorboard : bool
        Write TensorBoard logs to ``out/tb``.
    verbose : int
        SB3 verbosity.

    Returns
    -------
    dict
        The config written to ``out/config.json``.
    """
    import torch
    from stable_baselines3.common.callbacks import CheckpointCallback, EvalCallback
    from stable_baselines3.common.vec_env import VecNormalize

    torch.set_num_threads(1)
    if algo not in H.ALGOS:
        raise ValueError(f"algo: expected one of {H.ALGOS}, got {algo!r}")
    if governor not in H.GOVERNOR_DEFAULTS:
        raise ValueError(
            f"governor: expected one of {tuple(H.GOVERNOR_DEFAULTS)}, got {governor!r}"
        )
    if vec not in VECS:
        raise ValueError(f"vec: expected one of {VECS}, got {vec!r}")
    if estimator not in H.ESTIMATOR_DEFAULTS:
        raise ValueError(
            f"estimator: expected one of {tuple(H.ESTIMATOR_DEFAULTS)}, got {estimator!r}"
        )
    if estimator != "none" and governor == "none":
        raise ValueError(f"estimator: {estimator!r} needs a shield (governor 'mrg' or 'lmrg')")
    if vec == "native" and estimator not in NATIVE_ESTIMATORS:
        raise ValueError(
            f"estimator: {estimator!r} has no batched form for vec 'native' (batched: "
            f"{NATIVE_ESTIMATORS}: battery_env.estimation.BatchEKF / BatchUKF); use vec "
            "'dummy' or 'subproc'"
        )
    if train_governor_kwargs is not None and governor == "none":
        raise ValueError("train_governor_kwargs: given without a governor")
    if backoff is None:
        backoff = H.BACKOFF_DEFAULT[estimator]
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    hp = H.get_hyperparams(algo, hyperparams)
    n_envs = int(n_envs or H.N_ENVS[algo])
    cfg: dict[str, Any] = {
        "algo": algo,
        "env_id": env_id,
        "env_kwargs": dict(
            H.default_env_kwargs(algo, env_id) if env_kwargs is None else env_kwargs
        ),
        "governor": governor,
        "governor_kwargs": dict(
            H.GOVERNOR_DEFAULTS[governor] if governor_kwargs is None else governor_kwargs
        ),
        "train_governor_kwargs": None
        if train_governor_kwargs is None
        else dict(train_governor_kwargs),
        "estimator": estimator,
        "estimator_kwargs": dict(
            H.ESTIMATOR_DEFAULTS[estimator] if estimator_kwargs is None else estimator_kwargs
        ),
        "backoff": float(backoff),
        "timesteps": int(timesteps),
        "seed": int(seed),
        "n_envs": n_envs,
        "vec": vec,
        "hyperparams": hp,
        "vecnormalize": dict(H.VECNORMALIZE, gamma=hp.get("gamma", 0.99)),
        "eval_freq": int(eval_freq),
        "eval_episodes": int(eval_episodes),
        "eval_seed": int(seed) + 1000,
        "checkpoint_freq": int(checkpoint_freq),
        "time_budget_s": None if time_budget_s is None else float(time_budget_s),
        "stop_at_steps": None if stop_at_steps is None else int(stop_at_steps),
        "preset": preset,
    }
    (out / "monitor").mkdir(exist_ok=True)
    venv = _vec_env(cfg, n_envs, seed, f"{out / 'monitor'}/", vec)
    venv = VecNormalize(venv, **cfg["vecnormalize"])
    model = build_model(cfg, venv, str(out / "tb") if tensorboard else None, verbose)

    callbacks = []
    if eval_freq > 0:
        eval_env = _vec_env(cfg, 1, cfg["eval_seed"], True, "dummy")
        eval_env = VecNormalize(
            eval_env,
            training=False,
            norm_obs=True,
            norm_reward=False,
            clip_obs=cfg["vecnormalize"]["clip_obs"],
            gamma=cfg["vecnormalize"]["gamma"],
        )
        eval_env.seed(cfg["eval_seed"])
        callbacks.append(
            EvalCallback(
                eval_env,
                n_eval_episodes=eval_episodes,
                eval_freq=max(eval_freq // n_envs, 1),
                log_path=str(out / "eval"),
                best_model_save_path=str(out / "eval"),
                deterministic=True,
                verbose=verbose,
            )
        )
    if checkpoint_freq > 0:
        callbacks.append(
            CheckpointCallback(
                save_freq=max(checkpoint_freq // n_envs, 1),
                save_path=str(out / "checkpoints"),
                name_prefix="model",
                save_vecnormalize=True,
            )
        )
    budget = TimeBudgetCallback(time_budget_s) if time_budget_s is not None else None
    if budget is not None:
        callbacks.append(budget)
    if stop_at_steps is not None:
        callbacks.append(StopAtStepsCallback(stop_at_steps))

    load_before = _load_average()
    t0, c0 = time.perf_counter(), time.process_time()
    model.learn(
        total_timesteps=int(timesteps),
        callback=callbacks,
        progress_bar=progress_bar,
        tb_log_name=algo,
    )
    wall = time.perf_counter() - t0
    cpu = time.process_time() - c0

    model.save(out / "model.zip")
    venv.save(str(out / "vecnormalize.pkl"))
    cfg.update(
        {
            "timesteps_done": int(model.num_timesteps),
            "stopped_by_time_budget": bool(budget is not None and budget.stopped),
            "wall_time_s": round(wall, 1),
            # this process's CPU time (all its threads; not SubprocVecEnv's workers)
            "cpu_time_s": round(cpu, 1),
            "load_average": {"before": load_before, "after": _load_average()},
            "episodes": _episodes(venv.venv),
            "versions": _versions(),
        }
    )
    cfg["command"] = " ".join(
        [os.path.basename(sys.executable), "-m", "agents.train", *_cli_args(cfg)]
    )
    (out / "config.json").write_text(json.dumps(cfg, indent=2, sort_keys=False) + "\n")
    venv.close()
    return cfg


def _load_average() -> list[float] | None:
    """The machine's 1, 5 and 15 min load averages (None where the OS has none)."""
    try:
        return [round(x, 2) for x in os.getloadavg()]
    except (AttributeError, OSError):
        return None


def _episodes(venv: Any) -> int:
    """Episodes finished during training (VecMonitor's count, or the Monitors')."""
    if hasattr(venv, "episode_count"):
        return int(venv.episode_count)
    return int(
        sum(len(getattr(e, "get_episode_rewards", list)()) for e in getattr(venv, "envs", []))
    )


def _repeat_steps(cfg: dict[str, Any]) -> tuple[int, int | None]:
    """``(timesteps, stop_at_steps)`` that repeat a config's run exactly."""
    if cfg.get("stopped_by_time_budget") or cfg.get("stop_at_steps") is not None:
        return int(cfg["timesteps"]), int(cfg.get("timesteps_done") or cfg["stop_at_steps"])
    return int(cfg["timesteps"]), None


def _cli_args(cfg: dict[str, Any]) -> list[str]:
    """The command-line arguments that repeat a config's run."""
    steps, stop = _repeat_steps(cfg)
    args = [
        "--algo",
        cfg["algo"],
        "--env",
        cfg["env_id"],
        "--governor",
        cfg["governor"],
        "--timesteps",
        str(steps),
        *([] if stop is None else ["--stop-at-steps", str(stop)]),
        "--seed",
        str(cfg["seed"]),
        "--n-envs",
        str(cfg["n_envs"]),
        "--env-kwargs",
        f"'{json.dumps(cfg['env_kwargs'])}'",
        "--governor-kwargs",
        f"'{json.dumps(cfg['governor_kwargs'])}'",
        *(
            []
            if cfg.get("train_governor_kwargs") is None
            else ["--train-governor-kwargs", f"'{json.dumps(cfg['train_governor_kwargs'])}'"]
        ),
        *([] if cfg.get("vec", "dummy") == "dummy" else ["--vec", cfg["vec"]]),
        *(
            []
            if cfg.get("estimator", "none") == "none"
            else [
                "--estimator",
                cfg["estimator"],
                "--estimator-kwargs",
                f"'{json.dumps(cfg['estimator_kwargs'])}'",
                "--backoff",
                repr(float(cfg["backoff"])),
            ]
        ),
        "--hyperparams",
        f"'{json.dumps(cfg['hyperparams'])}'",
        "--eval-freq",
        str(cfg["eval_freq"]),
        "--eval-episodes",
        str(cfg["eval_episodes"]),
        "--checkpoint-freq",
        str(cfg["checkpoint_freq"]),
    ]
    return args


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m agents.train", description=__doc__.splitlines()[0])
    ap.add_argument("--config", type=Path, help="repeat the run of this config.json")
    ap.add_argument("--algo", choices=H.ALGOS)
    ap.add_argument("--env", default="battery_env/FastCharge-v0")
    ap.add_argument("--governor", choices=tuple(H.GOVERNOR_DEFAULTS), default="none")
    ap.add_argument("--timesteps", type=int, default=50_000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--n-envs", type=int, default=None)
    ap.add_argument("--env-kwargs", type=json.loads, default=None, help="JSON dict")
    ap.add_argument("--governor-kwargs", type=json.loads, default=None, help="JSON dict")
    ap.add_argument(
        "--train-governor-kwargs",
        type=json.loads,
        default=None,
        help="JSON dict: the shield's arguments during training only (evaluation: "
        "--governor-kwargs)",
    )
    ap.add_argument(
        "--observation",
        choices=H.OBSERVATIONS,
        default=None,
        help="observation mode, merged into the env kwargs ('sensors': only the BMS readings)",
    )
    ap.add_argument(
        "--sensor",
        type=json.loads,
        default=None,
        help="JSON dict of battery_env.Sensor arguments, merged into the env kwargs",
    )
    ap.add_argument(
        "--estimator",
        choices=tuple(H.ESTIMATOR_DEFAULTS),
        default="none",
        help="state estimator in the shield (output feedback)",
    )
    ap.add_argument("--estimator-kwargs", type=json.loads, default=None, help="JSON dict")
    ap.add_argument(
        "--backoff",
        type=float,
        default=None,
        help="constraint back-off in estimated standard deviations (default: BACKOFF_DEFAULT)",
    )
    ap.add_argument(
        "--hyperparams",
        type=json.loads,
        default=None,
        help="JSON dict of overrides of agents.hyperparams",
    )
    ap.add_argument("--smoke", action="store_true", help="apply SMOKE_OVERRIDES (tests)")
    ap.add_argument(
        "--preset",
        choices=tuple(H.PRESETS),
        default=None,
        help="a training recipe of agents.hyperparams.PRESETS (its option defaults and "
        "hyperparameters; explicit options win)",
    )
    ap.add_argument("--eval-freq", type=int, default=5000)
    ap.add_argument("--eval-episodes", type=int, default=3)
    ap.add_argument("--checkpoint-freq", type=int, default=10_000)
    ap.add_argument("--time-budget-s", type=float, default=None)
    ap.add_argument(
        "--wall-minutes",
        type=float,
        default=None,
        help="time budget in minutes (= --time-budget-s 60*M): stop training, save",
    )
    ap.add_argument(
        "--stop-at-steps",
        type=int,
        default=None,
        help="stop at this step count as a time budget would (exact repeats)",
    )
    ap.add_argument(
        "--vec",
        choices=VECS,
        default="dummy",
        help="'native': one native vector env of --n-envs cells, batched shield",
    )
    ap.add_argument("--no-progress-bar", action="store_true")
    ap.add_argument("--no-tensorboard", action="store_true")
    ap.add_argument("-v", "--verbose", type=int, default=0)
    return ap


def _parse_args(argv: list[str] | None) -> argparse.Namespace:
    """Parse; a ``--preset`` sets the defaults of the options it names first."""
    ap = _parser()
    known, _ = ap.parse_known_args(argv)
    preset = dict(H.PRESETS[known.preset]) if known.preset else {}
    preset_hp = preset.pop("hyperparams", None)
    if preset:
        ap.set_defaults(**preset)
    args = ap.parse_args(argv)
    if args.wall_minutes is not None and args.time_budget_s is not None:
        given = argv if argv is not None else sys.argv[1:]
        if "wall_minutes" in preset and not any(a.startswith("--wall-minutes") for a in given):
            args.wall_minutes = None  # an explicit --time-budget-s beats the preset's budget
    args.preset_hyperparams = preset_hp
    return args


def main(argv: list[str] | None = None) -> dict[str, Any]:
    """Command-line entry point (see the module docstring)."""
    args = _parse_args(argv)
    if args.config is not None:
        cfg = json.loads(args.config.read_text())
        steps, stop = _repeat_steps(cfg)
        kwargs = dict(
            algo=cfg["algo"],
            env_id=cfg["env_id"],
            governor=cfg["governor"],
            timesteps=steps,
            stop_at_steps=stop,
            seed=cfg["seed"],
            env_kwargs=cfg["env_kwargs"],
            governor_kwargs=cfg["governor_kwargs"],
            hyperparams=cfg["hyperparams"],
            estimator=cfg.get("estimator", "none"),
            estimator_kwargs=cfg.get("estimator_kwargs") or {},
            backoff=cfg.get("backoff", 0.0),
            train_governor_kwargs=cfg.get("train_governor_kwargs"),
            preset=cfg.get("preset"),
            n_envs=cfg["n_envs"],
            vec=cfg.get("vec", "dummy"),
            eval_freq=cfg["eval_freq"],
            eval_episodes=cfg["eval_episodes"],
            checkpoint_freq=cfg["checkpoint_freq"],
        )
    else:
        if args.algo is None:
            _parser().error("--algo is required (or --config)")
        if args.wall_minutes is not None and args.time_budget_s is not None:
            _parser().error("give --wall-minutes or --time-budget-s, not both")
        budget_s = args.time_budget_s
        if args.wall_minutes is not None:
            budget_s = 60.0 * args.wall_minutes
        hp = H.merge_overrides(
            args.preset_hyperparams,
            H.SMOKE_OVERRIDES[args.algo] if args.smoke else None,
            args.hyperparams,
        )
        env_kwargs = args.env_kwargs
        if args.observation is not None or args.sensor is not None:
            if env_kwargs is None:
                env_kwargs = H.default_env_kwargs(args.algo, args.env)
            env_kwargs = dict(env_kwargs)
            if args.observation is not None:
                env_kwargs["observation"] = args.observation
            if args.sensor is not None:
                env_kwargs["sensor"] = args.sensor
        kwargs = dict(
            algo=args.algo,
            env_id=args.env,
            governor=args.governor,
            timesteps=args.timesteps,
            seed=args.seed,
            env_kwargs=env_kwargs,
            governor_kwargs=args.governor_kwargs,
            hyperparams=hp,
            estimator=args.estimator,
            estimator_kwargs=args.estimator_kwargs,
            backoff=args.backoff,
            n_envs=args.n_envs,
            vec=args.vec,
            eval_freq=args.eval_freq,
            eval_episodes=args.eval_episodes,
            checkpoint_freq=args.checkpoint_freq,
            time_budget_s=budget_s,
            stop_at_steps=args.stop_at_steps,
            train_governor_kwargs=args.train_governor_kwargs,
            preset=args.preset,
        )
    cfg = train(
        out=args.out,
        progress_bar=not args.no_progress_bar,
        tensorboard=not args.no_tensorboard,
        verbose=args.verbose,
        **kwargs,
    )
    shield = cfg["governor"] + ("" if cfg["estimator"] == "none" else f" + {cfg['estimator']}")
    print(
        f"{cfg['algo']} ({shield}): {cfg['timesteps_done']} steps, "
        f"{cfg['episodes']} episodes in {cfg['wall_time_s']:.0f} s -> {args.out}"
    )
    return cfg


if __name__ == "__main__":
    main()
