r"""N extended Kalman filters on one DFN, stepped together: :class:`BatchEKF`.

Each cell ``i`` of a :class:`BatchEKF` is the filter of :class:`~battery_env.estimation.EKF`
(the equations are in :mod:`~battery_env.estimation.ekf`): the same prediction, iterated
measurement update, lithium projection and ``z`` re-solve, with the same options. What is
batched:

- the **mean prediction**: the backward-Euler steps of all predicted cells from their
  history-free estimates are ONE :meth:`~battery_env.model.BatchDFN.step` call (through
  :class:`~battery_env.envs.vector.BatchStepper`, which keeps the batch state and equals
  :meth:`DFN.step` row for row, bit for bit). A prediction longer than the model's
  ``long_step_above`` (60 s by default: an error-controlled long step of :meth:`DFN.step`,
  which the batched model does not do) is stepped by the single model, cell by cell.

Looped per cell, with the single filter's own methods on per-cell filter objects
(:attr:`BatchEKF.filters`, one :class:`EKF` each, sharing their constant arrays): the step
sensitivity ``F``, ``G`` (the model's dense Jacobian at each cell's predicted point and the
LU factorisations of ``A22`` and ``I - h A``, kept for the update), the covariance step
``P <- Pi (F P F^T + Q) Pi^T``, and the iterated update (a data-dependent number of
Gauss-Newton iterations, each with a Newton re-solve of ``z`` and a domain check, then the
output linearisation of the estimate). The covariance step was written stacked over the
cells first (batched ``matmul`` over ``(N, nx, nx)`` with broadcast rank-one corrections)
and measured slower than the loop: 430 against 170 us per cell at N = 16, nx = 86 (the
stacked temporaries leave the cache; the per-cell ``F P F^T`` is two BLAS products either
way). Every remaining per-cell cost is an ``O(nx^3)`` dense factorisation or product, or a
compiled call, which batching over cells does not reduce on a CPU. So each cell's estimate,
covariance, ``soc_std`` and ``output_std`` are the single filter's bit for bit
(tests/test_batch_estimation.py, 300 steps from a 20 % SOC error; the tests allow 1e-10
relative), and the gain over N single filters is the batched model step and the Python
overhead saved.

Failures are per cell. A cell whose prediction step fails (the model's
:class:`~battery_env.model.ModelDomainError` or :class:`~battery_env.model.SolverError`,
raised by the single model exactly as the single filter would see it) or whose step
sensitivity is singular keeps its estimate unchanged, as the single filter does when its
``step`` raises; its error is in :attr:`BatchEKF.errors` and its entry of the returned list
is ``None``; the other cells go on.

Cost: ``python scripts/bench_estimation.py --batch`` times N single filters against one
:class:`BatchEKF` side by side (and the governed native vector env with the filter against
a ``SyncVectorEnv`` of wrapped single envs).
"""

from __future__ import annotations

import copy
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import numpy as np

from .._checks import ArgumentTypeError, integer, real, single_threaded_blas
from ..model.dfn import DFN
from ..model.errors import ModelError
from ..model.state import State
from .base import StateEstimate
from .ekf import EKF
from .sensors import Measurement, Sensor

__all__ = ["BatchEKF"]

#: what a cell's prediction may fail with (the single filter raises these from ``step``)
_CELL_ERRORS = (ModelError, ArithmeticError, np.linalg.LinAlgError)


