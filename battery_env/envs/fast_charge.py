"""Fast charging under electrochemical constraints: ``battery_env/FastCharge-v0``."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from .._checks import real
from .cell import CellEnv, _soc_arg

__all__ = ["FastChargeEnv"]


class FastChargeEnv(CellEnv):
    """Charge a cell from a start SOC to a target SOC as fast as the constraints allow.

    ## Description

    The agent chooses the charging current for each control period. Charging faster saves
    time, but drives the cell towards lithium plating (``eta_sr < 0`` at the
    negative-electrode/separator interface), electrolyte saturation at the positive collector,
    negative-electrode surface saturation and heating: the constraints of
    :func:`battery_env.constraints.paper` (Perez et al. 2015), whose margins ``info``
    reports every step. The paper's governed charging (its Fig. 5) is one solution; CC-CV is
    the industry baseline.

    ## Action Space

    ``Box(-1.0, 1.0, (1,), float32)``: the charging current, from rest to ``max_c_rate``:

    | Num | Action                | Min (a = -1) | Max (a = +1)                 |
    |-----|-----------------------|--------------|------------------------------|
    | 0   | charging current      | 0 A/m^2      | ``-max_c_rate * one_c``      |

    ``I = -(a + 1) / 2 * max_c_rate * one_c`` [A/m^2] (negative = charging). Actions outside
    [-1, 1] are clipped; NaN or infinite actions raise ``ValueError``.

    ## Observation Space

    ``Box`` of shape ``(4,)``, ``float32`` (``observation="full"`` appends the normalised
    internal state, see :class:`~battery_env.envs.CellEnv`):

    | Num | Observation                 | Unit | Min            | Max |
    |-----|-----------------------------|------|----------------|-----|
    | 0   | terminal voltage V          | V    | 0              | 6   |
    | 1   | applied current / one_c     | 1/h  | -max_c_rate    | 0   |
    | 2   | temperature rise T - T_amb  | K    | -100           | 200 |
    | 3   | state of charge             | -    | SOC(theta_n=0) | SOC(theta_n=1) |

    ``observation="sensors"``: what a BMS measures (through ``sensor``, default
    ``Sensor()``; see "Sensors" in :class:`~battery_env.envs.CellEnv`) and the task's
    reference, ``Box`` of shape ``(4,)``, ``float32``, no SOC:

    | Num | Observation                       | Unit | Min                | Max     |
    |-----|-----------------------------------|------|--------------------|---------|
    | 0   | measured terminal voltage V_m     | V    | 0                  | 6       |
    | 1   | measured current I_m / one_c      | 1/h  | -max_c_rate - e    | 0 + e   |
    | 2   | measured temperature T_m - T_amb  | K    | -100               | 200     |
    | 3   | target SOC (``target_soc``)       | -    | 0                  | 1       |

    (``e``: the sensor's current error at the ends of the range, six sigma, / one_c.)

    ## Rewards

    Per control period of length ``dt`` (sub-steps ``k`` of length ``h``)::

        r = soc_weight * 100 * (soc_end - soc_start)     # progress, in % SOC
            - time_weight * dt / 60                       # time, per minute
            - cost_weight * sum_k h * sum_i cost_i(k) / s_i   # constraint violation

    with ``cost_i = max(0, -margin_i)`` and the scales ``s_i`` of
    :func:`~battery_env.envs.default_cost_scale` (0.01 for stoichiometries, 0.01 V for
    ``eta_sr``, 100 mol/m^3, 1 K): a plating overpotential of -10 mV for one second costs 1.
    The progress terms add up to ``100 * (target - start)`` over a successful episode, so the
    return is essentially minus the charging time in minutes minus the violations. A step on
    which the model fails earns ``-failure_penalty`` and ends the episode.

    ## Starting State

    A uniform cell at rest at ambient temperature with SOC uniform in ``initial_soc``.
    ``reset(options={"soc": s})`` fixes the start SOC, ``reset(options={"state": state})``
    starts from a given state.

    The default range is [0.2, 0.5] intersected with ``env.unwrapped.feasible_rest_soc``,
    the SOC window where a cell at rest satisfies every hard constraint: on the paper cell
    with the ``paper()`` constraints the window is [0.1668, 0.9000], so U(0.2, 0.5): below
    SOC 0.1668 the bulk positive stoichiometry is above ``theta_p <= 0.99`` and no charging
    policy can leave that violation (at rest the surface relaxes to the bulk). A given
    ``initial_soc`` must lie in the window; infeasible starts from ``options`` are refused
    (``ValueError``) or, with ``allow_infeasible_start=True``, flagged in the reset
    ``info["start_violation"]``; see :class:`~battery_env.envs.CellEnv`.

    ## Episode End

    - Termination: SOC >= ``target_soc`` (reason ``"target_reached"``; success when no hard
      constraint was violated during the episode), or the model fails (``"model_domain"``,
      ``"solver_failure"``), or with ``terminate_on_violation=True`` a hard violation
      (``"constraint_violation"``).
    - Truncation: ``time_limit_s`` (default 3600 s) of simulated time (``"time_limit"``);
      the id's registered ``max_episode_steps=3600`` ends the episode on the same step at
      the default ``dt`` (pass ``max_episode_steps`` to ``gym.make`` for longer episodes).

    ## Info

    The keys of :class:`~battery_env.envs.CellEnv` (scalar outputs, ``margins``, ``cost``,
    ``cost_<name>``, ``violation``, ``termination_reason``) plus ``is_success`` (True only on
    the final step of a successful episode) and ``target_soc``. The final step's ``summary``
    adds ``charge_time_s`` (time to reach the target, None if it was not reached) and
    ``success``; ``charge_time_s`` is also a top-level key of the final ``info`` (for
    ``Monitor(info_keywords=...)``).

    ## Arguments

    params : str or ParameterSet, default "paper"
        Parameter set (``"paper"``: SOC = bulk negative stoichiometry, 1C = 67 A/m^2).
    initial_soc : float or (float, float), optional
        Start SOC or the range it is drawn from, inside the rest window; default
        [0.2, 0.5] intersected with it (see Starting State).
    target_soc : float, default 0.8
        Target SOC (above every start SOC).
    max_c_rate : float, default 3.0
        Largest charging C-rate (action +1).
    max_current : float, optional
        Largest charging current [A/m^2] (magnitude); overrides ``max_c_rate``.
    soc_weight, time_weight, cost_weight : float, default 1.0
        Reward weights (see Rewards).
    failure_penalty : float, default 10.0
        Penalty on a model failure.
    time_limit_s : float, default 3600.0
        Truncation time [s].
    **kwargs
        Any other :class:`~battery_env.envs.CellEnv` argument: ``thermal``, ``mesh``,
        ``constraints`` (default ``constraints.default_for(params)``), ``dt`` (control
        period; e.g. ``dt=10.0`` sub-steps the model ten times per action), ``substeps``,
        ``observation``, ``sensor``, ``terminate_on_violation``, ``cost_scales``,
        ``render_mode``, ...

    ## Example

    >>> import gymnasium as gym
    >>> import battery_env
    >>> env = gym.make("battery_env/FastCharge-v0", dt=10.0)
    >>> obs, info = env.reset(seed=0)
    >>> obs, reward, terminated, truncated, info = env.step([1.0])  # 3C charge for 10 s
    >>> info["current"] == -3 * env.unwrapped.one_c
    True

    ## Version History

    - v0: initial version.
    """

    task_name = "FastCharge"
    default_initial_soc = (0.2, 0.5)

    def __init__(
        self,
        params: Any = "paper",
        *,
        initial_soc: float | tuple[float, float] | None = None,
        target_soc: float = 0.8,
        max_c_rate: float = 3.0,
        max_current: float | None = None,
        soc_weight: float = 1.0,
        time_weight: float = 1.0,
        cost_weight: float = 1.0,
        failure_penalty: float = 10.0,
        time_limit_s: float | None = 3600.0,
        **kwargs: Any,
    ) -> None:
        for bad in ("current_range", "c_rate_range", "reward_fn"):
            if bad in kwargs:
                raise ValueError(
                    f"{bad}: not an option of FastCharge (use max_c_rate / max_current)"
                )
        self.target_soc = real("target_soc", target_soc, hi=1.0)
        if initial_soc is not None:  # the range itself is checked against the rest window later
            hi = _soc_arg(initial_soc, "initial_soc")[1]
            if not hi < self.target_soc:
                raise ValueError(
                    f"target_soc: must be above every start SOC (<= {hi}), got {target_soc}"
                )
        self._max_c_rate = real("max_c_rate", max_c_rate)
        self._max_current = None if max_current is None else real("max_current", max_current)
        if self._max_c_rate <= 0 or (self._max_current is not None and self._max_current <= 0):
            raise ValueError("max_c_rate: the largest charging current must be > 0")
        self.soc_weight = real("soc_weight", soc_weight)
        self.time_weight = real("time_weight", time_weight)
        super().__init__(
            params,
            initial_soc=initial_soc,
            cost_weight=cost_weight,
            failure_penalty=failure_penalty,
            time_limit_s=time_limit_s,
            c_rate_range=(-1.0, 1.0),  # replaced in _setup_task
            **kwargs,
        )

    def _setup_task(self) -> None:
        hi = self._initial_soc[1]
        if self._initial_state_fn is None and not hi < self.target_soc:
            raise ValueError(
                f"target_soc: must be above every start SOC (<= {hi:.4f}), got {self.target_soc}"
            )
        i_max = (
            self._max_current if self._max_current is not None else (self._max_c_rate * self.one_c)
        )
        self.max_current = float(i_max)
        self._set_action_map(0.0, -self.max_current)

    def _extra_obs_spec(self) -> list[tuple[str, float, float]]:
        # the reference of the sensor-only observation (the other modes carry the SOC)
        return [("target_soc", 0.0, 1.0)] if self.observation_mode == "sensors" else []

    def _extra_obs(self) -> list[float]:
        return [self.target_soc] if self.observation_mode == "sensors" else []

    def _validate_start(self, out: dict, options: Mapping[str, Any]) -> None:
        if out["soc"] >= self.target_soc:
            raise ValueError(
                f"options / initial_state_fn: the start SOC {out['soc']:.4f} is not below "
                f"target_soc {self.target_soc}"
            )

    def _reset_task(self, options: Mapping[str, Any]) -> None:
        self._charge_time = None
        self._success = False

    def _task_reward(self, prev: dict, out: dict, elapsed: float, cost_int: float) -> float:
        return (
            self.soc_weight * 100.0 * (out["soc"] - prev["soc"])
            - self.time_weight * elapsed / 60.0
            - self.cost_weight * cost_int
        )

    def _task_end(self, out: dict) -> tuple[bool, bool, str | None]:
        if out["soc"] >= self.target_soc:
            self._charge_time = self.time
            self._success = self._tracker.total_violation_time == 0.0
            return True, False, "target_reached"
        return False, False, None

    def _task_info(self, info: dict, out: dict) -> None:
        info["is_success"] = self._success
        info["target_soc"] = self.target_soc
        if info["termination_reason"] is not None:
            info["charge_time_s"] = self._charge_time

    def _task_summary(self, summary: dict) -> None:
        summary["charge_time_s"] = self._charge_time
        summary["success"] = self._success
        summary["target_soc"] = self.target_soc
        elapsed = summary["elapsed_s"]
        charge_Ah = -summary["net_discharge_Ah_m2"]
        summary["mean_charge_c_rate"] = (
            charge_Ah * 3600.0 / (elapsed * self.one_c) if elapsed > 0 else 0.0
        )
