"""The nonlinear modified reference governor (paper Section III-A, eq. 19-24) and voltage-only.

Feasibility of a scaling ``beta``: simulate the model from (a copy of) the state for the
horizon ``T_s`` at the constant current ``beta * i_ref``, in control steps of ``dt``; ``beta``
is feasible when every constraint holds after every step and the model did not fail. The
governor returns the largest feasible ``beta`` in [0, 1] to a tolerance:

- ``beta = 1`` whenever 1 is feasible (it is always tried first);
- otherwise a ``beta`` that was simulated feasible and such that some ``beta_hi`` with
  ``beta_hi - beta <= tol`` was simulated infeasible (the paper's bisection stops with the
  same resolution, but may return an untested or infeasible trial; this never does);
- ``beta = 0``, the safe fallback, when no positive ``beta`` was found feasible (zero current
  is simulated as well; ``feasible`` says whether even rest keeps the constraints);
- for a zero reference, ``beta = 1`` (nothing to scale) after simulating the horizon at rest,
  so that ``feasible`` is true only when rest keeps the constraints (after a hard charge the
  negative surface can cross its limit at the current step to zero).

The search beats the paper's >= 9 horizons per active step without weakening that guarantee:

1. trial horizons stop at the first violating step (an infeasible trial is usually cheap);
2. the bracket is warm-started from the previous call's bracket (as currents, so a changing
   reference is handled), which usually closes it in two trials;
3. new trials come from regula falsi on the margin of the limiting constraint, aimed just
   below the predicted root so that the next trial, one tolerance higher, closes the bracket;
   bisection takes over whenever interpolation is unavailable or stops shrinking the bracket.

Feasibility is assumed monotone in ``beta`` (as the paper's bisection does); every returned
``beta`` is nonetheless verified by simulation.
"""

from __future__ import annotations

import math
from collections.abc import Generator

import numpy as np

from battery_env import DFN, State
from battery_env import constraints as _constraints
from battery_env._checks import boolean, integer, real
from battery_env.constraints import ConstraintSet

from .base import (
    MODEL_ERROR,
    ForwardSim,
    GovernorResult,
    HorizonGovernor,
    check_reference,
    check_state,
    forward_sim,
    margin_scales,
)

__all__ = ["MRG", "VoltageOnly"]


