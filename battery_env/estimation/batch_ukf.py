r"""N sigma-point Kalman filters on one DFN, stepped together: :class:`BatchUKF`.

Each cell ``i`` of a :class:`BatchUKF` is the filter of :class:`~battery_env.estimation.UKF`
(the equations are in :mod:`~battery_env.estimation.ukf`): the same subspace split, sigma
points, per-side interval rescue, residual linearisation and update, with the same options.
What is batched:

- the **sigma-point predictions**: every model step of a prediction (the central point and
  up to ``2 (2 + n_directions)`` sigma points per cell, all from history-free starts) of
  all predicted cells is ONE :meth:`~battery_env.model.BatchDFN.step` call. The sigma points
  of cell ``i`` are extra rows of the batch (cell ``i`` owns rows ``i R .. i R + R - 1``,
  ``R = 1 + 2 (2 + n_directions)``). A sigma point whose step fails shrinks its side's
  interval and is stepped again, with the other cells' failed points, in one more batched
  call (there are none away from the domain's edges).

The single filter's prediction is written once, as a generator of its model steps
(:meth:`UKF._predict_steps`): the single :class:`UKF` runs it with ``model.step``
(:func:`~battery_env.estimation.ukf.run_steps`), the batch runs N of them and answers every
round of their requests with one batched call; a batched row that fails is stepped again by
the single model, which gives the exception the single filter sees. Since the batched rows
equal :meth:`DFN.step` bit for bit and the steps are independent of each other, every
cell's estimate, covariance, ``soc_std``, ``output_std`` and ``sigma_intervals`` are the
single filter's bit for bit (tests/test_batch_ukf.py). A step longer than the model's
``long_step_above`` (an error-controlled long step, which the batched model does not do) is
stepped by the single model.

Looped per cell with the single filter's own code, as in
:class:`~battery_env.estimation.BatchEKF`: the subspace (probes, deflation, one subspace
iteration), the sigma points' domain checks, the step sensitivity at the central point
(dense Jacobian and two factorisations) and the update.

Cost (``python scripts/bench_estimation.py --batch``, paper cell, 1 s cycles, one process on
the shared 2-core machine): one BatchUKF cycle of N = 16 / 64 cells took 1.27 / 1.21x less
time than N single UKFs (CPU 1.25 / 1.21x), bit-identical estimates. The gain is small
because a batched row costs what a single step costs at the batch's default of one thread
(0.31 against 0.32 ms on the paper cell): what is saved is the Python around each of the
nine steps per cell, while the per-cell dense algebra stays. Threads over the rows
(``batch_threads=2``, opt-in, see :class:`~battery_env.model.BatchDFN`) would divide the
batched part, more than half of a BatchUKF cycle's CPU time at one thread (N = 16: 144 rows
of 0.31 ms, 45 of 73 ms).

Failures are per cell, as in :class:`~battery_env.estimation.BatchEKF`: a cell whose
prediction raises what the single filter raises (its central step's
:class:`~battery_env.model.ModelDomainError` or :class:`~battery_env.model.SolverError`, a
singular step sensitivity, a mean outside the domain before a second prediction) keeps what
the single filter keeps after that error, its error is in :attr:`BatchUKF.errors` and its
entry of the returned list is ``None``; the other cells go on.
"""

from __future__ import annotations

import functools
from collections.abc import Mapping, Sequence
from typing import Any

from .._checks import ArgumentTypeError, integer
from ..model.dfn import DFN
from ..model.state import State
from .batch import _CELL_ERRORS, BatchEKF
from .sensors import Sensor
from .ukf import UKF

__all__ = ["BatchUKF", "batch_ukf_from"]

#: what a cell's prediction may fail with (the single UKF raises these from ``predict``)
_PREDICT_ERRORS = (*_CELL_ERRORS, ValueError, RuntimeError)


