"""DUALFOIL material fits shared by the LiCoO2/graphite sets, with analytic derivatives.

Sources: the DUALFOIL fits as used by fastDFN (``refPotentialAnode/Cathode.m``,
``electrolyteDe/Cond.m``) and PyBaMM's Marquis2019 set. theta is a stoichiometry, c a
concentration in mol/m^3. Each tanh sum is stored as coefficient tables so that the value
and its first and second derivatives come from one place.
"""

from __future__ import annotations

from functools import partial

import numpy as np

from ._fits_jit import tanh_sum3
from .base import MaterialFunction, MaterialKind

# U_n(theta) = 0.194 + 1.5 exp(-120 theta) + sum_i a_i tanh((theta - b_i) / w_i)   [V]
_UN_A = np.array([0.0351, -0.0045, -0.035, -0.0147, -0.102, -0.022, -0.011, 0.0155])
_UN_B = np.array([0.286, 0.849, 0.9233, 0.5, 0.194, 0.9, 0.124, 0.105])
_UN_W = np.array([0.083, 0.119, 0.05, 0.034, 0.142, 0.0164, 0.0226, 0.029])

# U_p(theta) = 2.16216 + sum_i a_i tanh(b_i + m_i theta)   [V]
_UP_A = np.array([0.07645, 2.1581, -0.14169, 0.2051, 0.2531, -0.02167])
_UP_B = np.array([30.834, 52.294, 11.0923, 1.4684, 0.56478 / 0.1316, -0.525 / 0.006])
_UP_M = np.array([-54.4806, -50.294, -19.8543, -5.4888, -1.0 / 0.1316, 1.0 / 0.006])


def _tanh_sums(theta, a, b, m):
    t = np.ascontiguousarray(theta, dtype=float).ravel()
    v = np.empty_like(t)
    d1 = np.empty_like(t)
    d2 = np.empty_like(t)
    tanh_sum3(t, a, b, m, v, d1, d2)
    shape = np.shape(theta)
    return v.reshape(shape), d1.reshape(shape), d2.reshape(shape)


_UN_M = 1.0 / _UN_W
_UN_BB = -_UN_B / _UN_W


def graphite_all(theta):
    """U_n and its first two derivatives (value, d/dtheta, d2/dtheta2)."""
    t = np.asarray(theta, dtype=float)
    v, d1, d2 = _tanh_sums(t, _UN_A, _UN_BB, _UN_M)
    ex = 1.5 * np.exp(-120.0 * t)
    return 0.194 + ex + v, -120.0 * ex + d1, 14400.0 * ex + d2


def lco_all(s):
    """The LiCoO2 fit U_p(s) and its first two derivatives."""
    v, d1, d2 = _tanh_sums(np.asarray(s, dtype=float), _UP_A, _UP_B, _UP_M)
    return 2.16216 + v, d1, d2


def ocp_graphite(theta):
    """U_n(theta) of MCMB 2528 graphite [V] (valid 0.01 < theta < 0.9)."""
    return graphite_all(theta)[0]


def docp_graphite(theta):
    return graphite_all(theta)[1]


def d2ocp_graphite(theta):
    return graphite_all(theta)[2]


def ocp_lco_fit(s):
    """The DUALFOIL LiCoO2 fit U_p(s) [V] (valid 0.5 < s < 0.99)."""
    return lco_all(s)[0]


def docp_lco_fit(s):
    return lco_all(s)[1]


def d2ocp_lco_fit(s):
    return lco_all(s)[2]


#: Window of the graphite fit (see GRAPHITE_WINDOW_SOURCE).
GRAPHITE_WINDOW = (1e-8, 1.0 - 1e-8)
GRAPHITE_WINDOW_SOURCE = (
    "U_n (DUALFOIL MCMB 2528 fit): DUALFOIL quotes 0.01 < theta < 0.9, but the fit is smooth "
    "on all of [0, 1] (U_n from 1.82 V at 0 to 0.059 V at 1) and the sets' own SOC scales use "
    "it outside that range (fastdfn down to 0.0095, marquis2019 up to 0.949, as PyBaMM does), "
    "so its window is the model's domain (0, 1), closed 1e-8 short of the ends (where the "
    "exchange current, proportional to sqrt(theta (1 - theta)), vanishes)."
)
#: Window of the LiCoO2 fit in its argument s = stretch * theta (see LCO_WINDOW_SOURCE).
LCO_FIT_WINDOW = (0.35, 1.03)
LCO_WINDOW_SOURCE = (
    "U_p (DUALFOIL LiCoO2 fit, argument s = stretch * theta): DUALFOIL quotes 0.5 < s < 0.99; "
    "the fit is smooth and monotone below 0.5 (U_p(0.35) = 4.45 V), and PyBaMM's Marquis2019 "
    "SOC scale uses it up to s = 1.0206 (its 0 % at 3.105 V). Past s = 1.03 (U_p = 2.73 V) the "
    "fit extrapolates its discharge knee towards U_p = 0 (1.04: 1.72 V, 1.06: 0.09 V), which "
    "is what gave negative cell voltages on over-discharge, so the window is 0.35 <= s <= 1.03 "
    "(and theta <= 1 - 1e-8)."
)


