"""DUALFOIL material fits shared by the LiCoO2/graphite sets, with analytic derivatives.

Sources: the DUALFOIL fits as used by fastDFN (``refPotentialAnode/Cathode.m``,
``electrolyteDe/Cond.m``) and PyBaMM's Marquis2019 set. theta is a stoichiometry, c a
concentration in mol/m^3. Each tanh sum is stored as coefficient tables so that the value
and its first and second derivatives come from one place.
"""

from __future__ import annotations

import numpy as np

from .base import MaterialFunction

# U_n(theta) = 0.194 + 1.5 exp(-120 theta) + sum_i a_i tanh((theta - b_i) / w_i)   [V]
_UN_A = np.array([0.0351, -0.0045, -0.035, -0.0147, -0.102, -0.022, -0.011, 0.0155])
_UN_B = np.array([0.286, 0.849, 0.9233, 0.5, 0.194, 0.9, 0.124, 0.105])
_UN_W = np.array([0.083, 0.119, 0.05, 0.034, 0.142, 0.0164, 0.0226, 0.029])

# U_p(theta) = 2.16216 + sum_i a_i tanh(b_i + m_i theta)   [V]
_UP_A = np.array([0.07645, 2.1581, -0.14169, 0.2051, 0.2531, -0.02167])
_UP_B = np.array([30.834, 52.294, 11.0923, 1.4684, 0.56478 / 0.1316, -0.525 / 0.006])
_UP_M = np.array([-54.4806, -50.294, -19.8543, -5.4888, -1.0 / 0.1316, 1.0 / 0.006])


def _tanh_sum(theta, a, b, m, order):
    t = np.asarray(theta, dtype=float)[..., None]
    th = np.tanh(b + m * t)
    if order == 0:
        return np.sum(a * th, axis=-1)
    sech2 = 1.0 - th * th
    if order == 1:
        return np.sum(a * m * sech2, axis=-1)
    return np.sum(-2.0 * a * m * m * th * sech2, axis=-1)


_UN_M = 1.0 / _UN_W
_UN_BB = -_UN_B / _UN_W


def ocp_graphite(theta):
    """U_n(theta) of MCMB 2528 graphite [V] (valid 0.01 < theta < 0.9)."""
    t = np.asarray(theta, dtype=float)
    return 0.194 + 1.5 * np.exp(-120.0 * t) + _tanh_sum(t, _UN_A, _UN_BB, _UN_M, 0)


def docp_graphite(theta):
    t = np.asarray(theta, dtype=float)
    return -180.0 * np.exp(-120.0 * t) + _tanh_sum(t, _UN_A, _UN_BB, _UN_M, 1)


def d2ocp_graphite(theta):
    t = np.asarray(theta, dtype=float)
    return 21600.0 * np.exp(-120.0 * t) + _tanh_sum(t, _UN_A, _UN_BB, _UN_M, 2)


def ocp_lco_fit(s):
    """The DUALFOIL LiCoO2 fit U_p(s) [V] (valid 0.5 < s < 0.99)."""
    return 2.16216 + _tanh_sum(s, _UP_A, _UP_B, _UP_M, 0)


def docp_lco_fit(s):
    return _tanh_sum(s, _UP_A, _UP_B, _UP_M, 1)


def d2ocp_lco_fit(s):
    return _tanh_sum(s, _UP_A, _UP_B, _UP_M, 2)


def graphite_ocp() -> MaterialFunction:
    return MaterialFunction("U_n(theta) graphite MCMB 2528 [V]", ocp_graphite, docp_graphite)


def lco_ocp(stretch: float = 1.0) -> MaterialFunction:
    """LiCoO2 OCP evaluated at ``stretch * theta`` (PyBaMM's Marquis2019 uses 1.062)."""
    s = float(stretch)
    return MaterialFunction(
        f"U_p({s:g} theta) LiCoO2 [V]",
        lambda t: ocp_lco_fit(s * np.asarray(t, float)),
        lambda t: s * docp_lco_fit(s * np.asarray(t, float)),
    )


def graphite_entropic_moura2016(c_max: float) -> MaterialFunction:
    """PyBaMM's "entropic change Moura2016": (dU_n/dtheta) / c_max, used as dU/dT [V/K]."""
    return MaterialFunction(
        "dU_n/dT = U_n'(theta)/c_max [V/K]",
        lambda t: docp_graphite(t) / c_max,
        lambda t: d2ocp_graphite(t) / c_max,
    )


def lco_entropic_moura2016(c_max: float, stretch: float) -> MaterialFunction:
    """PyBaMM's positive "entropic change Moura2016": U_p'(stretch theta) / c_max [V/K]."""
    s = float(stretch)
    return MaterialFunction(
        "dU_p/dT = U_p'(s theta)/c_max [V/K]",
        lambda t: docp_lco_fit(s * np.asarray(t, float)) / c_max,
        lambda t: s * d2ocp_lco_fit(s * np.asarray(t, float)) / c_max,
    )


def electrolyte_diffusivity_capiglia() -> MaterialFunction:
    """D_e(c) = 5.34e-10 exp(-0.65 c/1000) m^2/s at T_ref."""
    return MaterialFunction(
        "D_e(c_e) [m^2/s]",
        lambda c: 5.34e-10 * np.exp(-0.65e-3 * np.asarray(c, float)),
        lambda c: -0.65e-3 * 5.34e-10 * np.exp(-0.65e-3 * np.asarray(c, float)),
    )


def electrolyte_conductivity_capiglia() -> MaterialFunction:
    """kappa(c) = 0.0911 + 1.9101 x - 1.052 x^2 + 0.1554 x^3 S/m, x = c/1000, at T_ref."""

    def value(c):
        x = 1e-3 * np.asarray(c, float)
        return 0.0911 + x * (1.9101 + x * (-1.052 + 0.1554 * x))

    def deriv(c):
        x = 1e-3 * np.asarray(c, float)
        return 1e-3 * (1.9101 + x * (-2.104 + 0.4662 * x))

    return MaterialFunction("kappa(c_e) [S/m]", value, deriv)
