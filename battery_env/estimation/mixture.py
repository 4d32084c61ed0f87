r"""A multi-hypothesis (Gaussian-sum) start for the DFN filters: robust to a wrong SOC guess
where the measured voltage is not monotonic in SOC.

A Gaussian filter (EKF or UKF) carries one mean. On the paper cell's 1C-charge branch the
voltage is not monotonic in SOC: 1 s into a 1C charge from rest (n_Li from the paper's 96 %
equilibrium) it rises to a maximum at SOC 0.25 (3.9295 V), falls to a minimum at 0.37-0.40
(3.920 V) and rises again (3.9064, 3.9276, 3.9295, 3.9242, 3.9197, 3.9202, 3.9280 V at SOC
0.16, 0.22, 0.25, 0.31, 0.37, 0.40, 0.46), so one voltage has up to three SOCs and a 20 %
SOC error can put the guess on a wrong branch: the EKF (true 0.2, guess 0.4, constant 1C
charge) then locks onto a wrong SOC (+0.13) with an over-confident covariance. The
posterior is multimodal; a bank of filters represents it (a Gaussian sum, Alspach and
Sorenson). Each member's (iterated) update follows the local slope of its own
neighbourhood, so the members must be spaced more finely than the narrowest branch (the
middle one, 0.25-0.38): with 5 members (spacing 0.15) a true SOC of 0.3 from the guess 0.5
has no member on its branch (the first update sends the member started at 0.35 past the
maximum to 0.22 and the others to 0.46) and the bank settles on the low branch (-0.21 after
300 s); the default 7 (spacing 0.1) start one at 0.3 and find the true SOC (-1.1e-3).
For the same reason a member's own prior is narrow (SOC standard deviation half the
spacing): with the full spacing a UKF member started on the true SOC (0.28, guess 0.48,
seed 0) wanders over the maximum onto the low branch within two updates (-0.196).

- ``n_hypotheses`` filters start at SOC guesses spread over the prior, ``guess + k d`` for
  ``k = -(n-1)/2 ... (n-1)/2`` with ``d = 2 spread soc_std0 / (n - 1)`` (default spread
  1.5 standard deviations), clipped into the model's SOC window, each with the SOC standard
  deviation ``d / 2`` (neighbours meet at one standard deviation) and prior weight
  ``exp(-(k d)^2 / (2 soc_std0^2))``;
- each cycle every member runs its own predict and update, and its weight is multiplied by
  the likelihood of its innovation, ``N(nu_i; 0, S_i)`` (``S_i`` the member's innovation
  covariance, the voltage and temperature prediction uncertainty plus the sensor's);
- members whose normalised weight falls below ``prune`` are dropped (a member whose step
  fails, e.g. leaves the model's domain, too), and of two members whose SOCs agree within
  ``merge`` combined standard deviations (the same mode) the less probable one. When one
  member is left the bank is that filter (the cost per update drops to one filter's).

The estimate is the most probable member's (``state``, ``outputs``: a consistent model
State), with the spread of the others added to its uncertainty (``soc_std`` and
``output_std``: ``sqrt(sum_i w_i (sigma_i^2 + (m_i - m_best)^2))``; ``covariance``: the
member's plus ``sum_i w_i (x_i - x_best)(x_i - x_best)^T``, still without variance along the
lithium inventory, since every member starts with the set's inventory and keeps it).

References
----------
D. L. Alspach and H. W. Sorenson, "Nonlinear Bayesian estimation using Gaussian sum
approximations", IEEE Trans. Autom. Control 17 (1972) 439-448.
"""

from __future__ import annotations

import numpy as np

from .._checks import ArgumentTypeError, integer, real
from ..model.dfn import DFN
from ..model.errors import ModelError
from ..model.state import State
from .base import DFNFilter, StateEstimate
from .ekf import EKF
from .sensors import Measurement

__all__ = ["GaussianSum"]