def lco_window(stretch: float = 1.0) -> tuple[float, float]:
    """The LiCoO2 fit's window in theta for ``U_p(stretch * theta)``."""
    lo, hi = LCO_FIT_WINDOW
    return (lo / stretch, min(hi / stretch, GRAPHITE_WINDOW[1]))


def _fit_spec(k0, s, order, c0, c1, c2, a, b, m):
    return (MaterialKind.FIT, (k0, s, order, c0, c1, c2, len(a), *a, *b, *m))


def _graphite_spec(k0=1.0, order=0):
    return _fit_spec(k0, 1.0, order, 0.194, 1.5, -120.0, _UN_A, _UN_BB, _UN_M)


def _lco_spec(stretch, k0=1.0, order=0):
    return _fit_spec(k0, stretch, order, 2.16216, 0.0, 0.0, _UP_A, _UP_B, _UP_M)


def _fit_eval(fit, k0: float, s: float, order: int, t):
    """``k0 * fit^(order)(s t)`` and its t-derivative, from one pass over the fit."""
    vals = fit(s * np.asarray(t, dtype=float))
    return k0 * vals[order], k0 * s * vals[order + 1]


def _fit_value(fit, k0, s, order, t):
    return _fit_eval(fit, k0, s, order, t)[0]


def _fit_deriv(fit, k0, s, order, t):
    return _fit_eval(fit, k0, s, order, t)[1]


def _fit_function(name, fit, k0, s, order, spec) -> MaterialFunction:
    # partials of module-level functions keep parameter sets picklable
    return MaterialFunction(
        name,
        partial(_fit_value, fit, k0, s, order),
        partial(_fit_deriv, fit, k0, s, order),
        vd=partial(_fit_eval, fit, k0, s, order),
        compiled=spec,
    )


def graphite_ocp() -> MaterialFunction:
    """U_n(theta) of MCMB 2528 graphite [V]."""
    return _fit_function(
        "U_n(theta) graphite MCMB 2528 [V]", graphite_all, 1.0, 1.0, 0, _graphite_spec()
    )


def lco_ocp(stretch: float = 1.0) -> MaterialFunction:
    """LiCoO2 OCP evaluated at ``stretch * theta`` (PyBaMM's Marquis2019 uses 1.062)."""
    s = float(stretch)
    return _fit_function(f"U_p({s:g} theta) LiCoO2 [V]", lco_all, 1.0, s, 0, _lco_spec(s))


def graphite_entropic_moura2016(c_max: float) -> MaterialFunction:
    """PyBaMM's "entropic change Moura2016": (dU_n/dtheta) / c_max, used as dU/dT [V/K]."""
    k0 = 1.0 / float(c_max)
    return _fit_function(
        "dU_n/dT = U_n'(theta)/c_max [V/K]",
        graphite_all,
        k0,
        1.0,
        1,
        _graphite_spec(k0, order=1),
    )


def lco_entropic_moura2016(c_max: float, stretch: float) -> MaterialFunction:
    """PyBaMM's positive "entropic change Moura2016": U_p'(stretch theta) / c_max [V/K]."""
    s = float(stretch)
    k0 = 1.0 / float(c_max)
    return _fit_function(
        "dU_p/dT = U_p'(s theta)/c_max [V/K]", lco_all, k0, s, 1, _lco_spec(s, k0, order=1)
    )


def _de_capiglia(c):
    return 5.34e-10 * np.exp(-0.65e-3 * np.asarray(c, float))


def _dde_capiglia(c):
    return -0.65e-3 * _de_capiglia(c)


def electrolyte_diffusivity_capiglia() -> MaterialFunction:
    """D_e(c) = 5.34e-10 exp(-0.65 c/1000) m^2/s at T_ref."""
    return MaterialFunction(
        "D_e(c_e) [m^2/s]",
        _de_capiglia,
        _dde_capiglia,
        compiled=(MaterialKind.EXP, (5.34e-10, -0.65e-3)),
    )


def _kappa_capiglia(c):
    x = 1e-3 * np.asarray(c, float)
    return 0.0911 + x * (1.9101 + x * (-1.052 + 0.1554 * x))


def _dkappa_capiglia(c):
    x = 1e-3 * np.asarray(c, float)
    return 1e-3 * (1.9101 + x * (-2.104 + 0.4662 * x))


def electrolyte_conductivity_capiglia() -> MaterialFunction:
    """kappa(c) = 0.0911 + 1.9101 x - 1.052 x^2 + 0.1554 x^3 S/m, x = c/1000, at T_ref."""
    return MaterialFunction(
        "kappa(c_e) [S/m]",
        _kappa_capiglia,
        _dkappa_capiglia,
        compiled=(MaterialKind.POLY, (4, 0.0911, 1.9101e-3, -1.052e-6, 0.1554e-9)),
    )
