"""Hyperparameters of the RL charging agents: the one place where they are set.

Every run of :mod:`agents.train` starts from :data:`HYPERPARAMS[algo]`, applies the caller's
overrides (``--hyperparams '{"learning_rate": 1e-3}'``) and writes the result to the run's
``config.json``, so a run is repeated exactly from its config.

Why these values
----------------
The task (``battery_env/FastCharge-v0`` with a 10 s control period, see
:data:`ENV_DEFAULTS`) has a 4-dimensional observation (V, I, T - T_amb, SOC), one action
and episodes of 40-120 control periods. Its return is essentially minus the charge time in
minutes minus the (normalised) constraint violations. The budget is small: about an hour of
wall time in total on 2 shared CPU cores for four agents, i.e. 10-60 thousand environment
steps per agent (a shielded step costs several forward simulations of the MRG). Hence:

- small networks (2 x 64 tanh/relu units): the policy is a smooth function of 4 numbers;
- ``gamma = 0.99`` (horizon about 100 periods = one episode), GAE ``lambda = 0.95``;
- PPO: 4 environments x 128 steps per rollout (512 transitions, about 8 episodes), 10 epochs
  of minibatches of 64, learning rate 5e-4 (a little above SB3's 3e-4 for the short budget);
  ``log_std_init = -0.5`` (initial exploration std 0.6 in action units: the current range is
  only [-1, 1]);
- SAC / TD3: one environment, replay buffer of 100 000, 1000 random warm-up steps, batch 256,
  one gradient step per environment step (cheap next to a DFN step), learning rate 1e-3,
  ``tau = 0.005``; TD3 adds Gaussian action noise of std 0.1 and SB3's default policy delay;
- SAC's entropy: initial coefficient 0.01 (SB3's default 1.0) and target entropy 0 (default
  -1 = -dim(action)). The entropy bonus is paid every step, so while it is large next to the
  (normalised) rewards it rewards *long* episodes, i.e. slow charging: with SB3's defaults
  both SAC agents collapsed to (almost) zero current within 5000-9000 steps, before the
  coefficient had decayed, and never explored high currents again (first two attempts, with
  and without the SOC-progress reward, see ALGO_ENV_KWARGS). A target entropy of 0 keeps a
  moderately wide policy (exploration) while the average bonus per step stays near zero;
- ``VecNormalize`` on observations and rewards (clip 10) for all three.

:data:`SMOKE_OVERRIDES` shrinks everything for the test-suite's few-thousand-step runs.
:data:`PRESETS` are whole training recipes (``--preset fast``: a shielded agent at the governed
maximum within a 10 minute budget, issue 13).
"""

from __future__ import annotations

import copy
from typing import Any

__all__ = [
    "ALGOS",
    "ALGO_ENV_KWARGS",
    "BACKOFF_DEFAULT",
    "ENV_DEFAULTS",
    "ESTIMATOR_DEFAULTS",
    "GOVERNOR_DEFAULTS",
    "OBSERVATIONS",
    "HYPERPARAMS",
    "N_ENVS",
    "PRESETS",
    "SMOKE_OVERRIDES",
    "VECNORMALIZE",
    "default_env_kwargs",
    "get_hyperparams",
    "merge_overrides",
]

#: Algorithms :mod:`agents.train` knows.
ALGOS = ("ppo", "sac", "td3")

#: Keyword arguments of ``gym.make`` for the FastCharge task used by every agent.
#: ``dt = 10`` s: one action per 10 s, sub-stepped by the environment in ten 1 s model steps
#: (the paper's step), so an episode from SOC 0.2-0.5 to 0.8 takes 40-120 actions instead of
#: 400-1200 and the shield's forward simulations stay affordable (see GOVERNOR_DEFAULTS).
ENV_DEFAULTS: dict[str, dict[str, Any]] = {
    "battery_env/FastCharge-v0": {"dt": 10.0},
}