class BatchUKF(BatchEKF):
    """N :class:`~battery_env.estimation.UKF` filters on one model, stepped together.

    The interface (construction, :meth:`reset`, :meth:`start`, :meth:`predict`,
    :meth:`update`, :meth:`step`, the per-cell arrays, :attr:`errors`) is
    :class:`~battery_env.estimation.BatchEKF`'s, whose bookkeeping it shares (a subclass);
    the cells are UKFs and their predictions run as described in
    :mod:`~battery_env.estimation.batch_ukf`.

    Parameters
    ----------
    model : DFN
        The estimator's model of every cell.
    n_cells : int
        Number of filters N (>= 1).
    initial_state : State or sequence of (State or None), optional
        As for :class:`~battery_env.estimation.BatchEKF`.
    sensor : Sensor or sequence of Sensor, optional
        As for :class:`~battery_env.estimation.BatchEKF`.
    soc_std0, temperature_std0, ce_rel_std0, particle_rel_std0 : float
        As for :class:`UKF` (common to all cells).
    process_soc_std, process_rel_std, model_error_std : optional
        As for :class:`UKF` (common to all cells).
    n_directions, interval, max_iterations, iterate_tol, domain : optional
        As for :class:`UKF` (common to all cells).
    batch_backend : {"compiled", "loop"}, optional
        Backend of the :class:`~battery_env.model.BatchDFN` of the predictions.
    batch_threads : int, optional
        Its threads over rows (default its own).
    min_batch : int, default 2
        A round of fewer model steps than this uses the single model (equal results).

    Attributes
    ----------
    filters : list of UKF
        The per-cell filters.
    errors : list
        Per cell, the error of its last failed prediction or update (None otherwise).

    Raises
    ------
    TypeError, ValueError
        A bad argument, named in the message.

    Examples
    --------
    >>> from battery_env import DFN
    >>> from battery_env.estimation import BatchUKF, Measurement
    >>> model = DFN("paper")
    >>> bukf = BatchUKF(model, 2, initial_state=model.initial_state(soc=0.4))
    >>> meas = [Measurement(3.9, 67.0, 298.15), Measurement(3.91, 20.0, 298.15)]
    >>> ests = bukf.step(meas, dt=1.0)
    >>> len(ests), bukf.soc.shape
    (2, (2,))
    """

    kind = "BatchUKF"
    _filter_cls: type = UKF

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
        n_directions: int = 2,
        interval: float = 3.0**0.5,
        max_iterations: int = 5,
        iterate_tol: float = 0.5,
        domain: str = "shrink",
        batch_backend: str | None = None,
        batch_threads: int | None = None,
        min_batch: int = 2,
    ) -> None:
        options = dict(
            soc_std0=soc_std0,
            temperature_std0=temperature_std0,
            ce_rel_std0=ce_rel_std0,
            particle_rel_std0=particle_rel_std0,
            process_soc_std=process_soc_std,
            process_rel_std=process_rel_std,
            model_error_std=model_error_std,
            n_directions=n_directions,
            interval=interval,
            max_iterations=max_iterations,
            iterate_tol=iterate_tol,
            domain=domain,
        )
        batch_kw = dict(batch_backend=batch_backend, batch_threads=batch_threads,
                        min_batch=min_batch)  # fmt: skip
        # the rows of a cell: its central point and two sigma points per direction
        rows = 1 + 2 * (2 + integer("n_directions", n_directions, lo=0, hi=64))
        self._setup(model, n_cells, initial_state, sensor, options, batch_kw, rows)
        self.rows_per_cell = rows

    # ------------------------------------------------------------------ internals
    def _predict(self, idx: list[int], currents: list[float], dt: float) -> None:
        """:meth:`UKF._predict` of cells ``idx``: every round of their model steps in one
        batched call. A failed cell keeps what the single filter keeps after its error."""
        m = self.model
        fs = self.filters
        R = self.rows_per_cell
        batched = dt <= m.long_step_above  # the batched model does one BDF step
        gens: dict[int, Any] = {}
        reqs: dict[int, list[State]] = {}
        cur: dict[int, float] = {}
        for i, c in zip(idx, currents, strict=True):
            g = fs[i]._predict_steps(c, dt)
            try:
                reqs[i] = next(g)  # the subspace and the starts (per cell)
            except _PREDICT_ERRORS as err:
                self.errors[i] = err
                continue
            gens[i], cur[i] = g, c
        first = True  # the first round: every request starts with its central point
        while reqs:
            rows, starts, row_cur = [], [], []
            for i, req in reqs.items():
                rows.extend(range(i * R, i * R + len(req)))
                starts.extend(req)
                row_cur.extend([cur[i]] * len(req))
            if batched:
                # a failed row comes with its error (the one m.step raises for it): no
                # single re-run to learn it
                res = self.stepper.step_cells(rows, starts, row_cur, dt, True)
            else:
                res = [None] * len(starts)
            new: dict[int, list[State]] = {}
            k = 0
            for i, req in reqs.items():
                out = res[k : k + len(req)]
                k += len(req)
                try:
                    if first and out[0] is None:  # the central point is long (or unreported)
                        try:
                            out[0] = m.step(req[0], cur[i], dt)
                        except Exception as err:  # noqa: BLE001 - raised by the filter
                            gens[i].throw(err)
                    if first and isinstance(out[0], Exception):  # the central point failed
                        gens[i].throw(out[0])
                    for j, s in enumerate(req):
                        if out[j] is None:  # long (or unreported): the single model's answer
                            try:
                                out[j] = m.step(s, cur[i], dt)
                            except Exception as err:  # noqa: BLE001 - the filter decides
                                out[j] = err
                    new[i] = gens[i].send(out)
                except StopIteration:
                    pass
                except _PREDICT_ERRORS as err:
                    self.errors[i] = err
            reqs = new
            first = False

    def __repr__(self) -> str:
        o = self.options
        return (
            f"BatchUKF(n_cells={self.n_cells}, model={self.model!r}, "
            f"n_directions={o['n_directions']}, interval={o['interval']:g})"
        )


def batch_ukf_from(estimator: Any, model: DFN, n_cells: int, sensor: Any = None) -> Any:
    """The :class:`BatchUKF` of a UKF-family output-feedback ``estimator``, else None.

    ``UKF`` or ``functools.partial(UKF, **options)`` (what
    :class:`~governors.GovernorWrapper` takes per cell), ``BatchUKF`` or a partial of it,
    give ``BatchUKF(model, n_cells, sensor=sensor, **options)`` (``sensor`` unless the
    partial binds its own). Anything else (a ``BatchUKF`` instance included, which
    :func:`~governors.feedback.make_batch_estimator` copies) gives None.

    Raises
    ------
    TypeError
        A partial that binds positional arguments (named ``estimator``).
    ValueError
        A bad option (named).
    """
    func = estimator.func if isinstance(estimator, functools.partial) else estimator
    if func is not UKF and func is not BatchUKF:
        return None
    kw = dict(estimator.keywords) if isinstance(estimator, functools.partial) else {}
    if isinstance(estimator, functools.partial) and estimator.args:
        raise ArgumentTypeError(
            "estimator: a functools.partial of UKF/BatchUKF must bind keywords only "
            "(the model and the number of cells are the governor's)"
        )
    if sensor is not None and "sensor" not in kw:
        kw["sensor"] = sensor
    return BatchUKF(model, n_cells, **kw)
