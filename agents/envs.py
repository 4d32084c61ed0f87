"""The environments the RL agents train and are evaluated in, built from a JSON-able spec.

One function, :func:`make_env`, builds the exact wrapper stack from ``(env_id, env_kwargs,
governor, governor_kwargs, estimator, estimator_kwargs, backoff)``; the training config
stores these (configs without the last three are full-state runs), so
:func:`agents.zoo.make_env` and :mod:`agents.evaluate` rebuild the environment an agent was
trained for. The stack, innermost first:

1. ``gym.make(env_id, **env_kwargs)`` (a battery_env task; a ``"sensor"`` entry may be a
   dict of :class:`battery_env.Sensor` arguments, so that configs stay JSON);
2. :class:`governors.GovernorWrapper` with an MRG or LMRG (the "shield"), if asked for; with
   an ``estimator`` (output feedback) the shield acts on the estimator's state estimate,
   fed by the env's sensor readings, with constraints tightened by ``backoff`` estimated
   standard deviations, never on the true state;
3. :class:`EpisodeSummaryInfo`: copies the final step's ``summary`` entries to top-level
   ``info`` keys (what ``Monitor(info_keywords=...)`` can log);
4. optionally ``stable_baselines3.common.monitor.Monitor`` with :data:`MONITOR_KEYS`.

Shield timing: with a control period ``dt`` sub-stepped in ``substeps`` model steps of
``h = dt / substeps``, the governor predicts in steps of ``h`` over a horizon of ``dt``,
which is the environment's own transition at the held current (the MRG's simulated period
is handed to the environment and not simulated again; see :class:`governors.GovernorWrapper`).
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any

import gymnasium as gym

import battery_env  # noqa: F401  (registers the environments)

__all__ = [
    "ESTIMATORS",
    "EpisodeSummaryInfo",
    "MONITOR_KEYS",
    "SUMMARY_KEYS",
    "build_estimator",
    "build_governor",
    "env_factory",
    "gym_kwargs",
    "make_env",
]

#: Summary entries copied to the top level of the final ``info``.
SUMMARY_KEYS = (
    "elapsed_s",
    "start_soc",
    "final_soc",
    "total_time_in_violation_s",
    "net_discharge_Ah_m2",
    "mean_charge_c_rate",
    "termination_reason",
)

#: Keys Monitor writes per episode (besides reward, length, time).
MONITOR_KEYS = (
    "is_success",
    "charge_time_s",
    "total_time_in_violation_s",
    "final_soc",
    "worst_margin_norm",
    "termination_reason",
)


class EpisodeSummaryInfo(gym.Wrapper):
    """Copy the final ``info["summary"]`` entries to top-level keys of that ``info``.

    Adds :data:`SUMMARY_KEYS`, ``charge_time_s`` (``nan`` when the target was not reached,
    so that Monitor's CSV stays numeric) and ``worst_margin_norm`` (the smallest worst margin
    over the hard constraints divided by the env's ``cost_scales``: 0.01 for stoichiometries
    and volts, 100 mol/m^3, 1 K; negative = violated) on the step that ends an episode.
    Every other step is passed through unchanged.
    """

    def step(self, action: Any):
        """Step, and flatten the summary on the last step of an episode."""
        obs, reward, terminated, truncated, info = self.env.step(action)
        summary = info.get("summary")
        if summary is not None:
            for key in SUMMARY_KEYS:
                if key in summary:
                    info[key] = summary[key]
            ct = summary.get("charge_time_s")
            info["charge_time_s"] = float("nan") if ct is None else float(ct)
            base = self.env.unwrapped
            worst = summary.get("worst_margins", {})
            info["worst_margin_norm"] = min(
                (
                    worst[c.name] / base.cost_scales[c.name]
                    for c in base.constraints
                    if c.hard and c.name in worst
                ),
                default=float("nan"),
            )
        return obs, reward, terminated, truncated, info


def build_governor(env: gym.Env, kind: str, **kwargs: Any):
    """The shield for ``env``: an MRG or LMRG on its model and constraints, or None.

    Parameters
    ----------
    env : gymnasium.Env
        A battery_env environment (``env.unwrapped`` gives ``model``, ``constraints``,
        ``dt`` and ``substeps``).
    kind : {"none", "mrg", "lmrg"}
        The governor.
    **kwargs
        Governor arguments; ``horizon=None`` means the env's control period, ``dt=None`` the
        env's sub-step.

    Returns
    -------
    Governor or None
    """
    if kind == "none":
        return None
    from governors import LMRG, MRG

    base = env.unwrapped
    kw = dict(kwargs)
    if kw.get("horizon") is None:
        kw["horizon"] = float(base.dt)
    if kw.get("dt") is None:
        kw["dt"] = float(base.dt) / int(base.substeps)
    if kind == "mrg":
        return MRG(base.model, base.constraints, **kw)
    if kind == "lmrg":
        return LMRG(base.model, base.constraints, **kw)
    raise ValueError(f"governor: expected 'none', 'mrg' or 'lmrg', got {kind!r}")


#: Estimators by name: ``name -> class name in battery_env.estimation``.
ESTIMATORS = {"ekf": "EKF", "ukf": "UKF"}


def build_estimator(kind: str, **kwargs: Any) -> Callable[..., Any] | None:
    """The estimator factory of an output-feedback shield, or None for ``"none"``.

    Parameters
    ----------
    kind : {"none", "ekf", "ukf"}
        ``"ekf"``: :class:`battery_env.estimation.EKF`; ``"ukf"``: the sigma-point
        :class:`battery_env.estimation.UKF`.
    **kwargs
        Estimator options (JSON values), bound with ``functools.partial``.

    Returns
    -------
    callable or None
        ``f(model, **more) -> estimator`` (what :class:`governors.GovernorWrapper` takes).

    Raises
    ------
    ValueError
        For an unknown ``kind``.
    """
    if kind == "none":
        return None
    if kind not in ESTIMATORS:
        raise ValueError(f"estimator: expected one of {['none', *ESTIMATORS]}, got {kind!r}")
    from battery_env import estimation

    cls = getattr(estimation, ESTIMATORS[kind])
    return functools.partial(cls, **kwargs) if kwargs else cls


def gym_kwargs(env_kwargs: dict[str, Any] | None) -> dict[str, Any]:
    """``env_kwargs`` as ``gym.make`` arguments: a ``"sensor"`` dict becomes a ``Sensor``."""
    kwargs = dict(env_kwargs or {})
    sensor = kwargs.get("sensor")
    if isinstance(sensor, dict):
        kwargs["sensor"] = battery_env.Sensor(**sensor)
    return kwargs


def make_env(
    env_id: str = "battery_env/FastCharge-v0",
    env_kwargs: dict[str, Any] | None = None,
    governor: str = "none",
    governor_kwargs: dict[str, Any] | None = None,
    monitor: str | None | bool = False,
    render_mode: str | None = None,
    estimator: str = "none",
    estimator_kwargs: dict[str, Any] | None = None,
    backoff: float = 0.0,
) -> gym.Env:
    """Build the wrapper stack of the module docstring.

    Parameters
    ----------
    env_id : str
        A registered battery_env id.
    env_kwargs : dict, optional
        ``gym.make`` keyword arguments (e.g. ``{"dt": 10.0}``, ``{"observation":
        "sensors", "sensor": {"sigma_v": 0.003}}``).
    governor : {"none", "mrg", "lmrg"}
        Shield around the environment.
    governor_kwargs : dict, optional
        See :func:`build_governor`.
    estimator : {"none", "ekf", "ukf"}
        Output feedback: the shield acts on this estimator's estimate (see
        :func:`build_estimator`). Needs a shield and a sensor on the env (``sensor`` in
        ``env_kwargs``, or ``observation="sensors"``, whose default is ``Sensor()``).
    estimator_kwargs : dict, optional
        Estimator options.
    backoff : float
        Constraint tightening in estimated standard deviations (with an estimator).
    monitor : str, bool or None
        Wrap in SB3's ``Monitor`` with :data:`MONITOR_KEYS`: a file prefix for its CSV, or
        True for no file; False / None: no Monitor.
    render_mode : str, optional
        Passed to ``gym.make``.

    Returns
    -------
    gymnasium.Env
    """
    kwargs = gym_kwargs(env_kwargs)
    if render_mode is not None:
        kwargs["render_mode"] = render_mode
    est = build_estimator(estimator, **dict(estimator_kwargs or {}))
    if est is not None and governor == "none":
        raise ValueError(
            f"estimator: {estimator!r} feeds a shield's state estimate; give a governor "
            "('mrg' or 'lmrg') too"
        )
    if est is None and backoff:
        raise ValueError("backoff: only used with an estimator")
    env = gym.make(env_id, **kwargs)
    gov = build_governor(env, governor, **dict(governor_kwargs or {}))
    if gov is not None:
        from governors import GovernorWrapper

        if est is None:
            env = GovernorWrapper(env, gov)
        else:
            env = GovernorWrapper(env, gov, estimator=est, backoff=float(backoff))
    env = EpisodeSummaryInfo(env)
    if monitor is not False and monitor is not None:
        from stable_baselines3.common.monitor import Monitor

        env = Monitor(
            env, filename=None if monitor is True else str(monitor), info_keywords=MONITOR_KEYS
        )
    return env


def _make(rank: int, seed: int | None, **kwargs: Any) -> gym.Env:
    env = make_env(**kwargs)
    if seed is not None:
        env.action_space.seed(seed + rank)
    return env


def env_factory(rank: int = 0, seed: int | None = None, **kwargs: Any) -> Callable[[], gym.Env]:
    """A picklable ``() -> env`` for SB3's VecEnvs (arguments of :func:`make_env`).

    When ``monitor`` is a directory path string ending in ``/``, the Monitor file is
    ``<dir>/<rank>``.
    """
    mon = kwargs.get("monitor")
    if isinstance(mon, str) and mon.endswith("/"):
        kwargs["monitor"] = f"{mon}{rank}"
    return functools.partial(_make, rank, seed, **kwargs)
