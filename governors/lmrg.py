"""The linearised modified reference governor (paper Section III-B, eq. 26-39).

At every call the DAE is linearised at an operating point ``(x0, z0, I0)`` (by default the
state of the previous call, as in the paper; ``linearize_at="current"`` uses the present
state), the algebraic unknowns are eliminated, the state is predicted over the horizon at a
constant current and the largest admissible ``beta`` follows from an explicit 1-D linear
program.

Linear model, *with* the affine drift
-------------------------------------
Away from equilibrium ``f0 = f(x0, z0, I0) != 0``. With ``dx = x - x0``, ``dz = z - z0``,
``dI = I - I0``::

    dx' = A11 dx + A12 dz + B1 dI + f0
    0   = A21 dx + A22 dz + B2 dI + g0
    dz  = -A22^-1 (A21 dx + B2 dI + g0)                   (A22 is small: dense LU)
    dx' = A dx + B dI + c,   A = A11 - A12 A22^-1 A21,  B = B1 - A12 A22^-1 B2,
                             c = f0 - A12 A22^-1 g0

The paper's eq. 29 drops ``c`` (exact only at an equilibrium); ``drift=False`` reproduces
that. The exponential of the augmented matrix ``M = [[A, B, c], [0, 0, 0], [0, 0, 0]]``
holds ``Phi = e^{A dt}`` and the input and drift responses ``Gamma = int e^{As} ds B`` and
``Gamma_c = int e^{As} ds c`` (eq. 35 with ``L = Gamma``): the state at every control step
of the horizon (``check="all"``, the same sampling the MRG checks) or only at its end
(``check="end"``, the paper's eq. 31) is ``[I 0 0] e^{M k dt} [dx(0); dI; 1]``.

Two ways to evaluate it, equal to ~1e-13 (tested): ``expm="dense"`` forms
``e^{M dt}`` with ``scipy.linalg.expm`` and steps it ``T_s / dt`` times (the readable
reference, ~1.4 ms for the paper cell's 88 x 88 matrix); ``expm="action"`` (default) never
forms it: only its action on the two vectors ``[dx(0); -I0; 1]`` and ``[0; 1; 0]`` is
needed, and on the real dissipative spectrum of the DFN an error-controlled Chebyshev
series gives that with ~90 matrix-vector products for a 5 s horizon (~0.4 ms; falls back to
the dense path when it does not converge; see :mod:`governors._lmrg_kernel`).

Outputs come from :meth:`battery_env.DFN.output_linearization` at the same point,
``y = y0 + Cx dx + Cz dz + D dI`` (``C1 = Cx``, ``C2 = Cz``, ``E = y0 - Cx x0 - Cz z0 - D I0``
in the paper), so ``y_k = P_k + Q_k I`` is affine in the applied current ``I = beta I_r``.

The linear program
------------------
Each constraint ``sign * (y - limit) >= 0`` at each checked time is a row ``F_i beta <= G_i``
with ``F = -sign Q I_r``, ``G = sign (P - limit)`` (eq. 32-34). Rows with ``F_i > 0`` bound
``beta`` above by ``G_i / F_i``, rows with ``F_i < 0`` bound it *below* by ``G_i / F_i``, rows
with ``F_i = 0`` hold for every ``beta`` or for none; ``beta`` is the largest point of that
interval intersected with [0, 1] (:func:`solve_beta_lp`). The authors' code took
``-G_i / F_i`` as a further upper bound for ``F_i < 0`` and never clamped at 0 (fastDFN spec
11.3); neither is reproduced. When the interval misses [0, 1] the linear model sees no
admissible ``beta``: the governor falls back to ``beta = 0`` with ``feasible=False``.

Current limit and power capacity (eq. 38-39): ``current_limit = I_r * beta_upper``, the
unclamped upper bound (the largest current in the reference's direction that the linear
prediction admits; ``inf`` if nothing bounds it, 0 if the program is infeasible), and
``power_capacity = current_limit * V(t)`` with ``V(t)`` the (linearised) voltage of the
present state. For ``i_ref = 0`` they are given for the discharge direction (1C reference).

If no linear model can be formed at the point (singular ``A22``, non-finite Jacobian) the
result is the fallback ``beta = 0``, ``feasible=False``, ``limiting="model_error"``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
import scipy.linalg as sla

from battery_env import DFN, ModelError, State
from battery_env._checks import boolean, choice, real
from battery_env.constraints import ConstraintSet

from . import _lmrg_kernel as _kern
from .base import (
    MODEL_ERROR,
    GovernorResult,
    HorizonGovernor,
    check_reference,
    check_state,
    single_threaded_blas,
)

__all__ = ["LMRG", "BetaLP", "solve_beta_lp"]


@dataclass(frozen=True)
class BetaLP:
    """Solution of ``max beta in [0, 1] s.t. F beta <= G`` (:func:`solve_beta_lp`).

    Attributes
    ----------
    beta : float
        The solution, or 0 (fallback) when the program is infeasible.
    feasible : bool
        Whether some ``beta in [0, 1]`` satisfies every row.
    upper, lower : float
        ``min G_i / F_i`` over ``F_i > 0`` (``inf`` if none) and ``max G_i / F_i`` over
        ``F_i < 0`` (``-inf`` if none), unclamped.
    limiting : int or None
        The row that sets ``beta`` (``None`` when ``beta = 1``); when infeasible, a row that
        causes the conflict.
    """

    beta: float
    feasible: bool
    upper: float
    lower: float
    limiting: int | None


def solve_beta_lp(F: np.ndarray, G: np.ndarray) -> BetaLP:
    """The explicit solution of the LMRG's 1-D linear program ``max beta``, ``F beta <= G``.

    Parameters
    ----------
    F, G : array_like, shape (n,)
        One row per constraint (and checked time). Rows with a NaN are treated as violated.

    Returns
    -------
    BetaLP
        ``beta = min(1, upper)`` if ``max(0, lower) <= min(1, upper)`` and every ``F_i = 0``
        row has ``G_i >= 0``; otherwise ``beta = 0`` and ``feasible = False``.

    Examples
    --------
    >>> solve_beta_lp([2.0, -1.0], [1.0, 0.2]).beta   # beta <= 0.5 and beta >= -0.2
    0.5
    >>> solve_beta_lp([-1.0], [-0.3]).beta             # beta >= 0.3: no upper bound
    1.0
    """
    F = np.asarray(F, dtype=float).ravel()
    G = np.asarray(G, dtype=float).ravel()
    if F.shape != G.shape:
        raise ValueError(f"F and G must have the same length, got {F.shape} and {G.shape}")
    nan = np.isnan(F) | np.isnan(G)
    pos = (F > 0.0) & ~nan
    neg = (F < 0.0) & ~nan
    zero_bad = ((F == 0.0) & (G < 0.0)) | nan
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = G / F
    upper, i_up = math.inf, None
    if pos.any():
        idx = np.flatnonzero(pos)
        k = int(np.argmin(ratio[idx]))
        upper, i_up = float(ratio[idx[k]]), int(idx[k])
    lower, i_low = -math.inf, None
    if neg.any():
        idx = np.flatnonzero(neg)
        k = int(np.argmax(ratio[idx]))
        lower, i_low = float(ratio[idx[k]]), int(idx[k])
    if zero_bad.any():
        return BetaLP(0.0, False, upper, lower, int(np.flatnonzero(zero_bad)[0]))
    lo, hi = max(lower, 0.0), min(upper, 1.0)
    if lo > hi:
        row = i_low if lower > min(upper, 1.0) else i_up
        return BetaLP(0.0, False, upper, lower, row)
    return BetaLP(hi, True, upper, lower, i_up if upper < 1.0 else None)


class LMRG(HorizonGovernor):
    """Linearised modified reference governor: explicit ``beta`` from a 1-D linear program.

    Parameters
    ----------
    model : DFN
        The cell model (its ``linearize`` and ``output_linearization``).
    constraints : ConstraintSet, optional
        Default :func:`battery_env.constraints.paper`.
    horizon : float
        Prediction horizon ``T_s`` [s] (paper: 5 s), a whole number of control steps.
    dt : float
        Control step [s].
    linearize_at : {"previous", "current"}
        ``"previous"`` (paper): the state passed at the previous call, if it is one control
        step earlier, else the present state. ``"current"``: always the present state.
    check : {"all", "end"}
        Constraints checked at every control step of the horizon (default, as the MRG) or at
        its end only (paper eq. 31).
    drift : bool
        Keep the affine drift ``c`` of a non-equilibrium linearisation point (default True);
        False is the paper's eq. 29.
    expm : {"action", "dense"}
        How the augmented exponential enters. ``"action"`` (default): only its action on the
        two vectors the prediction needs, by an error-controlled Chebyshev expansion
        (:mod:`governors._lmrg_kernel`; falls back to ``"dense"`` if it does not converge).
        ``"dense"``: ``Phi``, ``Gamma`` from ``scipy.linalg.expm`` of the augmented matrix,
        stepped over the horizon (the readable reference; the two agree to ~1e-12).
    tol : float
        Relative tolerance of the ``"action"`` series.
    relinearize : float or None, default None
        Re-linearise once when the governed current is more than this many C away from the
        linearisation point's current: the model is stepped one control step at the governed
        current, the prediction is linearised at that state, and its program's answer is
        taken when it has a solution (:class:`~governors.pack_lmrg.PackLMRG`'s rule; the
        first step after rest is where a linearisation at the old current is conservative).
        None: never (the paper's LMRG).

    Notes
    -----
    The governor keeps the previous state as its next linearisation point; :meth:`reset`
    forgets it (call it at the start of each episode; the wrapper does).
    """

    def __init__(
        self,
        model: DFN,
        constraints: ConstraintSet | None = None,
        horizon: float = 5.0,
        dt: float = 1.0,
        linearize_at: Literal["previous", "current"] = "previous",
        check: Literal["all", "end"] = "all",
        drift: bool = True,
        expm: Literal["action", "dense"] = "action",
        tol: float = 1e-12,
        relinearize: float | None = None,
    ):
        super().__init__(model, constraints, horizon, dt)
        self.relinearize = None if relinearize is None else real("relinearize", relinearize, lo=0.0)
        self.n_relinearized = 0
        self.expm = choice("expm", expm, ("action", "dense"))
        self.tol = real("tol", tol, lo=0.0, hi=1e-3, lo_open=True, hi_open=True)
        self.linearize_at = choice("linearize_at", linearize_at, ("previous", "current"))
        self.check = choice("check", check, ("all", "end"))
        self.drift = boolean("drift", drift)
        self.n_dense_fallbacks = 0
        self._balance: np.ndarray | None = None
        self._balanced_rho = math.inf
        cs = self.constraints
        names = list(cs.outputs)
        if "voltage" not in names:
            names.append("voltage")
        self._out_names = tuple(names)
        self._iv = names.index("voltage")
        self._sel = np.asarray(cs.index)  # constraint -> row of the selected outputs
        self._signs = np.asarray(cs.signs, dtype=float)
        self._prev: State | None = None

    def reset(self) -> None:
        """Forget the previous linearisation point."""
        self._prev = None

    def _lin_point(self, state: State) -> State:
        prev = self._prev
        if self.linearize_at == "current" or prev is None:
            return state
        gap = state.time - prev.time
        if not 0.0 < gap <= 1.5 * self.dt:  # not the previous control step: start afresh
            return state
        return prev

    def predict(self, state: State, lin_state: State | None = None):
        """Affine prediction of the constrained outputs over the horizon.

        Parameters
        ----------
        state : State
            The present state.
        lin_state : State, optional
            Linearisation point (default: ``state``).

        Returns
        -------
        P, Q : ndarray, shape (n_checks, n_outputs)
            ``y_k ~ P[k] + Q[k] * I`` for a constant applied current ``I`` over the horizon, at
            the checked times (every control step, or the end only), for the outputs
            ``self.output_names``.
        v_now : float
            Linearised voltage of the present state at its own current.

        Raises
        ------
        TypeError, ValueError
            ``state`` or ``lin_state`` is not a state of this governor's model.
        """
        state = check_state(self.model, state)
        if lin_state is not None:
            lin_state = check_state(self.model, lin_state)
        with single_threaded_blas():  # small dense algebra: threads only cost here
            return self._predict(state, lin_state)

    def _predict(self, state: State, lin_state: State | None):
        if self.expm == "dense":
            return self._predict_dense(state, lin_state)
        _kern.announce_compilation()
        m = self.model
        ls = state if lin_state is None else lin_state
        lin = m.linearize(ls, sparse=False)
        ol = m.output_linearization(ls, names=self._out_names)
        c = np.ascontiguousarray
        M, Ceff, Deff, e = _kern.eliminate(
            c(lin.A11),
            c(lin.A12),
            c(lin.A21),
            c(lin.A22),
            lin.B1,
            lin.B2,
            c(lin.f0),
            c(lin.g0),
            ol.Cx,
            ol.Cz,
            ol.D,
            ol.y0,
            self.drift,
            float(self.dt),
        )
        nx = lin.A11.shape[0]
        I0 = float(lin.I0)
        a0 = np.asarray(state.x, dtype=float) - lin.x0
        v_now = float(e[self._iv] + Ceff[self._iv] @ a0 + Deff[self._iv] * (state.current - I0))
        V = np.zeros((nx + 2, 2))
        V[:nx, 0] = a0
        V[nx, 0] = -I0  # with the drift column: the part of the response not scaled by I
        V[nx + 1, 0] = 1.0
        V[nx, 1] = 1.0  # the response per unit current
        ks = np.arange(1, self.n_steps + 1, dtype=float)
        times = ks if self.check == "all" else ks[-1:]
        rho = self._spectral_bound(M, nx)
        if not math.isfinite(rho):
            raise np.linalg.LinAlgError("the linear model is not finite")
        x_max = 0.5 * rho * times[-1]
        kmax = int(1.5 * math.sqrt(2.0 * x_max * math.log(1.0 / self.tol))) + 40
        Y, n_terms = _kern.chebyshev_action(M, V, Ceff, times, -rho, 0.0, self.tol, kmax)
        if n_terms < 0:  # no convergence (spectrum outside [-rho, 0]?): the dense path
            self.n_dense_fallbacks += 1
            return self._predict_dense(state, lin_state)
        P = e + Y[:, :, 0] - Deff * I0
        Q = Y[:, :, 1] + Deff
        return P, Q, v_now

    def _spectral_bound(self, M: np.ndarray, nx: int) -> float:
        """A bound on the spectral radius of ``A dt``: ``||D^-1 A D||_1`` with a balancing
        ``D`` kept between calls (valid for any ``D``) and redone when the bound drifts up."""
        d = self._balance
        if d is not None and d.size == nx:
            rho = _kern.scaled_norm(M, nx, d)
            if rho <= 1.25 * self._balanced_rho:
                return rho
        d = _kern.balance(M, nx)
        rho = _kern.scaled_norm(M, nx, d)
        self._balance, self._balanced_rho = d, rho
        return rho

    def _predict_dense(self, state: State, lin_state: State | None):
        m = self.model
        ls = state if lin_state is None else lin_state
        lin = m.linearize(ls, sparse=False)  # dense blocks from the compiled kernel
        ol = m.output_linearization(ls, names=self._out_names)
        Cx, Cz, D, y0 = ol.Cx, ol.Cz, ol.D, ol.y0
        rows = range(len(self._out_names))
        nx = lin.A11.shape[0]
        # eliminate z: X = A22^-1 [A21, B2, g0]
        rhs = np.empty((lin.A22.shape[0], nx + 2))
        rhs[:, :nx] = lin.A21
        rhs[:, nx] = lin.B2
        rhs[:, nx + 1] = lin.g0 if self.drift else 0.0
        X = sla.solve(
            np.array(lin.A22), rhs, overwrite_a=True, overwrite_b=True, check_finite=False
        )
        A12X = lin.A12 @ X  # (nx, nx + 2)
        Mat = np.zeros((nx + 2, nx + 2))
        Mat[:nx, :nx] = lin.A11 - A12X[:, :nx]
        Mat[:nx, nx] = lin.B1 - A12X[:, nx]
        if self.drift:
            Mat[:nx, nx + 1] = lin.f0 - A12X[:, nx + 1]
        Mat *= self.dt
        E = sla.expm(Mat)
        Phi, Gam, Gc = E[:nx, :nx], E[:nx, nx], E[:nx, nx + 1]
        Ceff = Cx - Cz @ X[:, :nx]
        Deff = D - Cz @ X[:, nx]
        e = y0 - Cz @ X[:, nx + 1]
        I0 = float(lin.I0)
        a = np.asarray(state.x, dtype=float) - lin.x0  # dx(0): the affine part in I
        v_now = float(e[self._iv] + Ceff[self._iv] @ a + Deff[self._iv] * (state.current - I0))
        b = np.zeros(nx)  # the part proportional to I
        a_drive = Gc - Gam * I0
        ks = range(self.n_steps) if self.check == "all" else [self.n_steps - 1]
        P = np.empty((len(ks), len(rows)))
        Q = np.empty_like(P)
        j = 0
        for k in range(self.n_steps):
            a = Phi @ a + a_drive
            b = Phi @ b + Gam
            if self.check == "all" or k == self.n_steps - 1:
                P[j] = e + Ceff @ a - Deff * I0
                Q[j] = Ceff @ b + Deff
                j += 1
        return P, Q, v_now

    @property
    def output_names(self) -> tuple[str, ...]:
        """The outputs :meth:`predict` returns, in order (the constrained ones, then voltage)."""
        return self._out_names

    def lp_rows(self, P: np.ndarray, Q: np.ndarray, i_ref: float) -> tuple[np.ndarray, np.ndarray]:
        """Rows ``F beta <= G`` (eq. 33-34), one per constraint and checked time (time-major)."""
        s, lim, sel = self._signs, self.constraints.limits, self._sel  # tightened, if so
        F = (-s * Q[:, sel] * i_ref).ravel()
        G = (s * (P[:, sel] - lim)).ravel()
        return F, G

    def __call__(self, state: State, i_ref: float) -> GovernorResult:
        """Govern ``i_ref`` [A/m^2] from ``state`` (explicitly: ``n_forward_sims = 0``).

        Nothing is simulated but, with ``relinearize``, the one control step to the second
        linearisation point; the result's ``steps`` are empty.

        Raises
        ------
        TypeError, ValueError
            ``state`` is not a state of this governor's model, ``i_ref`` not a finite number.
        """
        state = check_state(self.model, state)
        i_ref = check_reference(i_ref)
        lin_state = self._lin_point(state)
        self._prev = state
        try:
            with single_threaded_blas():  # small dense algebra: threads only cost here
                P, Q, v_now = self._predict(state, lin_state)
            if not (np.isfinite(P).all() and np.isfinite(Q).all() and math.isfinite(v_now)):
                raise FloatingPointError("non-finite prediction")
        except (ModelError, np.linalg.LinAlgError, ValueError, ArithmeticError):
            # no usable linear model here (singular A22, non-finite Jacobian, the model
            # outside its domain): the safe fallback
            return GovernorResult(0.0, 0.0 * i_ref, i_ref, MODEL_ERROR, 0, False, 0.0, 0.0)
        res = self._answer(P, Q, v_now, i_ref)
        if not self._wants_relinearization(res, lin_state.current):
            return res
        try:  # one control step at the governed current: the new linearisation point
            lin2, out = self.model.step(state, res.current, self.dt)
            if not out.voltage > 0.0:
                return res
            with single_threaded_blas():
                P, Q, v_now = self._predict(state, lin2)
            if not (np.isfinite(P).all() and np.isfinite(Q).all() and math.isfinite(v_now)):
                return res
        except (ModelError, np.linalg.LinAlgError, ValueError, ArithmeticError):
            return res
        self.n_relinearized += 1
        second = self._answer(P, Q, v_now, i_ref)
        return second if second.feasible and second.limiting != MODEL_ERROR else res

    def _wants_relinearization(self, res: GovernorResult, i_lin: float) -> bool:
        """Whether ``res`` (a usable, feasible, nonzero answer) is more than ``relinearize``
        C from the linearisation point's current ``i_lin``."""
        return (
            self.relinearize is not None
            and res.feasible
            and res.limiting != MODEL_ERROR
            and res.i_ref != 0.0
            and math.isfinite(res.current)
            and res.current != 0.0
            and abs(res.current - i_lin) > self.relinearize * abs(self.model.one_c)
        )

    def _answer(self, P: np.ndarray, Q: np.ndarray, v_now: float, i_ref: float) -> GovernorResult:
        """The governed answer of the prediction ``P + Q i`` (the 1-D linear program)."""
        i_dir = i_ref if i_ref != 0.0 else self.model.one_c
        F, G = self.lp_rows(P, Q, i_dir)
        sol = solve_beta_lp(F, G)
        lim_cur = i_dir * max(sol.upper, 0.0) if sol.feasible else 0.0  # eq. 38 (+-inf if free)
        p_cap = lim_cur * v_now  # eq. 39
        if i_ref == 0.0:  # nothing to scale; rest is feasible if every row holds at I = 0
            beta = 1.0
            feasible = bool(np.all(G >= 0.0))  # False with a NaN row too
            limiting = (
                None
                if feasible
                else self.constraints.names[
                    int(np.argmin(np.nan_to_num(G, nan=-np.inf))) % len(self.constraints)
                ]
            )
        else:
            beta, feasible = sol.beta, sol.feasible
            limiting = (
                None
                if sol.limiting is None or (feasible and beta >= 1.0)
                else (self.constraints.names[sol.limiting % len(self.constraints)])
            )
        return GovernorResult(
            beta=float(beta),
            current=float(beta) * i_ref,
            i_ref=i_ref,
            limiting=limiting,
            n_forward_sims=0,
            feasible=feasible,
            current_limit=float(lim_cur),
            power_capacity=float(p_cap),
        )

    def __repr__(self) -> str:
        return (
            f"LMRG({len(self.constraints)} constraints, horizon={self.horizon:g} s, "
            f"dt={self.dt:g} s, linearize_at={self.linearize_at!r}, check={self.check!r}, "
            f"drift={self.drift}, expm={self.expm!r}, relinearize={self.relinearize})"
        )
