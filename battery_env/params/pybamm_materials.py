"""Material functions of PyBaMM's ``Chen2020`` and ``Prada2013`` sets, with exact derivatives.

Two functional forms cover every non-constant function of both sets (compiled kinds
:attr:`~battery_env.params.MaterialKind.EXP_TANH` and
:attr:`~battery_env.params.MaterialKind.POWER_SUM`):

* ``c0 + c1 x + sum_j e_j exp(f_j (x - g_j)) + sum_i a_i tanh(m_i (x - b_i))``: the LG M50
  graphite and NMC811 OCPs of Chen et al. (2020) and the LFP OCP of Afshar et al. (2017);
* ``sum_i a_i (s x)^p_i``: the electrolyte conductivities of Nyman et al. (2008) (Chen2020)
  and of Prada et al. (2013), and the Nyman diffusivity.

Coefficients are PyBaMM's, copied from ``pybamm/input/parameters/lithium_ion/Chen2020.py``
and ``Prada2013.py`` (PyBaMM 26.10.1.1) and written in the same grouping, e.g.
``29.8538 * (sto - 0.1234)``, so that the values agree with PyBaMM's to round-off. The
exchange-current densities of both sets are ``m_ref exp(E_r / R (1/298.15 - 1/T))
sqrt(c_e c_s (c_max - c_s))``, the model's own form (``k``, ``E_k`` and ``T_ref`` of the
:class:`~battery_env.params.ParameterSet`); no function of these sets depends on temperature
otherwise (the Nyman and Prada electrolyte functions ignore their T argument, the particle
diffusivities are constants).
"""

from __future__ import annotations

from functools import partial

import numpy as np

from .base import MaterialFunction, MaterialKind

#: PyBaMM's constants (SI 2019 exact: e N_A and k_B N_A), not the rounded 96485.33212 and
#: 8.314462618 of the older sets (3e-11 and 2e-11 relative apart).
FARADAY = 1.602176634e-19 * 6.02214076e23
R_GAS = 1.380649e-23 * 6.02214076e23


def fast_tanh(u):
    """``tanh(u)`` as ``1 - 2 / (exp(2 u) + 1)``, the formula of the compiled engine
    (:func:`battery_env.model.kernel.fast_tanh`), so that the two keep agreeing to round-off."""
    with np.errstate(over="ignore"):  # exp(2 u) = inf in the tails: tanh = 1 exactly
        return 1.0 - 2.0 / (np.exp(2.0 * u) + 1.0)


def power(y, p: float):
    """``y ** p`` as the compiled engine takes it (:func:`battery_env.model.kernel.power`):
    integer ``0 <= p <= 8`` by multiplications, half-integers up to 8.5 times ``sqrt(y)``, in
    the same order (the same bits); other powers by ``**``."""
    y = np.asarray(y, dtype=float)
    if not (p >= 0.0 and p <= 8.5) or (p != int(p) and p - int(p) != 0.5):  # (NaN included)
        return y**p
    k = int(p)
    if p == k:
        if k == 0:
            return np.ones(y.shape)
        r = y
    else:
        with np.errstate(invalid="ignore"):  # sqrt of a negative y: NaN, as y ** 0.5 gives
            r = np.sqrt(y)
        k += 1
    for _ in range(k - 1):
        r = r * y
    return r


def _exp_tanh_vd(c0, c1, exps, tanhs, x):
    """Value and derivative of ``c0 + c1 x + sum e exp(f (x - g)) + sum a tanh(m (x - b))``."""
    x = np.asarray(x, dtype=float)
    v = c0 + c1 * x
    d = np.full(x.shape, c1)
    for e, f, g in exps:
        ex = e * np.exp(f * (x - g))
        v = v + ex
        d = d + f * ex
    for a, m, b in tanhs:
        th = fast_tanh(m * (x - b))
        v = v + a * th
        d = d + a * m * (1.0 - th * th)
    return v, d


def _exp_tanh_value(c0, c1, exps, tanhs, x):
    return _exp_tanh_vd(c0, c1, exps, tanhs, x)[0]


def _exp_tanh_deriv(c0, c1, exps, tanhs, x):
    return _exp_tanh_vd(c0, c1, exps, tanhs, x)[1]


def exp_tanh_function(
    name: str,
    c0: float,
    c1: float = 0.0,
    exps: tuple[tuple[float, float, float], ...] = (),
    tanhs: tuple[tuple[float, float, float], ...] = (),
) -> MaterialFunction:
    """``c0 + c1 x + sum_j e_j exp(f_j (x - g_j)) + sum_i a_i tanh(m_i (x - b_i))``.

    Parameters
    ----------
    name : str
        Description with units.
    c0, c1 : float
        Constant and linear coefficients.
    exps : tuple of (e, f, g)
        Exponential terms.
    tanhs : tuple of (a, m, b)
        Hyperbolic-tangent terms.
    """
    exps = tuple(tuple(float(v) for v in t) for t in exps)
    tanhs = tuple(tuple(float(v) for v in t) for t in tanhs)
    if any(len(t) != 3 for t in exps + tanhs):
        raise ValueError("exps and tanhs must be tuples of 3-tuples")
    coef = (float(c0), float(c1), len(exps))
    coef += tuple(t[0] for t in exps) + tuple(t[1] for t in exps) + tuple(t[2] for t in exps)
    coef += (len(tanhs),)
    coef += tuple(t[0] for t in tanhs) + tuple(t[1] for t in tanhs) + tuple(t[2] for t in tanhs)
    args = (float(c0), float(c1), exps, tanhs)
    return MaterialFunction(
        name,
        partial(_exp_tanh_value, *args),
        partial(_exp_tanh_deriv, *args),
        vd=partial(_exp_tanh_vd, *args),
        compiled=(MaterialKind.EXP_TANH, coef),
    )


