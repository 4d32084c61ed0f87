"""Baseline policies with stable-baselines3's ``predict`` signature.

Every policy here has ``predict(observation, state=None, episode_start=None,
deterministic=True) -> (action, state)`` and so drops into anything written for an SB3 model
(``evaluate_policy``, the governors' :func:`governors.simulate`, a hand-written loop):

- :class:`ConstantCurrent`: one current (or action) for ever;
- :class:`ProfileReplay`: a recorded current (or action) sequence, one entry per step;
- :class:`CCCVPolicy`: CC-CV charging (constant current until ``v_max``, then the current
  that holds ``v_max``), from the environment's model state;
- :class:`GovernedMaxCurrent`: always ask for the maximum current and let a governor (default:
  the MRG on the environment's constraints) cut it.

Actions are the environment's normalised actions (``float32``, shape ``(1,)``, or ``(n, 1)``
for a batch of ``n`` observations). Currents are converted with the environment's
``current_to_action`` (or the inverse of its affine ``action_to_current``).

The last two read ``env.unwrapped.state`` (full-state feedback, as in the paper), so they need
the environment they act in (a Gymnasium env, or a ``DummyVecEnv`` of them), and they return
the current as a ``float32`` action: the applied current matches the governor's to float32
precision. For exactly the governor's current, use the plain reference policy under
:class:`governors.GovernorWrapper` instead, e.g.
``GovernorWrapper(env, MRG)`` with ``ConstantCurrent(action=1.0)``.

>>> import gymnasium as gym
>>> import battery_env
>>> from agents.baselines import CCCVPolicy
>>> env = gym.make("battery_env/FastCharge-v0")
>>> policy = CCCVPolicy(env, c_rate=1.0, v_max=4.2)
>>> obs, info = env.reset(seed=0)
>>> action, _ = policy.predict(obs)
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

__all__ = [
    "BaselinePolicy",
    "ConstantCurrent",
    "ProfileReplay",
    "CCCVPolicy",
    "GovernedMaxCurrent",
    "current_to_action_fn",
]


def _bases(env: Any) -> list[Any]:
    """The unwrapped environments behind a Gymnasium env or an SB3 DummyVecEnv."""
    if env is None:
        return []
    if hasattr(env, "envs"):  # DummyVecEnv
        return [e.unwrapped for e in env.envs]
    return [env.unwrapped]


def current_to_action_fn(env: Any) -> Callable[[float], float]:
    """``current [A/m^2] -> action`` for a battery_env environment.

    Uses ``env.unwrapped.current_to_action`` when present, else inverts the (affine)
    ``action_to_current``.

    Raises
    ------
    ValueError
        If the environment maps neither way, or ``action_to_current`` is not affine.
    """
    bases = _bases(env)
    if not bases:
        raise ValueError("env: an environment is needed to convert currents to actions")
    base = bases[0]
    if hasattr(base, "current_to_action"):
        return lambda i: float(np.asarray(base.current_to_action(float(i))).reshape(-1)[0])
    if not hasattr(base, "action_to_current"):
        raise ValueError("env: has neither current_to_action nor action_to_current")
    a2c = base.action_to_current
    i_m, i_0, i_p = (float(a2c(np.array([a], dtype=np.float32))) for a in (-1.0, 0.0, 1.0))
    if abs(i_0 - 0.5 * (i_m + i_p)) > 1e-9 * max(abs(i_m), abs(i_p), 1.0) or i_p == i_m:
        raise ValueError("env: action_to_current is not affine; cannot invert it")
    mid, half = 0.5 * (i_m + i_p), 0.5 * (i_p - i_m)
    return lambda i: (float(i) - mid) / half


class BaselinePolicy:
    """Base class: SB3's ``predict`` on top of :meth:`_act` (one action per environment).

    Parameters
    ----------
    env : gymnasium.Env or DummyVecEnv, optional
        The environment (needed to convert currents, and for state-feedback policies).
    clip : bool
        Clip actions to [-1, 1] (the action space; the environment clips anyway).
    """

    #: Whether the policy reads the environment's model state.
    needs_state = False

    def __init__(self, env: Any = None, clip: bool = True):
        self.env = env
        self.clip = bool(clip)
        self._counter = np.zeros(1, dtype=np.int64)
        obs_space = getattr(env, "observation_space", None)
        self._obs_ndim = len(obs_space.shape) if obs_space is not None else 1

    def reset(self) -> None:
        """Start a new episode (clears internal counters)."""
        self._counter[:] = 0

    def _act(self, index: int, step: int) -> float:  # pragma: no cover - abstract
        raise NotImplementedError

    def predict(
        self,
        observation: Any,
        state: Any = None,
        episode_start: Any = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, Any]:
        """SB3-compatible prediction.

        Parameters
        ----------
        observation : array_like
            One observation, or a batch (leading axis) from a vectorised environment.
        state : ndarray of int, optional
            Per-environment step counters as returned by the previous call; ``None`` uses the
            policy's own counters.
        episode_start : array_like of bool, optional
            Restart the counters (and any memory) of the environments flagged True.
        deterministic : bool
            Ignored (the baselines are deterministic).

        Returns
        -------
        action : ndarray, float32
            Shape ``(1,)`` for one observation, ``(n, 1)`` for a batch.
        state : ndarray of int
            The step counters after this call (pass back as ``state``).
        """
        obs = np.asarray(observation)
        batched = obs.ndim > self._obs_ndim
        n = obs.shape[0] if batched else 1
        if state is None:
            counters = self._counter.copy()
            if counters.size != n:  # first call with this batch size
                counters = np.zeros(n, dtype=np.int64)
        else:
            counters = np.array(state, dtype=np.int64).ravel()
            if counters.size != n:
                raise ValueError(f"state: expected {n} step counter(s), got {counters.size}")
        if episode_start is not None:
            starts = np.broadcast_to(np.asarray(episode_start, dtype=bool).ravel(), (n,))
            counters[starts] = 0
            for i in np.flatnonzero(starts):
                self._episode_start(int(i))
        acts = np.array([self._act(i, int(counters[i])) for i in range(n)], dtype=np.float64)
        if self.clip:
            acts = np.clip(acts, -1.0, 1.0)
        counters = counters + 1
        if state is None:
            self._counter = counters
        action = acts.astype(np.float32).reshape(n, 1)
        return (action if batched else action[0]), counters

    def _episode_start(self, index: int) -> None:
        """Hook: environment ``index`` starts an episode."""

    def __call__(self, observation: Any) -> np.ndarray:
        """``predict(observation)[0]``: the policy as a plain function."""
        return self.predict(observation)[0]


class ConstantCurrent(BaselinePolicy):
    """A constant current (or a constant action).

    Parameters
    ----------
    current : float, optional
        Current [A/m^2, + = discharge]; needs ``env`` (or ``current_to_action``).
    action : float, optional
        The normalised action instead of a current.
    env : gymnasium.Env, optional
    c_rate : float, optional
        The current as a multiple of ``env.unwrapped.model.one_c`` (signed, + = discharge).
    current_to_action : callable, optional
        Conversion to use instead of the environment's.
    """

    def __init__(
        self,
        current: float | None = None,
        *,
        action: float | None = None,
        c_rate: float | None = None,
        env: Any = None,
        current_to_action: Callable[[float], float] | None = None,
    ):
        super().__init__(env)
        if sum(v is not None for v in (current, action, c_rate)) != 1:
            raise ValueError("ConstantCurrent: give exactly one of current, action or c_rate")
        if action is not None:
            self.action = float(action)
            self.current = None
            return
        if c_rate is not None:
            bases = _bases(env)
            if not bases:
                raise ValueError("env: c_rate needs the environment (for its one_c)")
            current = float(c_rate) * float(bases[0].model.one_c)
        c2a = current_to_action or current_to_action_fn(env)
        self.current = float(current)
        self.action = float(c2a(self.current))

    def _act(self, index: int, step: int) -> float:
        return self.action


class ProfileReplay(BaselinePolicy):
    """Replay a sequence of currents (or actions), one entry per control step.

    Parameters
    ----------
    currents : sequence of float, optional
        Currents [A/m^2]; needs ``env`` (or ``current_to_action``).
    actions : sequence of float, optional
        Normalised actions instead.
    env : gymnasium.Env, optional
    after_end : {"zero", "hold", "loop"}
        After the last entry: rest (zero current), hold the last entry, or start again.
    current_to_action : callable, optional
    """

    def __init__(
        self,
        currents: Sequence[float] | np.ndarray | None = None,
        *,
        actions: Sequence[float] | np.ndarray | None = None,
        env: Any = None,
        after_end: str = "zero",
        current_to_action: Callable[[float], float] | None = None,
    ):
        super().__init__(env)
        if (currents is None) == (actions is None):
            raise ValueError("ProfileReplay: give exactly one of currents or actions")
        if after_end not in ("zero", "hold", "loop"):
            raise ValueError(f"after_end: must be 'zero', 'hold' or 'loop', got {after_end!r}")
        self.after_end = after_end
        if actions is not None:
            self.actions = np.asarray(actions, dtype=float).ravel()
            self._rest = None
        else:
            c2a = current_to_action or current_to_action_fn(env)
            self.actions = np.array([c2a(i) for i in np.asarray(currents, float).ravel()])
            self._rest = float(c2a(0.0))
        if self.actions.size == 0:
            raise ValueError("ProfileReplay: the profile is empty")
        if not np.all(np.isfinite(self.actions)):
            raise ValueError("ProfileReplay: the profile has non-finite entries")

    def _act(self, index: int, step: int) -> float:
        n = self.actions.size
        if step < n:
            return float(self.actions[step])
        if self.after_end == "loop":
            return float(self.actions[step % n])
        if self.after_end == "hold":
            return float(self.actions[-1])
        if self._rest is None:
            raise ValueError("ProfileReplay: after_end='zero' needs currents (not actions)")
        return self._rest


class _StateFeedback(BaselinePolicy):
    """A policy that reads ``env.unwrapped.state`` and asks a governor for the current."""

    needs_state = True

    def __init__(self, env: Any, make_governor: Callable[[Any], Any]):
        if env is None:
            raise ValueError("env: this policy reads the environment's model state")
        super().__init__(env)
        self._bases = _bases(env)
        self._governors = [make_governor(b) for b in self._bases]
        self._c2a = current_to_action_fn(env)
        self.last_results: list = [None] * len(self._bases)

    def _reference(self, index: int) -> float:  # pragma: no cover - abstract
        raise NotImplementedError

    def _episode_start(self, index: int) -> None:
        if index < len(self._governors):
            self._governors[index].reset()

    def reset(self) -> None:
        super().reset()
        for g in self._governors:
            g.reset()

    def _act(self, index: int, step: int) -> float:
        base = self._bases[index]
        res = self._governors[index](base.state, self._reference(index))
        self.last_results[index] = res
        return self._c2a(res.current)


class CCCVPolicy(_StateFeedback):
    """CC-CV charging: ``current`` until ``v_max``, then the current that holds ``v_max``.

    Parameters
    ----------
    env : gymnasium.Env or DummyVecEnv
        The environment the policy acts in (its ``unwrapped.model`` and ``state``).
    current : float, optional
        Charging current [A/m^2] (negative); default ``-c_rate * one_c``.
    c_rate : float
        Charging C-rate (positive number) when ``current`` is not given; default 1.
    v_max : float, optional
        CV voltage [V]; default the parameter set's ``v_max`` (paper and chen2020: 4.2 V,
        prada2013: 3.6 V).
    v_tol : float
        Voltage tolerance of the CV phase [V].
    """

    def __init__(
        self,
        env: Any,
        current: float | None = None,
        *,
        c_rate: float = 1.0,
        v_max: float | None = None,
        v_tol: float = 1e-5,
    ):
        from governors import CCCV

        def make(base):
            return CCCV(base.model, v_max=v_max, dt=float(getattr(base, "dt", 1.0)), v_tol=v_tol)

        super().__init__(env, make)
        one_c = float(self._bases[0].model.one_c)
        self.current = float(current) if current is not None else -abs(float(c_rate)) * one_c
        if self.current >= 0.0:
            raise ValueError(f"current: a charging current is negative, got {self.current}")
        self.v_max = float(self._governors[0].v_max)

    def _reference(self, index: int) -> float:
        return self.current


class GovernedMaxCurrent(_StateFeedback):
    """Always ask for the maximum current; a governor cuts it to what the constraints allow.

    Parameters
    ----------
    env : gymnasium.Env or DummyVecEnv
        The environment the policy acts in.
    governor : callable, optional
        Factory ``f(model) -> Governor`` (default: :class:`governors.MRG` with the
        environment's constraints and ``dt``), or a Governor instance (single env only).
    current : float, optional
        The reference [A/m^2]; default the end of the environment's current range in
        ``direction``.
    direction : {"charge", "discharge"}
        Which end of the current range is "maximum" when ``current`` is not given.
    """

    def __init__(
        self,
        env: Any,
        governor: Any = None,
        *,
        current: float | None = None,
        direction: str = "charge",
    ):
        from governors import MRG, Governor

        if direction not in ("charge", "discharge"):
            raise ValueError(f"direction: must be 'charge' or 'discharge', got {direction!r}")

        def make(base):
            if governor is None:
                dt = float(getattr(base, "dt", 1.0))
                # the paper's 5 s horizon, or one control period when that is longer
                horizon = dt * max(1, round(5.0 / dt))
                return MRG(base.model, getattr(base, "constraints", None), horizon=horizon, dt=dt)
            if isinstance(governor, Governor):
                return governor
            return governor(base.model)

        super().__init__(env, make)
        if current is None:
            base = self._bases[0]
            if hasattr(base, "current_range"):
                lo, hi = base.current_range
            else:
                a2c = base.action_to_current
                ends = [float(a2c(np.array([a], np.float32))) for a in (-1.0, 1.0)]
                lo, hi = min(ends), max(ends)
            current = lo if direction == "charge" else hi
        self.current = float(current)

    def _reference(self, index: int) -> float:
        return self.current
