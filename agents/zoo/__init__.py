"""Shipped RL charging agents: ``list()``, ``load(name)``, ``make_env(name)``.

Each agent is a directory ``agents/zoo/<name>/`` with the SB3 model (``model.zip``), its
``VecNormalize`` statistics (``vecnormalize.pkl``) and the training config
(``config.json``, written by :mod:`agents.train`; it names the environment, its arguments and
the shield). Names read ``<algo>-<task>-<shield>``, e.g. ``ppo-fastcharge-mrg`` (trained and
run inside the MRG shield) and ``ppo-fastcharge-none`` (no shield), on the paper cell; an
agent on another parameter set names it: ``td3-fastcharge-chen2020-mrg`` (LG M50 cell,
10 -> 80 %, results/chemistries/agent).

>>> import agents.zoo as zoo
>>> zoo.list()                                       # doctest: +SKIP
['ppo-fastcharge-mrg', 'ppo-fastcharge-none', 'sac-fastcharge-mrg', 'sac-fastcharge-none',
 'td3-fastcharge-chen2020-mrg', 'td3-fastcharge-mrg', 'td3-fastcharge-none']
>>> agent = zoo.load("sac-fastcharge-mrg")           # doctest: +SKIP
>>> env = zoo.make_env("sac-fastcharge-mrg")         # the env it was trained for, shield included
>>> obs, info = env.reset(seed=0)                    # doctest: +SKIP
>>> done = False
>>> while not done:                                  # doctest: +SKIP
...     action, _ = agent.predict(obs, deterministic=True)
...     obs, reward, terminated, truncated, info = env.step(action)
...     done = terminated or truncated
>>> info["summary"]["charge_time_s"]                 # doctest: +SKIP

``load`` and ``make_env`` also accept the path of any :mod:`agents.train` output directory.
"""

from __future__ import annotations

import builtins
import json
import pickle
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["ZOO_DIR", "NormalizedPolicy", "config", "install", "list", "load", "make_env"]

#: The files of an agent.
FILES = ("model.zip", "vecnormalize.pkl", "config.json")

#: Where the shipped agents live.
ZOO_DIR = Path(__file__).resolve().parent


def _resolve(name: str | Path) -> Path:
    """The directory of a zoo agent name, or ``name`` itself if it is a run directory."""
    p = Path(name)
    if (p / "config.json").is_file():
        return p
    d = ZOO_DIR / str(name)
    if (d / "config.json").is_file():
        return d
    raise KeyError(f"no zoo agent or run directory {str(name)!r}; available: {list()}")


def list() -> builtins.list[str]:  # noqa: A001 - the brief's name
    """Names of the shipped agents (sorted)."""
    return sorted(
        p.parent.name for p in ZOO_DIR.glob("*/config.json") if (p.parent / "model.zip").is_file()
    )


def config(name: str | Path) -> dict[str, Any]:
    """The training config of an agent (``config.json``)."""
    return json.loads((_resolve(name) / "config.json").read_text())


class NormalizedPolicy:
    """An SB3 model behind the observation normalisation it was trained with.

    Parameters
    ----------
    model : stable_baselines3.common.base_class.BaseAlgorithm
        The trained model.
    vecnormalize : VecNormalize or None
        The training ``VecNormalize`` (only its observation statistics are used; its
        ``training`` flag is switched off).
    name : str
        Label.

    Notes
    -----
    :meth:`predict` takes raw observations (one, or a batch) as a battery_env environment
    returns them, normalises them with the frozen training statistics and returns the
    model's (deterministic by default) action, with SB3's signature.
    """

    def __init__(self, model: Any, vecnormalize: Any = None, name: str = "") -> None:
        self.model = model
        self.vecnormalize = vecnormalize
        if vecnormalize is not None:
            vecnormalize.training = False
        self.name = name
        self.observation_space = model.observation_space
        self.action_space = model.action_space

    def normalize(self, observation: Any) -> np.ndarray:
        """The observation as the network sees it."""
        obs = np.asarray(observation, dtype=np.float32)
        if self.vecnormalize is None or not self.vecnormalize.norm_obs:
            return obs
        return self.vecnormalize.normalize_obs(obs)

    def predict(
        self,
        observation: Any,
        state: Any = None,
        episode_start: Any = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, Any]:
        """SB3's ``predict`` on the normalised observation (deterministic by default)."""
        return self.model.predict(
            self.normalize(observation),
            state=state,
            episode_start=episode_start,
            deterministic=deterministic,
        )

    def reset(self) -> None:
        """No memory: nothing to reset (baselines have the same method)."""

    def __call__(self, observation: Any) -> np.ndarray:
        return self.predict(observation)[0]

    def __repr__(self) -> str:
        return f"NormalizedPolicy({self.name or type(self.model).__name__})"


def load(name: str | Path) -> NormalizedPolicy:
    """Load a zoo agent (or a run directory) as a :class:`NormalizedPolicy`.

    Parameters
    ----------
    name : str or path
        A name from :func:`list`, or an :mod:`agents.train` output directory.

    Returns
    -------
    NormalizedPolicy
        ``predict(obs)`` on raw environment observations.
    """
    from stable_baselines3 import PPO, SAC, TD3

    d = _resolve(name)
    cfg = config(d)
    cls = {"ppo": PPO, "sac": SAC, "td3": TD3}[cfg["algo"]]
    model = cls.load(d / "model.zip", device="cpu")
    vn = None
    if (d / "vecnormalize.pkl").is_file():
        with open(d / "vecnormalize.pkl", "rb") as f:
            vn = pickle.load(f)  # noqa: S301 - our own file
    return NormalizedPolicy(model, vn, name=d.name)


def make_env(name: str | Path, monitor: bool = False, render_mode: str | None = None):
    """The environment (wrappers included: shield and its estimator, summary info) an agent
    was trained for.

    Parameters
    ----------
    name : str or path
        A zoo name or run directory.
    monitor : bool
        Add SB3's ``Monitor`` (as in training).
    render_mode : str, optional
        E.g. ``"rgb_array"``.

    Returns
    -------
    gymnasium.Env
    """
    from ..envs import make_env as _make_env

    cfg = config(name)
    return _make_env(
        cfg["env_id"],
        cfg["env_kwargs"],
        cfg["governor"],
        cfg["governor_kwargs"],
        monitor=monitor,
        render_mode=render_mode,
        estimator=cfg.get("estimator", "none"),
        estimator_kwargs=cfg.get("estimator_kwargs") or {},
        backoff=cfg.get("backoff", 0.0),
    )


def install(run_dir: str | Path, name: str, zoo_dir: str | Path | None = None) -> Path:
    """Copy an :mod:`agents.train` run's ``model.zip``, ``vecnormalize.pkl`` and
    ``config.json`` into the zoo as ``name`` (checkpoints, logs and TensorBoard files stay).

    Returns
    -------
    Path
        The agent's zoo directory.
    """
    import shutil

    src = Path(run_dir)
    dst = Path(zoo_dir or ZOO_DIR) / name
    dst.mkdir(parents=True, exist_ok=True)
    for f in FILES:
        shutil.copy2(src / f, dst / f)
    return dst
