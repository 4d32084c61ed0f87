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
``A22`` from the model's dense Jacobian, starting from the linear prediction
``z + dz/dx dx``), so the estimate is a State the model accepts (:meth:`DFN.check_state`).

Cost. ``dz/dx`` is never formed: it is applied to a correction (one solve with ``A22``) or,
transposed, to the few output rows (``H = Cx - (A22^{-T} Cz^T)^T A21``); the voltage and
temperature rows are state-independent; Newton on ``g`` stops after the iteration whose
scaled update is below 1e-6 (quadratic convergence). What remains per 1 s cycle is one
model step, one dense Jacobian at the predicted and one at the corrected state, the LU
of ``A22`` (65 x 65 at the default mesh) and of ``I - h (A11 + A12 dz/dx)`` (86 x 86), and
``F P F^T`` (scripts/bench_estimation.py).

Limitation: the EKF is local. Where the measured voltage is not monotonic in SOC (the
paper cell 1 s into a 1C charge: 3.940, 3.932, 3.924, 3.921, 3.924 V at SOC 0.25 ... 0.45)
a guess on the wrong side locks onto the wrong branch with an over-confident covariance
(true 0.5, guess 0.3: error -0.36 after 300 s; tests/test_estimation.py, an xfail). The
BMS start at rest avoids it (the rest voltage is monotonic), as do the sigma-point
:class:`~battery_env.estimation.UKF` (-9e-4) and a bank of EKFs started at spread guesses,
:class:`~battery_env.estimation.GaussianSum` (-9.1e-4).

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

from collections.abc import Mapping

import numpy as np

from .._checks import integer, real
from ..model.dfn import DFN
from ..model.state import State
from .base import DFNFilter, StateEstimate
from .sensors import Sensor

__all__ = ["EKF", "EKFEstimate"]

#: the estimate type of the EKF (kept importable; the same type for every filter)
EKFEstimate = StateEstimate


class EKF(DFNFilter):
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
    model_error_std : Mapping[str, float], optional
        Standard deviation of each named output's model error (parameter uncertainty),
        added in quadrature to its reported standard deviation (see
        :class:`~battery_env.estimation.DFNFilter`). Default none.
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

    kind = "EKF"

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
        max_iterations: int = 5,
        iterate_tol: float = 0.5,
    ) -> None:
        self.max_iterations = integer("max_iterations", max_iterations, lo=1)
        self.iterate_tol = real("iterate_tol", iterate_tol, lo=0.0, lo_open=True)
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

    def _predict(self, current: float, dt: float) -> None:
        m = self.model
        s1, out = m.step(self._state, current, dt)
        # drop the BDF2 history: the next step from the estimate is backward Euler again
        st = m._trusted(State(s1.time, s1.current, s1.x, s1.z, signature=m.signature))
        F, G = self._step_linearization(st, dt)
        self.last_sensitivity = F
        self._var_i = self._current_var(current)
        Q = self._process_noise(G, self._var_i, dt)
        self._P = self._project(F @ self._P @ F.T + Q)
        self._state = st
        self._y_pred = np.array([getattr(out, n) for n in self._y_names])

    def _update(self, y: np.ndarray) -> StateEstimate:
        return self._ekf_update(y, self.max_iterations, self.iterate_tol)
