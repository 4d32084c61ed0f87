r"""What the DFN state estimators share: the estimate type, the lithium constraint, the
consistent re-solve of the algebraic unknowns and the exact step linearisation.

Both filters (:class:`~battery_env.estimation.EKF`, :class:`~battery_env.estimation.UKF`)
estimate the model's differential unknowns ``x`` and keep every estimate a consistent model
:class:`State` (``z`` re-solved from ``g(x, z, I) = 0``). The equations are in the module
docstrings of :mod:`~battery_env.estimation.ekf` (step Jacobian, lithium projection) and
:mod:`~battery_env.estimation.ukf` (sigma points in the dominant subspace).

Fast paths (the reason this module talks to the model's engine directly): the dense Jacobian
comes from the compiled kernel (``engine.dense_jacobian``), the small dense factorisations
from LAPACK (``getrf``/``getrs``, no SciPy wrappers), ``dz/dx = -A22^{-1} A21`` is only ever
applied (to a correction, or transposed to the few output rows) and never formed, and the
voltage/temperature rows of the output map are state-independent and built once.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from scipy.linalg.lapack import dgetrf, dgetrs

from .._checks import ArgumentTypeError, real, single_threaded_blas
from ..model.dfn import DFN
from ..model.state import State
from .sensors import Measurement, Sensor

__all__ = ["StateEstimate", "DFNFilter"]

#: the constrained outputs every estimate reports (plus the theta faces of the layout)
CONSTRAINED = ("eta_sr", "ce_x0", "ce_xL")


@dataclass(frozen=True)
class StateEstimate:
    """What a filter knows after an update (the same type for every estimator).

    Attributes
    ----------
    state : State
        The estimated model state (consistent: ``z`` solves ``g(x, z, I) = 0``).
    covariance : ndarray
        Covariance of the estimated ``x`` (``nx`` x ``nx``); ``w^T P = 0`` for the lithium
        weights ``w`` (no uncertainty in the total lithium).
    soc, soc_std : float
        Estimated state of charge and its standard deviation.
    outputs : dict
        Estimated value of each constrained output (``eta_sr``, ``ce_x0``, ``ce_xL``, the
        ``theta_*`` faces, ``temperature``) and ``voltage``.
    output_std : dict
        Standard deviation of each of those outputs, ``sqrt(h P h^T + sigma_model^2)`` with
        ``h`` the row of ``Cx + Cz dz/dx`` at the estimate (the output's sensitivity on the
        algebraic manifold) and ``sigma_model`` the filter's ``model_error_std`` of that
        output (zero unless given).
    """

    state: State
    covariance: np.ndarray
    soc: float
    soc_std: float
    outputs: dict
    output_std: dict


def _lu(a: np.ndarray):
    lu, piv, info = dgetrf(a, overwrite_a=False)
    if info != 0:
        raise np.linalg.LinAlgError(f"singular matrix (zero pivot {info})")
    return lu, piv


def _inv_small(S: np.ndarray) -> np.ndarray:
    """Inverse of the 1 x 1 or 2 x 2 innovation covariance (closed form), else LAPACK."""
    if S.shape == (1, 1):
        return 1.0 / S
    if S.shape == (2, 2):
        a, b, c, d = S[0, 0], S[0, 1], S[1, 0], S[1, 1]
        return np.array([[d, -b], [-c, a]]) / (a * d - b * c)
    return np.linalg.inv(S)


def _solve(lu, b: np.ndarray, trans: int = 0) -> np.ndarray:
    x, info = dgetrs(lu[0], lu[1], b, trans=trans)
    if info != 0:  # pragma: no cover - only on a malformed call
        raise np.linalg.LinAlgError(f"getrs failed ({info})")
    return x


class DFNFilter:
    """Base of the DFN state estimators (not used directly; see :class:`EKF`, :class:`UKF`).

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
    model_error_std : Mapping[str, float], optional
        Standard deviation ``sigma_model`` of the error of each named output (in its unit:
        V for ``eta_sr``, mol/m^3 for ``ce_*``, - for ``theta_*`` and ``soc``, K for
        ``temperature``) that the *model* makes even at the true state: the output error
        that uncertain parameters (diffusivities, reaction rates, capacity) cause, which no
        state covariance contains. It is added in quadrature to the state part of every
        reported standard deviation, ``output_std = sqrt(h P h^T + sigma_model^2)``, so a
        back-off of ``k`` output standard deviations covers both. It does not enter the
        filter's gain or covariance (the estimate itself is unchanged). Calibrate it offline
        on perturbed plants (:func:`~battery_env.estimation.model_error_std`; the
        benchmark's ``calibration`` in ``scripts/bench_estimation.py``), never on the runs
        it is judged on. Default none: ``output_std = sqrt(h P h^T)``.
    """

    #: name used in messages
    kind = "filter"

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
        if initial_state is not None:
            initial_state = model.check_state(initial_state, "initial_state")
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
        qc = (self.process_rel_std * scale) ** 2
        qc[-1] = self.process_rel_std**2 if m.thermal else 0.0
        self._qc = qc
        self._th_rows = None
        if m.pm_n.diagonal:  # surface stoichiometry = C0_e . P_e / cmax_e
            th = np.zeros((Ne, m.nx))
            for e in range(Ne):
                th[e, m.i_P[e]] = m.C0_e[e] / m.cmax_e[e]
            self._th_rows = th
        self._names = (*CONSTRAINED, *m.layout.theta_faces, "temperature")
        self._all_names = (*self._names, "soc", "voltage")
        self.model_error_std, self._var_model = self._check_model_error(model_error_std)
        self._y_names = ("voltage", "temperature") if m.thermal else ("voltage",)
        # the voltage, temperature and SOC rows of the output map do not depend on the state
        # (V = phi_s(L) - phi_s(0) + I dV/dI, T = x[-1], SOC linear in the particle unknowns):
        # built once, checked against output_linearization in the tests
        ref = m.initial_state(soc=float(np.mean(m.soc_window)))
        ol = m.output_linearization(ref, names=(*self._y_names, "soc"))
        ny = len(self._y_names)
        self._Cy, self._Dzy, self._Dy = ol.Cx[:ny].copy(), ol.Cz[:ny].copy(), ol.D[:ny].copy()
        self._c_soc = ol.Cx[ny].copy()
        self._y_pos = np.array([self._all_names.index(n) for n in self._y_names])
        self._state: State | None = None
        self._P: np.ndarray | None = None
        self._lu22 = None
        self._A21: np.ndarray | None = None
        self._y_pred: np.ndarray | None = None
        self._estimate: StateEstimate | None = None
        if initial_state is not None:
            self._start(initial_state)

    # ----------------------------------------------------------------- construction
    def _check_model_error(self, model_error_std) -> tuple[dict, np.ndarray | None]:
        """``model_error_std`` as a dict of finite floats ``>= 0`` over known output names,
        and their variances in ``_all_names`` order (``None`` when there are none)."""
        if model_error_std is None:
            return {}, None
        if not isinstance(model_error_std, Mapping):
            raise ArgumentTypeError(
                "model_error_std must be a mapping output name -> standard deviation, got "
                f"{type(model_error_std).__name__}"
            )
        unknown = [n for n in model_error_std if n not in self._all_names]
        if unknown:
            raise ValueError(
                f"model_error_std: unknown output(s) {unknown}; known: {list(self._all_names)}"
            )
        sd = {n: real(f"model_error_std[{n!r}]", v, lo=0.0) for n, v in model_error_std.items()}
        var = np.array([sd.get(n, 0.0) ** 2 for n in self._all_names])
        return sd, (var if np.any(var > 0.0) else None)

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
        self._state = st = self._consistent(state.x, state.z, state.current, state.time)
        self._dzdI = -_solve(self._lu22, m._d_dcurrent(st.z, st.current)[1])
        self._var_i = self._current_var(state.current)
        self._y_pred = None
        self._finish()

    def _project(self, P: np.ndarray) -> np.ndarray:
        """``Pi P Pi^T``, symmetrised (as rank-one corrections: O(nx^2))."""
        u = self._w_unit
        Pu = P @ u
        P = P - np.outer(u, Pu) - np.outer(Pu, u) + (u @ Pu) * np.outer(u, u)
        return 0.5 * (P + P.T)

    def _project_cols(self, K: np.ndarray) -> np.ndarray:
        """``Pi K`` (rank-one correction)."""
        u = self._w_unit
        return K - np.outer(u, u @ K)

    def _check_domain(self, x: np.ndarray, z: np.ndarray) -> None:
        """``ValueError`` unless ``(x, z)`` is finite and inside the model's domain (the
        checks of :meth:`DFN.check_state`: c_e > 0, T > 0, surface stoichiometries inside
        their OCP-fit windows)."""
        m = self.model
        lay = m.layout
        if not np.isfinite(x.sum() + z.sum()):  # finite iff every entry is
            raise ValueError(f"{self.kind}: non-finite state")
        if x[: m.N].min() <= 0.0 or x[-1] <= 0.0:
            raise ValueError(f"{self.kind}: c_e or T outside the domain")
        if self._th_rows is not None:  # Pade particle: theta_surf linear in x
            th = self._th_rows @ x
        else:
            th = lay.theta_surf(x, z)
        if np.any(th < lay.th_lo_e) or np.any(th > lay.th_hi_e):
            raise ValueError(f"{self.kind}: a surface stoichiometry outside its window")

    def _consistent(self, x, z, current: float, time: float) -> State:
        """A history-free State at ``x`` with ``z`` re-solved from ``g(x, z, I) = 0``.

        Newton on ``g`` from the guess ``z`` (a linear prediction, usually within 1e-6 of the
        solution, when one iteration suffices: the next would change ``z`` by the square of
        the scaled update). Keeps the LU of ``A22`` and ``A21`` at the solution for
        :meth:`_dz` and :meth:`_rows`. Raises ``ValueError`` when ``x`` (or the solution) is
        outside the model's domain, ``RuntimeError`` when Newton does not converge.
        """
        m = self.model
        nx = m.nx
        x = np.array(x, dtype=float)
        z = np.array(z, dtype=float)
        inv_scale = m.layout.inv_scale[nx:]
        eng = m._engine
        for _ in range(8):
            J, R = eng.dense_jacobian(x, z, current)
            try:
                lu = _lu(J[nx:, nx:])
            except np.linalg.LinAlgError:
                raise RuntimeError(f"{self.kind}: singular dg/dz at the corrected x") from None
            dz = _solve(lu, R[nx:])
            z -= dz
            err = np.max(np.abs(dz) * inv_scale)
            if not np.isfinite(err):
                raise RuntimeError(f"{self.kind}: z did not converge at the corrected x")
            if err < 1e-6:  # quadratic convergence: the remaining error is ~ err^2
                break
        else:
            raise RuntimeError(f"{self.kind}: z did not converge at the corrected x")
        self._check_domain(x, z)
        self._lu22, self._A21 = lu, J[nx:, :nx]
        x.setflags(write=False)
        z.setflags(write=False)
        # the arrays and the domain were checked above: mark it as the model's own state
        return m._trusted(State(float(time), float(current), x, z, signature=m.signature))

    def _dz(self, dx: np.ndarray) -> np.ndarray:
        """``dz/dx @ dx = -A22^{-1} A21 dx`` at the last consistent point."""
        return -_solve(self._lu22, self._A21 @ dx)

    def _rows(self, Cx: np.ndarray, Cz: np.ndarray) -> np.ndarray:
        """Output rows on the algebraic manifold, ``Cx + Cz dz/dx = Cx - (A22^{-T} Cz^T)^T
        A21``, at the last consistent point (a transposed solve with one column per row)."""
        u = _solve(self._lu22, np.ascontiguousarray(Cz.T), trans=1)
        return Cx - u.T @ self._A21

    def _step_linearization(self, s1: State, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """``F = dx1/dx0`` and ``G = dx1/dI`` of a backward-Euler step of length ``dt`` that
        ended in ``s1`` (the equations in :mod:`~battery_env.estimation.ekf`). Leaves the LU
        of ``A22`` at ``s1`` for :meth:`_rows` and stores ``dz/dI`` as ``self._dzdI``."""
        m = self.model
        nx = m.nx
        J, _ = m._engine.dense_jacobian(s1.x, s1.z, s1.current)
        A11, A12, A21, A22 = J[:nx, :nx], J[:nx, nx:], J[nx:, :nx], J[nx:, nx:]
        B1, B2 = m._d_dcurrent(s1.z, s1.current)
        lu = _lu(A22)
        X = _solve(lu, np.column_stack([A21, B2]))
        dzdx, dzdI = X[:, :nx], X[:, nx]  # minus dz/dx, minus dz/dI
        M = -dt * (A11 - A12 @ dzdx)
        M.flat[:: nx + 1] += 1.0
        luM = _lu(M)
        rhs = np.zeros((nx, nx + 1))
        rhs.flat[:: nx + 2] = 1.0
        rhs[:, nx] = dt * (B1 - A12 @ dzdI)
        FG = _solve(luM, rhs)
        self._lu22, self._A21, self._dzdI = lu, A21, -dzdI
        return FG[:, :nx], FG[:, nx]

    def _current_var(self, current: float) -> float:
        """Variance of the measured current around the true one, as the filter models it."""
        s = self.sensor
        var_i = s.current_std(current) ** 2 + s.current_offset**2
        return var_i + (s.current_gain_error * current) ** 2 + s.i_step**2 / 12

    def _process_noise(self, G: np.ndarray, var_i: float, dt: float) -> np.ndarray:
        """``Q = G G^T sigma_I^2 + h (sigma_soc^2 v v^T + Q_c)``."""
        v = self._v_soc
        Q = var_i * np.outer(G, G) + (dt * self.process_soc_std**2) * np.outer(v, v)
        Q.flat[:: self.model.nx + 1] += dt * self._qc
        return Q

    def _measurement(self, measurement: Measurement) -> np.ndarray:
        vals = [real("measurement.voltage", measurement.voltage)]
        if self.model.thermal:
            vals.append(real("measurement.temperature", measurement.temperature))
        return np.array(vals)

    def _meas_cov(self, var_i: float) -> np.ndarray:
        """``R``: voltage noise, quantisation, the instantaneous effect of the current noise
        on ``V`` (``dV/dI`` on the manifold at the predicted point) and temperature noise."""
        s = self.sensor
        dv_di = float(self._Dy[0] + self._Dzy[0] @ self._dzdI)
        r = [s.sigma_v**2 + s.v_step**2 / 12 + dv_di**2 * var_i]
        if self.model.thermal:
            r.append(s.sigma_t**2 + s.t_step**2 / 12)
        return np.diag(r)

    def _y_at(self, st: State) -> np.ndarray:
        """The measured outputs (V, and T if thermal) of a consistent state."""
        sc = self.model._engine.scalars(st.x, st.z, st.current, st.time)
        return np.array([sc[n] for n in self._y_names])

    # ----------------------------------------------------------------- public cycle
    @property
    def started(self) -> bool:
        """Whether the filter has an estimate (after ``initial_state`` or a first step)."""
        return self._state is not None

    @property
    def estimate(self) -> StateEstimate:
        """The current :class:`StateEstimate` (``ValueError`` before the first measurement)."""
        if self._estimate is None:
            raise ValueError(
                f"{self.kind}: no estimate yet (give initial_state or call step first)"
            )
        return self._estimate

    def predict(self, current: float, dt: float = 1.0) -> None:
        """Advance the estimate by ``dt`` s at the (measured) ``current`` [A/m^2]."""
        current = real("current", current)
        dt = real("dt", dt, lo=0.0, lo_open=True)
        if self._state is None:
            raise ValueError(
                f"{self.kind}: predict before the filter has started (no initial state)"
            )
        with single_threaded_blas():
            self._predict(current, dt)

    def update(self, measurement: Measurement) -> StateEstimate:
        """Correct the estimate with a measured voltage (and temperature if thermal)."""
        if not isinstance(measurement, Measurement):
            raise ArgumentTypeError(
                f"measurement must be a Measurement, got {type(measurement).__name__}"
            )
        if self._state is None:
            raise ValueError(
                f"{self.kind}: update before the filter has started (no initial state)"
            )
        y = self._measurement(measurement)
        with single_threaded_blas():
            return self._update(y)

    def step(self, measurement: Measurement, dt: float = 1.0) -> StateEstimate:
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
        y = self._measurement(measurement)
        with single_threaded_blas():
            self._predict(current, dt)
            return self._update(y)

    def _predict(self, current: float, dt: float) -> None:  # pragma: no cover - abstract
        raise NotImplementedError

    def _update(self, y: np.ndarray) -> StateEstimate:  # pragma: no cover - abstract
        raise NotImplementedError

    # ----------------------------------------------------------------- shared update
    def _output_lin(self, st: State):
        return self.model.output_linearization(st, names=self._all_names)

    def _ekf_update(self, y: np.ndarray, max_iterations: int, iterate_tol: float) -> StateEstimate:
        """The iterated EKF measurement update from the predicted state (see
        :mod:`~battery_env.estimation.ekf`); the LU of ``A22`` at ``self._state`` must be
        current (it is after a prediction or an update)."""
        st = self._state
        R = self._meas_cov(self._var_i)
        sd_y = np.sqrt(np.diag(R))
        P = self._P
        x_pred = st.x
        xi = st
        yi = self._y_pred if self._y_pred is not None else self._y_at(st)
        self.last_innovation = y - yi
        H = self._rows(self._Cy, self._Dzy)
        ol = None
        for _ in range(max_iterations):
            # iterated EKF (Gauss-Newton on the measurement): relinearise at the iterate xi
            PHt = P @ H.T
            S = H @ PHt + R
            if ol is None:  # the innovation covariance of the prediction (first iteration)
                self.last_innovation_cov = S
            K = self._project_cols(PHt @ _inv_small(S))
            nu = y - yi - H @ (x_pred - xi.x)
            step = x_pred + K @ nu - xi.x
            dz = self._dz(step)
            frac = 1.0
            for _ in range(12):
                try:
                    new = self._consistent(
                        xi.x + frac * step, xi.z + frac * dz, st.current, st.time
                    )
                    break
                except (ValueError, RuntimeError):
                    frac *= 0.5
            else:
                new, frac = xi, 0.0
                self._consistent(xi.x, xi.z, st.current, st.time)
            y_lin = yi + H @ (new.x - xi.x)  # the linear model's prediction at new
            xi = new
            ol = self._output_lin(xi)
            yi = ol.y0[self._y_pos]
            lin_err = np.max(np.abs(yi - y_lin) / sd_y)
            if lin_err < iterate_tol or frac == 0.0:
                break
            H = self._rows(self._Cy, self._Dzy)
        # Joseph form (I - K H) P (I - K H)^T + K R K^T with the optimal (projected) gain
        # K = Pi P H^T S^-1: P - K S K^T, a rank-m update that keeps w^T P = 0
        KS = K @ S
        P = P - KS @ K.T
        self._P = 0.5 * (P + P.T)
        self._state = xi
        self._y_pred = None
        return self._finish(ol)

    def _finish(self, ol=None) -> StateEstimate:
        """The :class:`StateEstimate` of ``self._state`` (the LU of ``A22`` there current)."""
        st = self._state
        names = self._all_names
        if ol is None:
            ol = self._output_lin(st)
        H = self._rows(ol.Cx, ol.Cz)
        var = np.maximum(((H @ self._P) * H).sum(axis=1), 0.0)
        if self._var_model is not None:  # the model's own output error, in quadrature
            var = var + self._var_model
        std = np.sqrt(var)
        vals = dict(zip(names, ol.y0.tolist(), strict=True))
        sd = dict(zip(names, std.tolist(), strict=True))
        soc, soc_std = vals.pop("soc"), sd.pop("soc")
        self._estimate = StateEstimate(st, self._P.copy(), soc, soc_std, vals, sd)
        return self._estimate