class MRG(HorizonGovernor):
    """Nonlinear modified reference governor: largest simulated-feasible ``beta``.

    Parameters
    ----------
    model : DFN
        The cell model used for the forward simulations.
    constraints : ConstraintSet, optional
        Constraints to enforce; default :func:`battery_env.constraints.paper`. All of them
        (hard and soft) are enforced.
    horizon : float
        Prediction horizon ``T_s`` [s] (paper: 5 s); a whole number of control steps.
    dt : float
        Control step [s]: the plant holds the applied current for ``dt`` (must equal the
        environment's step for the guarantee to carry over to the plant).
    tol : float
        Resolution of ``beta`` (paper: 0.005).
    max_iter : int
        Maximum number of trial horizons per call (paper: 25), including ``beta = 1``.
    warm_start : bool
        Start the search from the previous call's bracket (see the module notes).
    recover : bool
        From a state that already violates a constraint, accept currents under which that
        constraint's margin never falls below its present value (it must not get worse; the
        others must hold) instead of falling back to zero current, which may not help
        (e.g. a positive electrode above theta_max at rest, which only charging relieves).
        Results from such states have ``feasible = False``.

    Examples
    --------
    >>> from battery_env import DFN, constraints
    >>> model = DFN("paper")
    >>> mrg = MRG(model, constraints.paper(), horizon=5.0)
    >>> res = mrg(model.initial_state(ocv=3.88), -201.0)
    >>> 0.0 <= res.beta <= 1.0 and res.current == res.beta * -201.0
    True
    """

    def __init__(
        self,
        model: DFN,
        constraints: ConstraintSet | None = None,
        horizon: float = 5.0,
        dt: float = 1.0,
        tol: float = 0.005,
        max_iter: int = 25,
        warm_start: bool = True,
        recover: bool = True,
    ):
        super().__init__(model, constraints, horizon, dt)
        self.tol = real("tol", tol, lo=0.0, hi=1.0, lo_open=True, hi_open=True)
        self.max_iter = integer("max_iter", max_iter, lo=1)
        self.warm_start = boolean("warm_start", warm_start)
        self.recover = boolean("recover", recover)
        self._floor: np.ndarray | None = None
        self._scales = margin_scales(self.constraints)
        self._roots: list[tuple[float, float]] = []  # (time, root current) of active calls
        self._slope: tuple[int, float] | None = None  # (constraint, d margin / d current)

    def reset(self) -> None:
        """Forget the warm-start history."""
        self._roots = []
        self._slope = None

    # ------------------------------------------------------------------ search
    def _trial(self, state: State, i_ref: float, beta: float) -> ForwardSim:
        return forward_sim(
            self.model,
            self.constraints,
            state,
            beta * i_ref,
            self.dt,
            self.n_steps,
            self._scales,
            floor=self._floor,
        )

    def __call__(self, state: State, i_ref: float) -> GovernorResult:
        """Govern ``i_ref`` [A/m^2] from ``state``.

        Returns
        -------
        GovernorResult
            ``current == beta * i_ref``; ``n_forward_sims`` trial horizons were simulated;
            ``steps`` are the simulated steps of the trial at ``current``. For
            ``i_ref == 0`` there is nothing to scale: ``beta = 1`` (as in the authors' code),
            and the one horizon at rest is simulated all the same, so that ``feasible``
            says whether rest keeps the constraints (it need not: a cell relaxing after a
            charge can cross a limit at zero current).

        Raises
        ------
        TypeError, ValueError
            ``state`` is not a state of this governor's model, ``i_ref`` not a finite number.
        """
        search = self.search(state, i_ref)
        current = next(search)
        while True:
            try:
                current = search.send(self._trial(state, current, 1.0))
            except StopIteration as stop:
                return stop.value

    def search(self, state: State, i_ref: float) -> Generator[float, ForwardSim, GovernorResult]:
        """:meth:`__call__` as a generator: yields each trial's current [A/m^2], receives its
        :class:`~governors.base.ForwardSim`, returns the :class:`~governors.GovernorResult`.

        The one search of the MRG: ``__call__`` simulates each trial itself,
        :class:`~governors.batch.BatchMRG` simulates the trials of N searches together.
        The warm-start memory is read and updated as by a call.
        """
        state = check_state(self.model, state)
        i_ref = check_reference(i_ref)
        self._floor = None
        if self.recover:  # a constraint violated already must only not get worse
            cs = self.constraints
            m0 = cs.margins_from_vector(cs.values(self.model.outputs(state)))
            if np.any(m0 < 0.0):
                self._floor = np.minimum(np.nan_to_num(m0, nan=0.0), 0.0)
        if i_ref == 0.0:  # nothing to scale; is rest feasible?
            rest = yield 1.0 * 0.0
            limiting = None if rest.feasible else self._name(rest)
            return self._result(1.0, 0.0, rest, limiting, 1, feasible=rest.feasible)
        tol = self.tol
        n = 1
        top = yield 1.0 * i_ref
        if top.feasible:
            self._roots = []  # inactive: the root lies beyond the reference
            return self._result(1.0, i_ref, top, None, n)

        lo, lo_sim = 0.0, None  # lo: largest beta simulated feasible (0: not yet)
        hi, hi_sim = 1.0, top  # hi: smallest beta simulated infeasible
        sims: list[tuple[float, ForwardSim]] = [(1.0, top)]
        pending = self._warm_guesses(state.time, i_ref)
        checkpoint_width, since_checkpoint = hi - lo, 0
        while hi - lo > tol and n < self.max_iter:
            t = None
            while pending and t is None:
                g = pending.pop(0)
                if lo < g < hi:
                    t = g
            if t is None:
                force_bisect = since_checkpoint >= 3 and hi - lo > 0.5 * checkpoint_width
                r = None if force_bisect else self._interpolate(i_ref, lo, lo_sim, hi, hi_sim, sims)
                if force_bisect:
                    checkpoint_width, since_checkpoint = hi - lo, 0
                if r is None:
                    t = 0.5 * (lo + hi)
                elif r - lo <= 0.5 * tol:
                    t = lo + 0.99 * tol  # expect infeasible: closes the bracket
                elif hi - r <= 0.5 * tol:
                    t = hi - 0.99 * tol  # expect feasible: closes the bracket
                else:
                    t = r - 0.45 * tol  # just below the root; the next trial closes
            eps = 1e-3 * tol
            t = min(max(t, lo + eps), hi - eps)
            sim = yield t * i_ref
            n += 1
            since_checkpoint += 1
            sims.append((t, sim))
            if sim.feasible:
                lo, lo_sim = t, sim
            else:
                hi, hi_sim = t, sim
            if hi - lo <= 0.5 * checkpoint_width:
                checkpoint_width, since_checkpoint = hi - lo, 0

        limiting = self._name(hi_sim)
        if lo_sim is not None:
            self._remember(state.time, 0.5 * (lo + hi) * i_ref)
            self._learn_slope(i_ref, lo, lo_sim, hi, hi_sim)
            return self._result(lo, i_ref, lo_sim, limiting, n)
        # safe fallback: nothing positive was feasible; rest is what remains
        self._roots = []
        zero = yield 0.0 * i_ref
        n += 1
        return self._result(0.0, i_ref, zero, limiting, n, feasible=zero.feasible)

    def _remember(self, t: float, root_current: float) -> None:
        self._roots = [*self._roots[-2:], (t, root_current)]

    def _warm_guesses(self, t: float, i_ref: float) -> list[float]:
        """Two trials straddling the predicted root, one tolerance apart (lower one first).

        The root (as a current) is extrapolated from the last active calls: quadratic through
        the last three if they are evenly spaced in time and end one spacing ago, linear
        through two, else the last. The spacing is the caller's control period (``dt``, or
        a whole sub-stepped environment period around :class:`~governors.GovernorWrapper`).
        """
        if not self.warm_start or not self._roots:
            return []
        period = t - self._roots[-1][0]
        chain = [self._roots[-1]]  # evenly spaced roots, newest first, ending one period ago
        if period > 0.0:
            for tr, r in reversed(self._roots[:-1]):
                if abs((chain[-1][0] - tr) - period) < 1e-9 * max(period, 1.0):
                    chain.append((tr, r))
                else:
                    break
        r = [c[1] for c in chain]
        if len(r) >= 3:
            pred = 3.0 * r[0] - 3.0 * r[1] + r[2]
        elif len(r) == 2:
            pred = 2.0 * r[0] - r[1]
        else:
            pred = r[0]
        if not pred * i_ref > 0.0:
            return []
        b = pred / i_ref - 0.45 * self.tol
        return [b, b + 0.99 * self.tol]

    def _learn_slope(self, i_ref, lo, lo_sim, hi, hi_sim) -> None:
        """Keep d(margin)/d(current) of the limiting constraint at the root, for one-point
        Newton steps at the next call."""
        c = hi_sim.limiting
        if c is None or hi_sim.n_steps != self.n_steps or hi <= lo:
            return
        dm = float(hi_sim.worst[c] - lo_sim.worst[c])
        if math.isfinite(dm) and dm < 0.0:
            self._slope = (c, dm / ((hi - lo) * i_ref))

    def _interpolate(self, i_ref, lo, lo_sim, hi, hi_sim, sims) -> float | None:
        """Root in beta of the limiting constraint's horizon-minimum margin, or None.

        Uses the two trials nearest to the root whose margins are reliable (the whole horizon
        was simulated: a trial stopped early only bounds the minimum from above): regula falsi
        if they straddle the root, else the secant through the two nearest on one side. Falls
        back to regula falsi on the bracket ends.
        """
        c = hi_sim.limiting
        if c is None:  # model failure without a violation: no margin to interpolate
            return None
        full = [
            (b, float(sm.worst[c]))
            for b, sm in sims
            if sm.n_steps == self.n_steps and not sm.model_error and math.isfinite(sm.worst[c])
        ]
        below = sorted(p for p in full if p[1] > 0.0)  # ascending beta
        above = sorted(p for p in full if p[1] < 0.0)
        if below and above:
            (b1, m1), (b2, m2) = below[-1], above[0]
        elif len(below) >= 2:
            (b1, m1), (b2, m2) = below[-2], below[-1]
        elif len(above) >= 2:
            (b1, m1), (b2, m2) = above[0], above[1]
        elif full and self._slope is not None and self._slope[0] == c:
            b1, m1 = (below or above)[-1 if below else 0]
            r = b1 - m1 / (self._slope[1] * i_ref)  # Newton with the last call's slope
            return min(max(r, lo), hi)
        elif lo_sim is not None:
            (b1, m1), (b2, m2) = (lo, float(lo_sim.worst[c])), (hi, float(hi_sim.worst[c]))
            if not (m1 > 0.0 > m2 and math.isfinite(m1) and math.isfinite(m2)):
                return None
        else:
            return None
        if m1 == m2 or b1 == b2:
            return None
        r = b1 - m1 * (b2 - b1) / (m2 - m1)
        return min(max(r, lo), hi)

    def _name(self, sim: ForwardSim) -> str:
        if sim.limiting is None:
            return MODEL_ERROR
        return self.constraints.names[sim.limiting]

    def _result(self, beta, i_ref, sim, limiting, n, feasible=True) -> GovernorResult:
        return GovernorResult(
            beta=float(beta),
            current=sim.current,
            i_ref=i_ref,
            limiting=limiting,
            n_forward_sims=n,
            feasible=bool(feasible) and self._floor is None,
            steps=tuple(sim.steps),
        )

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}({len(self.constraints)} constraints, horizon="
            f"{self.horizon:g} s, dt={self.dt:g} s, tol={self.tol:g})"
        )


class VoltageOnly(MRG):
    """The paper's voltage-only (VO) controller: the MRG machinery on ``V in [v_min, v_max]``.

    Parameters
    ----------
    model : DFN
        The cell model.
    v_min, v_max : float
        Voltage window [V] (paper: 2.8 and 3.9 V), see
        :func:`battery_env.constraints.voltage_only`.
    horizon, dt, tol, max_iter, warm_start
        As for :class:`MRG`.
    """

    def __init__(
        self,
        model: DFN,
        v_min: float = 2.8,
        v_max: float = 3.9,
        horizon: float = 5.0,
        dt: float = 1.0,
        tol: float = 0.005,
        max_iter: int = 25,
        warm_start: bool = True,
    ):
        v_min, v_max = real("v_min", v_min), real("v_max", v_max)  # order: voltage_only
        super().__init__(
            model,
            _constraints.voltage_only(v_min, v_max),
            horizon=horizon,
            dt=dt,
            tol=tol,
            max_iter=max_iter,
            warm_start=warm_start,
        )
        self.v_min, self.v_max = v_min, v_max
