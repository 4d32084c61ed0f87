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
back-off.
"""

from __future__ import annotations

import copy
import functools
import inspect
from typing import Any

from battery_env import DFN
from battery_env._checks import ArgumentTypeError, real

from .base import Governor, GovernorResult

__all__ = ["check_backoff", "make_estimator", "estimate_std", "govern_estimate"]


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
