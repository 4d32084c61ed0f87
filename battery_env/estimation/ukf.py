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
leading eigenvectors of the scaled remaining covariance (found by two subspace iterations
warm-started from the previous cycle's; scale: ``c_e0`` for the electrolyte, ``c_max`` for
the particles). Default ``r`` = 2 + 2: 9 model steps per update.

Prediction (the central-difference / Stirling-interpolation form of Norgaard et al., which
keeps the covariance positive semi-definite for any interval): with interval ``h_j``
(default ``sqrt(3)``, the Gaussian optimum) the ``2 r + 1`` points ``x, x +- h_j e_j`` are
advanced by ``model.step`` (backward Euler from a history-free state, as in the EKF) to
``chi_0, chi_j+-``, each with its measured outputs ``y = [V, T]`` from the same step. With
``zeta = [chi; y]``::

    mean   = zeta_0 + sum_j (zeta_j+ + zeta_j- - 2 zeta_0) / (2 h_j^2)
    S1_j   = (zeta_j+ - zeta_j-) / (2 h_j)
    S2_j   = sqrt(h_j^2 - 1) / (2 h_j^2) (zeta_j+ + zeta_j- - 2 zeta_0)
    P_zeta = sum_j S1_j S1_j^T + S2_j S2_j^T

The residual ``P_perp`` (small: the particle and electrolyte profiles' own uncertainty,
which diffusion damps) goes through the exact step sensitivity ``F`` of the EKF at the
central point, and the current noise ``Q = G G^T sigma_I^2 + h Q_c`` as in the EKF. A
sigma point that would leave the model's domain (or whose step fails) shrinks its
direction's interval ``h_j`` (by 0.6, down to 1e-3: then the direction joins the residual).

Update: ``P_xy = Sx Sy^T + (F P_perp F^T + Q) H^T``, ``P_yy = Sy Sy^T + H (F P_perp F^T +
Q) H^T + R`` (``H`` at the predicted mean), ``K = Pi P_xy P_yy^{-1}``, ``x = mean + K (y -
y_mean)``, ``P <- P - K P_yy K^T``. No relinearisation of the voltage at one point: the
sigma points see the voltage over the whole SOC spread, which is what lets the filter leave
the wrong branch of a non-monotonic voltage (tests/test_estimation.py).

Lithium conservation: every direction ``e_j`` is ``P c`` with ``w^T P = 0``, so all sigma
points hold the estimate's lithium; the model's step conserves it; the mean is an affine
combination of them; the gain is projected (``Pi K``) as in the EKF. The estimate keeps
its total lithium to round-off. After the correction, ``z`` is re-solved (the estimate is a
consistent State), and the output standard deviations are ``sqrt(h P h^T)`` as for the EKF.
An :meth:`update` without a preceding :meth:`predict` (right after the start) is the
iterated EKF update.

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

import numpy as np

from .._checks import integer, real
from ..model.dfn import DFN
from ..model.errors import ModelError
from ..model.state import State
from .base import DFNFilter, StateEstimate
from .sensors import Sensor

