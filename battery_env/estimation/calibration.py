r"""Calibration of a filter's model-error term (``model_error_std``) from perturbed plants.

A filter on the nominal model reports ``sigma_x = sqrt(h P h^T)`` for each output: the
spread that the *state* uncertainty causes. When the plant's parameters differ from the
model's (a diffusivity, a reaction rate, the capacity), the output has a further error at
the very state the filter believes in, which ``P`` does not contain. Model it as an
independent, zero-mean error of standard deviation ``sigma_m`` per output, so that the
total error ``e = y_true - y_hat`` has variance ``sigma_x^2 + sigma_m^2``. Over a set of
calibration runs (plants drawn from the parameter uncertainty, seeds disjoint from any
evaluation) the moment estimate is::

    sigma_m^2 = max(0, mean(e^2) - mean(sigma_x^2))

(the RMS of the error beyond the state standard deviation, pooled over every sample after a
start-up window, so the filter's convergence from a wrong initial SOC, which ``P`` does
describe, is left out). The error is mostly a per-plant bias, not white noise; the pooled
RMS treats the plant as the random draw, and the back-off multiple ``k`` then sets how far
into that distribution the governor is protected (a Gaussian ``Phi(k)`` per constraint and
instant). Which ``k`` suffices on the true plants is an empirical question, answered on
evaluation runs the calibration never saw (``scripts/bench_estimation.py``).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from .._checks import integer

__all__ = ["model_error_std"]


def model_error_std(
    errors: Mapping[str, Sequence[np.ndarray]],
    state_std: Mapping[str, Sequence[np.ndarray]],
    *,
    skip: int = 0,
) -> dict[str, float]:
    """RMS output error beyond the filter's state standard deviation, per output.

    Parameters
    ----------
    errors : Mapping[str, sequence of array_like]
        Per output name, one array per calibration run of ``y_true - y_estimate`` at each
        sample (e.g. ``Trajectory.outputs[n] - Trajectory.estimate_outputs[n]``), in the
        output's unit.
    state_std : Mapping[str, sequence of array_like]
        The filter's reported standard deviation at the same samples, from a filter
        *without* a model-error term (the state part ``sqrt(h P h^T)``); same names and
        shapes as ``errors``.
    skip : int
        Samples left out at the start of every run (the filter's convergence), default 0.

    Returns
    -------
    dict[str, float]
        ``sigma_m = sqrt(max(0, mean(e^2) - mean(sigma_x^2)))`` per output, pooled over all
        runs' samples after ``skip``: the filter's ``model_error_std``.

    Raises
    ------
    ValueError
        Names or shapes that differ between the two, no sample left after ``skip``, or a
        non-finite value (named).
    """
    skip = integer("skip", skip, lo=0)
    if set(errors) != set(state_std):
        raise ValueError(
            f"errors and state_std: different outputs ({sorted(errors)} vs {sorted(state_std)})"
        )
    out = {}
    for name in errors:
        es, ss = list(errors[name]), list(state_std[name])
        if len(es) != len(ss):
            raise ValueError(f"errors[{name!r}]: {len(es)} runs, state_std has {len(ss)}")
        e2, s2 = [], []
        for e, s in zip(es, ss, strict=True):
            e, s = np.asarray(e, dtype=float), np.asarray(s, dtype=float)
            if e.shape != s.shape or e.ndim != 1:
                raise ValueError(
                    f"errors[{name!r}]: each run must be a 1-d array shaped like its state_std"
                    f" (got {e.shape} and {s.shape})"
                )
            e2.append(e[skip:] ** 2)
            s2.append(s[skip:] ** 2)
        e2, s2 = np.concatenate(e2) if e2 else np.empty(0), np.concatenate(s2) if s2 else None
        if e2.size == 0:
            raise ValueError(f"errors[{name!r}]: no sample after skip={skip}")
        if not (np.all(np.isfinite(e2)) and np.all(np.isfinite(s2))):
            raise ValueError(f"errors[{name!r}] / state_std[{name!r}]: non-finite values")
        out[name] = float(np.sqrt(max(0.0, float(e2.mean() - s2.mean()))))
    return out