def _power_sum_vd(s, terms, x):
    """Value and derivative of ``sum a (s x)^p`` (x >= 0)."""
    y = s * np.asarray(x, dtype=float)
    v = np.zeros(y.shape)
    d = np.zeros(y.shape)
    for a, p in terms:
        v = v + a * power(y, p)
        if p != 0.0:
            d = d + (a * p * s) * power(y, p - 1.0)
    return v, d


def _power_sum_value(s, terms, x):
    return _power_sum_vd(s, terms, x)[0]


def _power_sum_deriv(s, terms, x):
    return _power_sum_vd(s, terms, x)[1]


def power_sum_function(name: str, s: float, terms: tuple[tuple[float, float], ...]):
    """``sum_i a_i (s x)^p_i`` for ``x >= 0``, ``terms = ((a_1, p_1), ...)``.

    Powers are 0 or >= 1 so that the derivative is finite at x = 0.
    """
    terms = tuple((float(a), float(p)) for a, p in terms)
    if any(not (p == 0.0 or p >= 1.0) for _, p in terms):
        raise ValueError(f"powers must be 0 or >= 1, got {[p for _, p in terms]}")
    coef = (float(s), len(terms), *(a for a, _ in terms), *(p for _, p in terms))
    return MaterialFunction(
        name,
        partial(_power_sum_value, float(s), terms),
        partial(_power_sum_deriv, float(s), terms),
        vd=partial(_power_sum_vd, float(s), terms),
        compiled=(MaterialKind.POWER_SUM, coef),
    )


# ------------------------------------------------------------------ the sets' functions
def graphite_lgm50_ocp_chen2020() -> MaterialFunction:
    """PyBaMM ``graphite_LGM50_ocp_Chen2020`` [V] (Chen et al. 2020; also used by Prada2013).

    ``1.9793 exp(-39.3631 x) + 0.2482 - 0.0909 tanh(29.8538 (x - 0.1234))
    - 0.04478 tanh(14.9159 (x - 0.2769)) - 0.0205 tanh(30.4444 (x - 0.6103))``.
    """
    return exp_tanh_function(
        "U_n(theta) LG M50 graphite, Chen2020 [V]",
        0.2482,
        exps=((1.9793, -39.3631, 0.0),),
        tanhs=((-0.0909, 29.8538, 0.1234), (-0.04478, 14.9159, 0.2769), (-0.0205, 30.4444, 0.6103)),
    )


def nmc_lgm50_ocp_chen2020() -> MaterialFunction:
    """PyBaMM ``nmc_LGM50_ocp_Chen2020`` [V] (Chen et al. 2020).

    ``-0.8090 x + 4.4875 - 0.0428 tanh(18.5138 (x - 0.5542))
    - 17.7326 tanh(15.7890 (x - 0.3117)) + 17.5842 tanh(15.9308 (x - 0.3120))``.
    """
    return exp_tanh_function(
        "U_p(theta) LG M50 NMC811, Chen2020 [V]",
        4.4875,
        -0.8090,
        tanhs=((-0.0428, 18.5138, 0.5542), (-17.7326, 15.7890, 0.3117), (17.5842, 15.9308, 0.3120)),
    )


def lfp_ocp_afshar2017() -> MaterialFunction:
    """PyBaMM ``LFP_ocp_Afshar2017`` [V] (Afshar et al. 2017, used by Prada2013).

    ``3.4077 - 0.020269 x + 0.5 exp(-150 x) - 0.9 exp(-30 (1 - x))``; the last term is
    written ``-0.9 exp(30 (x - 1))``.
    """
    return exp_tanh_function(
        "U_p(theta) LFP, Afshar2017 [V]",
        3.4077,
        -0.020269,
        exps=((0.5, -150.0, 0.0), (-0.9, 30.0, 1.0)),
    )


def electrolyte_diffusivity_nyman2008() -> MaterialFunction:
    """PyBaMM ``electrolyte_diffusivity_Nyman2008`` [m^2/s], no temperature dependence.

    ``8.794e-11 y^2 - 3.972e-10 y + 4.862e-10``, y = c_e / 1000.
    """
    return power_sum_function(
        "D_e(c_e) LiPF6 in EC:EMC, Nyman2008 [m^2/s]",
        1e-3,
        ((8.794e-11, 2.0), (-3.972e-10, 1.0), (4.862e-10, 0.0)),
    )


def electrolyte_conductivity_nyman2008() -> MaterialFunction:
    """PyBaMM ``electrolyte_conductivity_Nyman2008`` [S/m], no temperature dependence.

    ``0.1297 y^3 - 2.51 y^1.5 + 3.329 y``, y = c_e / 1000.
    """
    return power_sum_function(
        "kappa(c_e) LiPF6 in EC:EMC, Nyman2008 [S/m]",
        1e-3,
        ((0.1297, 3.0), (-2.51, 1.5), (3.329, 1.0)),
    )


def electrolyte_conductivity_prada2013() -> MaterialFunction:
    """PyBaMM ``electrolyte_conductivity_Prada2013`` [S/m], no temperature dependence.

    ``(4.1253e-4 + 5.007 y - 4721.2 y^2 + 1.5094e6 y^3 - 1.6018e8 y^4) * 1e3`` with
    y = c_e / 1e6 (PyBaMM's scaling, kept as it is).
    """
    coefs = (4.1253e-4, 5.007, -4721.2, 1.5094e6, -1.6018e8)
    return power_sum_function(
        "kappa(c_e) Prada2013 [S/m]",
        1e-6,
        tuple((1e3 * a, float(p)) for p, a in enumerate(coefs)),
    )
