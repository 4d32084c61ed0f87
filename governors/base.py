"""What every governor returns, and the shared forward-simulation machinery.

A governor maps ``(state, i_ref)`` to a :class:`GovernorResult`: the scaling ``beta`` in
[0, 1] and the current ``beta * i_ref`` to apply for the next control step (the paper's
modified reference governor, eq. 19: ``I[k+1] = beta[k] I_r[k]``). Governors receive the model
and a state and may simulate forward from the state freely; states are immutable, so nothing a
governor does can change the caller's state.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from battery_env import DFN, ModelError, Outputs, State
from battery_env import constraints as _constraints
from battery_env._checks import ArgumentTypeError, real, single_threaded_blas
from battery_env.constraints import ConstraintSet

__all__ = [
    "GovernorResult",
    "Governor",
    "HorizonGovernor",
    "ForwardSim",
    "forward_sim",
    "margin_scales",
    "check_reference",
    "check_dt",
    "check_state",
    "single_threaded_blas",
]


#: ``limiting`` value when the only reason a trial was rejected is a model failure
#: (ModelDomainError / SolverError) in the forward simulation.
MODEL_ERROR = "model_error"


@dataclass(frozen=True)
class GovernorResult:
    """The decision of a governor for one control step.

    Attributes
    ----------
    beta : float
        Scaling of the reference in [0, 1].
    current : float
        Current to apply [A/m^2, + = discharge]; exactly ``beta * i_ref``.
    i_ref : float
        The reference current [A/m^2] that was governed.
    limiting : str or None
        Name of the constraint that limits ``beta`` (``None`` when ``beta == 1``, i.e. the
        governor is inactive). ``"model_error"`` when only a model failure was observed.
    n_forward_sims : int
        Forward simulations (trial horizons) used; 0 for the explicit LMRG. For CC-CV it
        counts single model steps.
    feasible : bool
        True when the returned current was verified admissible: simulated feasible (MRG,
        CC-CV) or feasible for the linear program (LMRG). False when the safe fallback
        ``beta = 0`` was taken without such a certificate.
    current_limit : float or None
        LMRG only (paper eq. 38): the largest current magnitude, in the direction of the
        reference, that the linear prediction admits (may exceed ``|i_ref|``; ``inf`` when
        no constraint bounds it).
    power_capacity : float or None
        LMRG only (paper eq. 39): ``current_limit * V(t)`` [W/m^2].
    steps : tuple of (State, Outputs)
        The model steps the governor simulated at exactly ``current`` from the given state,
        one per step of its own ``dt``, in order (the MRG: the whole horizon of the accepted
        trial, or its steps up to the first violation or model failure; CC-CV: one step;
        the LMRG simulates nothing: empty). The model is deterministic, so they are what the
        plant reaches when it holds ``current``: closed loops and
        :class:`~governors.GovernorWrapper` reuse them instead of simulating again. Not
        compared, not in ``repr``.
    """

    beta: float
    current: float
    i_ref: float
    limiting: str | None = None
    n_forward_sims: int = 0
    feasible: bool = True
    current_limit: float | None = None
    power_capacity: float | None = None
    steps: tuple[tuple[State, Outputs], ...] = field(default=(), repr=False, compare=False)

    @property
    def next_state(self) -> State | None:
        """The state after the first simulated step (``None`` when nothing was simulated)."""
        return self.steps[0][0] if self.steps else None

    @property
    def next_outputs(self) -> Outputs | None:
        """The outputs of :attr:`next_state`."""
        return self.steps[0][1] if self.steps else None

    def info(self) -> dict[str, float | int | str]:
        """The fields an environment's ``info`` reports (no states, no timings)."""
        d: dict[str, float | int | str] = {
            "beta": float(self.beta),
            "i_ref": float(self.i_ref),
            "i_applied": float(self.current),
            "n_forward_sims": int(self.n_forward_sims),
            "limiting": self.limiting or "",
            "governor_feasible": bool(self.feasible),
        }
        if self.current_limit is not None:
            d["current_limit"] = float(self.current_limit)
        if self.power_capacity is not None:
            d["power_capacity"] = float(self.power_capacity)
        return d


def check_reference(i_ref: Any) -> float:
    """``i_ref`` as a finite float; ``TypeError`` / ``ValueError`` naming it otherwise."""
    return real("i_ref", i_ref)


