"""Tabulated material functions: C2 cubic splines on uniform knots (``MaterialKind.SPLINE``).

A function imported from PyBaMM (or any smooth function of one variable) is sampled on
``n + 1`` uniform knots and interpolated by scipy's not-a-knot cubic spline (C2). The spline is
stored in Hermite form, its knot values ``y_i`` and knot slopes ``m_i``: on each interval it
is the cubic Hermite polynomial of its two end knots, which is the same C2 cubic. Beyond the end
knots it continues linearly with the end slope. Value and derivative are those of this
piecewise polynomial exactly, here (NumPy) and in the compiled kernel
(``battery_env.model.kernel._eval_spline``, the same arithmetic), so the Newton Jacobian is
exact for what the model computes.
"""

from __future__ import annotations

from collections.abc import Callable
from functools import partial

import numpy as np

from .base import MaterialFunction, MaterialKind


def _spline_eval(coef: np.ndarray, x):
    """Value and derivative of a ``SPLINE`` coefficient vector at ``x`` (any shape)."""
    x0, h, nint = coef[0], coef[1], int(coef[2])
    y = coef[3 : 4 + nint]
    m = coef[4 + nint : 5 + 2 * nint]
    xa = np.asarray(x, dtype=float)
    u = (xa - x0) * (1.0 / h)
    q = np.clip(np.floor(u), 0, nint - 1).astype(np.int64)
    q = np.where(np.isfinite(u), q, 0)
    t = u - q
    y0, y1 = y[q], y[q + 1]
    m0, m1 = m[q] * h, m[q + 1] * h
    a = 2.0 * (y0 - y1) + m0 + m1
    b = 3.0 * (y1 - y0) - 2.0 * m0 - m1
    v = y0 + t * (m0 + t * (b + t * a))
    d = (m0 + 2.0 * b * t + 3.0 * a * (t * t)) * (1.0 / h)
    lo, hi = u <= 0.0, u >= nint
    v = np.where(lo, y[0] + m[0] * (xa - x0), v)
    d = np.where(lo, m[0], d)
    v = np.where(hi, y[nint] + m[nint] * (xa - x0 - nint * h), v)
    d = np.where(hi, m[nint], d)
    return v, d


def _spline_value(coef, x):
    return _spline_eval(coef, x)[0]


def _spline_deriv(coef, x):
    return _spline_eval(coef, x)[1]


def spline_from_coefficients(name: str, coef) -> MaterialFunction:
    """The :class:`MaterialFunction` of a ``SPLINE`` coefficient vector
    ``(x0, h, n, y_0..y_n, m_0..m_n)`` (see :class:`~battery_env.params.MaterialKind`).

    Raises
    ------
    ValueError
        ``coef`` is not a finite vector of that layout (h > 0, n >= 1).
    """
    c = np.array(coef, dtype=float).ravel()
    if c.size < 3 or not np.all(np.isfinite(c)):
        raise ValueError(f"coef: a finite vector (x0, h, n, y.., m..) is needed for {name!r}")
    nint = int(c[2])
    if c[2] != nint or nint < 1 or c[1] <= 0.0 or c.size != 5 + 2 * nint:
        raise ValueError(
            f"coef: {name!r} needs h > 0, an integer n >= 1 and 2 n + 5 entries, got "
            f"h={c[1]!r}, n={c[2]!r}, {c.size} entries"
        )
    c.setflags(write=False)
    return MaterialFunction(
        name,
        partial(_spline_value, c),
        partial(_spline_deriv, c),
        vd=partial(_spline_eval, c),
        compiled=(MaterialKind.SPLINE, tuple(c.tolist())),
    )


def tabulate(
    name: str, fn: Callable[[np.ndarray], np.ndarray], lo: float, hi: float, n: int
) -> tuple[MaterialFunction, float]:
    """Sample ``fn`` on ``n + 1`` uniform knots of ``[lo, hi]`` and return its C2 spline.

    Returns
    -------
    (MaterialFunction, float)
        The spline and its largest deviation from ``fn`` at the interval midpoints (the
        interpolation error, in the function's unit).

    Raises
    ------
    ValueError
        ``fn`` is not finite on the knots.
    """
    from scipy.interpolate import CubicSpline

    x = np.linspace(lo, hi, n + 1)
    with np.errstate(all="ignore"):  # non-finite values are reported below
        y = np.asarray(fn(x), dtype=float) * np.ones_like(x)
    if not np.all(np.isfinite(y)):
        bad = x[~np.isfinite(y)]
        raise ValueError(f"{name}: not finite at {bad[:5].tolist()} (tabulating [{lo}, {hi}])")
    cs = CubicSpline(x, y, bc_type="not-a-knot")
    m = cs(x, 1)
    h = (hi - lo) / n
    mf = spline_from_coefficients(name, (lo, h, n, *y.tolist(), *m.tolist()))
    xm = 0.5 * (x[1:] + x[:-1])
    err = float(np.max(np.abs(mf(xm) - np.asarray(fn(xm), dtype=float))))
    return mf, err
