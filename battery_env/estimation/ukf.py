r"""Sigma-point Kalman filter on the DFN: sigma points in the dominant subspace, the rest linear.

A full sigma-point set for the DFN's ``nx`` = 86 differential unknowns would cost 173 model
steps per update. Almost all of the nonlinearity the filter meets is along a few
directions: the SOC (the OCV curve, the non-monotonic charge voltage of the paper cell) and
the measured voltage. The filter therefore splits the covariance exactly,

    P = E E^T + P_perp,

where the columns of ``E`` are the covariance's components along ``r`` probe vectors, by
sequential rank-one deflation (a Cholesky factorisation in the ``P`` metric): for a probe
``c``, ``e = P c / sqrt(c^T P c)`` and ``P <- P - e e^T`` (a Schur complement, so ``P_perp``
stays positive semi-definite and has no variance left along ``c``). The probes are, in this
order, the SOC gradient (so the SOC uncertainty lies entirely in the sigma points), the
voltage row ``h_V = Cx + Cz dz/dx`` on the algebraic manifold, and the ``n_directions``
leading eigenvectors of the scaled remaining covariance (one subspace iteration per cycle,
warm-started from the previous cycle's; scale: ``c_e0`` for the electrolyte, ``c_max`` for
the particles). Default ``r`` = 2 + 2: 9 model steps per update.

Prediction (the central-difference / Stirling-interpolation filter of Norgaard et al.,
which keeps the covariance positive semi-definite for any interval): the points
``x + t e_j`` at ``t = +h_j+`` and ``t = -h_j-`` (default ``h = sqrt(3)``, the Gaussian
optimum; each side shrinks on its own where a point would leave the model's domain, so a
guess near the edge of the SOC window still sees the other side) and ``x`` are advanced by
``model.step`` (backward Euler from a history-free state, as in the EKF) to ``chi``, each
with its measured outputs ``y = [V, T]`` from the same step. With ``zeta = [chi; y]`` and,
per direction, the quadratic ``zeta(t) ~ zeta_0 + a_j t + b_j t^2`` through the three
points (divided differences), for ``t ~ N(0, 1)``::

    mean   = zeta_0 + sum_j b_j
    P_zeta = sum_j a_j a_j^T + k_j b_j b_j^T,   k_j = h+^2 - h+ h- + h-^2 - 1

(``k_j = h^2 - 1`` for symmetric points: the fourth moment of the sigma-point set, exactly
the central-difference filter's second-order term). One side missing: the secant, no
curvature.

The residual ``P_perp`` (small: the particle and electrolyte profiles' own uncertainty,
which diffusion damps) goes through the exact step sensitivity ``F`` of the EKF at the
central point, and the current noise ``Q = G G^T sigma_I^2 + h Q_c`` as in the EKF. A
sigma point that would leave the model's domain (or whose step fails) shrinks its side's
interval (by 0.6, down to 1e-3; a direction with no point left joins the residual).

The domain (``domain="truncate"``). The moments above take ``t ~ N(0, 1)`` on both sides,
so where one side was shrunk by the domain's edge the fitted parabola is extrapolated past
the edge, where no state exists. That is what made the UKF diverge from low SOC under fast
charge (paper cell, seeded in tests/test_ukf_domain.py): started from a rest reading with
``soc_std0 = 0.2`` near the lower SOC edge (0.151) the minus side shrank to 0.6-0.02 of
``h`` while the plus side reached SOC ~0.67, where the charge voltage climbs steeply (at
2.7C: 4.03-4.05 V over SOC 0.15-0.45, 4.15 V at 0.66); the mirrored parabola raised the
predicted voltage by ~25 mV every cycle, and the update read the persistently negative
innovations, through the weak regression slope, as a lower SOC: the estimate walked to the
edge and collapsed there (SOC 0.17 +- 0.003 at a true 0.34 after 20 s; 4 of 12 seeded
2.8C-3.8C charges from SOC 0.3-0.5 ended 0.19-0.24 off). The covariance stayed positive
semi-definite to round-off throughout; neither the symmetrised covariance nor keeping the
points inside the domain was the issue, and narrowing the direction until a symmetric set
fits (tried) cures it too but fails the 1C wrong-branch case below. With ``"truncate"``
the direction's bounds are found (to 1 %) and its moments are those of the quadratic over
``t`` truncated to them: ``mean += a m1 + b m2`` and the 2 x 2 covariance of ``(t, t^2)``
(``m_k = E[t^k]`` of the truncated normal) factored into two columns, so the state mean
moves away from the edge with the prior's mass (the 12 charges: all within 0.01). Not
the default yet: the constant 1C charge from SOC 0.2 with the guess 0.4
(tests/test_estimation.py) converges (-9.9e-4) only with the extrapolated parabola's pull
towards the edge, where its truth is; truncated it locks onto the wrong branch (+0.13), the
bimodal case :class:`~battery_env.estimation.GaussianSum` is for.

Update: ``P_xy = Sx Sy^T + (F P_perp F^T + Q) H^T``, ``P_yy = Sy Sy^T + H (F P_perp F^T +
Q) H^T + R`` (``H`` at the central point), ``K = Pi P_xy P_yy^{-1}``, ``x = mean + K (y -
y_mean)``, ``P <- P - K P_yy K^T`` (a correction that has to be shortened to stay in the
domain keeps the prior covariance). No relinearisation of the voltage at one point: the
sigma points see the voltage over the whole SOC spread, which is what lets the filter leave
the wrong branch of a non-monotonic voltage (tests/test_estimation.py).

Lithium conservation: every direction ``e_j`` is ``P c`` with ``w^T P = 0``, so all sigma
points hold the estimate's lithium; the model's step conserves it; the mean is an affine
combination of them; the gain is projected (``Pi K``) as in the EKF. The estimate keeps
its total lithium to round-off. After the correction, ``z`` is re-solved (the estimate is a
consistent State), and the output standard deviations are ``sqrt(h P h^T)`` as for the EKF.
An :meth:`update` without a preceding :meth:`predict` (right after the start) is the
iterated EKF update.

Limitation: a Gaussian with one mean. Where the prior straddles the minimum of a
non-monotonic voltage the posterior is bimodal and the filter can still pick the wrong
mode (paper cell, constant 1C charge from SOC 0.2 with the guess 0.4: +0.149 after 300 s,
a strict xfail in tests/test_estimation.py); a bank of filters at spread guesses,
:class:`~battery_env.estimation.GaussianSum`, does not (-1.5e-3). Cost: 9 model steps and
one EKF-sized linearisation per update (22 model steps' worth in CPU time,
scripts/bench_estimation.py). The prediction is written as a generator of its model steps
(:meth:`UKF._predict_steps`, driven by :func:`run_steps`), so that
:class:`~battery_env.estimation.BatchUKF` does the steps of N filters in batched calls.

References
----------
S. J. Julier and J. K. Uhlmann, "Unscented filtering and nonlinear estimation",
Proc. IEEE 92 (2004) 401-422.
M. Norgaard, N. K. Poulsen and O. Ravn, "New developments in state estimation for nonlinear
systems", Automatica 36 (2000) 1627-1638 (the divided-difference / central-difference
filter used here).
M. Verlaan and A. W. Heemink, "Tidal flow forecasting using reduced rank square root
filters", Stoch. Hydrol. Hydraul. 11 (1997) 349-368 (sigma points only in the dominant
subspace of a large state).
G. L. Plett, "Sigma-point Kalman filtering for battery management systems of LiPB-based HEV
battery packs, part 2", J. Power Sources 161 (2006) 1369-1384.
"""

