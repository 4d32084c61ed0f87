"""Output feedback: a governor acting on a state estimate instead of the true state.

A battery management system measures voltage, current and temperature; an estimator (e.g.
:class:`battery_env.estimation.EKF`) turns those readings into an estimated model state with
a covariance. The governor then predicts from the *estimate*, and to keep the *true* cell
inside its limits despite the estimation error, every constraint is tightened by a multiple
of the estimated standard deviation of its output (a back-off)::

    lower bound  y >= y_min   becomes   y_hat >= y_min + k sigma_y
    upper bound  y <= y_max   becomes   y_hat <= y_max - k sigma_y

``k = backoff``. Under a Gaussian estimation error ``y - y_hat ~ N(0, sigma_y^2)`` (what the
filter's covariance claims), a tightened constraint that holds for the estimate holds for the
truth with probability at least ``Phi(k)``, per constraint and instant, one-sided: ``k = 1``
-> 84 %, ``1.645`` -> 95 %, ``2.326`` -> 99 %, ``3`` -> 99.87 %. ``k = 0`` is certainty
equivalence (the governor trusts the estimate). The guarantee is only as good as the
covariance: model mismatch the filter does not know about is not in ``sigma``. A filter
given a ``model_error_std`` (the output error that parameter uncertainty causes, calibrated
offline on perturbed plants: :func:`battery_env.estimation.model_error_std`) reports
``sigma_y = sqrt(h P h^T + sigma_model^2)``, so the same ``k`` then backs off from both.

This module holds what :class:`~governors.GovernorWrapper` and :func:`~governors.simulate`
share: building an estimator from a factory or an instance, feeding it, and applying the
back-off; and the same for N cells of a native vector environment
(:class:`BatchFeedback` on a :class:`~battery_env.estimation.BatchEKF`, used by
:class:`~governors.batch.GovernedVectorEnv`).
"""

from __future__ import annotations

import copy
import functools
import inspect
from typing import Any

from battery_env import DFN
from battery_env._checks import ArgumentTypeError, real

from .base import Governor, GovernorResult

__all__ = [
    "BatchFeedback",
    "check_backoff",
    "estimate_std",
    "govern_estimate",
    "make_batch_estimator",
    "make_estimator",
]


def check_backoff(backoff: Any) -> float:
    """``backoff`` as a finite float ``>= 0`` (``TypeError`` / ``ValueError`` naming it)."""
    return real("backoff", backoff, lo=0.0)


def _is_instance(est: Any) -> bool:
    """Whether ``est`` is an estimator object (not a class or a factory)."""
    return (
        not isinstance(est, type)
        and callable(getattr(est, "step", None))
        and callable(getattr(est, "update", None))
        and hasattr(est, "model")
    )


def _accepts_sensor(factory: Any) -> bool:
    """Whether ``factory(model, sensor=...)`` is possible and ``sensor`` is not bound yet."""
    if isinstance(factory, functools.partial) and "sensor" in factory.keywords:
        return False
    try:
        params = inspect.signature(factory).parameters
    except (TypeError, ValueError):
        return False
    return "sensor" in params or any(p.kind is p.VAR_KEYWORD for p in params.values())


def make_estimator(estimator: Any, model: DFN, sensor: Any = None) -> Any:
    """A fresh estimator for one run.

    Parameters
    ----------
    estimator : estimator object or callable
        An instance (a deep copy of it is returned, so every run starts from its initial
        configuration) or a factory ``f(model) -> estimator`` such as the class ``EKF`` or
        ``functools.partial(EKF, soc_std0=0.1)``. A factory that takes a ``sensor`` keyword
        (and does not bind it already) is given ``sensor``: the filter assumes the noise
        of the sensor that reads the cell, as a BMS is tuned to its own sensor's data sheet.
    model : DFN
        The model the estimator must use (the governor's).
    sensor : Sensor, optional
        The sensor that reads the plant.

    Raises
    ------
    TypeError
        ``estimator`` is neither an estimator nor a factory, or the factory returned
        something else (named ``estimator``).
    ValueError
        The estimator's model is not ``model`` (same mesh, particle model and parameters).
    """
    if _is_instance(estimator):
        est = copy.deepcopy(estimator)
    elif callable(estimator):
        if sensor is not None and _accepts_sensor(estimator):
            est = estimator(model, sensor=sensor)
        else:
            est = estimator(model)
        if not _is_instance(est):
            raise ArgumentTypeError(
                f"estimator: the factory returned {type(est).__name__}, not an estimator "
                "(with step(measurement, dt), update(measurement) and model)"
            )
    else:
        raise ArgumentTypeError(
            "estimator: expected an estimator (e.g. EKF(model)) or a factory f(model) -> "
            f"estimator (e.g. EKF), got {type(estimator).__name__}"
        )
    if est.model is not model and est.model.signature != model.signature:
        diff = "; ".join(model.signature.differences(est.model.signature))
        raise ValueError(
            f"estimator: it estimates with {est.model!r}, the governor predicts with {model!r} "
            f"({diff}); they must share one model (the governor acts on the estimated state)"
        )
    return est