class BatchEKF:
    """N :class:`~battery_env.estimation.EKF` filters on one model, stepped together.

    Parameters
    ----------
    model : DFN
        The estimator's model of every cell.
    n_cells : int
        Number of filters N (>= 1).
    initial_state : State or sequence of (State or None), optional
        The initial guess of every cell (one State), or one per cell (``None``: that cell
        starts from its first measurement as a BMS would, see :class:`EKF`). Default: every
        cell starts from its first measurement.
    sensor : Sensor or sequence of Sensor, optional
        The noise model each filter assumes (default ``Sensor()``), one for all or one per
        cell.
    soc_std0, temperature_std0, ce_rel_std0, particle_rel_std0 : float
        As for :class:`EKF` (common to all cells).
    process_soc_std, process_rel_std, model_error_std, max_iterations, iterate_tol
        As for :class:`EKF` (common to all cells).
    batch_backend : {"compiled", "loop"}, optional
        Backend of the :class:`~battery_env.model.BatchDFN` of the predictions.
    batch_threads : int, optional
        Its threads over cells (default its own).
    min_batch : int, default 2
        A prediction of fewer cells than this uses the single model's step (equal results,
        no batched call's fixed cost).

    Attributes
    ----------
    filters : list of EKF
        The per-cell filters (their estimates and settings; :meth:`reset` replaces them).
    errors : list
        Per cell, the error of its last failed prediction or update (None: it succeeded or
        was not asked), set by every :meth:`predict`, :meth:`update`, :meth:`step`.

    Raises
    ------
    TypeError, ValueError
        A bad argument, named in the message.

    Examples
    --------
    >>> from battery_env import DFN
    >>> from battery_env.estimation import BatchEKF, Measurement
    >>> model = DFN("paper")
    >>> bekf = BatchEKF(model, 2, initial_state=model.initial_state(soc=0.4))
    >>> meas = [Measurement(3.9, 67.0, 298.15), Measurement(3.91, 20.0, 298.15)]
    >>> ests = bekf.step(meas, dt=1.0)
    >>> len(ests), bekf.soc.shape
    (2, (2,))
    """

    kind = "BatchEKF"
    #: the single filter of every cell
    _filter_cls: type = EKF

    def __init__(
        self,
        model: DFN,
        n_cells: int,
        initial_state: State | Sequence[State | None] | None = None,
        *,
        sensor: Sensor | Sequence[Sensor] | None = None,
        soc_std0: float = 0.2,
        temperature_std0: float = 1.0,
        ce_rel_std0: float = 0.01,
        particle_rel_std0: float = 2e-3,
        process_soc_std: float = 2e-5,
        process_rel_std: float = 1e-5,
        model_error_std: Mapping[str, float] | None = None,
        max_iterations: int = 5,
        iterate_tol: float = 0.5,
        batch_backend: str | None = None,
        batch_threads: int | None = None,
        min_batch: int = 2,
    ) -> None:
        self._setup(
            model,
            n_cells,
            initial_state,
            sensor,
            dict(
                soc_std0=soc_std0,
                temperature_std0=temperature_std0,
                ce_rel_std0=ce_rel_std0,
                particle_rel_std0=particle_rel_std0,
                process_soc_std=process_soc_std,
                process_rel_std=process_rel_std,
                model_error_std=model_error_std,
                max_iterations=max_iterations,
                iterate_tol=iterate_tol,
            ),
            dict(batch_backend=batch_backend, batch_threads=batch_threads, min_batch=min_batch),
        )

    def _setup(
        self,
        model: DFN,
        n_cells: int,
        initial_state: State | Sequence[State | None] | None,
        sensor: Sensor | Sequence[Sensor] | None,
        options: dict[str, Any],
        batch_kw: dict[str, Any],
        rows_per_cell: int = 1,
    ) -> None:
        """What every batched filter builds: the per-cell filters of :attr:`_filter_cls`
        with ``options``, and a batch stepper of ``rows_per_cell`` rows per cell."""
        from ..envs.vector import BatchStepper  # the envs import this package

        if not isinstance(model, DFN):
            raise ArgumentTypeError(f"model must be a DFN, got {type(model).__name__}")
        self.model = model
        self.n_cells = N = integer("n_cells", n_cells, lo=1)
        self.sensors = self._check_sensors(sensor, N)
        self.options: dict[str, Any] = options
        # one unstarted filter per distinct sensor: the options checked once, the constant
        # arrays (lithium weights, projector, output rows) built once and shared by the cells
        self._templates: dict[int, Any] = {}
        for s in self.sensors:
            if id(s) not in self._templates:
                self._templates[id(s)] = self._filter_cls(model, sensor=s, **self.options)
        self.initial_states = self._check_initial(initial_state, N, "initial_state")
        self.filters: list[Any] = [self._fresh(i, self.initial_states[i]) for i in range(N)]
        self._batch_kw = batch_kw
        self.stepper = BatchStepper(
            model,
            N * rows_per_cell,
            backend=batch_kw["batch_backend"],
            threads=batch_kw["batch_threads"],
            min_batch=batch_kw["min_batch"],
        )
        self.errors: list[BaseException | None] = [None] * N

    # ------------------------------------------------------------------ construction
    @staticmethod
    def _check_sensors(sensor, N: int) -> tuple[Sensor, ...]:
        if sensor is None:
            sensor = Sensor()
        if isinstance(sensor, Sensor):
            return (sensor,) * N
        if not isinstance(sensor, Sequence) or isinstance(sensor, str):
            raise ArgumentTypeError(
                f"sensor must be a Sensor or a sequence of {N} Sensors, got {type(sensor).__name__}"
            )
        sensors = tuple(sensor)
        if len(sensors) != N:
            raise ValueError(f"sensor: {len(sensors)} sensors for {N} cells (n_cells)")
        for k, s in enumerate(sensors):
            if not isinstance(s, Sensor):
                raise ArgumentTypeError(f"sensor[{k}] must be a Sensor, got {type(s).__name__}")
        return sensors

    def _check_initial(self, initial_state, n: int, name: str) -> list[State | None]:
        if initial_state is None:
            return [None] * n
        if isinstance(initial_state, State):
            s = self.model.check_state(initial_state, name)
            return [s] * n
        if not isinstance(initial_state, Sequence):
            raise ArgumentTypeError(
                f"{name} must be a State, a sequence of {n} States (or None), or None, got "
                f"{type(initial_state).__name__}"
            )
        states = list(initial_state)
        if len(states) != n:
            raise ValueError(f"{name}: {len(states)} states for {n} cells")
        return [
            None if s is None else self.model.check_state(s, f"{name}[{k}]")
            for k, s in enumerate(states)
        ]

    def _fresh(self, i: int, initial_state: State | None) -> Any:
        """Cell ``i``'s new filter: what ``EKF(model, initial_state, sensor=..., **options)``
        (of :attr:`_filter_cls`) makes (a shallow copy of the unstarted template shares its
        constant arrays; every array a filter changes it replaces, never writes into)."""
        f = copy.copy(self._templates[id(self.sensors[i])])
        if initial_state is not None:
            with single_threaded_blas():
                f._start(initial_state)
        return f

    def fresh_copy(self) -> BatchEKF:
        """A new batch of this type with this one's model, settings, sensors and initial
        guesses, every cell as at construction (what a deep copy of a new one would be,
        without copying the model)."""
        return type(self)(
            self.model,
            self.n_cells,
            self.initial_states,
            sensor=list(self.sensors),
            **self.options,
            **self._batch_kw,
        )

    def _cells(self, cells: Iterable[int] | None, name: str = "cells") -> list[int]:
        if cells is None:
            return list(range(self.n_cells))
        if isinstance(cells, np.ndarray) and cells.dtype == np.bool_:
            if cells.shape != (self.n_cells,):
                raise ValueError(f"{name}: a boolean mask must have shape ({self.n_cells},)")
            return np.flatnonzero(cells).tolist()
        idx = [integer(name, c, lo=0, hi=self.n_cells - 1) for c in cells]
        if len(set(idx)) != len(idx):
            raise ValueError(f"{name}: indices must be distinct, got {idx}")
        return idx

    def reset(
        self,
        cells: Iterable[int] | None = None,
        initial_state: State | Sequence[State | None] | None = None,
    ) -> None:
        """Start the filters of ``cells`` (default all) afresh.

        ``initial_state``: one State for all of them, one per cell of ``cells`` (``None``:
        start from the next measurement), or ``None``: each cell's construction guess.
        """
        idx = self._cells(cells)
        if initial_state is None:
            starts = [self.initial_states[i] for i in idx]
        else:
            starts = self._check_initial(initial_state, len(idx), "initial_state")
        for i, s in zip(idx, starts, strict=True):
            self.filters[i] = self._fresh(i, s)
            self.errors[i] = None

    # ------------------------------------------------------------------ state
    @property
    def started(self) -> np.ndarray:
        """Boolean (N,): cells that have an estimate."""
        return np.array([f.started for f in self.filters], dtype=bool)

    @property
    def failed(self) -> np.ndarray:
        """Boolean (N,): cells whose last prediction or update failed (see :attr:`errors`)."""
        return np.array([e is not None for e in self.errors], dtype=bool)

    @property
    def estimates(self) -> list[StateEstimate | None]:
        """Every cell's current :class:`StateEstimate` (None before its first one)."""
        return [f._estimate for f in self.filters]

    def estimate(self, i: int) -> StateEstimate:
        """Cell ``i``'s current estimate (``ValueError`` before its first measurement)."""
        return self.filters[integer("i", i, lo=0, hi=self.n_cells - 1)].estimate

    def _array(self, what: str) -> np.ndarray:
        ests = self.estimates
        missing = [i for i, e in enumerate(ests) if e is None]
        if missing:
            raise ValueError(f"{self.kind}: no estimate yet for cells {missing[:10]}")
        return np.array([getattr(e, what) for e in ests])

    @property
    def soc(self) -> np.ndarray:
        """(N,) estimated SOC of every cell."""
        return self._array("soc")

    @property
    def soc_std(self) -> np.ndarray:
        """(N,) standard deviation of every cell's estimated SOC."""
        return self._array("soc_std")

    @property
    def covariances(self) -> np.ndarray:
        """(N, nx, nx) covariance of every cell's estimated ``x``."""
        return self._array("covariance")

    def output_std(self) -> dict[str, np.ndarray]:
        """``{output: (N,) standard deviation}`` of every reported output (and ``soc``)."""
        ests = self._array("output_std")
        out = {n: np.array([d[n] for d in ests]) for n in ests[0]}
        out["soc"] = self.soc_std
        return out

    def raise_first(self) -> None:
        """Raise the first cell's error of the last call (if any)."""
        for e in self.errors:
            if e is not None:
                raise e

    # ------------------------------------------------------------------ cycle
    def _measurements(self, measurements, n: int, need_current: bool) -> list[Measurement]:
        if isinstance(measurements, Measurement) or not isinstance(measurements, Sequence):
            raise ArgumentTypeError(
                f"measurements must be a sequence of {n} Measurements, got "
                f"{type(measurements).__name__}"
            )
        ms = list(measurements)
        if len(ms) != n:
            raise ValueError(f"measurements: {len(ms)} measurements for {n} cells")
        for k, m in enumerate(ms):
            if not isinstance(m, Measurement):
                raise ArgumentTypeError(
                    f"measurements[{k}] must be a Measurement, got {type(m).__name__}"
                )
            real(f"measurements[{k}].voltage", m.voltage)
            if need_current:
                real(f"measurements[{k}].current", m.current)
            if self.model.thermal:
                real(f"measurements[{k}].temperature", m.temperature)
        return ms

    def _need_started(self, idx: list[int], what: str) -> None:
        fs = self.filters
        bad = [i for i in idx if not fs[i].started]
        if bad:
            raise ValueError(
                f"{self.kind}: {what} before cells {bad[:10]} have started (no initial state)"
            )

    def predict(self, currents, dt: float = 1.0, cells: Iterable[int] | None = None) -> None:
        """Advance the estimates of ``cells`` (default all) by ``dt`` s at their measured
        ``currents`` [A/m^2] (one per cell of ``cells``, or a scalar): one batched model step.

        Raises
        ------
        TypeError, ValueError
            Bad arguments, or a cell that has not started (nothing is predicted then).
        """
        idx = self._cells(cells)
        cur = np.asarray(currents, dtype=float)
        if cur.ndim == 0:
            cur = np.full(len(idx), float(cur))
        if cur.shape != (len(idx),):
            raise ValueError(f"currents: must be a scalar or one per cell ({len(idx)})")
        if not np.isfinite(cur).all():
            raise ValueError("currents: must be finite")
        dt = real("dt", dt, lo=0.0, lo_open=True)
        self._need_started(idx, "predict")
        for i in idx:
            self.errors[i] = None
        with single_threaded_blas():
            self._predict(idx, cur.tolist(), dt)

    def update(
        self, measurements: Sequence[Measurement], cells: Iterable[int] | None = None
    ) -> list[StateEstimate | None]:
        """Correct the estimates of ``cells`` (default all) with one measurement each.

        Returns the new estimates (None for a cell whose update failed, see :attr:`errors`).
        """
        idx = self._cells(cells)
        ms = self._measurements(measurements, len(idx), need_current=False)
        self._need_started(idx, "update")
        with single_threaded_blas():
            return self._update(idx, ms, clear=True)

    def start(
        self, measurements: Sequence[Measurement], cells: Iterable[int] | None = None
    ) -> list[StateEstimate | None]:
        """The first estimate of ``cells``: from the measurement alone (a cell without an
        initial guess, as :meth:`EKF.step` starts), or the guess corrected by it (what
        :func:`governors.feedback.start_estimator` does with a single filter)."""
        idx = self._cells(cells)
        ms = self._measurements(measurements, len(idx), need_current=False)
        fs = self.filters
        out: list[StateEstimate | None] = [None] * len(idx)
        upd = [(j, i) for j, i in enumerate(idx) if fs[i].started]
        for j, i in enumerate(idx):
            self.errors[i] = None
            if not fs[i].started:
                try:
                    out[j] = fs[i].step(ms[j])
                except (*_CELL_ERRORS, ValueError) as err:
                    self.errors[i] = err
        if upd:
            with single_threaded_blas():
                res = self._update([i for _, i in upd], [ms[j] for j, _ in upd], clear=False)
            for (j, _), r in zip(upd, res, strict=True):
                out[j] = r
        return out

    def step(
        self,
        measurements: Sequence[Measurement],
        dt: float = 1.0,
        cells: Iterable[int] | None = None,
    ) -> list[StateEstimate | None]:
        """One filter cycle of ``cells`` (default all): predict over ``dt`` at each measured
        current (one batched model step), then update with the measurement.

        A cell that has not started starts from its measurement instead (as
        :meth:`EKF.step`). Returns the estimates of ``cells`` in order; None for a cell that
        failed (its estimate unchanged, its error in :attr:`errors`).

        Raises
        ------
        TypeError, ValueError
            Bad arguments (nothing is stepped then).
        """
        idx = self._cells(cells)
        ms = self._measurements(measurements, len(idx), need_current=True)
        dt = real("dt", dt, lo=0.0, lo_open=True)
        fs = self.filters
        out: list[StateEstimate | None] = [None] * len(idx)
        run = []
        for j, i in enumerate(idx):
            self.errors[i] = None
            if fs[i].started:
                run.append(j)
            else:
                try:
                    out[j] = fs[i].step(ms[j])
                except (*_CELL_ERRORS, ValueError) as err:
                    self.errors[i] = err
        if run:
            cells_run = [idx[j] for j in run]
            with single_threaded_blas():
                self._predict(cells_run, [float(ms[j].current) for j in run], dt)
                ok = [k for k, i in enumerate(cells_run) if self.errors[i] is None]
                res = self._update(
                    [cells_run[k] for k in ok], [ms[run[k]] for k in ok], clear=False
                )
            for k, r in zip(ok, res, strict=True):
                out[run[k]] = r
        return out

    # ------------------------------------------------------------------ internals
    def _predict(self, idx: list[int], currents: list[float], dt: float) -> None:
        """:meth:`EKF._predict` of cells ``idx``: the means in one batched step, ``F`` and
        ``G`` per cell, the covariances stacked. A failed cell is left as it was."""
        m = self.model
        fs = self.filters
        if dt <= m.long_step_above:
            res = self.stepper.step_cells(idx, [fs[i]._state for i in idx], currents, dt)
        else:  # an error-controlled long step, which the batched model (one BDF step) is not
            res = [None] * len(idx)
        good: list[int] = []
        Fs, Gs, vi, sts, ys = [], [], [], [], []
        sig = m.signature
        for i, c, r in zip(idx, currents, res, strict=True):
            f = fs[i]
            if r is None:  # the batched step failed: the single model raises the typed error
                try:
                    r = m.step(f._state, c, dt)
                except _CELL_ERRORS as err:
                    self.errors[i] = err
                    continue
            s1, out = r
            st = m._trusted(State(s1.time, s1.current, s1.x, s1.z, signature=sig))
            try:
                F, G = f._step_linearization(st, dt)
            except _CELL_ERRORS as err:
                self.errors[i] = err
                continue
            good.append(i)
            Fs.append(F)
            Gs.append(G)
            vi.append(f._current_var(c))
            sts.append(st)
            ys.append(np.array([getattr(out, n) for n in f._y_names]))
        for i, F, G, v, st, y in zip(good, Fs, Gs, vi, sts, ys, strict=True):
            # the single filter's covariance step, per cell: stacked over the cells it was
            # slower (N x nx x nx temporaries leave the cache; scripts/bench_estimation.py)
            f = fs[i]
            f.last_sensitivity = F
            f._var_i = v
            Q = f._process_noise(G, v, dt)
            f._P = f._project(F @ f._P @ F.T + Q)
            f._state = st
            f._y_pred = y

    def _update(
        self, idx: list[int], ms: list[Measurement], clear: bool
    ) -> list[StateEstimate | None]:
        """The iterated update of cells ``idx`` (per cell: the single filter's own)."""
        fs = self.filters
        out: list[StateEstimate | None] = []
        for i, meas in zip(idx, ms, strict=True):
            f = fs[i]
            if clear:
                self.errors[i] = None
            try:
                out.append(f._update(f._measurement(meas)))
            except (*_CELL_ERRORS, ValueError) as err:
                self.errors[i] = err
                out.append(None)
        return out

    def __repr__(self) -> str:
        o = self.options
        return (
            f"{type(self).__name__}(n_cells={self.n_cells}, model={self.model!r}, "
            f"max_iterations={o['max_iterations']}, iterate_tol={o['iterate_tol']})"
        )
