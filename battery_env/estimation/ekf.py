r"""Extended Kalman filter on the DFN itself (full electrochemical state from V, I and T).

The filter's state is the model's vector of differential unknowns ``x`` (electrolyte
concentrations, particle unknowns, temperature); the algebraic unknowns ``z`` (potentials,
pore-wall fluxes) are never estimated independently: they are re-solved from
``g(x, z, I) = 0`` by the model, so every estimate is a consistent model :class:`State`.

Equations
---------
The model is the semi-explicit DAE ``dx/dt = f(x, z, I)``, ``0 = g(x, z, I)``, advanced
by :meth:`DFN.step`. The filter keeps its states free of BDF2 history, so the model's step
from an estimate is one backward-Euler step of length ``h`` (BDF2 with history would make
``x_{k+1}`` depend on ``x_{k-1}`` too, which the filter does not carry)::

    x1 = x0 + h f(x1, z1, I),    0 = g(x1, z1, I).

Differentiating both equations with respect to ``x0`` at the new point (``A11 = f_x``,
``A12 = f_z``, ``A21 = g_x``, ``A22 = g_z``, all at ``(x1, z1, I)``, from
:meth:`DFN.linearize`) gives ``dz1/dx1 = -A22^{-1} A21`` and the exact step sensitivity

    F = dx1/dx0 = (I - h (A11 - A12 A22^{-1} A21))^{-1},

and likewise ``G = dx1/dI = F h (B1 - A12 A22^{-1} B2)``. Prediction: the mean by
``model.step`` (the nonlinear step, not its linearisation), the covariance by
``P <- F P F^T + Q``, with ``Q = G G^T sigma_I^2 + h Q_c`` (current-sensor noise through
the step, plus a small model-error random walk ``Q_c`` along the SOC direction and on every
unknown).

Measurement update on ``y = [V]`` (``[V, T]`` for a thermal model): with the output map of
:meth:`DFN.output_linearization`, ``y ~ y0 + Cx dx + Cz dz``, the sensitivity to ``x`` on
the algebraic manifold is ``H = Cx + Cz dz/dx = Cx - Cz A22^{-1} A21``. The gain is the
usual ``K = P H^T (H P H^T + R)^{-1}`` with ``R`` from the :class:`Sensor` (voltage noise,
quantisation ``step^2 / 12``, and the instantaneous effect of the current noise on ``V``).
The current sensor's offset and gain error are unknown to the filter and enter its noise
variance, ``sigma_I^2 = (sigma_rel |I| + sigma_abs)^2 + offset^2 + (gain I)^2 + step^2/12``
(a bias treated as white noise: over 300 s at the default 0.1 A/m^2 offset it moves the
paper cell's SOC by 1.2e-4, far below the filter's SOC standard deviation).

The update is iterated (Gauss-Newton on the measurement equation, the iterated EKF of
Bell and Cathey) while the outputs predicted at the corrected state differ from their
linear prediction by more than ``iterate_tol`` measurement standard deviations: from a
20 % SOC error a single linear update over- or undershoots (the OCV is curved) and leaves a
covariance that claims 12-sigma confidence in a wrong SOC; iterated, the reported
``soc_std`` bounds the actual error (tests/test_estimation.py).

Lithium conservation. The total lithium is linear in ``x``, ``n_Li = w . x`` with weights
``eps dx`` on the electrolyte cells and ``w_e eps_s dx_e`` on the particle unknowns (the
quadrature of :meth:`DFN.lithium_inventory`). The model's step conserves it, so ``w^T F =
w^T``. The filter makes conservation a constraint: with the projector ``Pi = I - w w^T /
(w^T w)`` onto ``{dx : w . dx = 0}``, the initial covariance and ``Q`` are projected
(``Pi P Pi^T``), and the correction is ``dx = Pi K nu``; the covariance is updated in
Joseph form with the projected gain, ``P <- (I - Pi K H) P (I - Pi K H)^T + Pi K R K^T
Pi^T``. Then ``w^T P = 0`` stays true and the total is unchanged by every update (to
round-off). A correction that would leave the model's domain is halved until it does not.

After the correction, ``z`` is re-solved at the corrected ``x`` by Newton on ``g`` (with
``A22`` from :meth:`DFN.linearize`, starting from the linear prediction ``z + dz/dx dx``),
so the estimate is a State the model accepts (:meth:`DFN.check_state`).

Limitation: the EKF is local. Where the measured voltage is not monotonic in SOC (the
paper cell 1 s into a 1C charge: 3.940, 3.932, 3.924, 3.921, 3.924 V at SOC 0.25 ... 0.45)
a guess on the wrong side locks onto the wrong branch with an over-confident covariance
(true 0.5, guess 0.3: error -0.36 after 300 s; tests/test_estimation.py, an xfail). The
BMS start at rest avoids it (the rest voltage is monotonic), as does a sigma-point filter.

References
----------
G. L. Plett, "Extended Kalman filtering for battery management systems of LiPB-based HEV
battery packs, part 3", J. Power Sources 134 (2004) 277-292 (the EKF for a BMS).
D. Simon and T. L. Chia, "Kalman filtering with state equality constraints", IEEE Trans.
Aerosp. Electron. Syst. 38 (2002) 128-136 (projection of the estimate onto a constraint).
B. M. Bell and F. W. Cathey, "The iterated Kalman filter update as a Gauss-Newton method",
IEEE Trans. Autom. Control 38 (1993) 294-297.
R. Klein et al., "Electrochemical model based observer design for a lithium-ion battery",
IEEE Trans. Control Syst. Technol. 21 (2013) 289-301 (observers on the DFN DAE).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg import lu_factor, lu_solve

from .._checks import ArgumentTypeError, integer, real, single_threaded_blas
from ..model.dfn import DFN
from ..model.state import State
from .sensors import Measurement, Sensor

__all__ = ["EKF", "EKFEstimate"]


@dataclass(frozen=True)
class EKFEstimate:
    """What the filter knows after an update.

    Attributes
    ----------
    state : State
        The estimated model state (consistent: ``z`` solves ``g(x, z, I) = 0``).
    covariance : ndarray
        Covariance of the estimated ``x`` (``nx`` x ``nx``).
    soc, soc_std : float
        Estimated state of charge and its standard deviation.
    outputs : dict
        Estimated value of each constrained output (``eta_sr``, ``ce_x0``, ``ce_xL``, the
        ``theta_*`` faces, ``temperature``) and ``voltage``.
    output_std : dict
        Standard deviation of each of those outputs, ``sqrt(h P h^T)`` with ``h`` the row of
        ``Cx + Cz dz/dx``.
    """

    state: State
    covariance: np.ndarray
    soc: float
    soc_std: float
    outputs: dict
    output_std: dict


class EKF:
    """Extended Kalman filter on a :class:`~battery_env.model.DFN` (see the module docstring).

    Parameters
    ----------
    model : DFN
        The estimator's model of the cell.
    initial_state : State, optional
        The initial guess. Default: none; the first :meth:`step` then starts the filter as a
        BMS would, from the measured voltage taken as the rest voltage
        (``model.initial_state(ocv=V, T0=T)``), without a prediction.
    sensor : Sensor, optional
        The noise model the filter assumes (default ``Sensor()``).
    soc_std0 : float
        Initial standard deviation of the SOC [-] (default 0.2: a 20 % SOC error is 1 sigma).
    temperature_std0 : float
        Initial standard deviation of the temperature [K] (default 1).
    ce_rel_std0 : float
        Initial relative standard deviation of each electrolyte concentration (default 0.01).
    particle_rel_std0 : float
        Initial standard deviation of each particle unknown relative to the electrode's
        maximum concentration, independent from cell to cell (default 0.002).
    process_soc_std : float
        Model-error random walk of the SOC [1/sqrt(s)] (default 2e-5).
    process_rel_std : float
        Model-error random walk of every unknown, relative to its scale [1/sqrt(s)]
        (default 1e-5).
    max_iterations : int
        Most Gauss-Newton iterations of the measurement update (iterated EKF; 1 = the plain
        EKF). Default 5.
    iterate_tol : float
        The update is iterated (relinearised at the corrected state) while the measured
        outputs predicted there differ from their linear prediction by more than this many
        measurement standard deviations (default 0.5). Near the truth one linear update is
        exact enough and no iteration happens; from a wrong SOC (a 20 % error moves the
        voltage by tens of mV) the plain EKF would overshoot and leave an over-confident
        covariance.

    Raises
    ------
    TypeError, ValueError
        A bad argument, named in the message.

    Examples
    --------
    >>> model = DFN("paper")
    >>> ekf = EKF(model, initial_state=model.initial_state(soc=0.4))
    >>> est = ekf.step(Measurement(voltage=3.9, current=67.0, temperature=298.15), dt=1.0)
    """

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
        max_iterations: int = 5,
        iterate_tol: float = 0.5,
    ) -> None:
        if not isinstance(model, DFN):
            raise ArgumentTypeError(f"model must be a DFN, got {type(model).__name__}")
        if sensor is None:
            sensor = Sensor()
        if not isinstance(sensor, Sensor):
            raise ArgumentTypeError(f"sensor must be a Sensor, got {type(sensor).__name__}")
        self.model = model
        self.sensor = sensor
        self.soc_std0 = real("soc_std0", soc_std0, lo=0.0)
        self.temperature_std0 = real("temperature_std0", temperature_std0, lo=0.0)
        self.ce_rel_std0 = real("ce_rel_std0", ce_rel_std0, lo=0.0)
        self.particle_rel_std0 = real("particle_rel_std0", particle_rel_std0, lo=0.0)
        self.process_soc_std = real("process_soc_std", process_soc_std, lo=0.0)
        self.process_rel_std = real("process_rel_std", process_rel_std, lo=0.0)
        self.max_iterations = integer("max_iterations", max_iterations, lo=1)
        self.iterate_tol = real("iterate_tol", iterate_tol, lo=0.0, lo_open=True)
        m = model
        N, Ne, nr = m.N, m.Ne, m.nr
        p = m.params
        # lithium weights: n_Li = w . x (the quadrature of DFN.lithium_inventory)
        eps_s = np.where(m.is_n, p.eps_s_n, p.eps_s_p)
        w = np.zeros(m.nx)
        w[:N] = m.eps * m.dx
        w[N : N + Ne * nr] = (m.w_e * (eps_s * m.dx_e)[:, None]).ravel()
        self.lithium_weights = w
        self._w_unit = w / np.linalg.norm(w)
        self._Pi = np.eye(m.nx) - np.outer(self._w_unit, self._w_unit)
        scale = np.ones(m.nx)
        scale[:N] = p.c_e0
        scale[N : N + Ne * nr] = np.repeat(m.cmax_e, nr)
        self._scale = scale
        self._Qc = np.diag((self.process_rel_std * scale) ** 2)
        self._Qc[-1, -1] = self.process_rel_std**2 if m.thermal else 0.0
        self._names = ("eta_sr", "ce_x0", "ce_xL", *m.layout.theta_faces, "temperature")
        self._y_names = ("voltage", "temperature") if m.thermal else ("voltage",)
        self._state: State | None = None
        self._P: np.ndarray | None = None
        self._dzdx: np.ndarray | None = None
        self._estimate: EKFEstimate | None = None
        if initial_state is not None:
            self._start(m.check_state(initial_state, "initial_state"))

    # ----------------------------------------------------------------- construction
    def _soc_direction(self, state: State) -> np.ndarray:
        """``dx/dSOC`` along rest states (lithium moved between the electrodes)."""
        m = self.model
        soc = float(m.outputs(state).soc)
        lo, hi = m.soc_window
        d = 1e-3
        a, b = max(lo, soc - d), min(hi, soc + d)
        xa = m.initial_state(soc=a, T0=float(state.x[-1])).x
        xb = m.initial_state(soc=b, T0=float(state.x[-1])).x
        v = (xb - xa) / (b - a)
        v[: m.N] = 0.0
        return v

    def _start(self, state: State) -> None:
        m = self.model
        v = self._soc_direction(state)
        self._v_soc = v
        sd = np.zeros(m.nx)
        sd[: m.N] = self.ce_rel_std0 * m.params.c_e0
        sd[m.N : -1] = self.particle_rel_std0 * self._scale[m.N : -1]
        sd[-1] = self.temperature_std0 if m.thermal else 0.0
        P = self.soc_std0**2 * np.outer(v, v) + np.diag(sd**2)
        self._P = self._project(P)
        self._state = self._consistent(state.x, state.z, state.current, state.time)
        self._finish()

    def _project(self, P: np.ndarray) -> np.ndarray:
        """``Pi P Pi^T``, symmetrised (as rank-one corrections: O(nx^2))."""
        u = self._w_unit
        Pu = P @ u
        P = P - np.outer(u, Pu) - np.outer(Pu, u) + (u @ Pu) * np.outer(u, u)
        return 0.5 * (P + P.T)

    def _consistent(self, x, z, current: float, time: float) -> State:
        """A history-free State at ``x`` with ``z`` re-solved from ``g(x, z, I) = 0``.

        Also stores ``dz/dx = -A22^{-1} A21`` at the solution. Raises ``ValueError`` (from
        :meth:`DFN.check_state`) when ``x`` is outside the model's domain.
        """
        m = self.model
        x = np.array(x, dtype=float)
        x.setflags(write=False)
        z = np.array(z, dtype=float)
        zscale = 1.0 + np.abs(z)
        for _ in range(8):
            z.setflags(write=False)
            st = State(float(time), float(current), x, z, signature=m.signature)
            lin = m.linearize(st, sparse=False)
            lu = lu_factor(lin.A22, check_finite=False)
            dz = lu_solve(lu, lin.g0, check_finite=False)
            if np.max(np.abs(dz) / zscale) < 1e-12:
                break
            z = z - dz
        else:
            raise RuntimeError("EKF: z did not converge at the corrected x")
        self._lin = lin
        self._dzdx = -lu_solve(lu, lin.A21, check_finite=False)
        return st

    # ----------------------------------------------------------------- filter
    @property
    def started(self) -> bool:
        """Whether the filter has an estimate (after ``initial_state`` or a first step)."""
        return self._state is not None

    @property
    def estimate(self) -> EKFEstimate:
        """The current :class:`EKFEstimate` (``ValueError`` before the first measurement)."""
        if self._estimate is None:
            raise ValueError("EKF: no estimate yet (give initial_state or call step first)")
        return self._estimate

    def predict(self, current: float, dt: float = 1.0) -> None:
        """Advance the estimate by ``dt`` s at the (measured) ``current`` [A/m^2]."""
        current = real("current", current)
        dt = real("dt", dt, lo=0.0, lo_open=True)
        if self._state is None:
            raise ValueError("EKF: predict before the filter has started (no initial state)")
        with single_threaded_blas():
            self._predict(current, dt)

    def _predict(self, current: float, dt: float) -> None:
        m = self.model
        s1, _ = m.step(self._state, current, dt)
        lin = m.linearize(s1, sparse=False)
        A22i = lu_solve(
            lu_factor(lin.A22, check_finite=False),
            np.column_stack([lin.A21, lin.B2]),
            check_finite=False,
        )
        dzdx, dzdI = -A22i[:, :-1], -A22i[:, -1]
        h = dt
        M = np.eye(m.nx) - h * (lin.A11 + lin.A12 @ dzdx)
        rhs = np.column_stack([np.eye(m.nx), h * (lin.B1 + lin.A12 @ dzdI)])
        FG = lu_solve(lu_factor(M, check_finite=False), rhs, check_finite=False)
        F, G = FG[:, :-1], FG[:, -1]
        self.last_sensitivity = F
        s = self.sensor
        var_i = s.current_std(current) ** 2 + s.current_offset**2
        var_i += (s.current_gain_error * current) ** 2 + s.i_step**2 / 12
        self._var_i = var_i
        Q = var_i * np.outer(G, G) + h * (self.process_soc_std**2 * np.outer(self._v_soc,
                                                                           self._v_soc)
                                          + self._Qc)  # fmt: skip
        self._P = self._project(F @ self._P @ F.T + Q)
        x1 = np.array(s1.x)  # drop BDF2 history: the next step is backward Euler again
        x1.setflags(write=False)
        self._state = State(s1.time, s1.current, x1, s1.z, signature=m.signature)
        self._lin, self._dzdx, self._dzdI = lin, dzdx, dzdI

    def update(self, measurement: Measurement) -> EKFEstimate:
        """Correct the estimate with a measured voltage (and temperature if thermal)."""
        if not isinstance(measurement, Measurement):
            raise ArgumentTypeError(
                f"measurement must be a Measurement, got {type(measurement).__name__}"
            )
        if self._state is None:
            raise ValueError("EKF: update before the filter has started (no initial state)")
        with single_threaded_blas():
            return self._update(measurement)

    def _update(self, measurement: Measurement) -> EKFEstimate:
        m, s = self.model, self.sensor
        st = self._state
        y = np.array([real("measurement.voltage", measurement.voltage)]
                     + ([real("measurement.temperature", measurement.temperature)]
                        if m.thermal else []))  # fmt: skip
        ol = m.output_linearization(st, names=self._y_names)
        dv_di = float(ol.D[0] + ol.Cz[0] @ self._dzdI)
        R = np.diag([s.sigma_v**2 + s.v_step**2 / 12 + dv_di**2 * self._var_i]
                    + ([s.sigma_t**2 + s.t_step**2 / 12] if m.thermal else []))  # fmt: skip
        P = self._P
        x_pred = st.x
        xi, dzdx = st, self._dzdx
        self.last_innovation = y - ol.y0
        for _ in range(self.max_iterations):
            # iterated EKF (Gauss-Newton on the measurement): relinearise at the iterate xi
            H = ol.Cx + ol.Cz @ dzdx
            PHt = P @ H.T
            S = H @ PHt + R
            K = self._Pi @ np.linalg.solve(S, PHt.T).T
            nu = y - ol.y0 - H @ (x_pred - xi.x)
            target = x_pred + K @ nu
            step = target - xi.x
            frac = 1.0
            for _ in range(12):
                try:
                    new = self._consistent(
                        xi.x + frac * step, xi.z + dzdx @ (frac * step), st.current, st.time
                    )
                    break
                except (ValueError, RuntimeError):
                    frac *= 0.5
            else:
                new, frac = xi, 0.0
                self._consistent(xi.x, xi.z, st.current, st.time)
            y_lin = ol.y0 + H @ (new.x - xi.x)  # the linear model's prediction at new
            xi, dzdx = new, self._dzdx
            ol = m.output_linearization(xi, names=self._y_names)
            lin_err = np.max(np.abs(ol.y0 - y_lin) / np.sqrt(np.diag(R)))
            if lin_err < self.iterate_tol or frac == 0.0:
                break
        # Joseph form (I - K H) P (I - K H)^T + K R K^T, expanded: rank-m terms, O(nx^2 m)
        KHP = K @ PHt.T
        self._P = self._project(P - KHP - KHP.T + K @ S @ K.T)
        self._state = xi
        return self._finish()

    def step(self, measurement: Measurement, dt: float = 1.0) -> EKFEstimate:
        """One filter cycle: predict over ``dt`` at the measured current, then update.

        On the first call of a filter made without ``initial_state`` the estimate starts
        from the measurement instead (rest-voltage inversion, see the class docstring).
        """
        if not isinstance(measurement, Measurement):
            raise ArgumentTypeError(
                f"measurement must be a Measurement, got {type(measurement).__name__}"
            )
        if self._state is None:
            m = self.model
            T0 = real("measurement.temperature", measurement.temperature) if m.thermal else None
            st = m.initial_state(ocv=real("measurement.voltage", measurement.voltage), T0=T0)
            self._start(st)
            return self._estimate
        current = real("measurement.current", measurement.current)
        dt = real("dt", dt, lo=0.0, lo_open=True)
        with single_threaded_blas():
            self._predict(current, dt)
            return self._update(measurement)

    def _finish(self) -> EKFEstimate:
        m = self.model
        st = self._state
        names = (*self._names, "soc", "voltage")
        ol = m.output_linearization(st, names=names)
        H = ol.Cx + ol.Cz @ self._dzdx
        std = np.sqrt(np.maximum(((H @ self._P) * H).sum(axis=1), 0.0))
        vals = dict(zip(names, ol.y0.tolist(), strict=True))
        sd = dict(zip(names, std.tolist(), strict=True))
        soc, soc_std = vals.pop("soc"), sd.pop("soc")
        self._estimate = EKFEstimate(st, self._P.copy(), soc, soc_std, vals, sd)
        return self._estimate