from __future__ import annotations

import math
from collections.abc import Generator, Mapping
from typing import Any

import numpy as np

from .._checks import choice, integer, real
from ..model.dfn import DFN
from ..model.errors import ModelError
from ..model.state import State
from .base import DFNFilter, StateEstimate, _inv_small
from .sensors import Sensor

__all__ = ["UKF"]

#: The prediction as a generator of its model steps (:meth:`UKF._predict_steps`): it yields
#: lists of start States and is sent, per start, ``(State, Outputs)`` or an exception.
PredictSteps = Generator[list[State], list[Any], None]


def run_steps(steps: PredictSteps, model: DFN, current: float, dt: float) -> None:
    """Drive a :data:`PredictSteps` generator with the single model: every start it yields
    is stepped by ``model.step(s, current, dt)``; a step's exception is sent back (the
    generator raises what the filter does not handle), except the central point's (the
    first start of the first list), which is thrown into the generator before the other
    starts are stepped (the filter raises it)."""
    try:
        req = next(steps)
        try:  # the central point first: the filter raises its error, the rest is not needed
            res: list[Any] = [model.step(req[0], current, dt)]
        except Exception as err:  # noqa: BLE001 - raised by the filter
            steps.throw(err)
        req = req[1:]
        while True:
            for s in req:
                try:
                    res.append(model.step(s, current, dt))
                except Exception as err:  # noqa: BLE001 - handed to the filter, re-raised there
                    res.append(err)
            req = steps.send(res)
            res = []
    except StopIteration:
        pass