class GaussianSum:
    """A bank of DFN filters started at spread SOC guesses, weighted by their innovations.

    Same interface as :class:`EKF` and :class:`UKF` (``GaussianSum(model, **options)``,
    ``step``, ``predict``, ``update``, ``estimate``, ``started``). See the module docstring.

    Parameters
    ----------
    model : DFN
        The estimator's model of the cell.
    initial_state : State, optional
        The guess; its SOC is the centre of the hypotheses (the other members are rest
        states at the same temperature). Default: from the first measurement (rest-voltage
        inversion), as for the filters.
    filter : class or str
        The member filter: :class:`EKF` (default), :class:`UKF`, or their names.
    n_hypotheses : int
        Members at the start (default 7, spacing 0.1 in SOC at the default spread and
        ``soc_std0``: finer than the paper cell's narrowest charge-voltage branch; 1 = the
        plain filter).
    spread : float
        Half-width of the hypotheses in prior standard deviations (default 1.5).
    prune : float
        Members whose normalised weight falls below this are dropped (default 1e-3).
    merge : float
        Two members whose SOC estimates differ by less than this many (combined) standard
        deviations track the same mode: the less probable one is dropped and its weight
        given to the other (default 1).
    soc_std0 : float
        Prior standard deviation of the SOC guess (default 0.2).
    **options
        Passed to every member (``sensor``, process noise, ...).

    Raises
    ------
    TypeError, ValueError
        A bad argument, named in the message.

    Examples
    --------
    >>> model = DFN("paper")
    >>> bank = GaussianSum(model, initial_state=model.initial_state(soc=0.3), filter="UKF")
    >>> est = bank.step(Measurement(voltage=3.93, current=-67.0, temperature=298.15))
    """

    kind = "GaussianSum"

    def __init__(
        self,
        model: DFN,
        initial_state: State | None = None,
        *,
        filter: type | str = EKF,  # noqa: A002 - the natural name of the option
        n_hypotheses: int = 7,
        spread: float = 1.5,
        prune: float = 1e-3,
        merge: float = 1.0,
        soc_std0: float = 0.2,
        **options,
    ) -> None:
        from . import ukf

        names = {"EKF": EKF, "UKF": ukf.UKF}
        if isinstance(filter, str):
            if filter not in names:
                raise ValueError(
                    f"filter must be one of {sorted(names)} or a class, got {filter!r}"
                )
            filter = names[filter]
        if not (isinstance(filter, type) and issubclass(filter, DFNFilter)):
            raise ArgumentTypeError(f"filter must be a DFN filter class, got {filter!r}")
        if not isinstance(model, DFN):
            raise ArgumentTypeError(f"model must be a DFN, got {type(model).__name__}")
        self.model = model
        self.filter = filter
        self.n_hypotheses = integer("n_hypotheses", n_hypotheses, lo=1, hi=64)
        self.spread = real("spread", spread, lo=0.0)
        self.prune = real("prune", prune, lo=0.0, hi=0.5)
        self.merge = real("merge", merge, lo=0.0)
        self.soc_std0 = real("soc_std0", soc_std0, lo=0.0)
        self.options = dict(options)
        filter(model, soc_std0=self.soc_std0, **self.options)  # options checked once, here
        self.members: list[DFNFilter] = []
        self.log_weights = np.zeros(0)
        self._estimate: StateEstimate | None = None
        if initial_state is not None:
            self._start(model.check_state(initial_state, "initial_state"))

    # ----------------------------------------------------------------- bank
    def _start(self, state: State) -> None:
        m = self.model
        n = self.n_hypotheses
        soc0 = float(m.outputs(state).soc)
        if n == 1 or self.spread == 0.0 or self.soc_std0 == 0.0:
            self.members = [self.filter(m, state, soc_std0=self.soc_std0, **self.options)]
            self.log_weights = np.zeros(1)
            self._combine()
            return
        d = 2.0 * self.spread * self.soc_std0 / (n - 1)
        lo, hi = m.soc_window
        margin = 1e-3 * (hi - lo)
        members, logw, socs = [], [], []
        for k in np.arange(n) - (n - 1) / 2:
            soc = min(max(soc0 + k * d, lo + margin), hi - margin)
            if any(abs(soc - s) < 0.25 * d for s in socs):
                continue  # clipped onto a neighbour
            socs.append(soc)
            st = state if k == 0 else m.initial_state(soc=soc, T0=float(state.x[-1]))
            members.append(self.filter(m, st, soc_std0=0.5 * d, **self.options))
            logw.append(-0.5 * ((soc - soc0) / self.soc_std0) ** 2)
        self.members = members
        self.log_weights = np.array(logw) - max(logw)
        self._combine()

    @property
    def weights(self) -> np.ndarray:
        """Normalised weights of the members."""
        w = np.exp(self.log_weights - np.max(self.log_weights))
        return w / w.sum()

    @property
    def started(self) -> bool:
        """Whether the bank has an estimate."""
        return bool(self.members)

    @property
    def estimate(self) -> StateEstimate:
        """The current :class:`StateEstimate` (``ValueError`` before the first measurement)."""
        if self._estimate is None:
            raise ValueError(
                f"{self.kind}: no estimate yet (give initial_state or call step first)"
            )
        return self._estimate

    def _run(self, call) -> None:
        """Apply ``call`` to every member; a member that fails is dropped (unless it is the
        last, whose error is raised)."""
        keep, logw = [], []
        err = None
        for f, lw in zip(self.members, self.log_weights, strict=True):
            try:
                call(f)
            except (ModelError, RuntimeError, np.linalg.LinAlgError) as e:
                err = e
                continue
            keep.append(f)
            logw.append(lw)
        if not keep:
            raise err
        self.members, self.log_weights = keep, np.array(logw)

    def _weigh_and_prune(self) -> None:
        lw = self.log_weights.copy()
        for i, f in enumerate(self.members):
            nu = f.last_innovation
            S = f.last_innovation_cov
            _, logdet = np.linalg.slogdet(2.0 * np.pi * S)
            lw[i] += -0.5 * (float(nu @ np.linalg.solve(S, nu)) + logdet)
        lw -= np.max(lw)
        w = np.exp(lw)
        w /= w.sum()
        keep = w >= self.prune
        # members that found the same mode (SOCs within merge standard deviations): keep the
        # more probable one, with both weights
        ests = [f.estimate for f in self.members]
        for i in np.argsort(-w):
            if not keep[i]:
                continue
            for j in range(len(w)):
                if j == i or not keep[j] or w[j] > w[i]:
                    continue
                gap = abs(ests[i].soc - ests[j].soc)
                if gap < self.merge * np.hypot(ests[i].soc_std, ests[j].soc_std):
                    keep[j] = False
                    w[i] += w[j]
        self.members = [f for f, k in zip(self.members, keep, strict=True) if k]
        self.log_weights = np.log(w[keep])

    def _combine(self) -> StateEstimate:
        w = self.weights
        ests = [f.estimate for f in self.members]
        b = int(np.argmax(w))
        best = ests[b]
        if len(ests) == 1:
            self._estimate = best
            return best
        soc_var = sum(
            wi * (e.soc_std**2 + (e.soc - best.soc) ** 2) for wi, e in zip(w, ests, strict=True)
        )
        out_std = {
            n: float(np.sqrt(sum(wi * (e.output_std[n] ** 2 + (e.outputs[n] - best.outputs[n]) ** 2)
                                 for wi, e in zip(w, ests, strict=True))))
            for n in best.output_std
        }  # fmt: skip
        P = best.covariance.copy()
        for wi, e in zip(w, ests, strict=True):
            dx = e.state.x - best.state.x
            P += wi * np.outer(dx, dx)
        self._estimate = StateEstimate(
            best.state, P, best.soc, float(np.sqrt(soc_var)), dict(best.outputs), out_std
        )
        return self._estimate

    # ----------------------------------------------------------------- public cycle
    def predict(self, current: float, dt: float = 1.0) -> None:
        """Advance every member by ``dt`` s at the (measured) ``current`` [A/m^2]."""
        current = real("current", current)
        dt = real("dt", dt, lo=0.0, lo_open=True)
        if not self.members:
            raise ValueError(f"{self.kind}: predict before the bank has started")
        self._run(lambda f: f.predict(current, dt))

    def update(self, measurement: Measurement) -> StateEstimate:
        """Correct every member, reweigh by the innovations, prune, combine."""
        if not isinstance(measurement, Measurement):
            raise ArgumentTypeError(
                f"measurement must be a Measurement, got {type(measurement).__name__}"
            )
        if not self.members:
            raise ValueError(f"{self.kind}: update before the bank has started")
        self.members[0]._measurement(measurement)  # named errors before any member moves
        self._run(lambda f: f.update(measurement))
        self._weigh_and_prune()
        return self._combine()

    def step(self, measurement: Measurement, dt: float = 1.0) -> StateEstimate:
        """One cycle of every member (predict, update), then reweigh, prune and combine; the
        first call without ``initial_state`` starts the bank from the measurement."""
        if not isinstance(measurement, Measurement):
            raise ArgumentTypeError(
                f"measurement must be a Measurement, got {type(measurement).__name__}"
            )
        if not self.members:
            m = self.model
            T0 = real("measurement.temperature", measurement.temperature) if m.thermal else None
            st = m.initial_state(ocv=real("measurement.voltage", measurement.voltage), T0=T0)
            self._start(st)
            return self._estimate
        real("measurement.current", measurement.current)
        real("dt", dt, lo=0.0, lo_open=True)
        self.members[0]._measurement(measurement)
        self._run(lambda f: f.step(measurement, dt))
        self._weigh_and_prune()
        return self._combine()