def check_state(model: DFN, state: Any) -> State:
    """``state`` if ``model`` made it (shapes, finite entries, model fingerprint).

    Raises
    ------
    TypeError
        ``state`` is not a :class:`~battery_env.State` (an ``ArgumentTypeError``, also a
        ``ValueError``).
    ValueError
        A state of another model (mesh, particle model, parameter set, thermal flag) or with
        a non-finite entry (from :meth:`battery_env.DFN.check_state`), naming ``state``.
    """
    if not isinstance(state, State):
        raise ArgumentTypeError(f"state must be a battery_env State, got {type(state).__name__}")
    return model.check_state(state, name="state")


def check_dt(dt: Any, horizon: Any | None = None) -> tuple[float, int]:
    """Validate the step ``dt`` [s] and the ``horizon`` [s]; return ``(dt, n_steps)``.

    Both must be finite and > 0, and the horizon a whole number (>= 1) of steps ``dt``.
    """
    dt = real("dt", dt, lo=0.0, lo_open=True)
    if horizon is None:
        return dt, 1
    horizon = real("horizon", horizon, lo=0.0, lo_open=True)
    n = round(horizon / dt)
    if n < 1 or abs(n * dt - horizon) > 1e-9 * max(horizon, 1.0):
        raise ValueError(
            f"horizon must be a whole number of steps dt = {dt:g} s, got {horizon:g} s"
        )
    return dt, int(n)


class Governor:
    """Base class: ``governor(state, i_ref) -> GovernorResult``.

    Parameters
    ----------
    model : DFN
        The cell model the governor predicts with.
    constraints : ConstraintSet or None
        The constraints it enforces.
    dt : float
        Step [s] of the governor's prediction: the applied current is held for at least
        ``dt``. Around an environment that sub-steps its control period, ``dt`` is the
        environment's sub-step (see :class:`~governors.GovernorWrapper`).

    Attributes
    ----------
    horizon : float
        The time [s] the governor's prediction covers from the present state (``dt`` unless
        a subclass predicts further).

    Notes
    -----
    Governors that keep memory between calls (warm starts, the LMRG's previous linearisation
    point) forget it in :meth:`reset`; call it at the start of every episode. Memory only
    speeds a governor up or (LMRG) sets its linearisation point; the MRG's guarantees never
    depend on it.
    """

    def __init__(self, model: DFN, constraints: ConstraintSet | None, dt: float = 1.0):
        if not isinstance(model, DFN):
            raise ArgumentTypeError(f"model must be a battery_env DFN, got {type(model).__name__}")
        if constraints is not None and not isinstance(constraints, ConstraintSet):
            raise ArgumentTypeError(
                f"constraints must be a ConstraintSet, got {type(constraints).__name__}"
            )
        self.model = model
        self.constraints = constraints
        #: The constraints as given; :attr:`constraints` is this set tightened by :meth:`tighten`.
        self.nominal_constraints = constraints
        self.dt, _ = check_dt(dt)
        self.horizon = self.dt

    def __call__(self, state: State, i_ref: float) -> GovernorResult:  # pragma: no cover
        raise NotImplementedError

    def tighten(self, offsets: Any = None) -> None:
        """Enforce the constraints tightened by ``offsets`` from the next call on (back-off).

        :attr:`constraints` becomes ``nominal_constraints.tightened(offsets)`` (see
        :meth:`battery_env.constraints.ConstraintSet.tightened`): every lower limit raised
        and every upper limit lowered by its offset, so every margin the governor checks is
        the nominal margin minus the offset. A governor acting on an estimated state is
        tightened each step by ``backoff * sigma`` of each constrained output
        (:meth:`back_off`). ``None`` or all-zero offsets restore the nominal set exactly.

        Raises
        ------
        ValueError
            The governor has no constraints, or bad offsets (named ``offsets``).
        """
        if self.nominal_constraints is None:
            raise ValueError("offsets: this governor has no constraints to tighten")
        if offsets is None:
            self.constraints = self.nominal_constraints
        else:
            self.constraints = self.nominal_constraints.tightened(offsets)

    def back_off(self, std: Any, backoff: float) -> np.ndarray:
        """Tighten each constraint by ``backoff`` standard deviations of its output.

        Parameters
        ----------
        std : Mapping[str, float]
            Standard deviation of each constrained output (an estimator's ``output_std``).
        backoff : float
            Multiple ``k >= 0``: a one-sided Gaussian confidence level ``Phi(k)`` per
            constraint and instant (1.645 -> 95 %, 2.326 -> 99 %); 0 is the nominal set.

        Returns
        -------
        ndarray
            The offsets applied, one per constraint (in its unit).
        """
        if self.nominal_constraints is None:
            raise ValueError("backoff: this governor has no constraints to tighten")
        offsets = self.nominal_constraints.offsets_from_std(std, backoff)
        self.tighten(offsets)
        return offsets

    def reset(self) -> None:
        """Forget any memory kept between calls (no-op for memoryless governors)."""

    def __repr__(self) -> str:
        n = len(self.constraints) if self.constraints is not None else 0
        return f"{type(self).__name__}({n} constraints, dt={self.dt:g} s)"


