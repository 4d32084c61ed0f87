"""Tracking a drive-cycle current under electrochemical constraints: ``DriveCycle-v0``."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from .._checks import real
from ..cycles import CurrentProfile, build_profile
from .cell import CellEnv

__all__ = ["DriveCycleEnv"]


def _period_references(profile: CurrentProfile, dt: float) -> np.ndarray:
    """Mean reference current [A/m^2] over each control period ``[k dt, (k + 1) dt)``.

    The profile is a zero-order hold on its own grid and zero after its end, so the mean is
    exact; there are ``ceil(duration / dt)`` periods.
    """
    cur = np.asarray(profile.current_A_m2, dtype=float)
    pdt = float(profile.dt_s)
    duration = cur.size * pdt
    n = max(1, math.ceil(duration / dt - 1e-9))
    q = np.concatenate([[0.0], np.cumsum(cur * pdt)])  # charge at the profile's grid points
    edges = np.minimum(np.arange(n + 1) * dt, duration)
    qe = np.interp(edges, np.arange(cur.size + 1) * pdt, q)
    return np.diff(qe) / dt


class DriveCycleEnv(CellEnv):
    """Deliver a drive cycle's current while respecting the cell's electrochemical limits.

    ## Description

    An electric vehicle asks the cell for a current profile built from a standard speed
    schedule (:func:`battery_env.cycles.build_profile`: road-load vehicle model, then the
    paper's scaling to a net discharge of ``0.4 * k * 35`` A h/m^2). The agent sees the
    reference for the coming control period and chooses the current actually applied:
    tracking the reference exactly is best until a constraint of
    :func:`battery_env.constraints.paper` would be violated (the paper's Section V compares
    its governors with a voltage-only limiter on exactly these profiles, k = 1.0, 1.2, 1.4).

    ## Action Space

    ``Box(-1.0, 1.0, (1,), float32)``: ``I = a * i_max`` [A/m^2] with
    ``i_max = current_headroom * max |I_ref|`` over the profiles (so every reference is one
    action, ``a = I_ref / i_max``):

    | Num | Action            | Min (a = -1)        | Max (a = +1)       |
    |-----|-------------------|---------------------|--------------------|
    | 0   | applied current   | ``-i_max`` (charge) | ``i_max`` (disch.) |

    Actions outside [-1, 1] are clipped; NaN or infinite actions raise ``ValueError``.

    ## Observation Space

    ``Box`` of shape ``(5 + reference_preview,)``, ``float32`` (``observation="full"``
    appends the normalised internal state, see :class:`~battery_env.envs.CellEnv`):

    | Num | Observation                             | Unit | Min            | Max            |
    |-----|-----------------------------------------|------|----------------|----------------|
    | 0   | terminal voltage V                      | V    | 0              | 6              |
    | 1   | applied current / one_c                 | 1/h  | -i_max / one_c | i_max / one_c  |
    | 2   | temperature rise T - T_amb              | K    | -100           | 200            |
    | 3   | state of charge                         | -    | SOC(theta_n=0) | SOC(theta_n=1) |
    | 4   | reference for the coming period / one_c | 1/h  | min ref        | max ref        |
    | 4+j | reference j periods further / one_c     | 1/h  | min ref        | max ref        |

    The reference bounds are the smallest and largest references of the profiles (and 0);
    the reference is 0 after the end of the profile.

    ``observation="sensors"``: what a BMS measures (through ``sensor``, default
    ``Sensor()``; see "Sensors" in :class:`~battery_env.envs.CellEnv`) and the reference,
    ``Box`` of shape ``(4 + reference_preview,)``, ``float32``, no SOC:

    | Num | Observation                             | Unit | Min               | Max              |
    |-----|-----------------------------------------|------|-------------------|------------------|
    | 0   | measured terminal voltage V_m           | V    | 0                 | 6                |
    | 1   | measured current I_m / one_c            | 1/h  | -i_max / one_c - e| i_max / one_c + e|
    | 2   | measured temperature T_m - T_amb        | K    | -100              | 200              |
    | 3   | reference for the coming period / one_c | 1/h  | min ref           | max ref          |
    | 3+j | reference j periods further / one_c     | 1/h  | min ref           | max ref          |

    (``e``: the sensor's current error at the ends of the range, six sigma, / one_c.)

    ## Rewards

    Per control period of length ``dt`` with reference ``I_ref`` (its mean over the period)::

        r = - tracking_weight * dt * |I - I_ref| / one_c
            - loss_weight * E_loss / (one_c * 1 V)
            - cost_weight * sum_k h * sum_i cost_i(k) / s_i

    ``E_loss = integral((OCV - V) I dt)`` [J/m^2] is the energy the cell dissipates in
    overpotentials over the period (>= 0 under load), ``cost_i = max(0, -margin_i)`` with the
    scales ``s_i`` of :func:`~battery_env.envs.default_cost_scale`. Defaults 1.0, 0.1, 1.0: a
    tracking error of 0.1C for one second costs 0.1, as does an overpotential of 1 V at 1C.
    A step on which the model fails earns ``-failure_penalty`` and ends the episode.

    ## Starting State

    A uniform cell at rest at ambient temperature with open-circuit voltage ``initial_ocv``
    (3.8 V, the paper's, on the paper cell and its variants; SOC 0.7 on other sets) or SOC
    ``initial_soc`` (a value or a range drawn uniformly). Both
    are checked at construction: the start must satisfy every hard constraint, i.e. its SOC
    lies in ``env.unwrapped.feasible_rest_soc`` (paper cell and ``paper()`` constraints:
    [0.1668, 0.9000]; 3.8 V is SOC 0.637). Starts from ``options`` that violate a hard
    constraint are refused as in :class:`~battery_env.envs.CellEnv` (or flagged, with
    ``allow_infeasible_start=True``). With
    several profiles one is drawn uniformly per episode; ``reset(options={"profile": i})``
    (index or name) chooses it, ``options={"soc": s}`` or ``{"state": state}`` the start.

    ## Episode End

    - Truncation: the profile is over (reason ``"end_of_cycle"``; the observation has no
      clock, so this is a time limit), or ``time_limit_s`` if given (``"time_limit"``).
    - Termination: the model fails (``"model_domain"``, ``"solver_failure"``), or with
      ``terminate_on_violation=True`` a hard violation (``"constraint_violation"``).

    The id is registered without ``max_episode_steps`` (``env.spec.max_episode_steps`` is
    None): the episode is the profile, whose number of control periods depends on ``cycle``,
    ``repeats`` and ``dt`` (``len(env.unwrapped.period_references)``), and a fixed step
    limit would cut every longer profile short without its summary.

    ## Info

    The keys of :class:`~battery_env.envs.CellEnv` plus ``reference_current`` (the reference
    of the period just applied, A/m^2; 0 at reset), ``tracking_error`` (``I - I_ref``,
    A/m^2) and ``profile`` (its name). The final ``summary`` adds ``profile``,
    ``completed`` (the profile ran to its end), ``tracking_rmse_c_rate``,
    ``tracking_mae_c_rate`` and ``loss_energy_Wh_m2``.

    ## Arguments

    params : str or ParameterSet, default "paper"
        Parameter set.
    cycle : str or sequence of str, default "us06"
        Speed schedule(s) (:func:`battery_env.cycles.available_cycles`); several give one
        profile each, drawn per episode.
    repeats : int, default 3
        Back-to-back repeats of the schedule (the paper's US06x3).
    scale : {"paper", "peak", "none"}, default "paper"
        Profile scaling (see :func:`battery_env.cycles.build_profile`); ``"paper"`` on a
        set other than the paper cell scales to the same fraction of its 1C charge
        (:meth:`paper_net_discharge`).
    k : float, default 1.0
        Current multiplier (the paper's 1.0I, 1.2I, 1.4I).
    profile : CurrentProfile or sequence of CurrentProfile, optional
        Ready-made profiles, instead of ``cycle``/``repeats``/``scale``/``k``.
    initial_ocv : float, optional
        Start open-circuit voltage [V] (ignored when ``initial_soc`` is given). Default: 3.8 V
        (the paper's) on the paper cell and its variants; on other sets the start is SOC
        :attr:`DEFAULT_SOC` = 0.7 instead.
    initial_soc : float or (float, float), optional
        Start SOC or range.
    current_headroom : float, default 1.0
        ``i_max`` as a multiple of the largest reference magnitude.
    reference_preview : int, default 0
        Number of further future references in the observation.
    tracking_weight, loss_weight, cost_weight : float
        Reward weights, default 1.0, 0.1, 1.0.
    failure_penalty : float, default 10.0
        Penalty on a model failure.
    time_limit_s : float, optional
        Truncation time [s]; default: the end of the profile.
    **kwargs
        Any other :class:`~battery_env.envs.CellEnv` argument (``thermal``, ``mesh``,
        ``constraints``, ``dt``, ``substeps``, ``observation``, ``sensor``,
        ``render_mode``, ...).

    ## Example

    >>> import gymnasium as gym
    >>> import battery_env
    >>> env = gym.make("battery_env/DriveCycle-v0", cycle="udds", repeats=2, k=1.2)
    >>> obs, info = env.reset(seed=0)
    >>> i_ref = obs[4] * env.unwrapped.one_c   # the reference for the coming second
    >>> obs, reward, terminated, truncated, info = env.unwrapped.step_current(i_ref)
    >>> bool(info["tracking_error"] == 0.0)
    True

    ## Version History

    - v0: initial version.
    """

    task_name = "DriveCycle"
    #: Start SOC of the sets other than the paper cell when neither ``initial_ocv`` nor
    #: ``initial_soc`` is given (3.8 V is SOC 0.678 on the paper cell; on an LFP cell's flat
    #: OCV a voltage is a poor SOC marker, and 3.8 V lies above its full charge).
    DEFAULT_SOC = 0.7

    def __init__(
        self,
        params: Any = "paper",
        *,
        cycle: str | Sequence[str] = "us06",
        repeats: int = 3,
        scale: str = "paper",
        k: float = 1.0,
        profile: CurrentProfile | Sequence[CurrentProfile] | None = None,
        initial_ocv: float | None = None,
        initial_soc: float | tuple[float, float] | None = None,
        current_headroom: float = 1.0,
        reference_preview: int = 0,
        tracking_weight: float = 1.0,
        loss_weight: float = 0.1,
        cost_weight: float = 1.0,
        failure_penalty: float = 10.0,
        time_limit_s: float | None = None,
        **kwargs: Any,
    ) -> None:
        for bad in ("current_range", "c_rate_range", "reward_fn", "initial_state_fn"):
            if bad in kwargs:
                raise ValueError(f"{bad}: not an option of DriveCycle")
        if profile is not None:
            profiles = [profile] if isinstance(profile, CurrentProfile) else list(profile)
            if not profiles or not all(isinstance(p, CurrentProfile) for p in profiles):
                raise ValueError(
                    "profile: must be a CurrentProfile or a non-empty sequence of them"
                )
        else:
            profiles = None
        self._cycle_spec = (
            [cycle] if isinstance(cycle, str) else list(cycle),
            repeats,
            scale,
            real("k", k),
        )
        if not self._cycle_spec[0]:
            raise ValueError("cycle: give at least one cycle name")
        self._given_profiles = profiles
        if initial_ocv is None and initial_soc is None:
            from battery_env.constraints import DEFAULT_SETS
            from battery_env.params import ParameterSet, get

            name = params.name if isinstance(params, ParameterSet) else get(params).name
            if DEFAULT_SETS.get(name) == "paper":
                initial_ocv = 3.8  # the paper's start (SOC 0.678 on its cell)
            else:
                initial_soc = self.DEFAULT_SOC
        self.initial_ocv = None if initial_ocv is None else real("initial_ocv", initial_ocv)
        self._use_soc = initial_soc is not None
        self.current_headroom = real("current_headroom", current_headroom)
        if self.current_headroom < 1.0:
            raise ValueError(f"current_headroom: must be >= 1, got {current_headroom}")
        if (
            isinstance(reference_preview, bool)
            or not isinstance(reference_preview, int | np.integer)
            or reference_preview < 0
        ):
            raise ValueError(
                f"reference_preview: must be an integer >= 0, got {reference_preview!r}"
            )
        self.reference_preview = int(reference_preview)
        self.tracking_weight = real("tracking_weight", tracking_weight)
        self.loss_weight = real("loss_weight", loss_weight)
        super().__init__(
            params,
            initial_soc=initial_soc,
            cost_weight=cost_weight,
            failure_penalty=failure_penalty,
            time_limit_s=time_limit_s,
            **kwargs,
        )

    # ------------------------------------------------------------------ set-up
    @staticmethod
    def paper_net_discharge(params: Any) -> float:
        """Net discharge [A h/m^2] of a ``scale="paper"`` profile at ``k = 1`` on a set.

        The paper cell and its variants: the authors' 0.4 * 35 = 14 A h/m^2
        (:data:`battery_env.cycles.profiles.PAPER_NET_DISCHARGE_AH_M2`). Other sets: the same
        fraction of the set's 1C charge as on the paper cell, ``14 * one_c / 67``
        (Chen2020: 10.2 A h/m^2; Prada2013: 2.7 A h/m^2, where 14 would exceed the LFP
        cell's whole 12.8 A h/m^2).
        """
        from battery_env.constraints import DEFAULT_SETS
        from battery_env.cycles.profiles import PAPER_NET_DISCHARGE_AH_M2
        from battery_env.params import get

        if DEFAULT_SETS.get(params.name) == "paper":
            return PAPER_NET_DISCHARGE_AH_M2
        return PAPER_NET_DISCHARGE_AH_M2 * float(params.one_c) / float(get("paper").one_c)

    def _setup_task(self) -> None:
        if self._given_profiles is not None:
            self.profiles = tuple(self._given_profiles)
        else:
            names, repeats, scale, k = self._cycle_spec
            extra = {}
            if scale == "paper":
                extra["net_discharge_Ah_m2"] = self.paper_net_discharge(self.model.params)
            self.profiles = tuple(
                build_profile(c, repeats, one_c=self.one_c, scale=scale, k=k, **extra)
                for c in names
            )
        self._refs = [_period_references(p, self.dt) for p in self.profiles]
        peak = max(float(np.max(np.abs(r))) for r in self._refs)
        if not peak > 0:
            raise ValueError("profile: the reference current is zero everywhere")
        self.max_current = self.current_headroom * peak
        self._set_action_map(-self.max_current, self.max_current)
        self._ref_lo = min(0.0, min(float(r.min()) for r in self._refs)) / self.one_c
        self._ref_hi = max(0.0, max(float(r.max()) for r in self._refs)) / self.one_c
        self._ocv_state = None
        if not self._use_soc:
            try:
                state = self.model.initial_state(ocv=self.initial_ocv)
            except ValueError as err:
                raise ValueError(f"initial_ocv: {err}") from None
            margins = self.constraints.margins(self.model.outputs(state))
            bad = [c.name for c in self.constraints if c.hard and not margins[c.name] >= 0.0]
            if bad and not self.allow_infeasible_start:
                lo, hi = self.feasible_rest_soc
                raise ValueError(
                    f"initial_ocv: a cell at rest at {self.initial_ocv:g} V violates hard "
                    f"constraint(s) {bad}; rest is feasible for SOC in [{lo:.4f}, {hi:.4f}] "
                    f"(or pass allow_infeasible_start=True)"
                )
            self._ocv_state = state
        self._p = 0
        self._k = 0
        self._ref_applied = 0.0

    def _extra_obs_spec(self) -> list[tuple[str, float, float]]:
        spec = [("reference_c_rate", self._ref_lo, self._ref_hi)]
        spec += [
            (f"reference_c_rate+{j}", self._ref_lo, self._ref_hi)
            for j in range(1, self.reference_preview + 1)
        ]
        return spec

    # ------------------------------------------------------------------ episode
    def _default_initial_state(self):
        if self._ocv_state is not None:
            return self._ocv_state
        return super()._default_initial_state()

    def _start_soc_range(self, initial_soc: Any) -> tuple[float, float]:
        if not self._use_soc:
            return (0.5, 0.5)  # not used: the start is the OCV state
        return super()._start_soc_range(initial_soc)

    def _validate_start(self, out: dict, options: Mapping[str, Any]) -> None:
        choice = options.get("profile")
        if choice is None:
            return
        n = len(self.profiles)
        if isinstance(choice, str):
            names = [p.name for p in self.profiles]
            if choice not in names:
                raise ValueError(f"options['profile']: unknown profile {choice!r}; have {names}")
        else:
            if isinstance(choice, bool) or not isinstance(choice, int | np.integer):
                raise ValueError(f"options['profile']: must be an index or a name, got {choice!r}")
            if not 0 <= choice < n:
                raise ValueError(f"options['profile']: index {choice} outside [0, {n})")

    def _reset_task(self, options: Mapping[str, Any]) -> None:
        choice = options.get("profile")  # checked by _validate_start
        n = len(self.profiles)
        if choice is None:
            self._p = 0 if n == 1 else int(self.np_random.integers(n))
        elif isinstance(choice, str):
            self._p = [p.name for p in self.profiles].index(choice)
        else:
            self._p = int(choice)
        self._ref = self._refs[self._p]
        self._ref_list = self._ref.tolist()
        self._n = len(self._ref_list)
        self._k = 0
        self._ref_applied = 0.0
        self._track_abs = 0.0
        self._track_sq = 0.0
        self._loss = 0.0
        self._e0 = 0.0

    def _begin_period(self) -> None:
        k = self._k
        self._ref_applied = self._ref_list[k] if k < self._n else 0.0
        self._k = k + 1
        self._e0 = self._energy

    def _task_reward(self, prev: dict, out: dict, elapsed: float, cost_int: float) -> float:
        err = abs(out["current"] - self._ref_applied) / self.one_c
        # dissipated energy: mean OCV times charge minus the energy actually delivered
        loss = 0.5 * (prev["ocv"] + out["ocv"]) * out["current"] * elapsed - (
            self._energy - self._e0
        )
        self._track_abs += err * elapsed
        self._track_sq += err * err * elapsed
        self._loss += loss
        return (
            -self.tracking_weight * err * elapsed
            - self.loss_weight * loss / self.one_c
            - self.cost_weight * cost_int
        )

    def _task_end(self, out: dict) -> tuple[bool, bool, str | None]:
        if self._k >= self._n:
            return False, True, "end_of_cycle"
        return False, False, None

    def _extra_obs(self) -> list[float]:
        k, n, refs = self._k, self._n, self._ref_list
        inv = 1.0 / self.one_c
        vals = [refs[k] * inv if k < n else 0.0]
        for j in range(1, self.reference_preview + 1):
            vals.append(refs[k + j] * inv if k + j < n else 0.0)
        return vals

    def _task_info(self, info: dict, out: dict) -> None:
        info["reference_current"] = self._ref_applied
        info["tracking_error"] = out["current"] - self._ref_applied
        info["profile"] = self.profiles[self._p].name

    def _task_summary(self, summary: dict) -> None:
        t = summary["elapsed_s"]
        summary["profile"] = self.profiles[self._p].name
        summary["completed"] = self._k >= self._n and self._reason == "end_of_cycle"
        summary["tracking_mae_c_rate"] = self._track_abs / t if t > 0 else 0.0
        summary["tracking_rmse_c_rate"] = math.sqrt(self._track_sq / t) if t > 0 else 0.0
        summary["loss_energy_Wh_m2"] = self._loss / 3600.0

    def _reference_for_render(self) -> float:
        return self._ref_applied / self.one_c

    @property
    def period_references(self) -> np.ndarray:
        """The reference [A/m^2] of every control period of the episode's profile."""
        return self._refs[self._p]

    @property
    def reference_current(self) -> float:
        """The reference [A/m^2] for the coming control period (0 after the profile)."""
        return self._ref_list[self._k] if self._k < self._n else 0.0