#: Per-algorithm changes to :data:`ENV_DEFAULTS` (merged on top). SAC and TD3 train on the
#: pure time-and-violation reward (``soc_weight = 0``: every step costs ``dt / 60`` plus the
#: violation cost, so the return is minus the charge time in minutes minus the violations,
#: without the SOC-progress shaping). With the shaping, the per-step reward is positive while
#: charging, so a bootstrapped critic can find "the episode goes on" worth more than "the
#: target is reached"; with only negative rewards ending sooner is always better. (The first
#: SAC run, with the shaping and SB3's entropy defaults, learnt to charge ever more slowly;
#: the main cause was the entropy bonus, see the SAC notes above.) The evaluation does not use
#: rewards, so every policy is still compared on the same task.
ALGO_ENV_KWARGS: dict[str, dict[str, Any]] = {
    "ppo": {},
    "sac": {"soc_weight": 0.0},
    "td3": {"soc_weight": 0.0},
}

#: Shield settings. The MRG / LMRG predicts in 1 s steps (the environment's sub-step) over a
#: horizon of one control period (10 s), i.e. exactly the environment's transition for the
#: held current: the MRG's "every constraint holds at every sub-step" is then the
#: environment's own check, and the shielded agent cannot violate a hard constraint unless
#: even rest does (beta = 0 fallback). ``horizon`` / ``dt`` of ``None`` mean "the env's
#: control period" / "the env's sub-step".
GOVERNOR_DEFAULTS: dict[str, dict[str, Any]] = {
    "none": {},
    "mrg": {"horizon": None, "dt": None, "tol": 0.005},
    "lmrg": {"horizon": None, "dt": None},
}

#: Observation modes an agent can train on (``gym.make(..., observation=...)``): ``"measured"``
#: (true V, I, T, SOC: the paper's full-information setting, the environments' default),
#: ``"full"`` (plus the DFN state) and ``"sensors"`` (only a BMS's noisy readings of V, I, T
#: and the target SOC, through the env's ``sensor``; output feedback).
OBSERVATIONS = ("measured", "full", "sensors")

#: State estimators the shield can act on (output feedback), with their default arguments
#: (``battery_env.estimation.EKF(model, **kwargs)``, ``UKF`` likewise; the wrapper hands the
#: env's sensor to the filter so that it is tuned to the sensor that reads the cell).
#: ``"none"``: the shield reads the true state (full-state feedback, the paper's assumption).
ESTIMATOR_DEFAULTS: dict[str, dict[str, Any]] = {
    "none": {},
    "ekf": {},
    "ukf": {},
}

#: Default back-off of an output-feedback shield: every constraint tightened by this many
#: estimated standard deviations of its output (a one-sided Gaussian confidence
#: ``Phi(backoff)`` per constraint and instant: 2 ~ 97.7 %; see ``governors.feedback``).
#: 0 for full-state shields (no estimate, nothing to back off from). Why 2: the governed
#: maximum current under the EKF shield on the paper cell, 10 seeded starts (seed 12345),
#: ``Sensor()``: time in violation of the true plant 229 s per charge at k = 0, 10.5 s at
#: k = 1, 0.6 s at k = 2 (2 of 10 charges, at most 5 s), 3.6 s at k = 3 (one charge, 35 s),
#: for charge times 8.4, 8.6, 8.8, 9.0 min (``agents.evaluate --output-feedback --backoffs
#: 0 1 2 3 --episodes 10``). No back-off tried gave zero; 2 was the least violating.
BACKOFF_DEFAULT: dict[str, float] = {"none": 0.0, "ekf": 2.0, "ukf": 2.0}

#: Number of environments in the (Dummy)VecEnv per algorithm.
N_ENVS: dict[str, int] = {"ppo": 4, "sac": 1, "td3": 1}

