"""A Gymnasium wrapper that puts a governor between any policy and a battery_env environment.

The policy's action becomes the reference current, ``i_ref = env.action_to_current(action)``;
the governor scales it from the environment's present state, and the environment applies
``beta * i_ref`` through ``step_current``. ``info`` gains the governor's decision.

>>> import gymnasium as gym
>>> import battery_env
>>> from governors import MRG, GovernorWrapper
>>> env = GovernorWrapper(gym.make("battery_env/Cell-v0"), MRG)   # MRG on the env's model
>>> obs, info = env.reset(seed=0)
>>> obs, r, term, trunc, info = env.step(env.action_space.sample())
>>> sorted(k for k in ("beta", "i_ref", "i_applied", "n_forward_sims") if k in info)
['beta', 'i_applied', 'i_ref', 'n_forward_sims']

Protocol used (``env.unwrapped``, see :mod:`battery_env.envs.cell`): ``model``, ``state``,
``dt``, ``action_to_current(action)`` and ``step_current(current)``.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable
from typing import Any

import gymnasium as gym

from .base import Governor

__all__ = ["GovernorWrapper"]

# wrappers whose step() can be bypassed without changing the transition
_TRANSPARENT = (gym.wrappers.OrderEnforcing, gym.wrappers.PassiveEnvChecker)


class GovernorWrapper(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Govern every action of a battery_env environment.

    Parameters
    ----------
    env : gymnasium.Env
        A battery_env environment (possibly made with ``gym.make``). Place this wrapper
        directly around it: the governed current goes to ``env.unwrapped.step_current``, so
        wrappers in between are bypassed in ``step`` (``TimeLimit`` is emulated; order
        enforcing and the passive checker do not matter; any other one triggers a warning).
    governor : Governor or callable
        A governor, or a factory ``f(model) -> Governor`` (e.g. the class ``MRG`` or
        ``functools.partial(LMRG, horizon=5.0)``) called with ``env.unwrapped.model``.

    Notes
    -----
    ``info`` of every step gains ``beta``, ``i_ref`` (the policy's reference) and
    ``i_applied`` [A/m^2], ``n_forward_sims``, ``limiting`` (constraint name, ``""`` when the
    governor is inactive), ``governor_feasible`` and, when the governor gives them (LMRG),
    ``current_limit`` [A/m^2] and ``power_capacity`` [W/m^2]. ``reset`` resets the governor.

    ``env.spec`` records the wrapper, so ``env.spec.make()`` recreates it; pass a factory
    (not an instance) if the copies must not share one governor's memory.

    The MRG's guarantee (every constraint holds at the next control step) carries over to the
    environment when the governor predicts with the environment's model, step and sub-steps
    (``governor.dt == env.dt`` and one sub-step per period, the defaults); the wrapper warns
    otherwise.
    """

    def __init__(self, env: gym.Env, governor: Governor | Callable[[Any], Governor]):
        gym.utils.RecordConstructorArgs.__init__(self, governor=governor)
        gym.Wrapper.__init__(self, env)
        base = env.unwrapped
        missing = [
            a for a in ("model", "action_to_current", "step_current") if not hasattr(base, a)
        ]
        if missing or not hasattr(type(base), "state"):
            raise TypeError(
                f"env: not a battery_env environment (env.unwrapped lacks {missing or ['state']})"
            )
        if not isinstance(governor, Governor):
            if not callable(governor):
                raise TypeError("governor: expected a Governor or a factory f(model) -> Governor")
            governor = governor(base.model)
            if not isinstance(governor, Governor):
                raise TypeError(f"governor: the factory returned {type(governor).__name__}")
        self.governor = governor
        if governor.model is not base.model and repr(governor.model) != repr(base.model):
            warnings.warn(
                f"governor predicts with {governor.model!r}, the environment runs "
                f"{base.model!r}: model mismatch",
                stacklevel=2,
            )
        env_dt = float(getattr(base, "dt", governor.dt))
        substeps = int(getattr(base, "substeps", 1))
        if abs(env_dt - governor.dt) > 1e-9 * env_dt or substeps != 1:
            warnings.warn(
                f"governor steps dt = {governor.dt:g} s, the environment dt = {env_dt:g} s in "
                f"{substeps} sub-step(s): its prediction is not the environment's transition",
                stacklevel=2,
            )
        # wrappers between this one and the base env
        self._max_steps: int | None = None
        e = env
        while isinstance(e, gym.Wrapper):
            if isinstance(e, gym.wrappers.TimeLimit):
                self._max_steps = int(e._max_episode_steps)
            elif not isinstance(e, _TRANSPARENT):
                warnings.warn(
                    f"GovernorWrapper: {type(e).__name__} sits between it and the environment "
                    f"and is bypassed by step(); wrap the environment directly",
                    stacklevel=2,
                )
            e = e.env
        self._elapsed = 0

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Reset the environment and the governor's memory."""
        self.governor.reset()
        self._elapsed = 0
        return self.env.reset(seed=seed, options=options)

    def step(self, action: Any):
        """Treat ``action`` as the reference, apply the governed current."""
        base = self.env.unwrapped
        i_ref = float(base.action_to_current(action))
        res = self.governor(base.state, i_ref)
        obs, reward, terminated, truncated, info = base.step_current(res.current)
        info.update(res.info())
        self._elapsed += 1
        if self._max_steps is not None and self._elapsed >= self._max_steps:
            truncated = True
        return obs, reward, terminated, truncated, info
