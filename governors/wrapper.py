"""A Gymnasium wrapper that puts a governor between any policy and a battery_env environment.

The policy's action becomes the reference current, ``i_ref = action_to_current(action)``; the
governor scales it from the environment's present state; the governed current goes back to
an action (``current_to_action``) and down through ``self.env.step``, so every wrapper between
this one and the environment runs as usual (a reward wrapper, ``RecordEpisodeStatistics``,
``TimeLimit``). ``info`` gains the governor's decision.

>>> import gymnasium as gym
>>> import battery_env
>>> from governors import MRG, GovernorWrapper
>>> env = GovernorWrapper(gym.make("battery_env/Cell-v0"), MRG)   # MRG on the env's model
>>> obs, info = env.reset(seed=0)
>>> obs, r, term, trunc, info = env.step(env.action_space.sample())
>>> sorted(k for k in ("beta", "i_ref", "i_applied", "n_forward_sims") if k in info)
['beta', 'i_applied', 'i_ref', 'n_forward_sims']

Protocol used (``env.unwrapped``, see :class:`battery_env.envs.CellEnv`): ``model``,
``state``, ``dt``, ``substeps``, ``one_c``, ``action_to_current(action)``,
``current_to_action(current)`` and ``offer_transition(start, current, steps)``.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable
from typing import Any

import gymnasium as gym

from battery_env._checks import ArgumentTypeError

from .base import Governor

__all__ = ["GovernorWrapper"]

#: Relative tolerance (of ``max(|current|, one_c)``) within which the env's applied current
#: counts as the governed one (the action is float32; the env applies an offered current
#: exactly).
_CURRENT_RTOL = 1e-5


class GovernorWrapper(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Govern every action of a battery_env environment.

    Parameters
    ----------
    env : gymnasium.Env
        A battery_env environment, possibly wrapped (``gym.make``'s wrappers, a reward
        wrapper, ``RecordEpisodeStatistics``, ...): the governed action goes down through
        every wrapper between this one and the environment. Action wrappers are refused
        there, see the notes.
    governor : Governor or callable
        A governor, or a factory ``f(model) -> Governor`` (e.g. the class ``MRG`` or
        ``functools.partial(LMRG, horizon=5.0)``) called with ``env.unwrapped.model``.

    Raises
    ------
    TypeError
        ``env`` is not a battery_env environment, or ``governor`` neither a Governor nor a
        factory of one.
    ValueError
        An action wrapper (other than ``ClipAction``) sits between this wrapper and the
        environment, or a wrapper in between changed the action space.

    Warns
    -----
    UserWarning
        At construction, when the governor's prediction is not the environment's transition:
        it predicts with another model (a model-mismatch study), its step ``dt`` is not the
        environment's sub-step ``env.dt / env.substeps``, or its horizon is shorter than the
        control period ``env.dt``. At a step, when the environment applied another current
        than the governed one (a wrapper in between changed the action).

    Notes
    -----
    **Step.** ``step(action)``: ``i_ref = env.unwrapped.action_to_current(action)`` (the
    policy acts in the environment's own action space), ``res = governor(state, i_ref)`` on
    ``env.unwrapped.state``, then ``self.env.step(env.unwrapped.current_to_action(res.current))``.
    ``info`` of every step gains ``beta``, ``i_ref`` (the policy's reference) and
    ``i_applied`` [A/m^2] (the governed current; the environment's own ``current`` entry is
    what it applied: exactly that when it took the offer below, else that up to the float32
    round-off of the action), ``n_forward_sims``, ``limiting`` (constraint name, ``""`` when the
    governor is inactive), ``governor_feasible`` and, when the governor gives them (LMRG),
    ``current_limit`` [A/m^2] and ``power_capacity`` [W/m^2]. ``reset`` resets the governor.

    **One simulation.** The MRG and CC-CV simulate the current they return; when they
    predict with the environment's model object and step (below), the wrapper hands the
    simulated steps of the control period to ``env.unwrapped.offer_transition`` and the
    environment uses them instead of simulating the period again (it still applies the
    action that reached it: the offer is only taken when that action maps to the governed
    current, and missing sub-steps are simulated). The LMRG simulates nothing; the
    environment then simulates the period itself.

    **Timing.** An environment with control period ``dt`` sub-stepped in ``substeps`` model
    steps of ``h = dt / substeps`` holds the action for ``dt``. A governor predicting in steps
    of ``h`` over a horizon ``>= dt`` (e.g. ``MRG(model, horizon=env.dt, dt=h)``) predicts
    exactly that transition, and the MRG's guarantee (every constraint holds at every model
    step of the period whenever ``governor_feasible``) carries over to the environment. Any
    other setup warns once, at construction; e.g. the class ``MRG`` as a factory predicts
    5 s in 1 s steps, right for ``dt = 1`` (the default) and too short for ``dt = 10``,
    where ``functools.partial(MRG, horizon=10.0)`` fits.

    **Wrappers in between.** Observation, reward and bookkeeping wrappers (``TimeLimit``,
    ``RecordEpisodeStatistics``, ``TransformReward``, ...) see every step as usual. An action
    wrapper would transform the *governed* action, so the environment would apply a current
    the governor never checked: every ``gymnasium.ActionWrapper`` except ``ClipAction``
    (the identity on governed actions, which lie in [-1, 1] when the environment's current
    range includes zero, as every shipped task's does) is refused; put it around the
    ``GovernorWrapper`` instead, where it transforms the policy's action before the
    governor sees it. A plain wrapper whose ``step`` changes the action cannot be detected
    in advance: the environment then simulates the period itself (the offer does not match)
    and the wrapper warns at the first step whose applied current differs from the governed
    one.

    ``env.spec`` records the wrapper, so ``env.spec.make()`` recreates it; pass a factory
    (not an instance) if the copies must not share one governor's memory.
    """

    def __init__(self, env: gym.Env, governor: Governor | Callable[[Any], Governor]):
        gym.utils.RecordConstructorArgs.__init__(self, governor=governor)
        gym.Wrapper.__init__(self, env)
        base = env.unwrapped
        need = (
            "model",
            "dt",
            "substeps",
            "one_c",
            "action_to_current",
            "current_to_action",
            "offer_transition",
        )
        missing = [a for a in need if not hasattr(base, a)]
        if missing or not hasattr(type(base), "state"):
            raise ArgumentTypeError(
                f"env: not a battery_env environment (env.unwrapped lacks {missing or ['state']})"
            )
        if not isinstance(governor, Governor):
            if not callable(governor):
                raise ArgumentTypeError(
                    "governor: expected a Governor or a factory f(model) -> Governor, got "
                    f"{type(governor).__name__}"
                )
            governor = governor(base.model)
            if not isinstance(governor, Governor):
                raise ArgumentTypeError(
                    f"governor: the factory returned {type(governor).__name__}, not a Governor"
                )
        self.governor = governor
        self._check_stack(env)
        self.action_space = base.action_space  # the policy acts in the environment's space
        self._substeps = int(base.substeps)
        self._reuse = self._check_timing(base) and governor.model is base.model
        self._warned_action = False

    @staticmethod
    def _check_stack(env: gym.Env) -> None:
        """Refuse action wrappers and changed action spaces between here and the env."""
        space = env.unwrapped.action_space
        e = env
        while isinstance(e, gym.Wrapper):
            if isinstance(e, gym.wrappers.ClipAction):  # widens its space; clips nothing here
                e = e.env
                continue
            if isinstance(e, gym.ActionWrapper):
                raise ValueError(
                    f"env: {type(e).__name__} is an action wrapper inside the GovernorWrapper; "
                    "it would change the governed action. Wrap it around the GovernorWrapper "
                    "instead"
                )
            if e.action_space != space:
                raise ValueError(
                    f"env: {type(e).__name__} changed the action space to {e.action_space} "
                    f"(the environment's is {space}); the governor needs the environment's "
                    "actions"
                )
            e = e.env

    def _check_timing(self, base: Any) -> bool:
        """Warn when the governor's prediction is not the environment's transition."""
        gov = self.governor
        same = True
        if gov.model is not base.model and gov.model.signature != base.model.signature:
            diff = "; ".join(base.model.signature.differences(gov.model.signature))
            warnings.warn(
                f"GovernorWrapper: the governor predicts with {gov.model!r}, the environment "
                f"runs {base.model!r}: model mismatch ({diff})",
                stacklevel=3,
            )
            same = False
        period = float(base.dt)
        h = period / self._substeps
        if not math.isclose(gov.dt, h, rel_tol=1e-9):
            warnings.warn(
                f"GovernorWrapper: the governor predicts in steps of {gov.dt:g} s, the "
                f"environment steps its model in {h:g} s (dt = {period:g} s in "
                f"{self._substeps} sub-steps): its prediction is not the "
                f"environment's transition (use dt={h:g})",
                stacklevel=3,
            )
            same = False
        if gov.horizon < period * (1.0 - 1e-9):
            warnings.warn(
                f"GovernorWrapper: the governor's horizon {gov.horizon:g} s is shorter than "
                f"the environment's control period {period:g} s: the rest of the period is "
                "not checked",
                stacklevel=3,
            )
            same = False
        return same

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Reset the environment and the governor's memory."""
        self.governor.reset()
        return self.env.reset(seed=seed, options=options)

    def step(self, action: Any):
        """Treat ``action`` as the reference; send the governed action down the stack."""
        base = self.env.unwrapped
        i_ref = base.action_to_current(action)
        state = base.state
        res = self.governor(state, i_ref)
        if self._reuse and res.steps:
            base.offer_transition(state, res.current, res.steps[: self._substeps])
        obs, reward, terminated, truncated, info = self.env.step(
            base.current_to_action(res.current)
        )
        applied = None if "model_error" in info else info.get("current")
        if (
            not self._warned_action
            and applied is not None
            and abs(applied - res.current) > _CURRENT_RTOL * max(abs(res.current), base.one_c)
        ):
            self._warned_action = True
            warnings.warn(
                f"GovernorWrapper: the environment applied {applied:g} A/m^2, the governor "
                f"chose {res.current:g} A/m^2: a wrapper between them changed the action",
                stacklevel=2,
            )
        info.update(res.info())
        return obs, reward, terminated, truncated, info
