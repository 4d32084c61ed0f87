"""The generic current-controlled cell environment, base class of every battery_env task.

Model-access protocol for wrappers
----------------------------------
Governors and baselines wrap any environment of this package through ``env.unwrapped``, a
:class:`CellEnv`. These names are the stable interface:

==============================  ==============================================================
``model``                       The :class:`~battery_env.DFN` (built once; ``reset`` reuses it).
``state``                       The current :class:`~battery_env.State` (immutable; a wrapper
                                may simulate forward from it freely with ``model.step``).
``time``                        Seconds simulated since the last ``reset``.
``last_outputs``                :class:`~battery_env.Outputs` of ``state``.
``constraints``                 The :class:`~battery_env.constraints.ConstraintSet` the task
                                reports in ``info``.
``current_range``               ``(i_min, i_max)`` [A/m^2] the action maps onto.
``dt``, ``substeps``            Control period [s] and model steps per period.
``action_to_current(a)``        The current [A/m^2] action ``a`` asks for (clipped, checked).
``current_to_action(i)``        The inverse map, as a ``float32`` action array.
``observe(state, outputs)``     The observation the env gives for a model state.
``step_current(i)``             Step with a physical current [A/m^2] (clipped to
                                ``current_range``); returns the usual
                                ``(obs, reward, terminated, truncated, info)``.
``offer_transition(s, i, st)``  Hand the env the model steps of the next period, already
                                simulated from state ``s`` at current ``i`` (see the method):
                                the next step uses them instead of simulating again.
``feasible_rest_soc``           ``(soc_lo, soc_hi)``: where a cell at rest satisfies every hard
                                constraint (:meth:`ConstraintSet.feasible_rest_soc`).
==============================  ==============================================================

``step(action)`` is exactly ``step_current(action_to_current(action))``. A governor wrapper
computes ``i_ref = env.unwrapped.action_to_current(action)``, picks ``beta`` from
``(model, state, i_ref)`` by simulating forward, offers the simulated period with
``offer_transition(state, beta * i_ref, steps)`` and sends
``current_to_action(beta * i_ref)`` down through the wrappers in between: the env applies
exactly ``beta * i_ref`` and reuses the offered steps, and rewards, costs and termination
follow the current actually applied.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from .. import constraints as _constraints
from .._checks import ArgumentTypeError, boolean, choice, integer, real
from ..constraints import Constraint, ConstraintSet, MarginTracker
from ..estimation.sensors import Measurement, Sensor
from ..model import DFN, ModelDomainError, ModelError, Outputs, SolverError, State

__all__ = ["CellEnv", "default_cost_scale"]

RewardFn = Callable[[Outputs, Outputs, dict], float]

#: Observation modes of every env.
OBSERVATION_MODES = ("measured", "full", "sensors")
#: Last entry of the spawn key of the sensor's seed sequence (see ``CellEnv`` "Sensors").
_SENSOR_SPAWN_KEY = 0x5E5502
#: The sensor's current error that the "sensors" observation bounds leave room for, in
#: standard deviations of its noise (values beyond are clipped into the box).
_SENSOR_NOISE_ROOM = 6.0

#: Bounds of the measured observation entries (physical, generous; values are clipped).
_V_BOUNDS = (0.0, 6.0)  # V
_DT_BOUNDS = (-100.0, 200.0)  # K, T - T_amb
# Bounds of the normalised internal state ("full" observations); values are clipped.
_FULL_BOUNDS = {
    "c_e": (0.0, 20.0),  # c_e / c_e0
    "particle": (-10.0, 10.0),  # particle states / c_max
    "T": _DT_BOUNDS,  # T - T_amb [K]
    "phi_e": (-5.0, 5.0),  # V
    "phi_s": (-5.0, 10.0),  # V
    "j": (-100.0, 100.0),  # j / j_1C
}

# Per-output unit of "one unit of cost" in the reward (see default_cost_scale).
_COST_SCALE_BY_OUTPUT = {
    "eta_sr": 0.01,
    "voltage": 0.01,
    "ocv": 0.01,
    "temperature": 1.0,
    "ce_x0": 100.0,
    "ce_xL": 100.0,
    "ce_min": 100.0,
    "ce_max": 100.0,
    "soc": 0.01,
    "time": 1.0,
}


def default_cost_scale(constraint: Constraint, one_c: float) -> float:
    """The violation of ``constraint`` that costs 1 per second in the default rewards.

    Parameters
    ----------
    constraint : Constraint
        The constraint.
    one_c : float
        The cell's 1C [A/m^2] (scale of ``current`` and ``power`` constraints).

    Returns
    -------
    float
        0.01 for stoichiometries (``theta_*``), SOC and voltages (V), 100 mol/m^3 for
        electrolyte concentrations, 1 K for temperature, ``one_c`` for current [A/m^2] and
        power [W/m^2]; 1.0 otherwise.
    """
    out = constraint.output
    if out.startswith("theta_"):
        return 0.01
    if out in ("current", "power"):
        return float(one_c)
    return _COST_SCALE_BY_OUTPUT.get(out, 1.0)


def _range_arg(value: Any, argname: str) -> tuple[float, float]:
    """A (lo, hi) pair of finite reals with lo < hi."""
    try:
        lo, hi = value
    except (TypeError, ValueError):
        raise ValueError(f"{argname}: must be a pair (low, high), got {value!r}") from None
    lo, hi = real(argname, lo), real(argname, hi)
    if not lo < hi:
        raise ValueError(f"{argname}: low must be below high, got {value!r}")
    return lo, hi


def _soc_arg(value: Any, argname: str) -> tuple[float, float]:
    """A fixed SOC (lo == hi) or a uniform range, inside [0, 1]."""
    if isinstance(value, numbers.Real) and not isinstance(value, bool):
        lo = hi = real(argname, value)
    else:
        try:
            lo, hi = value
        except (TypeError, ValueError):
            raise ValueError(
                f"{argname}: must be a SOC or a pair (low, high), got {value!r}"
            ) from None
        lo, hi = real(argname, lo), real(argname, hi)
    if not 0.0 <= lo <= hi <= 1.0:
        raise ValueError(f"{argname}: need 0 <= low <= high <= 1, got {value!r}")
    return lo, hi


class CellEnv(gym.Env[np.ndarray, np.ndarray]):
    """A lithium-ion cell (DFN model) driven by its current, reporting constraint margins.

    ## Description

    One action sets the current density applied to the cell for one control period ``dt``
    (1 s by default: one model step, the paper's step). The model is the Doyle-Fuller-Newman
    simulator :class:`battery_env.DFN`; ``info`` reports the margin of every constraint of a
    :class:`~battery_env.constraints.ConstraintSet` (by default
    :func:`battery_env.constraints.paper`: lithium plating, electrolyte and solid
    depletion/saturation, temperature) together with Safety-Gymnasium style costs. This is
    the generic cell of ``battery_env/Cell-v0``; :class:`~battery_env.envs.FastChargeEnv`
    and :class:`~battery_env.envs.DriveCycleEnv` are tasks built on it.

    Sign convention: positive current = discharge, negative = charge (A/m^2 of plate area).

    ## Action Space

    ``Box(-1.0, 1.0, (1,), float32)``, mapped linearly onto ``current_range``:

    | Num | Action               | Min                          | Max                          |
    |-----|----------------------|------------------------------|------------------------------|
    | 0   | normalised current a | -1 (``i_min``, e.g. -3C)     | 1 (``i_max``, e.g. +3C)      |

    ``I = i_min + (a + 1) / 2 * (i_max - i_min)`` [A/m^2]; with the default symmetric range,
    ``a = 0`` is rest. Actions outside [-1, 1] are clipped to it (not an error); a NaN or
    non-finite action raises ``ValueError``.

    ## Observation Space

    ``observation="measured"`` (default): a ``Box`` of shape ``(4,)``, ``float32``

    | Num | Observation                    | Unit | Min               | Max               |
    |-----|--------------------------------|------|-------------------|-------------------|
    | 0   | terminal voltage V             | V    | 0                 | 6                 |
    | 1   | applied current / one_c        | 1/h  | ``i_min / one_c`` | ``i_max / one_c`` |
    | 2   | temperature rise T - T_amb     | K    | -100              | 200               |
    | 3   | state of charge (set's defn.)  | -    | SOC at theta_n=0  | SOC at theta_n=1  |

    Tasks append entries (e.g. the reference current of ``DriveCycle``). The SOC bounds are
    the SOC of bulk negative stoichiometry 0 and 1 (``[0, 1]`` for the paper set). Values are
    clipped into the box, so observations always lie inside it.

    ``observation="full"`` appends the model's internal state ``[x; z]``
    (``model.nx + model.nz`` entries, the paper assumes full-state feedback), normalised:
    electrolyte concentrations / ``c_e0`` in [0, 20], particle states / ``c_max`` of their
    electrode in [-10, 10], T - T_amb [K] in [-100, 200], phi_e [V] in [-5, 5], phi_s [V] in
    [-5, 10] and pore-wall fluxes j / j_1C in [-100, 100] (j_1C = one_c / (a_n F L_n)).
    ``env.unwrapped.observation_names`` names every entry.

    ``observation="sensors"``: only what a battery management system measures, through the
    env's :class:`~battery_env.Sensor` (``Sensor()`` when ``sensor`` is None): a ``Box`` of
    shape ``(3,)``, ``float32``, no SOC and no internal state:

    | Num | Observation                      | Unit | Min                   | Max                |
    |-----|----------------------------------|------|-----------------------|--------------------|
    | 0   | measured terminal voltage V_m    | V    | 0                     | 6                  |
    | 1   | measured current I_m / one_c     | 1/h  | ``i_min / one_c - e`` | ``i_max/one_c + e``|
    | 2   | measured temperature T_m - T_amb | K    | -100                  | 200                |

    ``e`` is the sensor's current error at the ends of the range (gain error, offset and
    six standard deviations of noise, plus one quantisation step) / one_c, so a reading is
    clipped only in a six-sigma event. Tasks append their reference (FastCharge: the target
    SOC; DriveCycle: the reference currents); T_amb is the set's ambient temperature, a
    constant of the env.

    ## Sensors

    With ``sensor=Sensor(...)`` (or ``observation="sensors"``) every ``reset`` and every
    ``step`` draws one reading of the outputs at the end of the period, ``V_m, I_m, T_m``
    (see :class:`~battery_env.Sensor`: noise, current offset and gain error,
    quantisation). ``info`` carries it as ``measured_voltage`` [V], ``measured_current``
    [A/m^2] and ``measured_temperature`` [K] next to the true ``voltage``, ``current``,
    ``temperature``, and ``env.unwrapped.measurement`` is the latest
    :class:`~battery_env.Measurement` (None before the first reset). The reading is an
    observation only: rewards, costs, margins and the physics use the true outputs, and
    the ``"measured"`` and ``"full"`` observations stay noise-free.

    The readings come from their own generator, derived from ``self.np_random`` without
    drawing from it: a child of the seed sequence of ``np_random``'s bit generator
    (``SeedSequence(entropy, spawn_key=(*spawn_key, 0x5E5502))``), re-derived whenever
    ``np_random`` is replaced (``reset(seed=...)``, assignment). So a seeded run is
    deterministic, and a sensor changes neither the physics trajectory nor any other random
    draw of the env (start SOC, profile) compared with the same run without one. Only a
    generator whose bit generator has no seed sequence (built from a saved state) falls back
    to seeding the sensor from one draw of ``np_random``. :meth:`observe` (an observation of
    a model state, for simulations outside the env) gives the noise-free reading in
    ``"sensors"`` mode and draws nothing.

    ## Rewards

    Per control period of length ``dt`` (sub-steps ``k`` of length ``h``)::

        r = -cost_weight * sum_k h * sum_i cost_i(k) / s_i

    with ``cost_i = max(0, -margin_i)`` and ``s_i`` the violation that costs 1 per second
    (``cost_scales``, default :func:`default_cost_scale`: 0.01 for stoichiometry, 0.01 V,
    100 mol/m^3, 1 K). The default cell task is "stay safe"; pass ``reward_fn`` for another
    objective. A step on which the model fails earns ``-failure_penalty`` instead.

    ## Starting State

    A uniform cell at rest at ambient temperature, SOC drawn uniformly from ``initial_soc``
    with ``self.np_random``, or ``initial_state_fn(model, np_random)``.
    ``reset(options={"soc": 0.5})`` fixes the SOC, ``reset(options={"state": state})`` starts
    from a given :class:`~battery_env.State`.

    Every start satisfies every hard constraint. The default ``initial_soc`` is the
    documented range [0.2, 0.8] intersected with :attr:`feasible_rest_soc`, the SOC window
    where a cell at rest satisfies the hard constraints
    (:meth:`~battery_env.constraints.ConstraintSet.feasible_rest_soc`; paper cell and
    ``paper()`` constraints: [0.1668, 0.9000], so the default is U(0.2, 0.8)). A given
    ``initial_soc`` must lie inside that window (else ``ValueError`` at construction). A start
    from ``options`` or ``initial_state_fn`` that violates a hard constraint is refused:
    ``reset`` raises ``ValueError`` naming the option, the violated constraints and the
    window, and the env stays as it was. With ``allow_infeasible_start=True`` such starts
    are accepted and flagged instead: the reset ``info["start_violation"]`` lists the violated
    hard constraints (it is ``[]`` on every feasible start).

    ## Episode End

    - Termination: the model leaves its domain (``ModelDomainError``, reason
      ``"model_domain"``) or its solver fails (``SolverError``, ``"solver_failure"``); the
      state stays at the last valid one. With ``terminate_on_violation=True`` also when a hard
      constraint is violated (``"constraint_violation"``).
    - Truncation: after ``time_limit_s`` simulated seconds (default 3600, reason
      ``"time_limit"``). The limit is the env's own, so the final ``info`` carries the reason
      and the episode summary.

    ``battery_env/Cell-v0`` and ``FastCharge-v0`` are registered with
    ``max_episode_steps=3600``, the default ``time_limit_s / dt``, so ``env.spec`` shows the
    limit and ``gym.make``'s ``TimeLimit`` truncates on the same step as the env itself (one
    truncation, with reason and summary). If your arguments give an episode more than 3600
    control periods (``dt < 1`` s or ``time_limit_s > 3600``), pass
    ``max_episode_steps=math.ceil(time_limit_s / dt)`` (or ``-1``, no outer limit) to
    ``gym.make``; otherwise ``TimeLimit`` ends the episode first, without ``summary``.

    ## Errors and gym.make

    Bad arguments raise ``ValueError`` (or ``TypeError``) naming the argument at
    construction, where everything that does not depend on a reset is checked (the start
    SOC range against the rest window too). Reset options are checked at reset. Gymnasium
    1.4's ``PassiveEnvChecker`` (added by ``gym.make``) leaves the env unusable when its
    *first* ``reset`` raises: it marks the reset checked before calling it, so every later
    ``step`` fails with ``TypeError: cannot unpack non-iterable NoneType object``. Workaround:
    after a failed first reset, make a new env (or ``gym.make(..., disable_env_checker=True)``,
    or do the first reset without options); ``env.unwrapped`` is not affected.

    ## Info

    Every ``reset`` and ``step`` returns a new dict with: the model's scalar outputs
    (``time`` [s, the model's clock ``state.time``; ``env.unwrapped.time`` counts from the
    reset], ``current`` [A/m^2], ``voltage`` [V], ``temperature`` [K], ``soc``,
    ``power`` [W/m^2], ``ocv``, ``eta_sr``, ``ce_x0``, ...: ``Outputs.as_dict()``);
    ``margins`` (``{constraint name: margin}``, output units, >= 0 when satisfied, at the end of
    the period); ``cost`` (sum of the ``cost_<name>``) and ``cost_<name>`` for every
    constraint (``max(0, -margin)``, the largest over the sub-steps of the period);
    ``violation`` (a hard constraint is violated); ``termination_reason`` (None while
    running); at reset ``start_violation`` (hard constraints the start violates, ``[]``).
    On a model failure also ``model_error``: ``{"type", "message"}`` plus ``"variable"``,
    ``"location_m"``, ``"value"`` for a domain error. The final step adds
    ``summary``: ``elapsed_s``, ``start_soc``, ``final_soc``, ``worst_margins`` (per
    constraint), ``time_in_violation_s`` (per constraint), ``total_time_in_violation_s`` (any
    hard constraint), ``net_discharge_Ah_m2``, ``net_energy_Wh_m2`` and
    ``termination_reason``; tasks add their own entries. No timings.

    ## Arguments

    params : str or ParameterSet, default "paper"
        Parameter set: ``"paper"``, ``"marquis2019"``, ``"fastdfn"``, ``"chen2020"``,
        ``"prada2013"`` or a ``ParameterSet``.
    thermal : bool, optional
        Lumped thermal model (else isothermal); default: the set's ``has_thermal`` (True
        except for the isothermal prada2013).
    mesh : tuple, optional
        Cells per region ``(n_n, n_s, n_p)``; default the set's ``default_mesh`` (the
        model's 10/5/10 where it declares none).
    particle : str or tuple, optional
        Particle model (``"pade3"``, ``"fv"``, ``("fv", n)``, ``("fv", n, grading)``);
        default the set's ``default_particle`` (``"pade3"`` where it declares none).
    model_options : dict, optional
        Further :class:`~battery_env.DFN` keyword arguments (``newton_tol``, ...).
    constraints : ConstraintSet, optional
        Constraints reported in ``info`` and priced in the reward; default
        :func:`battery_env.constraints.default_for` of the set (``paper()`` on the paper
        cell and its variants, ``chemistry(params)`` on the others).
    c_rate_range : (float, float), default (-3.0, 3.0)
        Current range as C-rates (times ``model.one_c``).
    current_range : (float, float), optional
        Current range [A/m^2]; overrides ``c_rate_range``.
    dt : float, default 1.0
        Control period [s] (one action per period).
    substeps : int, optional
        Model steps per period (length ``dt / substeps``); default ``ceil(dt / 1 s)``.
    initial_soc : float or (float, float), optional
        Start SOC, or a range sampled uniformly; inside :attr:`feasible_rest_soc`. Default:
        [0.2, 0.8] intersected with it (see Starting State).
    initial_state_fn : callable, optional
        ``f(model, np_random) -> State``, overrides ``initial_soc``.
    allow_infeasible_start : bool, default False
        Accept start states that violate a hard constraint (flagged in the reset
        ``info["start_violation"]``) instead of refusing them.
    time_limit_s : float, default 3600.0
        Truncate after this many simulated seconds (``None``: never).
    reward_fn : callable, optional
        ``f(prev_outputs, outputs, info) -> float`` replaces the default reward (``info`` is the
        step's info dict). It must be picklable for the env to be.
    cost_weight : float, default 1.0
        Weight of the normalised cost in the reward.
    cost_scales : dict, optional
        ``{constraint name: scale}`` overriding :func:`default_cost_scale`.
    failure_penalty : float, default 10.0
        Reward on a step where the model fails is ``-failure_penalty``.
    terminate_on_violation : bool, default False
        End the episode when a hard constraint is violated.
    observation : {"measured", "full", "sensors"}, default "measured"
        Observation mode (see above).
    sensor : Sensor, optional
        The BMS sensor whose readings go to ``info`` (and make the ``"sensors"``
        observation); default None: no sensor, except ``Sensor()`` for
        ``observation="sensors"`` (see Sensors).
    render_mode : {None, "rgb_array"}
        ``"rgb_array"``: ``render()`` draws the episode's trajectory (matplotlib, Agg).

    ## Model access for wrappers

    See :mod:`battery_env.envs.cell`: ``model``, ``state``, ``time``, ``last_outputs``,
    ``constraints``, ``current_range``, ``action_to_current``, ``current_to_action``,
    ``observe(state, outputs)`` and ``step_current(current)``.

    ## Example

    >>> import gymnasium as gym
    >>> import battery_env  # registers the environments
    >>> env = gym.make("battery_env/Cell-v0", params="paper", c_rate_range=(-2.0, 2.0))
    >>> obs, info = env.reset(seed=0)
    >>> obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    >>> sorted(info["margins"])[:2]
    ['ce_x0_max', 'ce_x0_min']

    ## Version History

    - v0: initial version.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 30}

    #: Name of the task (used in titles of rendered frames).
    task_name = "Cell"
    #: The documented start SOC range; the default start is this range intersected with
    #: :attr:`feasible_rest_soc`.
    default_initial_soc: tuple[float, float] = (0.2, 0.8)

    def __init__(
        self,
        params: Any = "paper",
        *,
        thermal: bool | None = None,
        mesh: tuple | None = None,
        particle: Any = None,
        model_options: Mapping[str, Any] | None = None,
        constraints: ConstraintSet | None = None,
        c_rate_range: tuple[float, float] = (-3.0, 3.0),
        current_range: tuple[float, float] | None = None,
        dt: float = 1.0,
        substeps: int | None = None,
        initial_soc: float | tuple[float, float] | None = None,
        initial_state_fn: Callable[[DFN, np.random.Generator], State] | None = None,
        allow_infeasible_start: bool = False,
        time_limit_s: float | None = 3600.0,
        reward_fn: RewardFn | None = None,
        cost_weight: float = 1.0,
        cost_scales: Mapping[str, float] | None = None,
        failure_penalty: float = 10.0,
        terminate_on_violation: bool = False,
        observation: str = "measured",
        sensor: Sensor | None = None,
        render_mode: str | None = None,
    ) -> None:
        # Everything that can be checked without a reset is checked here: under gym.make, a
        # first reset that raises leaves the env unusable (see "Errors and gym.make").
        if render_mode is not None:
            choice("render_mode", render_mode, tuple(self.metadata["render_modes"]))
        self.render_mode = render_mode
        self.observation_mode = choice("observation", observation, OBSERVATION_MODES)
        if sensor is not None and not isinstance(sensor, Sensor):
            raise ArgumentTypeError(
                f"sensor: must be a battery_env.Sensor (or None), got {type(sensor).__name__}"
            )
        if sensor is None and self.observation_mode == "sensors":
            sensor = Sensor()  # the documented realistic defaults
        #: The BMS sensor (None: no readings).
        self.sensor: Sensor | None = sensor
        #: The latest reading (a :class:`Measurement`; None without a sensor or before reset).
        self.measurement: Measurement | None = None
        self._sensor_rng: np.random.Generator | None = None
        self._sensor_parent: np.random.Generator | None = None
        if model_options is not None and not isinstance(model_options, Mapping):
            raise ValueError(
                f"model_options: must be a mapping of DFN arguments, got {model_options!r}"
            )
        # The model is built once; an unpickled env rebuilds it from this spec (cheap).
        self._model_spec = {
            "params": params,
            "thermal": None if thermal is None else boolean("thermal", thermal),
            "mesh": mesh,
            "particle": particle,
            **dict(model_options or {}),
        }
        self.model = DFN(**self._model_spec)
        p = self.model.params
        self.one_c = float(self.model.one_c)

        if constraints is None:
            constraints = _constraints.default_for(p)
        if not isinstance(constraints, ConstraintSet):
            raise ValueError(
                f"constraints: must be a ConstraintSet, got {type(constraints).__name__}"
            )
        self.constraints = constraints

        if current_range is None:
            lo, hi = _range_arg(c_rate_range, "c_rate_range")
            current_range = (lo * self.one_c, hi * self.one_c)
        i_lo, i_hi = _range_arg(current_range, "current_range")
        self._set_action_map(i_lo, i_hi)

        self.dt = real("dt", dt, lo=0.0, lo_open=True)
        if substeps is None:
            substeps = max(1, math.ceil(self.dt / 1.0 - 1e-9))
        self.substeps = integer("substeps", substeps, lo=1)
        self._h = self.dt / self.substeps

        if initial_state_fn is not None and not callable(initial_state_fn):
            raise ValueError("initial_state_fn: must be callable")
        self._initial_state_fn = initial_state_fn
        self.allow_infeasible_start = boolean("allow_infeasible_start", allow_infeasible_start)
        self._rest_window: tuple[float, float] | None = None
        self._initial_soc = self._start_soc_range(initial_soc)
        if time_limit_s is not None:
            time_limit_s = real("time_limit_s", time_limit_s, lo=0.0, lo_open=True)
        self.time_limit_s = time_limit_s
        if reward_fn is not None and not callable(reward_fn):
            raise ValueError("reward_fn: must be callable")
        self._reward_fn = reward_fn
        self.cost_weight = real("cost_weight", cost_weight)
        self.failure_penalty = real("failure_penalty", failure_penalty)
        self.terminate_on_violation = boolean("terminate_on_violation", terminate_on_violation)

        if cost_scales is not None and not isinstance(cost_scales, Mapping):
            raise ValueError(f"cost_scales: must be a mapping name -> scale, got {cost_scales!r}")
        scales = dict(cost_scales or {})
        unknown = [n for n in scales if n not in constraints]
        if unknown:
            raise ValueError(f"cost_scales: unknown constraint name(s) {unknown}")
        self.cost_scales = {
            c.name: real(
                f"cost_scales[{c.name!r}]",
                scales.get(c.name, default_cost_scale(c, self.one_c)),
                lo=0.0,
                lo_open=True,
            )
            for c in constraints
        }
        # The constraint loop of every step: margins from the set's own computation.
        self._tracker = MarginTracker(constraints, self.cost_scales)
        self._offer: tuple[State, float, tuple] | None = None

        self._T_amb = float(p.T_amb)
        span = p.soc_theta_n_100 - p.soc_theta_n_0
        soc_ends = sorted(((0.0 - p.soc_theta_n_0) / span, (1.0 - p.soc_theta_n_0) / span))
        self._soc_bounds = (soc_ends[0], soc_ends[1])

        self._setup_task()
        self._build_spaces()

        self._state: State | None = None
        self._out: Outputs | None = None
        self._t0 = 0.0
        self._traj: dict[str, list] | None = None

    # ------------------------------------------------------------------ task hooks
    def _setup_task(self) -> None:
        """Subclass hook, called once the model exists and before the spaces are built."""

    def _extra_obs_spec(self) -> list[tuple[str, float, float]]:
        """Task entries appended to the measured observation: ``(name, low, high)``."""
        return []

    def _extra_obs(self) -> list[float]:
        """Values of the task entries for the current step (same order as the spec)."""
        return []

    def _begin_period(self) -> None:
        """Subclass hook: a control period starts (the current is already checked)."""

    def _validate_start(self, out: dict, options: Mapping[str, Any]) -> None:
        """Subclass hook: refuse a start or an option (ValueError) before the env changes."""

    def _reset_task(self, options: Mapping[str, Any]) -> None:
        """Subclass hook: per-episode set-up, after the initial state is chosen."""

    def _task_reward(self, prev: dict, out: dict, elapsed: float, cost_int: float) -> float:
        """Reward of one control period (model step succeeded)."""
        return 0.0 - self.cost_weight * cost_int

    def _task_end(self, out: dict) -> tuple[bool, bool, str | None]:
        """``(terminated, truncated, reason)`` from the task's own rules."""
        return False, False, None

    def _task_info(self, info: dict, out: dict) -> None:
        """Add task keys to a step's (or reset's) info."""

    def _task_summary(self, summary: dict) -> None:
        """Add task entries to the episode summary."""

    # ------------------------------------------------------------------ spaces
    def _set_action_map(self, i_at_minus_one: float, i_at_plus_one: float) -> None:
        """Map action -1 to ``i_at_minus_one`` and +1 to ``i_at_plus_one`` [A/m^2]."""
        self._i_mid = 0.5 * (i_at_minus_one + i_at_plus_one)
        self._i_half = 0.5 * (i_at_plus_one - i_at_minus_one)
        self._i_minus_one, self._i_plus_one = float(i_at_minus_one), float(i_at_plus_one)
        lo, hi = min(i_at_minus_one, i_at_plus_one), max(i_at_minus_one, i_at_plus_one)
        self.current_range = (lo, hi)

    def _build_spaces(self) -> None:
        self.action_space = spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
        lo_i, hi_i = self.current_range
        if self.observation_mode == "sensors":
            e = self._sensor_current_room() / self.one_c
            spec = [
                ("measured_voltage", *_V_BOUNDS),
                ("measured_current_c_rate", lo_i / self.one_c - e, hi_i / self.one_c + e),
                ("measured_temperature_rise", *_DT_BOUNDS),
            ]
        else:
            spec = [
                ("voltage", *_V_BOUNDS),
                ("current_c_rate", lo_i / self.one_c, hi_i / self.one_c),
                ("temperature_rise", *_DT_BOUNDS),
                ("soc", *self._soc_bounds),
            ]
        spec += self._extra_obs_spec()
        self._n_measured = len(spec)
        names = [s[0] for s in spec]
        low = np.array([s[1] for s in spec], dtype=np.float32)
        high = np.array([s[2] for s in spec], dtype=np.float32)
        if self.observation_mode == "full":
            fnames, flow, fhigh, off, inv = self._full_layout()
            names += fnames
            low = np.concatenate([low, flow.astype(np.float32)])
            high = np.concatenate([high, fhigh.astype(np.float32)])
            self._full_off, self._full_inv = off, inv
            n = self._n_measured
            self._full_lo = low[n:].astype(np.float64)
            self._full_hi = high[n:].astype(np.float64)
        self.observation_names = tuple(names)
        self.observation_space = spaces.Box(low, high, dtype=np.float32)
        # clip bounds of the measured part, as float64 copies of the float32 box
        self._obs_lo = [float(v) for v in low[: self._n_measured]]
        self._obs_hi = [float(v) for v in high[: self._n_measured]]

    def _sensor_current_room(self) -> float:
        """The sensor's largest current error [A/m^2] at the ends of the range (6 sigma)."""
        s = self.sensor
        i_abs = max(abs(self.current_range[0]), abs(self.current_range[1]))
        return (
            abs(s.current_gain_error) * i_abs
            + abs(s.current_offset)
            + _SENSOR_NOISE_ROOM * s.current_std(i_abs)
            + s.i_step
        )

    def _read_sensor(self, d: dict) -> Measurement | None:
        """One sensor reading of the outputs ``d`` (None without a sensor); see "Sensors"."""
        if self.sensor is None:
            return None
        parent = self.np_random
        if self._sensor_parent is not parent:  # np_random was (re)seeded or replaced
            seq = getattr(parent.bit_generator, "seed_seq", None)
            if isinstance(seq, np.random.SeedSequence):
                child = np.random.SeedSequence(
                    seq.entropy,
                    spawn_key=(*seq.spawn_key, _SENSOR_SPAWN_KEY),
                    pool_size=seq.pool_size,
                )
            else:  # no seed sequence to derive from: one draw of np_random (documented)
                child = np.random.SeedSequence(int(parent.integers(2**63)))
            self._sensor_rng = np.random.Generator(np.random.PCG64(child))
            self._sensor_parent = parent
        m = self.sensor.measure(d, self._sensor_rng)
        self.measurement = m
        return m

    def _full_layout(self):
        """Names, bounds, offsets and inverse scales of the normalised [x; z] entries."""
        m, p = self.model, self.model.params
        n = m.nx + m.nz
        names = [""] * n
        off = np.zeros(n)
        inv = np.ones(n)
        low = np.empty(n)
        high = np.empty(n)

        def put(idx, kind, label, scale=1.0, offset=0.0):
            idx = np.asarray(idx)
            off[idx] = offset
            inv[idx] = 1.0 / scale
            low[idx], high[idx] = _FULL_BOUNDS[kind]
            for k, i in enumerate(idx.ravel()):
                names[int(i)] = f"{label}[{k}]"

        put(m.i_c, "c_e", "c_e_norm", p.c_e0)
        cmax = np.broadcast_to(np.asarray(m.cmax_e, float)[:, None], m.i_P.shape)
        put(m.i_P, "particle", "particle_norm")
        inv[m.i_P] = 1.0 / cmax
        put([m.i_T], "T", "temperature_rise", 1.0, self._T_amb)
        names[int(m.i_T)] = "temperature_rise_state"
        put(m.i_pe, "phi_e", "phi_e")
        put(m.i_ps, "phi_s", "phi_s")
        j_1c = self.one_c / (p.a_n * p.F * p.L_n)
        put(m.i_j, "j", "j_norm", j_1c)
        return names, low, high, off, inv

    # ------------------------------------------------------------------ protocol
    @property
    def state(self) -> State:
        """The current model state (immutable)."""
        if self._state is None:
            raise gym.error.ResetNeeded("call reset() before using the environment")
        return self._state

    @property
    def last_outputs(self) -> Outputs:
        """Outputs of :attr:`state`."""
        if self._out is None:
            raise gym.error.ResetNeeded("call reset() before using the environment")
        return self._out

    @property
    def time(self) -> float:
        """Seconds simulated since the last reset."""
        if self._state is None:
            return 0.0
        return self._state.time - self._t0

    def action_to_current(self, action: Any) -> float:
        """The current [A/m^2] an action asks for.

        Parameters
        ----------
        action : array_like
            One number (shape ``(1,)`` or scalar); clipped to [-1, 1].

        Returns
        -------
        float
            ``i_min + (a + 1) / 2 * (i_max - i_min)`` (task-specific direction, see the class
            docstring).

        Raises
        ------
        ValueError
            If the action is not one finite number.
        """
        if type(action) is np.ndarray and action.shape == (1,) and action.dtype.kind == "f":
            v = float(action[0])  # the usual case, fast
        else:
            try:
                a = np.asarray(action)
            except (TypeError, ValueError):
                a = None
            if a is None or a.dtype.kind not in "iuf":  # no strings, None, bools, objects
                raise ArgumentTypeError(f"action: must be one real number, got {action!r}")
            if a.size != 1:
                raise ValueError(f"action: must hold exactly one number, got shape {a.shape}")
            v = float(a.reshape(-1)[0])
        if not math.isfinite(v):
            raise ValueError(f"action: must be finite, got {v!r}")
        if v >= 1.0:  # the ends exactly (i_mid + i_half * v can be one ulp off)
            return self._i_plus_one
        if v <= -1.0:
            return self._i_minus_one
        i = self._i_mid + self._i_half * v
        lo, hi = self.current_range  # round-off must not leave the range
        return lo if i < lo else (hi if i > hi else i)

    def current_to_action(self, current: float) -> np.ndarray:
        """The action (``float32`` array of shape ``(1,)``) whose current is ``current``.

        Currents outside :attr:`current_range` map to actions outside [-1, 1].
        """
        i = real("current", current)
        return np.array([(i - self._i_mid) / self._i_half], dtype=np.float32)

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict]:
        """Apply the current of ``action`` for one control period (see the class docstring)."""
        return self.step_current(self.action_to_current(action))

    def step_current(self, current: float) -> tuple[np.ndarray, float, bool, bool, dict]:
        """Step with a physical current [A/m^2, + = discharge] held for one control period.

        Parameters
        ----------
        current : float
            Current density; clipped to :attr:`current_range` (the task's hardware limits).

        Returns
        -------
        tuple
            ``(observation, reward, terminated, truncated, info)`` as from :meth:`step`.

        Raises
        ------
        ValueError
            If ``current`` is not a finite real number.
        gymnasium.error.ResetNeeded
            If called before :meth:`reset`.
        """
        if self._state is None:
            raise gym.error.ResetNeeded("call reset() before step()")
        if type(current) is not float or not math.isfinite(current):
            current = real("current", current)
        lo, hi = self.current_range
        if current < lo:
            current = lo
        elif current > hi:
            current = hi

        offer, self._offer = self._offer, None  # an offer is good for this step only
        offered: tuple = ()
        if offer is not None:
            o_start, o_current, o_steps = offer
            if (
                o_start is self._state
                and abs(current - o_current) <= 1e-6 * max(abs(o_current), self.one_c)
                and lo <= o_current <= hi
            ):
                current, offered = o_current, o_steps  # exactly the current simulated

        self._begin_period()
        prev_out = self._out
        prev = self._prev_dict
        state = self._state
        error: ModelError | None = None
        elapsed = 0.0
        cost_int = 0.0
        costs: dict[str, float] = {}
        violation = False
        out = prev_out
        d = prev
        margins = None
        h = self._h
        tracker = self._tracker
        step = self.model.step
        n_offered = len(offered)
        for k in range(self.substeps):
            try:
                if k < n_offered and _continues(offered[k][0], state, current, h):
                    state, out = offered[k]
                else:
                    n_offered = 0  # a mismatch: simulate this and the remaining sub-steps
                    state, out = step(state, current, h)  # every rescue is in DFN.step
            except ModelError as err:
                error = err
                break
            except (ArithmeticError, np.linalg.LinAlgError) as err:  # a numerical bug: no crash
                error = SolverError(f"{type(err).__name__} in the model step: {err}")
                break
            d = out.as_dict()
            if not math.isfinite(sum(d.values())):  # never a silent NaN
                error = SolverError(f"non-finite model output at t = {d['time']:.6g} s")
                break
            margins, ncost, violated = tracker.update(d, h, costs, margins is None)
            elapsed += h
            cost_int += ncost * h
            self._charge += current * h
            self._energy += d["power"] * h
            violation = violation or violated
            self._state, self._out, self._prev_dict = state, out, d
            self._record(d)

        if margins is None:
            # nothing advanced: report the last valid state
            d = self._out.as_dict()
            margins, costs, violation = tracker.evaluate(d)
        elif error is not None:
            d = self._out.as_dict()  # the last good sub-step; a fresh dict for info
        else:
            d = d.copy()

        info = self._make_info(d, margins, costs, violation)
        reading = self._read_sensor(d)  # one reading per period, also on a failed step
        if reading is not None:
            _put_reading(info, reading)
        terminated = truncated = False
        reason = None
        if error is not None:
            terminated = True
            reason = "model_domain" if isinstance(error, ModelDomainError) else "solver_failure"
            info["model_error"] = _error_info(error)
            reward = -self.failure_penalty
        else:
            if self._reward_fn is not None:
                reward = float(self._reward_fn(prev_out, self._out, info))
            else:
                reward = self._task_reward(prev, d, elapsed, cost_int)
            terminated, truncated, reason = self._task_end(d)
            if not terminated and self.terminate_on_violation and info["violation"]:
                terminated, reason = True, "constraint_violation"
            if not (terminated or truncated) and self.time_limit_s is not None:
                if self.time >= self.time_limit_s - 1e-9 * self.time_limit_s:
                    truncated, reason = True, "time_limit"
        info["termination_reason"] = reason
        self._task_info(info, d)
        if terminated or truncated:
            self._reason = reason
            info["summary"] = self.episode_summary()
        obs = self._observation(d, self._state, reading)
        return obs, float(reward), terminated, truncated, info

    def offer_transition(self, start: State, current: float, steps: Sequence) -> None:
        """Hand the env the model steps of its next control period, already simulated.

        A caller that has simulated the coming period (a governor wrapper checking the
        current it is about to apply) offers the result so that the env does not simulate
        it again. The very next :meth:`step` / :meth:`step_current` uses the offered steps
        instead of calling the model when

        - it starts from exactly the state object ``start`` (``start is env.state``), and
        - its action asks for ``current`` within float32 round-off,
          ``|i - current| <= 1e-6 * max(|current|, one_c)`` (an action made by
          :meth:`current_to_action` passes), and ``current`` lies in :attr:`current_range`;

        the env then applies exactly ``current``. Otherwise the offer is ignored and the
        period simulated. An offer expires after one step and on reset. Sub-steps the offer
        lacks, or one whose state does not continue the previous (its ``current`` is not
        ``current``, or its ``time`` is not the previous time plus ``dt / substeps``), and
        all after it, are simulated.

        Parameters
        ----------
        start : State
            The state the steps start from (the env's present :attr:`state`).
        current : float
            The constant current [A/m^2] of the simulation.
        steps : sequence of (State, Outputs)
            ``model.step`` results, one per sub-step of length ``dt / substeps`` from
            ``start``, at most :attr:`substeps` of them.

        Raises
        ------
        ValueError
            If ``start`` is not a State, ``current`` not a finite number or ``steps`` not a
            sequence of at most ``substeps`` (State, Outputs) pairs (the message names the
            argument). A refused offer leaves no offer behind.
        """
        self._offer = None
        if not isinstance(start, State):
            raise ValueError(f"start: must be a State, got {type(start).__name__}")
        current = real("current", current)
        try:
            steps = tuple(steps)
        except TypeError:
            raise ValueError(
                f"steps: must be a sequence of (State, Outputs), got {type(steps).__name__}"
            ) from None
        if len(steps) > self.substeps:
            raise ValueError(
                f"steps: at most substeps = {self.substeps} sub-steps, got {len(steps)}"
            )
        for k, pair in enumerate(steps):
            if not (
                isinstance(pair, tuple)
                and len(pair) == 2
                and isinstance(pair[0], State)
                and isinstance(pair[1], Outputs)
            ):
                raise ValueError(f"steps[{k}]: must be a (State, Outputs) pair, got {pair!r}")
            self._check_state(pair[0], f"steps[{k}]")  # never adopt another model's state
        self._offer = (start, current, steps)

    # ------------------------------------------------------------------ reset
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict]:
        """Start an episode (the model is reused, never rebuilt).

        Parameters
        ----------
        seed : int, optional
            Seeds ``self.np_random`` (the only source of randomness).
        options : dict, optional
            ``"soc"``: start SOC; ``"state"``: start from this :class:`~battery_env.State`;
            tasks accept more (see their docstrings).

        Returns
        -------
        tuple
            ``(observation, info)``.

        Raises
        ------
        ValueError
            A bad option, or a start state that violates a hard constraint (unless
            ``allow_infeasible_start``); the env is then left as it was. Under ``gym.make``
            see "Errors and gym.make" in the class docstring.
        """
        super().reset(seed=seed)
        self._offer = None
        options = dict(options or {})
        state, source = self._initial_state(options)
        out = self.model.outputs(state)
        d = out.as_dict()
        tracker = self._tracker
        margins, costs, violated = tracker.evaluate(d)
        bad = [c.name for c in self.constraints if c.hard and not margins[c.name] >= 0.0]
        if bad and not self.allow_infeasible_start:
            raise ValueError(self._infeasible_start_message(source, d, margins, bad))
        self._validate_start(d, options)
        # checks done: the episode starts
        self._state = state
        self._t0 = state.time
        self._out = out
        self._prev_dict = d
        self._start_soc = d["soc"]
        tracker.reset()
        self._charge = 0.0  # A s/m^2, + = discharge
        self._energy = 0.0  # J/m^2, + = delivered
        self._reason = None
        self._traj = {k: [] for k in _TRAJ_KEYS} if self.render_mode is not None else None
        self._reset_task(options)
        self._record(d)
        costs = {}
        margins, _, violated = tracker.update(d, 0.0, costs, True)
        info = self._make_info(d.copy(), margins, costs, violated)
        reading = self._read_sensor(d)
        if reading is not None:
            _put_reading(info, reading)
        info["termination_reason"] = None
        info["start_violation"] = bad
        self._task_info(info, d)
        return self._observation(d, state, reading), info

    def _infeasible_start_message(self, source: str, d: dict, margins: dict, bad: list) -> str:
        detail = ", ".join(f"{n} = {margins[n]:.4g}" for n in bad)
        try:
            lo, hi = self.feasible_rest_soc
            window = (
                f"a cell at rest satisfies every hard constraint of this set for SOC in "
                f"[{lo:.4f}, {hi:.4f}] (env.unwrapped.feasible_rest_soc)"
            )
        except ValueError as err:
            window = str(err)
        return (
            f"{source}: the start state (SOC {d['soc']:.4f}) violates hard constraint(s) "
            f"{bad} (margins {detail}); {window}. Pass allow_infeasible_start=True to start "
            f"in violation anyway (flagged in info['start_violation'])"
        )

    @property
    def feasible_rest_soc(self) -> tuple[float, float]:
        """``constraints.feasible_rest_soc(model)``: where a cell at rest is feasible.

        Raises
        ------
        ValueError
            If no SOC is feasible at rest for this set.
        """
        if self._rest_window is None:
            self._rest_window = self.constraints.feasible_rest_soc(self.model)
        return self._rest_window

    def _start_soc_range(self, initial_soc: Any) -> tuple[float, float]:
        """The start SOC range: ``initial_soc``, or the default range within the rest window."""
        explicit = initial_soc is not None
        lo, hi = _soc_arg(initial_soc if explicit else self.default_initial_soc, "initial_soc")
        if self._initial_state_fn is not None:
            return lo, hi  # not used for default starts
        try:
            w_lo, w_hi = self.feasible_rest_soc
        except ValueError:
            if self.allow_infeasible_start:
                return lo, hi
            raise
        if explicit:
            if not self.allow_infeasible_start and (lo < w_lo or hi > w_hi):
                raise ValueError(
                    f"initial_soc: {initial_soc!r} leaves [{w_lo:.4f}, {w_hi:.4f}], the SOC "
                    f"window where a cell at rest satisfies every hard constraint of "
                    f"`constraints` (ConstraintSet.feasible_rest_soc); give a range inside "
                    f"it, or allow_infeasible_start=True"
                )
            return lo, hi
        new_lo, new_hi = max(lo, w_lo), min(hi, w_hi)
        if new_lo > new_hi:
            if self.allow_infeasible_start:
                return lo, hi
            raise ValueError(
                f"initial_soc: the default start range [{lo:g}, {hi:g}] does not meet "
                f"[{w_lo:.4f}, {w_hi:.4f}], the SOC window where a cell at rest satisfies "
                f"every hard constraint of `constraints`; give initial_soc"
            )
        return new_lo, new_hi

    def _initial_state(self, options: Mapping[str, Any]) -> tuple[State, str]:
        """The start state of an episode and where it came from (for error messages)."""
        if options.get("state") is not None:
            state = options["state"]
            return self._check_state(state, "options['state']"), "options['state']"
        if options.get("soc") is not None:
            soc = _soc_arg(options["soc"], "options['soc']")[0]
            try:
                return self.model.initial_state(soc=soc), "options['soc']"
            except ValueError as err:
                raise ValueError(f"options['soc']: {err}") from None
        if self._initial_state_fn is not None:
            state = self._initial_state_fn(self.model, self.np_random)
            return self._check_state(state, "initial_state_fn"), "initial_state_fn"
        return self._default_initial_state(), "initial_soc"

    def _check_state(self, state: Any, name: str) -> State:
        """``state`` if :attr:`model` made it (:meth:`DFN.check_state`), else ``ValueError``.

        Refused: a non-State, a state of another model (mesh, particle model, parameter set,
        thermal flag), malformed or non-finite arrays; the message names ``name``.
        """
        return self.model.check_state(state, name)

    def _default_initial_state(self) -> State:
        lo, hi = self._initial_soc
        soc = lo if lo == hi else float(self.np_random.uniform(lo, hi))
        return self.model.initial_state(soc=soc)

    # ------------------------------------------------------------------ internals
    def _make_info(self, d: dict, margins: dict, costs: dict, violation: bool) -> dict:
        """The info dict: ``d`` (a fresh scalar-output dict) plus constraint entries."""
        d["margins"] = margins
        d["cost"] = float(sum(costs.values()))
        d.update(costs)
        d["violation"] = violation
        return d

    def observe(self, state: State, outputs: Outputs | None = None) -> np.ndarray:
        """The observation this env gives for a model state.

        Parameters
        ----------
        state : State
            A state of :attr:`model`.
        outputs : Outputs, optional
            Its outputs (computed when not given).

        Returns
        -------
        numpy.ndarray
            As from :meth:`step`; task entries (e.g. the drive-cycle reference) are those of
            the env's present position in its episode. In ``"sensors"`` mode the reading is
            noise-free (the true V, I, T) and no random number is drawn.
        """
        if outputs is None:
            outputs = self.model.outputs(state)
        return self._observation(outputs.as_dict(), state)

    def _observation(self, d: dict, state: State, reading: Measurement | None = None) -> np.ndarray:
        if self.observation_mode == "sensors":
            if reading is None:  # observe(): a perfect sensor
                v, i, t = d["voltage"], d["current"], d["temperature"]
            else:
                v, i, t = reading.voltage, reading.current, reading.temperature
            vals = [v, i / self.one_c, t - self._T_amb]
        else:
            vals = [
                d["voltage"],
                d["current"] / self.one_c,
                d["temperature"] - self._T_amb,
                d["soc"],
            ]
        vals += self._extra_obs()
        lo, hi = self._obs_lo, self._obs_hi
        for k, v in enumerate(vals):
            if v < lo[k]:
                vals[k] = lo[k]
            elif v > hi[k]:
                vals[k] = hi[k]
        obs = np.array(vals, dtype=np.float32)
        if self.observation_mode == "full":
            y = np.concatenate([state.x, state.z])
            y -= self._full_off
            y *= self._full_inv
            np.clip(y, self._full_lo, self._full_hi, out=y)
            obs = np.concatenate([obs, y.astype(np.float32)])
        return obs

    def _record(self, d: dict) -> None:
        traj = self._traj
        if traj is None:
            return
        traj["time"].append(d["time"] - self._t0)
        traj["current"].append(d["current"] / self.one_c)
        traj["voltage"].append(d["voltage"])
        traj["temperature"].append(d["temperature"] - 273.15)
        traj["soc"].append(d["soc"])
        traj["eta_sr"].append(1e3 * d["eta_sr"])
        traj["margin"].append(self._tracker.normalised_worst(d))
        traj["reference"].append(self._reference_for_render())

    def _reference_for_render(self) -> float:
        return math.nan

    # ------------------------------------------------------------------ summary, render
    def episode_summary(self) -> dict[str, Any]:
        """Statistics of the episode so far (the final ``info["summary"]``).

        Returns
        -------
        dict
            ``elapsed_s``, ``start_soc``, ``final_soc``, ``worst_margins`` and
            ``time_in_violation_s`` (per constraint), ``total_time_in_violation_s`` (any hard
            constraint), ``net_discharge_Ah_m2`` and ``net_energy_Wh_m2`` (integrals of I and
            V I, + = discharge), ``termination_reason`` and task entries.
        """
        if self._state is None:
            raise gym.error.ResetNeeded("call reset() first")
        names = self.constraints.names
        tracker = self._tracker
        summary = {
            "elapsed_s": self.time,
            "start_soc": self._start_soc,
            "final_soc": self._prev_dict["soc"],
            "worst_margins": dict(zip(names, tracker.worst, strict=True)),
            "time_in_violation_s": dict(zip(names, tracker.time_in_violation, strict=True)),
            "total_time_in_violation_s": tracker.total_violation_time,
            "net_discharge_Ah_m2": self._charge / 3600.0,
            "net_energy_Wh_m2": self._energy / 3600.0,
            "termination_reason": self._reason,
        }
        self._task_summary(summary)
        return summary

    def render(self) -> np.ndarray | None:
        """An RGB frame (``uint8``, shape (480, 640, 3)) of the episode's trajectory.

        Panels: current (C-rate, with the reference where the task has one), voltage [V],
        temperature [deg C], the plating overpotential eta_s(L-) [mV] and the smallest
        normalised margin ``min_i margin_i / s_i``. The limits of the constraints on voltage,
        temperature and eta_s(L-) are dashed lines labelled in the right margin (e.g.
        ``T <= 45 deg C``); the title gives the SOC. Returns None when ``render_mode`` is
        None.
        """
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; set render_mode='rgb_array'")
            return None
        from ._render import render_trajectory

        traj = self._traj or {k: [] for k in _TRAJ_KEYS}
        return render_trajectory(traj, title=self._render_title(), limits=self._render_limits())

    def _render_limits(self) -> list[tuple[str, float, str]]:
        """Constraint lines of the render: ``(panel, value in panel units, label)``."""
        lines = []
        for c in self.constraints:
            op = (
                "\N{GREATER-THAN OR EQUAL TO}"
                if c.bound == "lower"
                else "\N{LESS-THAN OR EQUAL TO}"
            )
            if c.output == "voltage":
                lines.append(("voltage", c.limit, f"V {op} {c.limit:g} V"))
            elif c.output == "temperature":
                deg = c.limit - 273.15
                lines.append(("temperature", deg, f"T {op} {deg:.3g} \N{DEGREE SIGN}C"))
            elif c.output == "eta_sr":
                mv = 1e3 * c.limit
                lines.append(("eta_sr", mv, f"$\\eta_s(L^-)$ {op} {mv:g} mV"))
        return lines

    def _render_title(self) -> str:
        soc = self._prev_dict["soc"] if self._state is not None else math.nan
        return (
            f"battery_env {self.task_name} ({self.model.params.name}), "
            f"t = {self.time:.0f} s, SOC {soc:.3f}"
        )

    # ------------------------------------------------------------------ pickling
    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        state["model"] = None  # rebuilt from _model_spec
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self.model = DFN(**self._model_spec)

    def __repr__(self) -> str:
        if getattr(self, "model", None) is None or not hasattr(self, "observation_space"):
            return f"<{type(self).__name__} (not initialised)>"
        return (
            f"{type(self).__name__}(params={self.model.params.name!r}, "
            f"current_range=({self.current_range[0]:g}, {self.current_range[1]:g}) A/m^2, "
            f"dt={self.dt:g} s, observation={self.observation_mode!r})"
        )


_TRAJ_KEYS = (
    "time",
    "current",
    "voltage",
    "temperature",
    "soc",
    "eta_sr",
    "margin",
    "reference",
)


def _continues(new: State, state: State, current: float, h: float) -> bool:
    """Whether an offered sub-step ``new`` is ``state`` advanced by ``h`` at ``current``."""
    t = state.time + h
    return new.current == current and abs(new.time - t) <= 1e-9 * max(1.0, abs(t))


def _put_reading(info: dict, m: Measurement) -> None:
    info["measured_voltage"] = m.voltage
    info["measured_current"] = m.current
    info["measured_temperature"] = m.temperature


def _error_info(err: ModelError) -> dict[str, Any]:
    info: dict[str, Any] = {"type": type(err).__name__, "message": str(err)}
    if isinstance(err, ModelDomainError):
        info["variable"] = err.variable
        info["location_m"] = err.location
        info["value"] = err.value
    return info