#: VecNormalize arguments (``gamma`` is set to the algorithm's).
VECNORMALIZE: dict[str, Any] = {
    "norm_obs": True,
    "norm_reward": True,
    "clip_obs": 10.0,
    "clip_reward": 10.0,
}

#: Constructor arguments of the SB3 algorithm, per algorithm (JSON-serialisable: action
#: noise and activation functions are given by name and built in :mod:`agents.train`).
HYPERPARAMS: dict[str, dict[str, Any]] = {
    "ppo": {
        "n_steps": 128,
        "batch_size": 64,
        "n_epochs": 10,
        "learning_rate": 5e-4,
        "gamma": 0.99,
        "gae_lambda": 0.95,
        "clip_range": 0.2,
        "ent_coef": 0.0,
        "vf_coef": 0.5,
        "max_grad_norm": 0.5,
        "policy_kwargs": {"net_arch": [64, 64], "activation_fn": "tanh", "log_std_init": -0.5},
    },
    "sac": {
        "learning_rate": 1e-3,
        "buffer_size": 100_000,
        "learning_starts": 1000,
        "batch_size": 256,
        "tau": 0.005,
        "gamma": 0.99,
        "train_freq": 1,
        "gradient_steps": 1,
        "ent_coef": "auto_0.01",
        "target_entropy": 0.0,
        "policy_kwargs": {"net_arch": [64, 64]},
    },
    "td3": {
        "learning_rate": 1e-3,
        "buffer_size": 100_000,
        "learning_starts": 1000,
        "batch_size": 256,
        "tau": 0.005,
        "gamma": 0.99,
        "train_freq": 1,
        "gradient_steps": 1,
        "action_noise_std": 0.1,
        "policy_kwargs": {"net_arch": [64, 64]},
    },
}

#: Overrides for smoke runs (tests): tiny networks and batches, short warm-up.
SMOKE_OVERRIDES: dict[str, dict[str, Any]] = {
    "ppo": {
        "n_steps": 64,
        "batch_size": 64,
        "n_epochs": 2,
        "policy_kwargs": {"net_arch": [16, 16]},
    },
    "sac": {
        "learning_starts": 200,
        "batch_size": 32,
        "buffer_size": 5000,
        "policy_kwargs": {"net_arch": [16, 16]},
    },
    "td3": {
        "learning_starts": 200,
        "batch_size": 32,
        "buffer_size": 5000,
        "policy_kwargs": {"net_arch": [16, 16]},
    },
}