def start_estimator(est: Any, measurement: Any) -> Any:
    """The first estimate: from ``measurement`` alone (a filter without an initial guess
    starts from it), or corrected by it (a filter that has one)."""
    if getattr(est, "started", False):
        return est.update(measurement)
    return est.step(measurement)


def feed_estimator(est: Any, measurement: Any, dt: float, substeps: int = 1) -> Any:
    """Advance ``est`` over one control period ``dt`` and correct it with ``measurement``.

    With ``substeps > 1`` the prediction is done in ``substeps`` steps of ``dt / substeps``
    at the measured current (the plant's own sub-steps), then one update.
    """
    if substeps == 1:
        return est.step(measurement, dt=dt)
    h = dt / substeps
    for _ in range(substeps):
        est.predict(measurement.current, dt=h)
    return est.update(measurement)


def estimate_std(estimate: Any) -> dict[str, float]:
    """Standard deviation of every output an estimate reports (``output_std`` + ``soc``)."""
    std = dict(estimate.output_std)
    std["soc"] = float(estimate.soc_std)
    return std


def govern_estimate(
    governor: Governor, estimate: Any, i_ref: float, backoff: float
) -> GovernorResult:
    """``governor(estimate.state, i_ref)`` with each constraint backed off by ``backoff``
    standard deviations of its estimated output (the nominal set when ``backoff == 0``)."""
    if backoff > 0.0:
        governor.back_off(estimate_std(estimate), backoff)
    elif governor.nominal_constraints is not None:
        governor.tighten(None)
    return governor(estimate.state, i_ref)


def make_batch_estimator(estimator: Any, model: DFN, n_cells: int, sensor: Any = None) -> Any:
    """A :class:`~battery_env.estimation.BatchEKF` (or ``BatchUKF``) over ``n_cells`` cells,
    for output feedback on a native vector environment.

    Parameters
    ----------
    estimator : BatchEKF or BatchUKF, a class EKF / UKF / BatchEKF / BatchUKF, or a partial
        A ``BatchEKF`` / ``BatchUKF`` instance (its
        :meth:`~battery_env.estimation.BatchEKF.fresh_copy`; each cell's filter starts
        afresh with its episode), or a factory: ``EKF`` or ``functools.partial(EKF,
        **options)`` (what :class:`~governors.GovernorWrapper` takes) gives
        ``BatchEKF(model, n_cells, **options)``, the UKF likewise its ``BatchUKF``
        (:func:`~battery_env.estimation.batch_ukf.batch_ukf_from`); ``BatchEKF`` or
        ``functools.partial(BatchEKF, **options)`` is called as ``f(model, n_cells)``. A
        factory is given ``sensor`` unless it binds its own.
    model : DFN
        The governor's model.
    n_cells : int
        Number of cells.
    sensor : Sensor, optional
        The sensor that reads the cells.

    Raises
    ------
    TypeError
        Another estimator (one with no batched form, e.g. the mixture: use a
        ``SyncVectorEnv`` of :class:`~governors.GovernorWrapper` environments), named
        ``estimator``.
    ValueError
        The estimator's model is not ``model``, or it has another number of cells.
    """
    from battery_env.estimation import EKF, BatchEKF
    from battery_env.estimation.batch_ukf import batch_ukf_from

    func = estimator.func if isinstance(estimator, functools.partial) else estimator
    if isinstance(estimator, BatchEKF):  # BatchUKF instances included
        est = estimator.fresh_copy()
    elif (ukf := batch_ukf_from(estimator, model, n_cells, sensor)) is not None:
        est = ukf
    elif func is EKF or func is BatchEKF:
        kw = dict(estimator.keywords) if isinstance(estimator, functools.partial) else {}
        if isinstance(estimator, functools.partial) and estimator.args:
            raise ArgumentTypeError(
                "estimator: a functools.partial of EKF/BatchEKF must bind keywords only "
                "(the model and the number of cells are the governor's)"
            )
        if sensor is not None and "sensor" not in kw:
            kw["sensor"] = sensor
        est = BatchEKF(model, n_cells, **kw)
    else:
        name = getattr(func, "__name__", type(func).__name__)
        raise ArgumentTypeError(
            f"estimator: the native vector env has batched EKFs and UKFs (pass EKF, UKF, "
            f"BatchEKF, BatchUKF, a functools.partial of one, or a BatchEKF/BatchUKF), got "
            f"{name}; for another estimator use a SyncVectorEnv of GovernorWrapper environments"
        )
    if est.n_cells != n_cells:
        raise ValueError(f"estimator: it has {est.n_cells} cells, the env has {n_cells}")
    if est.model is not model and est.model.signature != model.signature:
        diff = "; ".join(model.signature.differences(est.model.signature))
        raise ValueError(
            f"estimator: it estimates with {est.model!r}, the governor predicts with {model!r} "
            f"({diff}); they must share one model (the governor acts on the estimated state)"
        )
    return est