class HorizonGovernor(Governor):
    """A governor that predicts over a horizon of whole steps (MRG, LMRG).

    ``constraints`` defaults to :func:`battery_env.constraints.default_for` of the model's
    parameter set (:func:`~battery_env.constraints.paper` on the paper cell) and must not be empty;
    ``horizon`` [s] must be a whole number of steps ``dt`` (sets ``horizon``, ``n_steps``).
    """

    def __init__(self, model: DFN, constraints: ConstraintSet | None, horizon: float, dt: float):
        if constraints is None:
            constraints = _constraints.default_for(model)
        super().__init__(model, constraints, dt)
        if len(constraints) == 0:
            raise ValueError("constraints: the set is empty")
        horizon = real("horizon", horizon, lo=0.0, lo_open=True)  # None is not "no horizon"
        self.dt, self.n_steps = check_dt(dt, horizon)
        self.horizon = self.dt * self.n_steps


def margin_scales(cs: ConstraintSet) -> np.ndarray:
    """A unit per constraint to compare margins of different outputs: ``|limit|``, or 1."""
    lim = np.abs(np.asarray(cs.limits, dtype=float))
    return np.where(lim > 0.0, lim, 1.0)


@dataclass
class ForwardSim:
    """One trial horizon at constant current.

    Attributes
    ----------
    current : float
        The trial current [A/m^2].
    feasible : bool
        Every constraint held at every step and the model did not fail.
    worst : ndarray, shape (n_constraints,)
        Per constraint, the smallest margin seen over the simulated steps (the whole horizon
        when feasible; up to and including the first violating step otherwise).
    limiting : int or None
        Index of the constraint with the most negative margin at the first violating step
        (None when feasible or when the model failed before any violation).
    model_error : bool
        The model raised ``ModelError`` during the horizon.
    n_steps : int
        Model steps attempted (including a failed one).
    steps : list of (State, Outputs)
        The steps that succeeded, in order.
    """

    current: float
    feasible: bool
    worst: np.ndarray
    limiting: int | None
    model_error: bool
    n_steps: int
    steps: list[tuple[State, Outputs]]


def forward_sim(
    model: DFN,
    cs: ConstraintSet,
    state: State,
    current: float,
    dt: float,
    n_steps: int,
    scales: np.ndarray | None = None,
    floor: np.ndarray | None = None,
) -> ForwardSim:
    """Simulate ``n_steps`` steps of ``dt`` at constant ``current`` and check ``cs`` after each.

    Stops at the first violating step. A model failure makes the trial infeasible. NaN
    margins count as violations. When several constraints are violated at that step, the
    limiting one has the most negative margin divided by ``scales`` (see
    :func:`margin_scales`). ``floor`` (per constraint, <= 0) lowers the bar: a margin counts
    as satisfied while it stays >= its floor (the MRG's recovery from a state that already
    violates a constraint); margins are reported relative to it.
    """
    worst = np.full(len(cs), np.inf)
    s = state
    steps: list[tuple[State, Outputs]] = []
    for k in range(n_steps):
        try:
            s, out = model.step(s, current, dt)
        except (ModelError, ArithmeticError, np.linalg.LinAlgError):
            # a failed forward simulation is infeasible (the env ends its episode on these)
            return ForwardSim(current, False, worst, None, True, k + 1, steps)
        steps.append((s, out))
        m = cs.margins_from_vector(cs.values(out))
        if floor is not None:
            m = m - floor
        m[np.isnan(m)] = -np.inf  # an undefined output counts as violated
        np.minimum(worst, m, out=worst)
        if m.min() < 0.0:
            limiting = int(np.argmin(m if scales is None else m / scales))
            return ForwardSim(current, False, worst, limiting, False, k + 1, steps)
    return ForwardSim(current, True, worst, None, False, len(steps), steps)