def _truncated_moments(lo: float, hi: float) -> tuple[float, float, float, float] | None:
    """``E[t^k]``, ``k = 1..4``, of a standard normal truncated to ``[-lo, hi]`` (``inf``:
    no bound), by ``E[t^k] = (k - 1) E[t^(k-2)] + (a^(k-1) phi(a) - b^(k-1) phi(b)) / Z``;
    None when the interval holds (almost) no mass."""
    a, b = -lo, hi
    Z = 0.5 * (math.erf(b / math.sqrt(2.0)) - math.erf(a / math.sqrt(2.0)))
    if not Z > 1e-9:
        return None

    def edge(k: int) -> float:
        ta = a ** (k - 1) * math.exp(-0.5 * a * a) if math.isfinite(a) else 0.0
        tb = b ** (k - 1) * math.exp(-0.5 * b * b) if math.isfinite(b) else 0.0
        return (ta - tb) / (Z * math.sqrt(2.0 * math.pi))

    m1 = edge(1)
    m2 = 1.0 + edge(2)
    m3 = 2.0 * m1 + edge(3)
    m4 = 3.0 * m2 + edge(4)
    return m1, m2, m3, m4


def _quadratic(g0, gp, gm, tp: float, tm: float):
    """Slope ``a`` and curvature ``b`` of the quadratic through ``(0, g0)``, ``(tp, gp)``,
    ``(-tm, gm)`` (``g(t) ~ g0 + a t + b t^2``); one side missing (None): the secant, no
    curvature; both: ``(None, None)``."""
    if gp is None and gm is None:
        return None, None
    if gm is None:
        return (gp - g0) / tp, None
    if gp is None:
        return (g0 - gm) / tm, None
    d1, d2 = (gp - g0) / tp, (g0 - gm) / tm
    return (d1 * tm + d2 * tp) / (tp + tm), (d1 - d2) / (tp + tm)


