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
``current_to_action(current)`` and ``offer_transition(start, current, steps)``; with an
estimator also ``sensor`` and the readings ``info["measured_voltage"]``,
``info["measured_current"]``, ``info["measured_temperature"]`` of reset and step.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable
from typing import Any

import gymnasium as gym

from battery_env import DFN
from battery_env._checks import ArgumentTypeError
from battery_env.estimation import Measurement

from .base import Governor
from .feedback import (
    check_backoff,
    feed_estimator,
    govern_estimate,
    make_estimator,
    start_estimator,
)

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
        ``functools.partial(LMRG, horizon=5.0)``) called with ``model``.
    estimator : estimator or callable, optional
        Output feedback (see the notes): an estimator such as
        :class:`battery_env.estimation.EKF` (an instance, copied at every reset, or a
        factory ``f(model) -> estimator`` such as the class ``EKF`` or
        ``functools.partial(EKF, soc_std0=0.1)``, called with ``model`` at every reset). The
        governor then acts on the estimate fed by the environment's sensor readings, never
        on the environment's state. The environment needs a sensor (``sensor=``).
    model : DFN, optional
        The model the governor (and the estimator) predict with; default the environment's
        ``env.unwrapped.model``. Another model (e.g. the nominal cell, while the
        environment runs a :func:`battery_env.params.perturb` copy) needs an ``estimator``:
        the governor cannot act on another model's state.
    backoff : float
        With an estimator: tighten each constraint by ``backoff`` standard deviations of its
        estimated output, a one-sided Gaussian confidence level ``Phi(backoff)`` per
        constraint and instant (0: trust the estimate; 1.645 ~ 95 %; 2.326 ~ 99 %; see
        :mod:`governors.feedback`). Default 0.

    Raises
    ------
    TypeError
        ``env`` is not a battery_env environment, ``governor`` neither a Governor nor a
        factory of one, ``estimator`` neither an estimator nor a factory, ``model`` not a DFN.
    ValueError
        An action wrapper (other than ``ClipAction``) sits between this wrapper and the
        environment, or a wrapper in between changed the action space; an ``estimator`` on
        an environment without a sensor; ``model`` without an ``estimator``; ``backoff``
        negative, or without an estimator; an estimator of another model than the governor's.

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

    **Output feedback.** With an ``estimator``, a fresh estimator starts at every reset from
    the reset's sensor reading (``info["measured_voltage"]``, ``["measured_current"]``,
    ``["measured_temperature"]``; a filter without an initial guess starts from it as a BMS
    would) and is fed the reading after every step (predicted over the control period at the
    measured current, corrected by the measured voltage and temperature). The governor is
    called on the estimated state, with every constraint tightened by ``backoff`` times the
    estimated standard deviation of its output; nothing of the environment's state reaches
    it, and no simulated steps are offered to the environment (they start from the
    estimate, not from the cell): the environment simulates its own transition. ``info``
    (of the reset and every step) gains ``soc_estimate`` and ``soc_std`` next to the true
    ``soc``. The policy sees what the environment observes: make it with
    ``observation="sensors"`` for a policy that sees only measurements. An estimator fails
    loudly (its error propagates) rather than leaving the governor on a stale estimate.

    ``env.spec`` records the wrapper, so ``env.spec.make()`` recreates it; pass a factory
    (not an instance) if the copies must not share one governor's memory.
    """

    def __init__(
        self,
        env: gym.Env,
        governor: Governor | Callable[[Any], Governor],
        estimator: Any = None,
        model: DFN | None = None,
        backoff: float = 0.0,
    ):
        gym.utils.RecordConstructorArgs.__init__(
            self, governor=governor, estimator=estimator, model=model, backoff=backoff
        )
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
        self.backoff = check_backoff(backoff)
        if model is None:
            model = base.model
        elif not isinstance(model, DFN):
            raise ArgumentTypeError(f"model must be a battery_env DFN, got {type(model).__name__}")
        if estimator is None:
            if model is not base.model:
                raise ValueError(
                    "model: without an estimator the governor acts on the environment's own "
                    "state, a state of env.unwrapped.model; pass estimator=... to predict with "
                    "another model"
                )
            if self.backoff != 0.0:
                raise ValueError("backoff: only used with an estimator (pass estimator=...)")
        elif getattr(base, "sensor", None) is None:
            raise ValueError(
                "estimator: the environment has no sensor, so there is nothing to estimate "
                "from; make it with sensor=battery_env.Sensor(...) (e.g. gym.make(id, "
                "sensor=Sensor()))"
            )
        if not isinstance(governor, Governor):
            if not callable(governor):
                raise ArgumentTypeError(
                    "governor: expected a Governor or a factory f(model) -> Governor, got "
                    f"{type(governor).__name__}"
                )
            governor = governor(model)
            if not isinstance(governor, Governor):
                raise ArgumentTypeError(
                    f"governor: the factory returned {type(governor).__name__}, not a Governor"
                )
        self.governor = governor
        self._estimator_spec = estimator
        self.estimator: Any = None  # the running estimator (made at every reset)
        self.estimate: Any = None  # its latest estimate
        if estimator is not None:  # refuse a bad estimator now, not at the first reset
            make_estimator(estimator, governor.model, base.sensor)
        self._check_stack(env)
        self.action_space = base.action_space  # the policy acts in the environment's space
        self._substeps = int(base.substeps)
        same = self._check_timing(base, mismatch_expected=estimator is not None)
        # offered steps would carry the estimate into the plant: only on the true state
        self._reuse = same and governor.model is base.model and estimator is None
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

    def _check_timing(self, base: Any, mismatch_expected: bool = False) -> bool:
        """Warn when the governor's prediction is not the environment's transition (model
        mismatch is asked for, and not warned about, with an estimator and ``model=``)."""
        gov = self.governor
        same = True
        if gov.model is not base.model and gov.model.signature != base.model.signature:
            same = False
            if not mismatch_expected:
                diff = "; ".join(base.model.signature.differences(gov.model.signature))
                warnings.warn(
                    f"GovernorWrapper: the governor predicts with {gov.model!r}, the "
                    f"environment runs {base.model!r}: model mismatch ({diff})",
                    stacklevel=3,
                )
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
        """Reset the environment and the governor's memory (and start a fresh estimator)."""
        self.governor.reset()
        obs, info = self.env.reset(seed=seed, options=options)
        if self._estimator_spec is not None:
            base = self.env.unwrapped
            self.estimator = make_estimator(self._estimator_spec, self.governor.model, base.sensor)
            self.estimate = start_estimator(self.estimator, _measurement(info))
            self._estimate_info(info)
        return obs, info

    def _estimate_info(self, info: dict) -> None:
        info["soc_estimate"] = float(self.estimate.soc)
        info["soc_std"] = float(self.estimate.soc_std)

    def step(self, action: Any):
        """Treat ``action`` as the reference; send the governed action down the stack."""
        base = self.env.unwrapped
        i_ref = base.action_to_current(action)
        if self.estimator is not None:
            res = govern_estimate(self.governor, self.estimate, i_ref, self.backoff)
        elif self._estimator_spec is not None:
            raise gym.error.ResetNeeded("call reset() before using the environment")
        else:
            state = base.state
            res = self.governor(state, i_ref)
            if self._reuse and res.steps:
                base.offer_transition(state, res.current, res.steps[: self._substeps])
        obs, reward, terminated, truncated, info = self.env.step(
            base.current_to_action(res.current)
        )
        if self.estimator is not None and "model_error" not in info:
            self.estimate = feed_estimator(
                self.estimator, _measurement(info), float(base.dt), self._substeps
            )
        if self.estimator is not None:
            self._estimate_info(info)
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


def _measurement(info: dict) -> Measurement:
    """The sensor reading an environment's ``info`` carries."""
    try:
        return Measurement(
            voltage=float(info["measured_voltage"]),
            current=float(info["measured_current"]),
            temperature=float(info["measured_temperature"]),
        )
    except KeyError as err:
        raise ValueError(
            f"estimator: the environment's info has no {err.args[0]!r}; make the environment "
            "with sensor=battery_env.Sensor(...)"
        ) from None