#: Training recipes for ``python -m agents.train --preset NAME``: defaults of the command-line
#: options (``algo``, ``governor``, ``vec``, ``n_envs``, ``wall_minutes``, ``eval_freq``,
#: ``checkpoint_freq``) and hyperparameter overrides (``hyperparams``, applied on top of
#: :data:`HYPERPARAMS`; ``--hyperparams`` overrides them in turn). Options given explicitly
#: win over the preset's.
#:
#: ``fast`` (issue 13: a shielded agent within 2 % of the governed maximum in <= 10 min of
#: training wall time on 2 cores). PPO inside the MRG shield on ONE native vector env of 16
#: cells (``--vec native``: batched MRG trials, SB3 adapter
#: :class:`agents.train.GovernedSB3VecEnv`), with the standard shield (tol 0.005, one 10 s
#: period in 1 s steps) in training and evaluation, and the default FastCharge reward
#: (with the SOC-progress term). Measured (seed 0, 20 starts of seed 12345, t / t(MRG max)):
#: 1.011 after 4 096 steps (~45 s), 1.000 from 8 192 steps on; the default PPO recipe
#: (:data:`HYPERPARAMS`, 4 dummy envs) gives 1.100 / 1.009 / 1.000 after 4 096 / 8 192 /
#: 12 288 steps, so the 45 min of ``ppo-fastcharge-mrg`` were its budget, not the need, and
#: this recipe needs about half the steps:
#: - under the shield the applied current is ``min(request, safe current)``, and with the
#:   SOC-progress term the reward of a period grows with the applied current: the greedy
#:   request "as much as possible" is the governed maximum, and every period says so right
#:   away. ``gamma = 0.95`` / ``gae_lambda = 0.9`` (horizon ~20 periods instead of ~100)
#:   let PPO use that immediate signal without waiting for a long-horizon critic;
#: - 16 cells x 32 steps = 512 transitions per update (about 10 episodes), so many updates
#:   per minute; learning rate 1e-3;
#: - ``log_std_init = 0`` (std 1 in action units): the samples cover the whole current range
#:   from the start, so "more current" is tried everywhere; the policy mean rises above the
#:   action bound +1 in most states (the deterministic action is the clipped mean: +1, 3C
#:   requested, cut by the shield to what is safe) and elsewhere stays above what the
#:   shield allows.
#:
#: No evaluation callback and no checkpoints by default (their simulations would count in
#: the budget); ``--checkpoint-freq`` adds checkpoints (the learning curve).
PRESETS: dict[str, dict[str, Any]] = {
    "fast": {
        "algo": "ppo",
        "governor": "mrg",
        "vec": "native",
        "n_envs": 16,
        "wall_minutes": 10.0,
        "timesteps": 1_000_000,
        "eval_freq": 0,
        "checkpoint_freq": 0,
        "hyperparams": {
            "n_steps": 32,
            "batch_size": 128,
            "n_epochs": 10,
            "learning_rate": 1e-3,
            "gamma": 0.95,
            "gae_lambda": 0.9,
            "policy_kwargs": {"log_std_init": 0.0},
        },
    },
}


def get_hyperparams(algo: str, overrides: dict[str, Any] | None = None) -> dict[str, Any]:
    """The hyperparameters of ``algo`` with ``overrides`` applied (a fresh deep copy).

    Parameters
    ----------
    algo : {"ppo", "sac", "td3"}
        The algorithm.
    overrides : dict, optional
        Keys replacing the defaults; ``policy_kwargs`` is merged key by key.

    Returns
    -------
    dict
        JSON-serialisable constructor arguments (see :data:`HYPERPARAMS`).

    Raises
    ------
    ValueError
        For an unknown algorithm.
    """
    if algo not in HYPERPARAMS:
        raise ValueError(f"algo: expected one of {ALGOS}, got {algo!r}")
    hp = copy.deepcopy(HYPERPARAMS[algo])
    for key, value in (overrides or {}).items():
        if key == "policy_kwargs" and isinstance(value, dict):
            hp.setdefault("policy_kwargs", {}).update(copy.deepcopy(value))
        else:
            hp[key] = copy.deepcopy(value)
    return hp


def merge_overrides(*layers: dict[str, Any] | None) -> dict[str, Any]:
    """Hyperparameter overrides layered left to right (later layers win; ``policy_kwargs``
    merged key by key, as :func:`get_hyperparams` merges them into the defaults).

    Parameters
    ----------
    *layers : dict or None
        Overrides, e.g. a preset's, then :data:`SMOKE_OVERRIDES`, then the command line's.

    Returns
    -------
    dict
        One override dict (a fresh deep copy).
    """
    out: dict[str, Any] = {}
    for layer in layers:
        for key, value in (layer or {}).items():
            if key == "policy_kwargs" and isinstance(value, dict):
                out.setdefault("policy_kwargs", {}).update(copy.deepcopy(value))
            else:
                out[key] = copy.deepcopy(value)
    return out


def default_env_kwargs(algo: str, env_id: str) -> dict[str, Any]:
    """``gym.make`` arguments an ``algo`` agent trains with by default on ``env_id``:
    :data:`ENV_DEFAULTS` with :data:`ALGO_ENV_KWARGS` merged on top."""
    return {**ENV_DEFAULTS.get(env_id, {}), **ALGO_ENV_KWARGS.get(algo, {})}