__all__ = ["UKF"]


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
    n_directions : int
        Leading covariance directions with sigma points beyond the SOC and voltage ones
        (default 2: 2 (2 + 2) + 1 = 9 model steps per update).
    interval : float
        Sigma-point interval ``h`` in standard deviations (default ``sqrt(3)``); shrunk per
        direction where a point would leave the model's domain.
    max_iterations, iterate_tol
        Of the iterated EKF update used when :meth:`update` follows no :meth:`predict`.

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
        n_directions: int = 2,
        interval: float = 3.0**0.5,
        max_iterations: int = 5,
        iterate_tol: float = 0.5,
    ) -> None:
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
            for _ in range(2):
                Q, _ = np.linalg.qr(A @ Q)
            self._probe = Q
            for j in range(k):
                deflate(Q[:, j] / s)
        return np.column_stack(cols) if cols else np.zeros((P.shape[0], 0))

    def _point_step(self, st: State, dx, dz, current: float, dt: float):
        """``model.step`` from ``(x + dx, z + dz)`` (history-free): ``(x1, z1, y1)``."""
        m = self.model
        x = st.x + dx
        z = st.z + dz
        self._check_domain(x, z)
        x.setflags(write=False)
        z.setflags(write=False)
        s = m._trusted(State(st.time, st.current, x, z, signature=m.signature))
        s1, out = m.step(s, current, dt)
        return s1.x, s1.z, np.array([getattr(out, n) for n in self._y_names])

    # ----------------------------------------------------------------- cycle
    def _predict(self, current: float, dt: float) -> None:
        m = self.model
        nx = m.nx
        st, P = self._state, self._P
        E = self._directions(P)
        dZ = self._dz(E) if E.shape[1] else np.zeros((m.nz, 0))  # z guesses (LU at st)
        P_perp = P - E @ E.T
        s0, out0 = m.step(st, current, dt)
        y0 = np.array([getattr(out0, n) for n in self._y_names])
        zeta0 = np.concatenate([s0.x, s0.z, y0])
        mean = zeta0.copy()
        S = []
        hs = []
        for j in range(E.shape[1]):
            h = self.interval
            while h >= 1e-3:
                try:
                    pts = [
                        np.concatenate(self._point_step(st, sg * h * E[:, j], sg * h * dZ[:, j],
                                                        current, dt))
                        for sg in (1.0, -1.0)
                    ]  # fmt: skip
                    break
                except (ValueError, ModelError):
                    h *= 0.6
            else:  # no sigma point fits in the domain: this direction is linear
                P_perp += np.outer(E[:, j], E[:, j])
                hs.append(0.0)
                continue
            hs.append(h)
            second = pts[0] + pts[1] - 2.0 * zeta0
            mean += second / (2.0 * h * h)
            S.append((pts[0] - pts[1]) / (2.0 * h))
            if h > 1.0:
                S.append(np.sqrt(h * h - 1.0) / (2.0 * h * h) * second)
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
        try:
            new = self._consistent(x_mean, z_mean, s0.current, s0.time)
        except (ValueError, RuntimeError):  # the mean outside the domain: the central point
            new = self._consistent(s0.x, s0.z, s0.current, s0.time)
            y_mean = y0
        H = self._rows(self._Cy, self._Dzy)
        FH = FPF @ H.T
        self._P = self._project(Sx @ Sx.T + FPF)
        self._sig = (Sx @ Sy.T + FH, Sy @ Sy.T + H @ FH, y_mean)
        self._state = new
        self._y_pred = y_mean
        self.sigma_intervals = hs  # the interval used per direction (0: linear)

    def _update(self, y: np.ndarray) -> StateEstimate:
        if self._sig is None:
            return self._ekf_update(y, self.max_iterations, self.iterate_tol)
        Pxy, Pyy, y_mean = self._sig
        self._sig = None
        st, P = self._state, self._P
        Pyy = Pyy + self._meas_cov(self._var_i)
        K = self._project_cols(np.linalg.solve(Pyy, Pxy.T).T)
        self.last_innovation = y - y_mean
        step = K @ (y - y_mean)
        dz = self._dz(step)
        frac = 1.0
        for _ in range(12):
            try:
                new = self._consistent(st.x + frac * step, st.z + frac * dz, st.current, st.time)
                break
            except (ValueError, RuntimeError):
                frac *= 0.5
        else:
            new, frac = st, 0.0
            self._consistent(st.x, st.z, st.current, st.time)
        Kf = frac * K  # P - Kf Pxy^T - Pxy Kf^T + Kf Pyy Kf^T (= P - K Pyy K^T at frac 1)
        KP = Kf @ Pxy.T
        self._P = self._project(P - KP - KP.T + Kf @ Pyy @ Kf.T)
        self._state = new
        self._y_pred = None
        return self._finish()
