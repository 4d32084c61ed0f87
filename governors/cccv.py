"""Constant current - constant voltage (CC-CV) charging as a governor.

CC phase: the reference current, as long as the voltage at the end of the next control step
stays at or below ``v_max``. CV phase: the current (a fraction ``beta`` of the reference)
whose next control step ends exactly at ``v_max``, found each step by a safeguarded secant
(regula falsi) on ``V(step(state, beta * i_ref)) - v_max``, warm-started from the previous
step's current. No PI loop and no tuning: the voltage is held to ``v_tol`` at every step end
(the model is deterministic, so the plant ends where the governor's trial step ended).

Optionally ``v_min`` does the same for discharge (constant voltage at ``v_min``).
"""

from __future__ import annotations

import math

import numpy as np

from battery_env import DFN, ModelError, State
from battery_env import constraints as _constraints
from battery_env._checks import integer, real

from .base import Governor, GovernorResult, check_reference, check_state

__all__ = ["CCCV"]


class CCCV(Governor):
    """CC-CV: ``i_ref`` until ``v_max``, then the current that holds ``V = v_max``.

    Parameters
    ----------
    model : DFN
        The cell model.
    v_max : float, optional
        Charge voltage limit [V]; default the parameter set's ``v_max`` (paper: 4.2 V,
        chen2020: 4.2 V, prada2013: 3.6 V).
    v_min : float, optional
        Discharge voltage limit [V]; ``None`` (default) passes discharge references through.
    dt : float
        Control step [s].
    v_tol : float
        Voltage tolerance of the CV phase [V].
    max_iter : int
        Maximum single-step simulations per call (>= 2).

    Notes
    -----
    ``n_forward_sims`` counts single model steps. ``limiting`` is ``"voltage_max"`` (or
    ``"voltage_min"``) in the CV phase. If even zero current ends above ``v_max`` the result
    is ``beta = 0`` with ``feasible=False`` (the charger does not discharge).
    """

    def __init__(
        self,
        model: DFN,
        v_max: float | None = None,
        v_min: float | None = None,
        dt: float = 1.0,
        v_tol: float = 1e-5,
        max_iter: int = 20,
    ):
        if v_max is None:  # the set's; a non-model is refused by name in Governor.__init__
            v_max = getattr(getattr(model, "params", None), "v_max", 4.2)
        v_max = real("v_max", v_max)
        if v_min is not None:
            v_min = real("v_min", v_min)
            cs = _constraints.voltage_only(v_min, v_max)
        else:
            cs = _constraints.cccv(v_max)
        super().__init__(model, cs, dt)
        self.v_max, self.v_min = v_max, v_min
        self.v_tol = real("v_tol", v_tol, lo=0.0, lo_open=True)
        self.max_iter = integer("max_iter", max_iter, lo=2)
        self._cv_current: float | None = None

    def reset(self) -> None:
        """Forget the previous CV current (the warm start)."""
        self._cv_current = None

    def __call__(self, state: State, i_ref: float) -> GovernorResult:
        """Govern ``i_ref`` [A/m^2] from ``state``.

        The result's ``steps`` hold the one simulated step at ``current`` (none in the CC
        phase of a discharge without ``v_min``, or when ``i_ref == 0``).

        Raises
        ------
        TypeError, ValueError
            ``state`` is not a state of this governor's model, ``i_ref`` not a finite number.
        """
        state = check_state(self.model, state)
        i_ref = check_reference(i_ref)
        if i_ref == 0.0:
            return GovernorResult(1.0, 0.0, 0.0, None, 0, True)
        if i_ref < 0.0:
            # the limits of self.constraints: v_max / v_min, or tighter after tighten()
            target, sgn, name = self.constraints["voltage_max"].limit, 1.0, "voltage_max"
        elif self.v_min is not None:
            target, sgn, name = self.constraints["voltage_min"].limit, -1.0, "voltage_min"
        else:
            return GovernorResult(1.0, i_ref, i_ref, None, 0, True)
        n = 0
        tried: dict[float, tuple] = {}

        def excess(beta: float) -> float:
            """sgn * (V_end - target): > 0 is over the limit; +inf if the model fails."""
            nonlocal n
            n += 1
            cur = beta * i_ref
            try:
                s, out = self.model.step(state, cur, self.dt)
            except (ModelError, ArithmeticError, np.linalg.LinAlgError):
                tried[beta] = (cur, None, None)
                return math.inf
            tried[beta] = (cur, s, out)
            return sgn * (out.voltage - target)

        def result(beta: float, limiting, feasible=True) -> GovernorResult:
            cur, s, out = tried[beta]
            steps = () if s is None else ((s, out),)
            return GovernorResult(float(beta), cur, i_ref, limiting, n, feasible, steps=steps)

        f_hi = excess(1.0)
        if f_hi <= self.v_tol:  # CC phase (at most v_tol over the limit, like the CV phase)
            return result(1.0, None if f_hi <= 0.0 else name)
        hi = 1.0  # f(hi) > 0
        lo = None  # f(lo) <= 0, unknown yet
        guess = None
        if self._cv_current is not None and self._cv_current * i_ref > 0.0:
            guess = self._cv_current / i_ref
        pts = [(hi, f_hi)]
        best = None
        while n < self.max_iter:
            a = 0.0 if lo is None else lo
            if guess is not None and a < guess < hi:
                b = guess
                guess = None
            elif (
                len(pts) >= 2
                and math.isfinite(pts[-1][1])
                and math.isfinite(pts[-2][1])
                and pts[-1][1] != pts[-2][1]
            ):
                (b1, f1), (b2, f2) = pts[-1], pts[-2]
                b = b1 - f1 * (b1 - b2) / (f1 - f2)
                if not a < b < hi:
                    b = 0.5 * (a + hi)
            else:
                b = 0.5 * (a + hi)
            fb = excess(b)
            pts.append((b, fb))
            if abs(fb) <= self.v_tol:
                best = b
                break
            if fb > 0.0:
                hi = b
            else:
                lo = b
            if hi - (0.0 if lo is None else lo) < 1e-12:
                break
        if best is None:
            if lo is not None:
                best = lo  # below the limit: safe side
            else:
                f0 = excess(0.0)
                self._cv_current = None
                return result(0.0, name, feasible=f0 <= self.v_tol)
        self._cv_current = best * i_ref
        return result(best, name)

    def __repr__(self) -> str:
        vmin = "" if self.v_min is None else f", v_min={self.v_min:g} V"
        return f"CCCV(v_max={self.v_max:g} V{vmin}, dt={self.dt:g} s, v_tol={self.v_tol:g} V)"
