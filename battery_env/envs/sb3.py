"""A stable-baselines3 ``VecEnv`` on the native vector environments (optional: needs SB3).

``SB3VecEnv(gym.make_vec("battery_env/FastCharge-v0", num_envs=16))`` lets SB3 train on the
batched model directly, with SB3's own conventions, exactly as its ``DummyVecEnv`` of
``gym.make`` environments behaves (tested bit for bit):

- same-step autoreset: a sub-environment whose episode ended is reset within the same
  ``step``; its info holds ``"terminal_observation"`` (the last observation of the episode)
  and the reset info goes to ``reset_infos``;
- ``info["TimeLimit.truncated"] = truncated and not terminated``; ``done = terminated or
  truncated``; rewards ``float32``;
- ``seed(s)`` seeds the next ``reset()`` with ``s + i``; ``set_options`` likewise.

Wrap it in SB3's ``VecMonitor`` for episode statistics (``info["episode"]``).

>>> import gymnasium as gym
>>> import battery_env
>>> from battery_env.envs.sb3 import SB3VecEnv
>>> venv = SB3VecEnv(gym.make_vec("battery_env/FastCharge-v0", num_envs=4))
>>> venv.reset().shape
(4, 4)
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import Any

import gymnasium as gym
import numpy as np

from .._checks import ArgumentTypeError
from .vector import CellVectorEnv, cell_infos

try:
    from stable_baselines3.common.vec_env.base_vec_env import VecEnv
except ImportError as err:  # pragma: no cover - the optional extra
    raise ImportError(
        "battery_env.envs.sb3 needs stable-baselines3 (pip install 'battery_env[rl]')"
    ) from err

__all__ = ["SB3VecEnv", "make_sb3_vec_env"]


class SB3VecEnv(VecEnv):
    """stable-baselines3 ``VecEnv`` over a native :class:`~battery_env.envs.CellVectorEnv`.

    Parameters
    ----------
    venv : CellVectorEnv
        A native vector environment (``gym.make_vec(id, num_envs=N)``), not wrapped:
        Gymnasium vector wrappers cannot act inside SB3's ``step``.

    Raises
    ------
    TypeError
        ``venv`` is not a battery_env native vector environment, or is wrapped.
    """

    def __init__(self, venv: CellVectorEnv) -> None:
        base = getattr(venv, "unwrapped", venv)
        if not isinstance(base, CellVectorEnv):
            raise ArgumentTypeError(
                f"venv: must be a battery_env native vector env (gym.make_vec), got "
                f"{type(venv).__name__}"
            )
        if base is not venv:
            # SB3 steps the bare env's cells itself: a Gymnasium vector wrapper (a governor,
            # say) would be skipped silently
            raise ArgumentTypeError(
                f"venv: a wrapped vector env ({type(venv).__name__}) would lose its wrapper "
                "here; pass the bare native env (shielded training: "
                "agents.train.GovernedSB3VecEnv)"
            )
        self.venv = base
        self._actions: np.ndarray | None = None
        super().__init__(base.num_envs, base.single_observation_space, base.single_action_space)
        self._obs = np.zeros(
            (self.num_envs, *base.single_observation_space.shape),
            dtype=base.single_observation_space.dtype,
        )

    # ------------------------------------------------------------------ VecEnv API
    def reset(self) -> np.ndarray:
        """Reset every sub-environment (with the seeds and options set for this reset)."""
        for i in range(self.num_envs):
            opts = self._options[i] if self._options[i] else None
            obs, self.reset_infos[i] = self.venv._reset_env(i, self._seeds[i], opts)
            self._obs[i] = obs
        self._reset_seeds()
        self._reset_options()
        return self._obs.copy()

    def step_async(self, actions: np.ndarray) -> None:
        """Store the actions of the coming :meth:`step_wait`."""
        self._actions = actions

    def step_wait(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[dict]]:
        """Step every sub-environment; reset those whose episode ended (same step)."""
        a = self._take_actions()
        self._check_started()
        n = self.num_envs
        venv = self.venv
        if self._plain and venv._fast_ready():
            return self._fast_step_wait(a)
        results = venv._advance(list(range(n)), self._currents(a))
        rewards = np.zeros(n, dtype=np.float32)
        dones = np.zeros(n, dtype=np.bool_)
        infos = []
        for i, (obs, r, te, tr, info) in enumerate(results):
            self._add_info(i, info)
            rewards[i] = r
            done = te or tr
            dones[i] = done
            info["TimeLimit.truncated"] = tr and not te
            if done:
                self._episode_end(i, info)
                info["terminal_observation"] = obs
                obs, self.reset_infos[i] = venv._reset_env(i)
            self._obs[i] = obs
            infos.append(info)
        return self._obs.copy(), rewards, dones, infos

    def _fast_step_wait(self, a: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, list]:
        """:meth:`step_wait` on the vector env's arrays (``CellVectorEnv._fast_period``):
        the same results, with each cell's info dict made from the vector entries."""
        venv = self.venv
        n = self.num_envs
        v = a[:, 0].astype(np.float64)
        bad = ~np.isfinite(v)
        if bad.any():
            raise ValueError(f"action: must be finite, got {float(v[np.argmax(bad)])!r}")
        run = np.ones(n, dtype=np.bool_)
        obs, rew, terms, truncs, fast, info, slow = venv._fast_period(run, venv._plan.currents(v))
        idx = np.flatnonzero(fast).tolist()
        infos: list[dict] = [None] * n  # type: ignore[list-item]
        for i, d in zip(idx, cell_infos(info, idx), strict=True):
            infos[i] = d
        for i, res in slow.items():
            infos[i] = res[4]
        rewards = rew.astype(np.float32)
        dones = terms | truncs
        tl = (truncs & ~terms).tolist()
        for i in range(n):
            infos[i]["TimeLimit.truncated"] = tl[i]
        self._obs[:] = obs
        for i in np.flatnonzero(dones).tolist():
            infos[i]["terminal_observation"] = obs[i]
            o, self.reset_infos[i] = venv._reset_env(i)
            self._obs[i] = o
        return self._obs.copy(), rewards, dones, infos

    @property
    def _plain(self) -> bool:
        """No subclass hook changes a step (the array path applies)."""
        t = type(self)
        return (
            t._currents is SB3VecEnv._currents
            and t._add_info is SB3VecEnv._add_info
            and t._episode_end is SB3VecEnv._episode_end
        )

    # hooks of step_wait (a subclass, e.g. a governed one, changes what it needs)
    def _take_actions(self) -> np.ndarray:
        """The stored actions as a ``(num_envs, 1)`` array (consumed)."""
        if self._actions is None:
            raise RuntimeError("step_wait: call step_async(actions) first")
        a = np.asarray(self._actions)
        self._actions = None
        n = self.num_envs
        if a.shape == (n,):
            a = a.reshape(n, 1)
        if a.dtype.kind not in "iuf" or a.shape != (n, 1):
            raise ValueError(f"actions: must be an array of shape ({n}, 1), got {a.shape}")
        return a

    def _check_started(self) -> None:
        if not self.venv._started.all():
            raise gym.error.ResetNeeded("call reset() before step()")

    def _currents(self, a: np.ndarray) -> list[float]:
        """The current each sub-environment applies for action row ``a[i]``."""
        envs = self.venv.envs
        return [envs[i].action_to_current(a[i]) for i in range(self.num_envs)]

    def _add_info(self, i: int, info: dict) -> None:
        """Add to sub-environment ``i``'s step info (nothing here)."""

    def _episode_end(self, i: int, info: dict) -> None:
        """Sub-environment ``i``'s episode ended with ``info``, before its reset (nothing here)."""

    def close(self) -> None:
        """Close the vector environment."""
        self.venv.close()

    def _indices(self, indices: None | int | Iterable[int]) -> Sequence[int]:
        if indices is None:
            return range(self.num_envs)
        if isinstance(indices, int):
            return [indices]
        return list(indices)

    def get_attr(self, attr_name: str, indices: Any = None) -> list[Any]:
        """``getattr`` of the selected sub-environments (brought up to date; reading does
        not move the next step off the vector env's arrays)."""
        self.venv._flush()
        envs = self.venv._envs
        return [getattr(envs[i], attr_name) for i in self._indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: Any = None) -> None:
        """``setattr`` on the selected sub-environments."""
        for i in self._indices(indices):
            setattr(self.venv.envs[i], attr_name, value)

    def env_method(
        self, method_name: str, *method_args: Any, indices: Any = None, **method_kwargs: Any
    ) -> list[Any]:
        """Call a method of the selected sub-environments."""
        return [
            getattr(self.venv.envs[i], method_name)(*method_args, **method_kwargs)
            for i in self._indices(indices)
        ]

    def env_is_wrapped(self, wrapper_class: type[gym.Wrapper], indices: Any = None) -> list[bool]:
        """Sub-environments are never wrapped (use ``VecMonitor`` and the like on this)."""
        return [False for _ in self._indices(indices)]

    def get_images(self) -> Sequence[np.ndarray | None]:
        """Each sub-environment's frame (``render_mode="rgb_array"``)."""
        return [env.render() for env in self.venv.envs]


def make_sb3_vec_env(env_id: str, num_envs: int, **kwargs: Any) -> SB3VecEnv:
    """``SB3VecEnv(gym.make_vec(env_id, num_envs, vectorization_mode="vector_entry_point"))``.

    Parameters
    ----------
    env_id : str
        A battery_env id (``"battery_env/FastCharge-v0"``, ...).
    num_envs : int
        Number of cells.
    **kwargs
        Task arguments (as for ``gym.make``).
    """
    return SB3VecEnv(
        gym.make_vec(env_id, num_envs=num_envs, vectorization_mode="vector_entry_point", **kwargs)
    )