class BatchFeedback:
    """Output feedback of N cells: a batched estimator fed by the cells' sensor readings,
    and the back-off of a batched governor's per-cell governors (what
    :class:`~governors.GovernorWrapper` does with an estimator, for N environments at once).

    Parameters
    ----------
    estimator : Any
        See :func:`make_batch_estimator`.
    model : DFN
        The governor's model.
    n_cells : int
        Number of cells.
    sensor : Sensor, optional
        The sensor that reads the cells.
    backoff : float
        See :class:`~governors.GovernorWrapper`.

    Notes
    -----
    An estimator failure (a cell's filter step raised) is raised, naming the cell, as the
    single wrapper lets the filter's error propagate rather than leave the governor on a
    stale estimate.
    """

    def __init__(
        self, estimator: Any, model: DFN, n_cells: int, sensor: Any = None, backoff: float = 0.0
    ) -> None:
        self.backoff = check_backoff(backoff)
        self.estimator = make_batch_estimator(estimator, model, n_cells, sensor)

    @property
    def estimates(self) -> list[Any]:
        """Every cell's latest estimate."""
        return self.estimator.estimates

    def _raise(self, cells: list[int], where: str) -> None:
        errs = self.estimator.errors
        for i in cells:
            if errs[i] is not None:
                err = errs[i]
                err.add_note(f"{where}: the state estimator of sub-environment {i} failed")
                raise err

    def start(self, cells: list[int], measurements: list[Any], where: str) -> None:
        """Fresh filters for ``cells`` (a reset), started from ``measurements``."""
        est = self.estimator
        est.reset(cells)
        est.start(measurements, cells)
        self._raise(cells, where)

    def feed(
        self, cells: list[int], measurements: list[Any], dt: float, substeps: int, where: str
    ) -> None:
        """:func:`feed_estimator` for ``cells``: predict over ``dt`` at the measured
        currents (in ``substeps`` steps), update with the measurements."""
        if not cells:
            return
        est = self.estimator
        if substeps == 1:
            est.step(measurements, dt, cells)
        else:
            h = dt / substeps
            for _ in range(substeps):
                est.predict([m.current for m in measurements], h, cells)
                self._raise(cells, where)
            est.update(measurements, cells)
        self._raise(cells, where)

    def govern(self, governor: Any, cells: list[int], refs: list[float]) -> list[GovernorResult]:
        """The batched ``governor`` on the estimates of ``cells``, each cell's governor
        backed off by ``backoff`` standard deviations of its estimated outputs
        (:func:`govern_estimate`, per cell)."""
        ests = self.estimator.estimates
        k = self.backoff
        for i in cells:
            g = governor.governors[i]
            if k > 0.0:
                g.back_off(estimate_std(ests[i]), k)
            elif g.nominal_constraints is not None:
                g.tighten(None)
        return governor([ests[i].state for i in cells], refs, cells=cells)

    def info(self, cells: list[int]) -> list[tuple[int, dict[str, float]]]:
        """``soc_estimate`` and ``soc_std`` of ``cells``, as the wrapper adds them to ``info``."""
        ests = self.estimator.estimates
        return [
            (i, {"soc_estimate": float(ests[i].soc), "soc_std": float(ests[i].soc_std)})
            for i in cells
        ]