class UKF(DFNFilter):
    """Sigma-point (central-difference unscented) Kalman filter on a DFN, reduced subspace.

    See the module docstring for the equations. Same interface as :class:`EKF`.

    Parameters
    ----------
    model : DFN
        The estimator's model of the cell.
    initial_state : State, optional
        The initial guess; default from the first measurement (rest-voltage inversion, as
        :class:`EKF`).
    sensor : Sensor, optional
        The noise model the filter assumes (default ``Sensor()``).
    soc_std0, temperature_std0, ce_rel_std0, particle_rel_std0 : float
        Initial standard deviations, as for :class:`EKF` (defaults 0.2, 1 K, 0.01, 0.002).
    process_soc_std, process_rel_std : float
        Model-error random walks, as for :class:`EKF` (defaults 2e-5, 1e-5 per sqrt(s)).
    model_error_std : Mapping[str, float], optional
        Output model-error standard deviations, as for :class:`EKF` (default none).
    n_directions : int
        Leading covariance directions with sigma points beyond the SOC and voltage ones
        (default 2: 2 (2 + 2) + 1 = 9 model steps per update).
    interval : float
        Sigma-point interval ``h`` in standard deviations (default ``sqrt(3)``); shrunk per
        direction where a point would leave the model's domain.
    max_iterations, iterate_tol
        Of the iterated EKF update used when :meth:`update` follows no :meth:`predict`.
    domain : {"shrink", "truncate"}
        Where a sigma point would leave the model's domain: its side's interval shrinks
        (``"shrink"``, default) and, with ``"truncate"``, the direction's mean and spread
        are also those of the prior restricted to the domain (the module docstring, "The
        domain"; fixes the divergence from low SOC under fast charge).

    Raises
    ------
    TypeError, ValueError
        A bad argument, named in the message.

    Examples
    --------
    >>> model = DFN("paper")
    >>> ukf = UKF(model, initial_state=model.initial_state(soc=0.4))
    >>> est = ukf.step(Measurement(voltage=3.9, current=67.0, temperature=298.15), dt=1.0)
    """

    kind = "UKF"

    def __init__(
        self,
        model: DFN,
        initial_state: State | None = None,
        *,
        sensor: Sensor | None = None,
        soc_std0: float = 0.2,
        temperature_std0: float = 1.0,
        ce_rel_std0: float = 0.01,
        particle_rel_std0: float = 2e-3,
        process_soc_std: float = 2e-5,
        process_rel_std: float = 1e-5,
        model_error_std: Mapping[str, float] | None = None,
        n_directions: int = 2,
        interval: float = 3.0**0.5,
        max_iterations: int = 5,
        iterate_tol: float = 0.5,
        domain: str = "shrink",
    ) -> None:
        self.domain = choice("domain", domain, ("shrink", "truncate"))
        self.n_directions = integer("n_directions", n_directions, lo=0, hi=64)
        self.interval = real("interval", interval, lo=0.0, lo_open=True, hi=10.0)
        self.max_iterations = integer("max_iterations", max_iterations, lo=1)
        self.iterate_tol = real("iterate_tol", iterate_tol, lo=0.0, lo_open=True)
        self._probe: np.ndarray | None = None
        self._sig = None
        super().__init__(
            model,
            initial_state,
            sensor=sensor,
            soc_std0=soc_std0,
            temperature_std0=temperature_std0,
            ce_rel_std0=ce_rel_std0,
            particle_rel_std0=particle_rel_std0,
            process_soc_std=process_soc_std,
            process_rel_std=process_rel_std,
            model_error_std=model_error_std,
        )

    # ----------------------------------------------------------------- subspace
    def _directions(self, P: np.ndarray) -> np.ndarray:
        """``E`` (``nx`` x ``r``) with ``P - E E^T`` positive semi-definite and without
        variance along the probes (SOC, voltage, leading scaled eigenvectors); the LU of
        ``A22`` at the estimate must be current (for the voltage row)."""
        cols = []
        P = P.copy()
        ref = max(float(np.trace(P)), 1e-300)

        def deflate(c: np.ndarray) -> None:
            pc = P @ c
            g = float(c @ pc)
            if g > 1e-14 * ref * float(c @ c) and g > 0.0:
                e = pc / np.sqrt(g)
                cols.append(e)
                P[...] -= np.outer(e, e)

        deflate(self._c_soc)
        deflate(self._rows(self._Cy[:1], self._Dzy[:1])[0])
        k = self.n_directions
        if k:
            s = self._scale
            A = P / np.outer(s, s)
            Q = self._probe
            if Q is None or Q.shape[1] != k:
                Q = np.zeros((A.shape[0], k))
                Q[np.argsort(np.diag(A))[::-1][:k], np.arange(k)] = 1.0
            Q, _ = np.linalg.qr(A @ Q)  # one subspace iteration per cycle (warm start)
            self._probe = Q
            for j in range(k):
                deflate(Q[:, j] / s)
        return np.column_stack(cols) if cols else np.zeros((P.shape[0], 0))

    def _reach(self, st: State, e: np.ndarray, dz: np.ndarray, sg: float) -> float:
        """The domain's bound along ``sg e`` in the units of ``t``: the largest ``t <=
        interval`` (to 1 %) with ``st + sg t e`` inside it (0 below 1e-3)."""

        def fits(t: float) -> bool:
            try:
                self._point_start(st, sg * t * e, sg * t * dz)
                return True
            except (ValueError, ModelError):
                return False

        hi, t = self.interval, 0.6 * self.interval
        while not fits(t):
            hi, t = t, 0.6 * t
            if t < 1e-3:
                return 0.0
        lo = t
        while hi - lo > 0.01 * lo:
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if fits(mid) else (lo, mid)
        return lo

    def _point_start(self, st: State, dx: np.ndarray, dz: np.ndarray) -> State:
        """The history-free start ``(x + dx, z + dz)`` of a sigma point's step (``ValueError``
        outside the model's domain)."""
        m = self.model
        x = st.x + dx
        z = st.z + dz
        self._check_domain(x, z)
        x.setflags(write=False)
        z.setflags(write=False)
        return m._trusted(State(st.time, st.current, x, z, signature=m.signature))

    # ----------------------------------------------------------------- cycle
    def _predict(self, current: float, dt: float) -> None:
        run_steps(self._predict_steps(current, dt), self.model, current, dt)

    def _predict_steps(self, current: float, dt: float) -> PredictSteps:
        """The prediction as a generator of its model steps (so that N filters can have
        theirs done in one batched call, :class:`~battery_env.estimation.BatchUKF`).

        Yields lists of start States, every one to be stepped by ``model.step(s, current,
        dt)``; is sent, per start, the ``(State, Outputs)`` of that step or the exception it
        raised (:func:`run_steps` does this with the single model). The first list is the
        central point and the first sigma point of every side (a failed central step may
        instead be thrown in, ``generator.throw``: it is raised, the sigma points are not
        needed); later ones are the sigma points whose step failed, at their shrunk
        intervals. The steps are independent of each other (history-free starts), so their
        order does not change a result; an error that is not a sigma point's domain or model
        error (or the central point's, any) is raised as the sequential filter would: the
        first one in direction and side order.
        """
        m = self.model
        nx = m.nx
        if self._sig is not None:  # two predictions in a row: make the mean the estimate
            x_mean, z_mean = self._sig[3], self._sig[4]
            self._sig = None
            self._state = self._consistent(x_mean, z_mean, self._state.current, self._state.time)
        st, P = self._state, self._P
        E = self._directions(P)
        dZ = self._dz(E) if E.shape[1] else np.zeros((m.nz, 0))  # z guesses (LU at st)
        P_perp = P - E @ E.T
        r = E.shape[1]

        def first_fit(j: int, side: int, t: float) -> tuple[float, State | None]:
            # each side's interval shrinks on its own to fit the domain
            sg = (1.0, -1.0)[side]
            while t >= 1e-3:
                try:
                    return t, self._point_start(st, sg * t * E[:, j], sg * t * dZ[:, j])
                except (ValueError, ModelError):
                    t *= 0.6
            return 0.0, None

        ts = [[0.0, 0.0] for _ in range(r)]
        pts: list[list[np.ndarray | None]] = [[None, None] for _ in range(r)]
        pending: dict[tuple[int, int], State] = {}  # (direction, side) -> its start
        h = self.interval
        edges = [(math.inf, math.inf)] * r  # per direction, the domain's (+, -) bounds in t
        for j in range(r):
            for side in (0, 1):
                ts[j][side], s = first_fit(j, side, h)
                if s is not None:
                    pending[(j, side)] = s
            if self.domain == "truncate" and min(ts[j]) < h:
                edges[j] = tuple(
                    self._reach(st, E[:, j], dZ[:, j], sg) if ts[j][k] < h else math.inf
                    for k, sg in enumerate((1.0, -1.0))
                )
        res = yield [st, *pending.values()]
        if isinstance(res[0], BaseException):
            raise res[0]
        s0, out0 = res[0]
        res = res[1:]
        fatal: tuple[tuple[int, int], BaseException] | None = None
        while True:
            again: dict[tuple[int, int], State] = {}
            for key, r_k in zip(pending, res, strict=True):
                j, side = key
                if not isinstance(r_k, BaseException):
                    s1, out = r_k
                    y1 = np.array([getattr(out, n) for n in self._y_names])
                    pts[j][side] = np.concatenate((s1.x, s1.z, y1))
                elif isinstance(r_k, ValueError | ModelError):
                    ts[j][side], s = first_fit(j, side, ts[j][side] * 0.6)
                    if s is not None:
                        again[key] = s
                elif fatal is None or key < fatal[0]:
                    fatal = (key, r_k)
            if fatal is not None:  # the sequential filter meets it after the earlier points
                again = {k: s for k, s in again.items() if k < fatal[0]}
                if not again:
                    raise fatal[1]
            if not again:
                break
            pending = again
            res = yield list(pending.values())
        y0 = np.array([getattr(out0, n) for n in self._y_names])
        zeta0 = np.concatenate([s0.x, s0.z, y0])
        mean = zeta0.copy()
        S = []
        hs = []
        for j in range(r):
            hs.append(tuple(ts[j]))
            a, b = _quadratic(zeta0, pts[j][0], pts[j][1], ts[j][0], ts[j][1])
            if a is None:  # no sigma point fits in the domain: this direction is linear
                P_perp += np.outer(E[:, j], E[:, j])
                continue
            cut = b is not None and edges[j] != (math.inf, math.inf)
            mom = _truncated_moments(edges[j][1], edges[j][0]) if cut else None
            if mom is not None:
                # the quadratic's moments over the prior restricted to the domain
                m1, m2, m3, m4 = mom
                c11, c12, c22 = m2 - m1 * m1, m3 - m1 * m2, m4 - m2 * m2
                if c11 > 0.0:
                    mean += a * m1 + b * m2
                    l11 = math.sqrt(c11)
                    l21 = c12 / l11
                    S.append(l11 * a + l21 * b)
                    S.append(math.sqrt(max(c22 - l21 * l21, 0.0)) * b)
                    continue
            S.append(a)
            if b is not None:
                mean += b
                tp, tm = ts[j]  # the fourth moment of the three-point set, minus one
                S.append(np.sqrt(max(tp * tp - tp * tm + tm * tm - 1.0, 0.0)) * b)
        nz = m.nz
        S = np.column_stack(S) if S else np.zeros((zeta0.size, 0))
        Sx, Sy = S[:nx], S[nx + nz :]
        # the residual through the exact step sensitivity at the central point
        s0 = m._trusted(State(s0.time, s0.current, s0.x, s0.z, signature=m.signature))
        F, G = self._step_linearization(s0, dt)
        self.last_sensitivity = F
        self._var_i = self._current_var(current)
        FPF = self._project(F @ P_perp @ F.T + self._process_noise(G, self._var_i, dt))
        x_mean, z_mean, y_mean = mean[:nx], mean[nx : nx + nz], mean[nx + nz :]
        # H at the central point (its LU of A22 is current: the update's z guesses use it)
        H = self._rows(self._Cy, self._Dzy)
        FH = FPF @ H.T
        self._P = self._project(Sx @ Sx.T + FPF)
        self._sig = (Sx @ Sy.T + FH, Sy @ Sy.T + H @ FH, y_mean, x_mean, z_mean)
        self._state = s0
        self._y_pred = y_mean
        self.sigma_intervals = hs  # the (+, -) intervals per direction (0: no point)

    def _update(self, y: np.ndarray) -> StateEstimate:
        if self._sig is None:
            return self._ekf_update(y, self.max_iterations, self.iterate_tol)
        Pxy, Pyy, y_mean, x_mean, _ = self._sig
        self._sig = None
        s0, P = self._state, self._P  # the central point (consistent) and the prior
        Pyy = Pyy + self._meas_cov(self._var_i)
        K = self._project_cols(Pxy @ _inv_small(Pyy))
        self.last_innovation = y - y_mean
        self.last_innovation_cov = Pyy
        corr = K @ (y - y_mean)
        step = x_mean + corr - s0.x  # from the central point, whose LU is current
        dz = self._dz(step)
        frac = 1.0
        for _ in range(12):
            try:
                new = self._consistent(s0.x + frac * step, s0.z + frac * dz, s0.current, s0.time)
                break
            except (ValueError, RuntimeError):
                frac *= 0.5
        else:
            new, frac = s0, 0.0
            self._consistent(s0.x, s0.z, s0.current, s0.time)
        # a rescued (shortened) step is not the Kalman correction: keep the prior covariance
        Kf = K if frac == 1.0 else 0.0 * K  # P - Kf Pxy^T - Pxy Kf^T + Kf Pyy Kf^T
        KP = Kf @ Pxy.T
        self._P = self._project(P - KP - KP.T + Kf @ Pyy @ Kf.T)
        self._state = new
        self._y_pred = None
        return self._finish()
